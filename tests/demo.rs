//! `diverwatch demo` with the model that ships in the repository: the whole chain that exists
//! runs, and the monitor reacts to what the classifier says.

mod support;
use support::*;

#[test]
fn the_demo_runs_the_chain_from_simulation_to_diver_state() {
    let dir = tempfile::tempdir().unwrap();
    // Through the services over in-process Zenoh, at 20x (6 s for the 120 s dive).
    let out = diverwatch_ok(&["demo", "--out-dir", path_str(dir.path()), "--speed", "20"]);
    assert!(out.contains("SYNTHETIC DATA"), "{out}");
    // Ground truth: diver 0 stops.
    assert!(out.contains("NOT SWIMMING"), "{out}");
    // The classifier's predictions moved both divers out of UNKNOWN.
    for diver in 0..2 {
        assert!(out.contains(&format!("diver {diver}  UNKNOWN -> SWIMMING")), "{out}");
    }
    // The stop is either alerted (with the delay) or reported missed: never silent.
    assert!(out.contains("after the true stop") || out.contains("was MISSED"), "{out}");
    assert!(out.contains("verdict:") && out.contains("false alarms:"), "{out}");
    assert!(dir.path().join("dive.mcap").exists() && dir.path().join("dive.png").exists());
    // Everything the stages published was recorded: states and predictions of both divers.
    let r = diverwatch_recording::RecordingReader::open(&dir.path().join("demo-run.mcap")).unwrap();
    let topics: Vec<String> = r.channels().unwrap().into_iter().map(|c| c.topic).collect();
    for t in ["diver/0/state", "diver/1/state", "diver/0/prediction", "diver/0/imu", "led"] {
        assert!(topics.iter().any(|k| k.ends_with(t)), "nothing recorded on .../{t}: {topics:?}");
    }
}

#[test]
fn the_demo_names_a_missing_model() {
    let dir = tempfile::tempdir().unwrap();
    let e = diverwatch_err(&["demo", "--out-dir", path_str(dir.path()), "--model", "/nonexistent/model"]);
    assert!(e.contains("/nonexistent/model") && e.contains("--model"), "{e}");
}

#[test]
fn the_demo_runs_the_evidence_rule_when_asked_and_checks_its_flags_first() {
    let dir = tempfile::tempdir().unwrap();
    let out = diverwatch_ok(&["demo", "--out-dir", path_str(dir.path()), "--speed", "20", "--rule", "evidence"]);
    assert!(out.contains("monitor (evidence rule: one sample per 0.50 s, LLR clip 6.0 nats, stop threshold 11.18 nats"), "{out}");
    assert!(out.contains("after the true stop") || out.contains("was MISSED"), "{out}");
    // A bad setting is refused before anything is simulated or written.
    let fresh = dir.path().join("fresh");
    let e = diverwatch_err(&["demo", "--out-dir", path_str(&fresh), "--rule", "evidence", "--evidence-llr-clip", "0"]);
    assert!(e.contains("--evidence-llr-clip"), "{e}");
    assert!(!fresh.exists(), "nothing written for a refused demo");
}
