//! `diverwatch fuzz`: every decoder that takes bytes from outside the process ([`targets`]),
//! fed well-formed inputs mutated the way a broken or hostile peer would ([`mutate`]). A
//! refusal is the right answer to a bad input; a panic never is: each input that panics is
//! written out, to be turned into a regression test beside the code it broke.
//!
//! Why our own loop and not cargo-fuzz: libFuzzer and AFL++ need a nightly toolchain and
//! instrumented builds of the whole dependency tree (Zenoh, ONNX Runtime, burn), which CI's
//! stable toolchain and time budget do not have. This harness runs on the build the tests use,
//! is deterministic (input `i` of seed `s` can be made again alone, `--start`), and its short
//! pass runs in CI (`tests/fuzz.rs`).

pub mod mutate;
pub mod targets;

use anyhow::{Context, Result};
use clap::Args;
use serde::Serialize;
use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::time::Instant;
use targets::Target;

#[derive(Debug, Clone, Args)]
pub struct FuzzArgs {
    /// A target to run (repeatable; default: every one, `--list` names them).
    #[arg(long = "target")]
    pub targets: Vec<String>,
    /// Inputs per target.
    #[arg(long, default_value_t = 1_000_000)]
    pub inputs: u64,
    /// Index of the first input: inputs are made from (--seed, index) alone, so the ones after
    /// an input that aborted the process can be run again without those before it.
    #[arg(long, default_value_t = 0)]
    pub start: u64,
    /// The run's seed: the same seed, the same inputs.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Where inputs that panicked are written, as `<target>-<index>.bin`.
    #[arg(long, default_value = "fuzz-crashes")]
    pub crashes: PathBuf,
    /// Write each input to `<crashes>/<target>-current.bin` before running it (slow): an
    /// input that aborts the process (a huge allocation, a stack overflow) is left there.
    #[arg(long)]
    pub keep_current: bool,
    /// Also write the figures as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Name the targets and stop.
    #[arg(long)]
    pub list: bool,
}

/// What one target's run found.
#[derive(Debug, Clone, Serialize)]
pub struct TargetReport {
    pub target: String,
    pub seeds: usize,
    pub first_input: u64,
    pub inputs: u64,
    pub seconds: f64,
    pub panics: u64,
    /// The first few: input index and panic message.
    pub first_panics: Vec<(u64, String)>,
    /// The slowest input, ms, and its index (a hang shows here before it shows as a timeout).
    pub slowest_ms: f64,
    pub slowest_input: u64,
    /// What the inputs reached beyond the decoder ([`Target::reached`]).
    pub reached: std::collections::BTreeMap<String, u64>,
}

thread_local! {
    /// The message of the last panic on this thread, caught by [`run_target`]'s hook.
    static LAST_PANIC: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Inputs `start..start + inputs` of seed `seed` through `target`; `saved` gets each input that
/// panicked (index, bytes, message); with `current`, each input is written there first.
pub fn run_target(
    target: &mut dyn Target,
    seed: u64,
    start: u64,
    inputs: u64,
    current: Option<&Path>,
    mut saved: impl FnMut(u64, &[u8], &str) -> Result<()>,
) -> Result<TargetReport> {
    let seeds = target.seeds().to_vec();
    let mut report = TargetReport {
        target: target.name().to_string(),
        seeds: seeds.len(),
        first_input: start,
        inputs: 0,
        seconds: 0.0,
        panics: 0,
        first_panics: Vec::new(),
        slowest_ms: 0.0,
        slowest_input: start,
        reached: Default::default(),
    };
    // Panics are counted and saved, not printed (thousands would bury the figures).
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|info| LAST_PANIC.with(|l| *l.borrow_mut() = Some(info.to_string()))));
    let started = Instant::now();
    let mut result = Ok(());
    for index in start..start.saturating_add(inputs) {
        let input = mutate::input(&seeds, seed, index);
        if let Some(p) = current
            && let Err(e) = std::fs::write(p, &input).with_context(|| format!("cannot write {}", p.display()))
        {
            result = Err(e);
            break;
        }
        let t = Instant::now();
        let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| target.run(&input)));
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if ms > report.slowest_ms {
            (report.slowest_ms, report.slowest_input) = (ms, index);
        }
        report.inputs += 1;
        if ran.is_err() {
            report.panics += 1;
            let message = LAST_PANIC.with(|l| l.borrow_mut().take()).unwrap_or_default();
            if report.first_panics.len() < 10 {
                report.first_panics.push((index, message.clone()));
            }
            if let Err(e) = saved(index, &input, &message) {
                result = Err(e);
                break;
            }
        }
        if report.inputs.is_multiple_of(100_000) {
            eprintln!("fuzz {}: {} inputs, {} panics, {:.0} s", report.target, report.inputs, report.panics, started.elapsed().as_secs_f64());
        }
    }
    std::panic::set_hook(previous_hook);
    report.seconds = started.elapsed().as_secs_f64();
    report.reached = target.reached();
    result.map(|()| report)
}

