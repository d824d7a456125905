//! `diverwatch eval --sweep DIR` (issue 13, item 6): the operating curve of each decision rule on
//! the same simulated dives (synthetic), as JSON and a PNG; the paper's default point equals a
//! plain `eval` on those dives; options the sweep cannot honour are refused.

mod support;
use support::*;

use std::path::Path;

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).expect("not JSON")
}

/// The size `diverwatch::eval::sweep::PLOT_SIZE` says (the binary's, read through the library).
const PLOT_SIZE: (u32, u32) = diverwatch::eval::sweep::PLOT_SIZE;

/// 2 short dives, both paths, 2-3 thresholds per rule: the curves, the paper's point (the same
/// figures as `eval`), and the plot.
#[test]
fn sweep_writes_one_curve_per_rule_and_path_with_the_paper_point_and_a_plot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("curve");
    let lifter_dir = repo("models/default/lifter-causal");
    let lifter = path_str(&lifter_dir);
    let dives = ["--dives", "2", "--seed", "700000", "--duration", "60", "--divers", "2"];
    let sweep = [
        &dives[..],
        &["--lifter", lifter, "--sweep", path_str(&out), "--sweep-delta", "3,12", "--sweep-vote-interval-s", "0,1", "--sweep-false-alarms-per-hour", "10,1e-4"],
    ]
    .concat();
    let stdout = diverwatch_ok(&[&["eval"][..], &sweep].concat());
    assert!(stdout.contains("SYNTHETIC"), "{stdout}");
    let v = read_json(&out.join("operating-curve.json"));
    assert_eq!(v["synthetic"], true, "{v}");
    assert_eq!(v["dives"], 2, "{v}");
    assert_eq!(v["seeds"], serde_json::json!([700000, 700001]), "{v}");
    let curves = v["curves"].as_array().unwrap();
    // (rule, knob) x (observation, camera), each once, with the thresholds asked for (delta 7,
    // the paper's, added), permissive first.
    let expected: [(&str, &str, &[f64]); 3] =
        [("paper", "delta", &[3.0, 7.0, 12.0]), ("paper", "vote_interval_s", &[0.0, 1.0]), ("evidence", "false_alarms_per_hour", &[10.0, 1e-4])];
    assert_eq!(curves.len(), 6, "{v}");
    for path in ["observation", "camera"] {
        for (rule, knob, thresholds) in expected {
            let found: Vec<&serde_json::Value> = curves.iter().filter(|c| c["rule"] == rule && c["knob"] == knob && c["path"] == path).collect();
            assert_eq!(found.len(), 1, "{rule}/{knob}/{path}: {v}");
            let points = found[0]["points"].as_array().unwrap();
            let got: Vec<f64> = points.iter().map(|p| p["threshold"].as_f64().unwrap()).collect();
            assert_eq!(got, thresholds, "{rule}/{knob}/{path}");
            for p in points {
                let f = |k: &str| p[k].as_f64().unwrap_or_else(|| panic!("{k} missing: {p}"));
                assert_eq!(p["stops"], 2, "{p}");
                assert!(p["missed"].as_u64().unwrap() <= 2, "{p}");
                assert!(f("swimming_diver_hours") > 0.0, "{p}");
                assert!(f("false_alarms_per_diver_hour") >= 0.0, "{p}");
                assert!(f("false_alarms_per_diver_hour_upper95") > f("false_alarms_per_diver_hour"), "{p}");
                if p["missed"] != 2 {
                    assert!(f("alert_delay_median_s") >= 0.0 && f("alert_delay_p95_s") >= f("alert_delay_median_s"), "{p}");
                    assert!(f("alert_delay_max_s") >= f("alert_delay_p95_s"), "{p}");
                }
            }
            // Stricter thresholds never alarm more on these dives (the first point is the
            // most permissive).
            let fa = |p: &serde_json::Value| p["false_alarms"].as_u64().unwrap();
            assert!(fa(points.last().unwrap()) <= fa(&points[0]), "{rule}/{knob}/{path}: {points:?}");
        }
        // The paper's rule as published (G = 15, delta = 7, every prediction votes) is a
        // marked point, on both paper curves and nowhere else.
        let marked: Vec<&serde_json::Value> =
            curves.iter().filter(|c| c["path"] == path).flat_map(|c| c["points"].as_array().unwrap().iter()).filter(|p| p["paper_default"] == true).collect();
        assert_eq!(marked.len(), 2, "{path}: {v}");
        for p in &marked {
            assert_eq!((p["g"].as_u64(), p["delta"].as_u64(), p["vote_interval_s"].as_f64()), (Some(15), Some(7), Some(0.0)), "{p}");
        }
        // ... and has exactly the figures a plain `eval` gives on the same dives and path.
        let json = dir.path().join(format!("eval-{path}.json"));
        let extra: &[&str] = if path == "camera" { &["--lifter", lifter] } else { &[] };
        diverwatch_ok(&[&["eval"][..], &dives, extra, &["--json", path_str(&json)]].concat());
        let e = read_json(&json);
        for k in ["stops", "missed", "false_alarms", "alert_delay_median_s", "alert_delay_p95_s", "alert_delay_max_s", "swimming_diver_hours"] {
            assert_eq!(marked[0][k], e[k], "{path}: {k}: sweep {} vs eval {}", marked[0], e);
        }
        // The stops a camera can judge (in view all 30 s after), as `eval` splits them.
        assert_eq!(marked[0]["stops_in_view"], e["stops_in_view"], "{path}: sweep {} vs eval {}", marked[0], e);
        for p in &marked {
            let v = &p["stops_in_view"];
            assert!(v["stops"].as_u64().unwrap() <= 2 && v["missed"].as_u64() <= p["missed"].as_u64(), "{p}");
            // Met on every stop implies met on the stops in view.
            assert!(p["meets_goal"] != true || p["meets_goal_in_view"] == true, "{p}");
        }
        let summary = v["paths"].as_array().unwrap().iter().find(|p| p["path"] == path).unwrap_or_else(|| panic!("{path}: {v}"));
        assert_eq!(summary["window_accuracy"], e["window_accuracy"], "{path}");
    }

    // The camera path alone (`--sweep-paths camera`): the same curves as the camera path's of
    // the sweep of both, point by point, and no observation path.
    let camera_out = dir.path().join("camera-only");
    let camera_only = [
        &dives[..],
        &["--lifter", lifter, "--sweep", path_str(&camera_out), "--sweep-paths", "camera"],
        &["--sweep-delta", "3,12", "--sweep-vote-interval-s", "0,1", "--sweep-false-alarms-per-hour", "10,1e-4"],
    ]
    .concat();
    diverwatch_ok(&[&["eval"][..], &camera_only].concat());
    let c = read_json(&camera_out.join("operating-curve.json"));
    let paths: Vec<&serde_json::Value> = c["paths"].as_array().unwrap().iter().map(|p| &p["path"]).collect();
    assert_eq!(paths, ["camera"], "{c}");
    let both_camera: Vec<&serde_json::Value> = curves.iter().filter(|c| c["path"] == "camera").collect();
    let alone: Vec<&serde_json::Value> = c["curves"].as_array().unwrap().iter().collect();
    assert_eq!(alone, both_camera, "camera alone against the camera path of both");

    let png = out.join("operating-curve.png");
    let img = image::open(&png).unwrap_or_else(|e| panic!("{}: {e}", png.display()));
    assert_eq!((img.width(), img.height()), PLOT_SIZE);
    // Not a blank canvas: curves, axes and the shaded goal make several colours.
    let rgb = img.to_rgb8();
    let colours: std::collections::BTreeSet<[u8; 3]> = rgb.pixels().map(|p| p.0).collect();
    assert!(colours.len() > 20, "{} colours", colours.len());
}

