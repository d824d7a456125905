//! The workspace's shape (issue 12): no import cycle between the modules of any crate, so that
//! every crate reads as layers, each module below the ones that use it.
//!
//! A module's dependencies are the sibling top-level modules its code names as `crate::NAME`,
//! anywhere in its files (its own submodules and its tests included). Doc comments are left out:
//! a link to a sibling is a reader's pointer, not a dependency. Cargo already refuses cycles
//! between crates, so only the modules inside each crate are checked.
//!
//! And no source builds in the checkout's path: CI's clone and a developer's share one target
//! directory, where cargo keeps a test binary whose sources did not change, so a path from
//! `CARGO_MANIFEST_DIR` read by `env!` would send that test to files of the other checkout (stale ones).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The source directory of every workspace member of the root `Cargo.toml`: the folder of its
/// `[lib] path` where it sets one (the root package's is `services/cli/src`), else `src`.
fn member_sources(root: &Path) -> Vec<PathBuf> {
    let table = |path: &Path| -> toml::Table {
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    };
    let members = table(&root.join("Cargo.toml"))["workspace"]["members"].as_array().expect("workspace.members is a list").clone();
    members
        .iter()
        .map(|m| {
            let dir = root.join(m.as_str().expect("a workspace member is a path"));
            let lib_path = table(&dir.join("Cargo.toml")).get("lib").and_then(|l| l.get("path")).and_then(|p| p.as_str()).map(String::from);
            match lib_path {
                Some(p) => dir.join(p).parent().expect("a lib path names a file").to_path_buf(),
                None => dir.join("src"),
            }
        })
        .collect()
}

/// The repository, looked up when the test runs (see `no_test_builds_in_the_checkouts_path`).
fn repo_root() -> PathBuf {
    PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR"))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.expect("a readable directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The top-level module a file of `src` belongs to (`None` for the crate root files).
fn top_module(src: &Path, file: &Path) -> Option<String> {
    let rel = file.strip_prefix(src).expect("the file lies under src");
    let first = rel.components().next()?.as_os_str().to_str()?.to_string();
    let name = first.strip_suffix(".rs").unwrap_or(&first).to_string();
    (!matches!(name.as_str(), "lib" | "main") || rel.components().count() > 1).then_some(name)
}

/// The top-level names `code` reaches through `crate::`: `crate::a::X` gives `a`, and a group
/// `crate::{a::X, b}` (over several lines too) gives `a` and `b`.
fn crate_paths(code: &str) -> Vec<String> {
    let ident = |s: &str| -> String { s.trim_start().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect() };
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(at) = rest.find("crate::") {
        let before = rest[..at].chars().next_back();
        rest = &rest[at + "crate::".len()..];
        // `$crate::` (macros) and `diverwatch_crate::` are not this crate's paths.
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '$') {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            // The group's items at depth 0, up to its closing brace.
            let (mut depth, mut item_start, mut end) = (0usize, 0usize, group.len());
            for (k, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => {
                        end = k;
                        break;
                    }
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        out.push(ident(&group[item_start..k]));
                        item_start = k + 1;
                    }
                    _ => {}
                }
            }
            out.push(ident(&group[item_start..end]));
        } else {
            out.push(ident(rest));
        }
    }
    out.retain(|n| !n.is_empty() && n != "self");
    out
}

/// Module -> the sibling modules it uses, for one crate's `src`.
fn module_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    let modules: BTreeSet<String> = files.iter().filter_map(|f| top_module(src, f)).collect();
    let mut graph: BTreeMap<String, BTreeSet<String>> = modules.iter().map(|m| (m.clone(), BTreeSet::new())).collect();
    for file in &files {
        let Some(module) = top_module(src, file) else { continue };
        let text = std::fs::read_to_string(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let code: Vec<&str> = text.lines().filter(|l| !l.trim_start().starts_with("//")).collect();
        for used in crate_paths(&code.join("\n")) {
            if used != module && modules.contains(&used) {
                graph.entry(module.clone()).or_default().insert(used);
            }
        }
    }
    graph
}

