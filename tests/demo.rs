//! `diverwatch demo` with the model that ships in the repository: the whole chain that exists
//! runs, and the monitor reacts to what the classifier says.

mod support;
use support::*;

#[test]
fn the_demo_runs_the_chain_from_simulation_to_diver_state() {
    let dir = tempfile::tempdir().unwrap();
    let out = diverwatch_ok(&["demo", "--out-dir", path_str(dir.path())]);
    assert!(out.contains("SYNTHETIC DATA"), "{out}");
    // Ground truth: diver 0 stops.
    assert!(out.contains("NOT SWIMMING"), "{out}");
    // The classifier's predictions moved both divers out of UNKNOWN.
    for diver in 0..2 {
        assert!(out.contains(&format!("diver {diver}  UNKNOWN -> SWIMMING")), "{out}");
    }
    // The stop is either alerted (with the delay) or reported missed: never silent.
    assert!(out.contains("after the true stop") || out.contains("was MISSED"), "{out}");
    assert!(dir.path().join("dive.mcap").exists() && dir.path().join("dive.png").exists());
}

#[test]
fn the_demo_names_a_missing_model() {
    let dir = tempfile::tempdir().unwrap();
    let e = diverwatch_err(&["demo", "--out-dir", path_str(dir.path()), "--model", "/nonexistent/model"]);
    assert!(e.contains("/nonexistent/model") && e.contains("--model"), "{e}");
}
