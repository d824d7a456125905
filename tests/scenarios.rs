//! Scenario files (`scenarios/*.toml`, SYNTHETIC dives) through the command line:
//! `diverwatch simulate --config`, its refusals, and the held-out file against what `eval`
//! builds itself. The files' own contents are tested in diverwatch-sim (services/sim/src/tests.rs).

mod support;
use clap::Parser;
use diverwatch::simulate::dive_config;
use diverwatch_recording::RecordingReader;
use diverwatch_sim::{ScenarioFile, SimConfig};
use std::path::PathBuf;
use support::*;

fn scenario(name: &str) -> PathBuf {
    repo("scenarios").join(name)
}

/// What `diverwatch simulate ARGS` would simulate, without running it.
fn simulate_config(args: &[&str]) -> anyhow::Result<SimConfig> {
    let argv = ["diverwatch", "simulate", "--out", "unused.mcap"].into_iter().chain(args.iter().copied());
    let cli = diverwatch::Cli::try_parse_from(argv)?;
    match cli.command {
        diverwatch::Command::Simulate(c) => c.config(),
        other => panic!("parsed as {other:?}"),
    }
}

/// The configuration eval builds for dive `seed` (services/cli/src/eval.rs, with its defaults).
fn evals_dive(seed: u64) -> SimConfig {
    dive_config(seed, 3, 180.0, "dive").expect("eval's settings are valid")
}

#[test]
fn simulate_config_writes_the_scenarios_dive_and_flags_win() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("glides.mcap");
    let stdout = diverwatch_ok(&["simulate", "--config", path_str(&scenario("long-glides.toml")), "--duration", "20", "--out", path_str(&out)]);
    assert!(stdout.contains("(synthetic)"), "{stdout}");
    let meta = RecordingReader::open(&out).expect("opens").metadata(diverwatch_proto::RECORDING_METADATA).expect("reads").expect("has the recording metadata");
    // seed and divers from the file, the duration from the flag.
    assert_eq!(meta.get("seed").map(String::as_str), Some("910000"), "{meta:?}");
    assert_eq!(meta.get("divers").map(String::as_str), Some("3"), "{meta:?}");
    assert_eq!(meta.get("duration_s").map(String::as_str), Some("20"), "{meta:?}");
    assert_eq!(meta.get("synthetic").map(String::as_str), Some("true"), "{meta:?}");
}

#[test]
fn flags_override_the_file_and_the_file_reaches_every_section() {
    let file = scenario("long-glides.toml");
    let f = ScenarioFile::load(&file).expect("loads");
    let cfg = simulate_config(&["--config", path_str(&file)]).expect("valid");
    assert_eq!(cfg, f.sim);
    assert_eq!(cfg.motion.styles.glide.duration_s, (8.0, 25.0));
    let cfg = simulate_config(&["--config", path_str(&file), "--seed", "5", "--divers", "1", "--stop-at", "30"]).expect("valid");
    assert_eq!(cfg, SimConfig { seed: 5, divers: 1, stop_at_s: Some(30.0), ..f.sim });
    // Without --config, simulate's defaults are what they always were.
    let plain = simulate_config(&[]).expect("valid");
    assert_eq!(plain, dive_config(1, 1, 120.0, "dive").expect("valid"));
}

#[test]
fn simulate_config_refuses_bad_files_naming_the_key() {
    let dir = tempfile::tempdir().expect("temp dir");
    let cases = [
        ("unknown-key.toml", "[motion]\nglide_s = [1.0, 2.0]\n", "motion.glide_s"),
        ("negative.toml", "[motion.styles.pause]\nduration_s = [-1.0, 2.0]\n", "motion.styles.pause.duration_s"),
        ("min-above-max.toml", "[rig]\nlook_away_s = [5.0, 1.5]\n", "rig.look_away_s"),
        ("probability.toml", "[noise]\nmiss_prob = 1.5\n", "noise.miss_prob"),
    ];
    for (name, text, key) in cases {
        let file = dir.path().join(name);
        std::fs::write(&file, text).expect("writes");
        let out = dir.path().join(format!("{name}.mcap"));
        let err = diverwatch_err(&["simulate", "--config", path_str(&file), "--out", path_str(&out)]);
        assert!(err.contains(key) && err.contains(name), "{name}: `{err}` should name `{key}` and the file");
        assert!(!out.exists(), "{name}: no dive written");
    }
    // A flag that makes the file's configuration invalid is refused too.
    let err =
        simulate_config(&["--config", path_str(&scenario("held-out.toml")), "--scenario", "trials", "--stop-at", "5"]).expect_err("trials have no forced stop");
    assert!(format!("{err:#}").contains("stop_at_s"), "{err:#}");
}

#[test]
fn the_held_out_file_is_evals_default_set() {
    let f = ScenarioFile::load(&scenario("held-out.toml")).expect("loads");
    assert_eq!(f.seeds(), 900_000..900_050);
    let dives: Vec<SimConfig> = f.dives().collect();
    assert_eq!(dives.len(), 50);
    for (i, cfg) in dives.iter().enumerate() {
        assert_eq!(*cfg, evals_dive(900_000 + i as u64));
    }
}
