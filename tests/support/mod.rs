//! What the end-to-end tests share: running the real binary and finding the set-up's Python.

#![allow(dead_code)]

pub mod procs;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs `diverwatch` with `args`; returns its output whatever the exit code.
pub fn diverwatch(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_diverwatch")).args(args).output().expect("diverwatch binary runs")
}

/// Runs `diverwatch`, requiring success; returns stdout.
pub fn diverwatch_ok(args: &[&str]) -> String {
    let out = diverwatch(args);
    assert!(
        out.status.success(),
        "diverwatch {args:?} failed:\nstdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs `diverwatch`, requiring failure; returns stderr.
pub fn diverwatch_err(args: &[&str]) -> String {
    let out = diverwatch(args);
    assert!(!out.status.success(), "diverwatch {args:?} should have failed");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!err.contains("panicked"), "diverwatch {args:?} panicked: {err}");
    err
}

/// The Python of the project's set-up (scripts/setup.sh), which has the PyPI `mcap` reader.
pub fn python() -> PathBuf {
    let p = std::env::var_os("DIVERWATCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache/diverwatch/venv/bin/python"));
    assert!(p.exists(), "{} is missing: run scripts/setup.sh (or scripts/test.sh) first", p.display());
    p
}

/// A path in the repository. Looked up when the test runs, not with `env!` when it is built: the
/// target directory is shared between checkouts (CI's clone and a developer's), and cargo does not
/// rebuild a test whose sources are unchanged, so a path built in would name the other checkout.
pub fn repo(rel: &str) -> PathBuf {
    Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR")).join(rel)
}

/// A file of the repository's `deploy/` directory.
pub fn deploy(rel: &str) -> PathBuf {
    repo("deploy").join(rel)
}

pub fn path_str(p: &Path) -> &str {
    p.to_str().expect("test paths are UTF-8")
}
