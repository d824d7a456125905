//! `diverwatch eval --scenario FILE.toml` evaluates on the dives a scenario file describes, and a
//! regression gate (issue 13, item 7): the shipped model and the paper's rule, on a few fixed
//! held-out dives (synthetic), through both paths, must not miss a stop nor raise false alarms
//! well above today's rate.

mod support;
use support::*;

use std::path::Path;

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).expect("not JSON")
}

#[test]
fn eval_runs_on_the_dives_of_a_scenario_file_and_names_it() {
    let dir = tempfile::tempdir().unwrap();
    // The shipped file, with its `[eval] dives` (20) cut to 2 so that the test stays short.
    let shipped = repo("scenarios/long-glides.toml");
    let text = std::fs::read_to_string(shipped).unwrap();
    let (before, after) = text.split_once("[eval]").expect("long-glides.toml has an [eval] table");
    let rest: String = after.lines().filter(|l| !l.trim_start().starts_with("dives")).map(|l| format!("{l}\n")).collect();
    let file = dir.path().join("long-glides.toml");
    std::fs::write(&file, format!("{before}[eval]\ndives = 2\n{rest}")).unwrap();
    let seed: u64 = text.lines().find_map(|l| l.strip_prefix("seed = ")).and_then(|v| v.trim().parse().ok()).expect("long-glides.toml sets its seed");

    let json = dir.path().join("eval.json");
    let out = diverwatch_ok(&["eval", "--scenario", path_str(&file), "--json", path_str(&json)]);
    assert!(out.contains("scenario long-glides"), "{out}");
    assert!(out.contains("false alarms by scenario: long-glides"), "{out}");
    let v = read_json(&json);
    assert_eq!(v["scenario"], "long-glides", "{v}");
    assert_eq!(v["dives"], 2, "{v}");
    assert_eq!(v["seeds"], serde_json::json!([seed, seed + 1]), "{v}");
    assert_eq!(v["divers_per_dive"], 3, "{v}");
    assert_eq!(v["dive_s"], 180.0, "{v}");
    assert_eq!(v["stops"], 2, "{v}");

    // The file sets the dives: the command line's are refused, naming both flags.
    for flag in [["--dives", "3"], ["--seed", "5"], ["--divers", "2"], ["--duration", "60"]] {
        let err = diverwatch_err(&["eval", "--scenario", path_str(&file), flag[0], flag[1]]);
        assert!(err.contains("--scenario") && err.contains(flag[0]), "{flag:?}: {err}");
    }
    // A scenario file that is not valid is named.
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "divers = 3\nno_such_key = 1\n").unwrap();
    let err = diverwatch_err(&["eval", "--scenario", path_str(&bad)]);
    assert!(err.contains("bad.toml") && err.contains("no_such_key"), "{err}");
}

/// Gate on false alarms per diver-hour, observation path (the simulator's 3D observations):
/// 2 false alarms in these dives' 0.495 swimming diver-hours (today: none).
const OBS_BOUND: f64 = 4.1;
/// The same through the camera path (2D detections -> lifter-causal), twice today's rate.
const CAM_BOUND: f64 = 40.0;

#[test]
fn regression_gate_no_stop_missed_and_false_alarms_bounded_on_both_paths() {
    let dir = tempfile::tempdir().unwrap();
    let lifter_dir = repo("models/default/lifter-causal");
    let lifter = path_str(&lifter_dir);
    // (path, extra flags, bound on false alarms per diver-hour). Today's result on these dives
    // (`eval --dives 4 --seed 900000 [--lifter models/default/lifter-causal] --json`, paper's
    // rule, the shipped defaults: cnn_cw-limbs on the observation path, cnn_cw-limbs-lifted on
    // the camera path; 2026-12-18; the observation path again on 2026-12-22 with the features
    // stage's 1 s bridge):
    //   observation path: 0 false alarms in 0.495 swimming diver-hours, 0 of 4 stops missed
    //     (median 2.7 s, p95 9.8 s; 4.9 s and 10.5 s with the 0.3 s bridge) -> bound 4.1 per
    //     diver-hour (2 false alarms);
    //   camera path: 9 false alarms in 0.495 h = 18.2 per diver-hour, 0 of 4 missed (median
    //     3.5 s, p95 12.2 s) -> bound 40.
    // (cnn_cw-cues / cnn_cw-cues-lifted before the lean layout: 0 and 20.2; cnn_cw-trans, before
    // the cues layout: 155.4 and 203.8 per diver-hour.)
    // Lower the bounds as the chain improves (issue 13's goal is < 0.1).
    let paths: [(&str, &[&str], f64); 2] = [("observation", &[], OBS_BOUND), ("camera", &["--lifter", lifter], CAM_BOUND)];
    for (name, extra, bound) in paths {
        let json = dir.path().join(format!("{name}.json"));
        let args = [&["eval", "--dives", "4", "--seed", "900000", "--json", path_str(&json)][..], extra].concat();
        diverwatch_ok(&args);
        let v = read_json(&json);
        // Each path runs its own shipped classifier (the camera path's was trained on lifted poses).
        let model = if extra.is_empty() { "models/default/cnn_cw-limbs)" } else { "models/default/cnn_cw-limbs-lifted)" };
        assert!(v["model"].as_str().is_some_and(|m| m.ends_with(model)), "{name}: {}", v["model"]);
        assert_eq!(v["stops"], 4, "{name}: {v}");
        assert_eq!(v["missed"], 0, "{name} path: a stop was missed: {}", v["stop_results"]);
        // Where the alarms come from: every band table covers the swimming time and the alarms.
        let hours = v["swimming_diver_hours"].as_f64().unwrap();
        for table in ["range", "end_on", "activity"] {
            let bands = v["false_alarms_by"][table].as_array().unwrap_or_else(|| panic!("{name}: no false_alarms_by.{table}: {v}"));
            let h: f64 = bands.iter().map(|b| b["swimming_diver_hours"].as_f64().unwrap()).sum();
            let n: u64 = bands.iter().map(|b| b["false_alarms"].as_u64().unwrap()).sum();
            assert!((h - hours).abs() < 1e-6 * hours.max(1.0), "{name}: {table} bands hold {h} of {hours} swimming diver-hours");
            assert_eq!(serde_json::json!(n), v["false_alarms"], "{name}: {table} bands");
        }
        for f in v["false_alarm_list"].as_array().unwrap() {
            let (range, angle) = (f["range_m"].as_f64().unwrap(), f["end_on_deg"].as_f64().unwrap());
            assert!((0.5..30.0).contains(&range) && (0.0..=90.0).contains(&angle) && f["activity_for_s"].as_f64().unwrap() >= 0.0, "{name}: {f}");
        }
        let fa = v["false_alarms_per_diver_hour"].as_f64().unwrap();
        assert!(
            fa <= bound,
            "{name} path: {fa:.1} false alarms per diver-hour > the gate's {bound} ({} false alarms: {})",
            v["false_alarms"],
            v["false_alarm_list"]
        );
    }
}