#[test]
fn sweep_refuses_what_it_cannot_honour() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("curve");
    let base = ["eval", "--dives", "1", "--duration", "30", "--sweep", path_str(&out)];
    // The sweep sets the rule, its threshold and the vote interval itself, and writes its own JSON.
    for flag in [["--rule", "evidence"], ["--false-alarms-per-hour", "1"], ["--vote-interval-s", "1"], ["--json", "x.json"]] {
        let err = diverwatch_err(&[&base[..], &flag].concat());
        assert!(err.contains("--sweep") && err.contains(flag[0]), "{flag:?}: {err}");
    }
    // The sweep's own lists only mean something with --sweep.
    let err = diverwatch_err(&["eval", "--dives", "1", "--sweep-delta", "3"]);
    assert!(err.contains("--sweep-delta") && err.contains("--sweep"), "{err}");
    // The camera path needs a lifter; an unknown path is named.
    let err = diverwatch_err(&[&base[..], &["--sweep-paths", "camera"]].concat());
    assert!(err.contains("--sweep-paths camera") && err.contains("--lifter"), "{err}");
    let err = diverwatch_err(&[&base[..], &["--sweep-paths", "sonar"]].concat());
    assert!(err.contains("--sweep-paths") && err.contains("sonar"), "{err}");
    // Bad thresholds are named before any dive is simulated.
    for flag in [["--sweep-delta", "0"], ["--sweep-vote-interval-s", "-1"], ["--sweep-false-alarms-per-hour", "0"]] {
        let err = diverwatch_err(&[&base[..], &flag].concat());
        assert!(err.contains(flag[0]), "{flag:?}: {err}");
    }
    assert!(!out.exists(), "nothing is written for a refused sweep");
}