/// `diverwatch fuzz`.
pub fn run(a: FuzzArgs) -> Result<()> {
    if a.list {
        for n in targets::NAMES {
            println!("{n}");
        }
        return Ok(());
    }
    let names: Vec<String> = if a.targets.is_empty() { targets::NAMES.iter().map(|s| s.to_string()).collect() } else { a.targets.clone() };
    let scratch = tempfile::tempdir().context("cannot create a temporary directory")?;
    // Every target is made before any runs: a misspelt name fails at once.
    let mut made = Vec::new();
    for n in &names {
        made.push(targets::target(n, scratch.path())?);
    }
    std::fs::create_dir_all(&a.crashes).with_context(|| format!("--crashes {}", a.crashes.display()))?;
    println!("{:<14} {:>6} {:>10} {:>9} {:>8} {:>12}", "target", "seeds", "inputs", "seconds", "panics", "slowest ms");
    let mut reports = Vec::new();
    for mut t in made {
        let current = a.keep_current.then(|| a.crashes.join(format!("{}-current.bin", t.name())));
        let name = t.name();
        let r = run_target(t.as_mut(), a.seed, a.start, a.inputs, current.as_deref(), |index, input, _| {
            let p = a.crashes.join(format!("{name}-{index}.bin"));
            std::fs::write(&p, input).with_context(|| format!("cannot write {}", p.display()))
        })?;
        println!("{:<14} {:>6} {:>10} {:>9.1} {:>8} {:>12.2}", r.target, r.seeds, r.inputs, r.seconds, r.panics, r.slowest_ms);
        if !r.reached.is_empty() {
            let reached: Vec<String> = r.reached.iter().map(|(k, n)| format!("{n} {k}")).collect();
            println!("  reached: {}", reached.join(", "));
        }
        for (index, message) in &r.first_panics {
            println!("  input {index}: {}", message.replace('\n', " "));
        }
        reports.push(r);
    }
    if let Some(p) = &a.json {
        let v = serde_json::json!({ "seed": a.seed, "start": a.start, "targets": reports });
        std::fs::write(p, serde_json::to_string_pretty(&v)?).with_context(|| format!("--json {}", p.display()))?;
    }
    let panics: u64 = reports.iter().map(|r| r.panics).sum();
    if panics > 0 {
        anyhow::bail!("{panics} inputs panicked; they are in {}", a.crashes.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Panics on any input holding the byte 0xff: what the harness must catch and keep.
    struct Fragile(Vec<Vec<u8>>);

    impl Target for Fragile {
        fn name(&self) -> &'static str {
            "fragile"
        }
        fn seeds(&self) -> &[Vec<u8>] {
            &self.0
        }
        fn run(&mut self, input: &[u8]) {
            assert!(!input.contains(&0xff), "an 0xff byte");
        }
    }

    #[test]
    fn a_panicking_input_is_counted_saved_and_the_run_goes_on() {
        let mut t = Fragile(vec![b"{\"a\": 1}".to_vec()]);
        let mut saved = Vec::new();
        let r = run_target(&mut t, 3, 0, 3000, None, |i, input, message| {
            saved.push((i, input.to_vec(), message.to_string()));
            Ok(())
        })
        .unwrap();
        assert_eq!(r.inputs, 3000);
        assert!(r.panics > 0 && r.panics < 3000, "{} panics", r.panics);
        assert_eq!(saved.len() as u64, r.panics);
        assert!(saved.iter().all(|(_, input, m)| input.contains(&0xff) && m.contains("an 0xff byte")), "{:?}", &saved[0]);
        // The saved input is input `i` of seed 3, made again alone.
        let (i, input, _) = &saved[0];
        assert_eq!(&mutate::input(&t.0, 3, *i), input);
    }
}
