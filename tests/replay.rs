//! `diverwatch replay` is deterministic (same bytes out, paced or not), and `diverwatch eval`
//! scores held-out simulated dives (synthetic) through it.

mod support;
use support::*;

use diverwatch_proto::{DiverState, KeyExpr, Topic};
use diverwatch_recording::RecordingReader;

#[test]
fn two_replays_of_one_recording_give_the_same_bytes_paced_or_not() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    diverwatch_ok(&["simulate", "--seed", "5", "--duration", "40", "--stop-at", "25", "--out", path_str(&p("dive.mcap"))]);
    let fast = diverwatch_ok(&["replay", path_str(&p("dive.mcap")), "--out", path_str(&p("a.mcap"))]);
    diverwatch_ok(&["replay", path_str(&p("dive.mcap")), "--out", path_str(&p("b.mcap"))]);
    // Paced at 40x: 1 s of wall time, and the same answer.
    diverwatch_ok(&["replay", path_str(&p("dive.mcap")), "--out", path_str(&p("c.mcap")), "--speed", "40"]);
    let a = std::fs::read(p("a.mcap")).unwrap();
    assert_eq!(a, std::fs::read(p("b.mcap")).unwrap(), "two fast replays differ");
    assert_eq!(a, std::fs::read(p("c.mcap")).unwrap(), "the paced replay differs from the fast one");
    assert!(fast.contains("poses through features"), "{fast}");

    // What came out: windows, predictions and states of both divers.
    let r = RecordingReader::open(&p("a.mcap")).unwrap();
    let mut states = 0;
    let mut kinds = std::collections::BTreeSet::new();
    for m in r.messages().unwrap() {
        let m = m.unwrap();
        let key = KeyExpr::parse(&m.topic).unwrap();
        kinds.insert(format!("{:?}", std::mem::discriminant(&key.topic)));
        if let Topic::State { .. } = key.topic {
            let _: DiverState = r.decode(&m).unwrap();
            states += 1;
        }
    }
    assert!(states > 0 && kinds.len() >= 4, "{states} states, {kinds:?}");
}

#[test]
fn replay_names_a_file_that_is_not_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, b"not an mcap file at all").unwrap();
    let e = diverwatch_err(&["replay", path_str(&bad)]);
    assert!(e.contains("bad.mcap"), "{e}");
}

#[test]
fn eval_scores_held_out_dives_and_writes_its_figures() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("eval.json");
    let out = diverwatch_ok(&["eval", "--dives", "2", "--divers", "2", "--duration", "60", "--json", path_str(&json)]);
    assert!(out.contains("SYNTHETIC DATA") && out.contains("false alarms per diver-hour"), "{out}");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(v["stops"], 2, "{v}");
    assert_eq!(v["stop_results"].as_array().unwrap().len(), 2);
    let hours = v["swimming_diver_hours"].as_f64().unwrap();
    // 2 dives x 2 divers x 60 s, diver 0 stopping a third to two thirds in: 0.044-0.056 h.
    assert!((0.035..0.06).contains(&hours), "{hours}");
    assert!(v["window_accuracy"].as_f64().unwrap() > 0.6, "{v}");
}

#[test]
fn eval_with_the_lifter_scores_the_same_dives_through_lifted_poses() {
    // The same two dives, once with the simulator's 3D observations and once with 3D poses
    // lifted from its 2D detections: same stops and swimming time, a different chain.
    let dir = tempfile::tempdir().unwrap();
    let (plain, lifted) = (dir.path().join("plain.json"), dir.path().join("lifted.json"));
    let common = ["eval", "--dives", "2", "--divers", "2", "--duration", "60", "--json"];
    diverwatch_ok(&[&common[..], &[path_str(&plain)]].concat());
    let lifter_dir = repo("models/default/lifter-centred");
    let lifter = path_str(&lifter_dir);
    let out = diverwatch_ok(&[&common[..], &[path_str(&lifted), "--lifter", lifter]].concat());
    assert!(out.contains("lifted by"), "{out}");
    let read = |p: &std::path::Path| -> serde_json::Value { serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap() };
    let (a, b) = (read(&plain), read(&lifted));
    assert!(a["lifter"].is_null() && b["lifter"].as_str().unwrap().ends_with("lifter-centred"), "{b}");
    assert_eq!(a["stops"], b["stops"]);
    assert_eq!(a["swimming_diver_hours"], b["swimming_diver_hours"]);
    // Lifted poses make windows too (the first 26 frames of each track are the lifter's
    // warm-up), and they are scored.
    assert!(b["window_accuracy"].as_f64().unwrap() > 0.3, "{b}");
    assert_ne!(a["window_accuracy"], b["window_accuracy"]);
    let err = diverwatch_err(&["eval", "--dives", "1", "--lifter", "/nonexistent/lifter"]);
    assert!(err.contains("--lifter /nonexistent/lifter"), "{err}");
}