/// One cycle of `graph`, as the modules along it (first = last), if there is one.
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        Open,
        Done,
    }
    fn visit(m: &str, graph: &BTreeMap<String, BTreeSet<String>>, marks: &mut BTreeMap<String, Mark>, path: &mut Vec<String>) -> Option<Vec<String>> {
        marks.insert(m.to_string(), Mark::Open);
        path.push(m.to_string());
        for next in &graph[m] {
            match marks[next] {
                Mark::Open => {
                    let from = path.iter().position(|p| p == next).expect("an open module is on the path");
                    let mut cycle = path[from..].to_vec();
                    cycle.push(next.clone());
                    return Some(cycle);
                }
                Mark::New => {
                    if let Some(c) = visit(next, graph, marks, path) {
                        return Some(c);
                    }
                }
                Mark::Done => {}
            }
        }
        path.pop();
        marks.insert(m.to_string(), Mark::Done);
        None
    }
    let mut marks: BTreeMap<String, Mark> = graph.keys().map(|k| (k.clone(), Mark::New)).collect();
    for m in graph.keys() {
        if marks[m] == Mark::New
            && let Some(c) = visit(m, graph, &mut marks, &mut Vec::new())
        {
            return Some(c);
        }
    }
    None
}

#[test]
fn no_crate_of_the_workspace_has_an_import_cycle_between_its_modules() {
    let root = &repo_root();
    let mut cycles = Vec::new();
    let mut checked = 0;
    for src in member_sources(root) {
        let graph = module_graph(&src);
        checked += graph.len();
        if let Some(cycle) = find_cycle(&graph) {
            cycles.push(format!("{}: {}", src.strip_prefix(root).unwrap_or(&src).display(), cycle.join(" -> ")));
        }
    }
    assert!(checked > 100, "only {checked} modules found: is the workspace list read right?");
    assert!(cycles.is_empty(), "import cycles between modules:\n{}", cycles.join("\n"));
}

#[test]
fn the_cycle_finder_finds_a_cycle_and_only_a_cycle() {
    let graph = |edges: &[(&str, &str)]| {
        let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (a, b) in edges {
            g.entry(a.to_string()).or_default().insert(b.to_string());
            g.entry(b.to_string()).or_default();
        }
        g
    };
    assert_eq!(find_cycle(&graph(&[("a", "b"), ("b", "c"), ("a", "c")])), None);
    assert_eq!(find_cycle(&graph(&[("a", "b"), ("b", "c"), ("c", "a")])), Some(vec!["a".into(), "b".into(), "c".into(), "a".into()]));
    assert_eq!(crate_paths("use crate::chain::{Chain, Input}; x = $crate::m; diverwatch_crate::y; crate::driver"), vec!["chain", "driver"]);
    assert_eq!(crate_paths("use crate::{\n    eval::{Eval, Stop},\n    sweep,\n    self,\n};"), vec!["eval", "sweep"]);
}

#[test]
fn no_test_builds_in_the_checkouts_path() {
    let root = repo_root();
    let forbidden = concat!("env!(", "\"CARGO_MANIFEST_DIR\")");
    let mut files = Vec::new();
    for src in member_sources(&root) {
        rust_files(&src, &mut files);
        let tests = src.parent().expect("a source folder has a parent").join("tests");
        if tests.is_dir() {
            rust_files(&tests, &mut files);
        }
    }
    rust_files(&root.join("tests"), &mut files);
    assert!(files.len() > 100, "only {} source files found", files.len());
    let offenders: Vec<String> = files
        .iter()
        .filter(|f| std::fs::read_to_string(f).is_ok_and(|text| text.contains(forbidden)))
        .map(|f| f.strip_prefix(&root).unwrap_or(f).display().to_string())
        .collect();
    assert!(offenders.is_empty(), "{forbidden} in {offenders:?}: read the variable when the test runs (std::env::var_os), as tests/support::repo does");
}
