//! `diverwatch features` against an independent recomputation from the 3D ground truth, and
//! its handling of bad input.

mod support;
use serde_json::Value;
use std::collections::BTreeMap;
use support::*;

/// Per diver: (t_ns, 12 x 3 joints) samples, by track id.
type Samples = BTreeMap<u64, Vec<(i64, Vec<[f64; 3]>)>>;

/// Every message of an MCAP file as (topic, JSON), read with the `mcap` crate directly.
fn read_json(path: &std::path::Path) -> Vec<(String, Value)> {
    let bytes = std::fs::read(path).expect("cannot read the MCAP file");
    mcap::MessageStream::new(&bytes)
        .expect("not an MCAP file")
        .map(|m| {
            let m = m.expect("an unreadable MCAP message");
            (m.channel.topic.clone(), serde_json::from_slice(&m.data).expect("a message that is not JSON"))
        })
        .collect()
}

#[test]
fn translational_windows_match_a_plain_recomputation_from_the_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive.mcap");
    let data = dir.path().join("windows.mcap");
    diverwatch_ok(&["simulate", "--seed", "3", "--divers", "2", "--duration", "40", "--out", path_str(&dive)]);
    diverwatch_ok(&["features", "--in", path_str(&dive), "--source", "truth", "--layout", "trans", "--n", "50", "--stride", "7", "--out", path_str(&data)]);

    // Ground truth per diver: (t_ns, 12 x 3), in recording order.
    let mut truth: Samples = BTreeMap::new();
    for (topic, v) in read_json(&dive) {
        if topic.ends_with("/truth/pose3d") {
            let joints = v["joints"].as_array().unwrap().iter().map(|j| {
                let j = j.as_array().unwrap();
                [j[0].as_f64().unwrap(), j[1].as_f64().unwrap(), j[2].as_f64().unwrap()]
            });
            truth.entry(v["track_id"].as_u64().unwrap()).or_default().push((v["header"]["capture_ns"].as_i64().unwrap(), joints.collect()));
        }
    }
    // Resample onto a 100 ms grid starting at the first sample, restarting after gaps over
    // 300 ms, by linear interpolation: the SPEC's time base, written out plainly.
    let dt = 100_000_000i64;
    let mut grids: Samples = BTreeMap::new();
    for (track, samples) in &truth {
        let grid = grids.entry(*track).or_default();
        let mut start = 0;
        for i in 0..samples.len() {
            let end_of_segment = i + 1 == samples.len() || samples[i + 1].0 - samples[i].0 > 300_000_000;
            if !end_of_segment {
                continue;
            }
            let seg = &samples[start..=i];
            let mut g = seg[0].0;
            while g <= seg[seg.len() - 1].0 {
                let b = seg.iter().position(|s| s.0 >= g).unwrap();
                let pose = if seg[b].0 == g {
                    seg[b].1.clone()
                } else {
                    let (ta, pa) = &seg[b - 1];
                    let (tb, pb) = &seg[b];
                    let w = (g - ta) as f64 / (tb - ta) as f64;
                    pa.iter().zip(pb).map(|(a, b)| [a[0] + (b[0] - a[0]) * w, a[1] + (b[1] - a[1]) * w, a[2] + (b[2] - a[2]) * w]).collect()
                };
                grid.push((g, pose));
                g += dt;
            }
            start = i + 1;
        }
    }

    let windows: Vec<Value> = read_json(&data).into_iter().filter(|(t, _)| t == "dataset/windows").map(|(_, v)| v).collect();
    assert!(windows.len() > 40, "only {} windows", windows.len());
    let mut worst = 0.0f64;
    for w in &windows {
        let grid = &grids[&w["track_id"].as_u64().unwrap()];
        let start = w["start_ns"].as_i64().unwrap();
        let i0 = grid.iter().position(|g| g.0 == start).expect("window starts on the grid");
        let values: Vec<f64> = w["data"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        assert_eq!(values.len(), 50 * 33);
        for r in 0..50 {
            let (prev, cur, next) = (&grid[i0 + r - 1].1, &grid[i0 + r].1, &grid[i0 + r + 1].1);
            let mut c = 0;
            for j in (0..12).filter(|&j| j != 6) {
                for a in 0..3 {
                    let rel = |p: &Vec<[f64; 3]>| p[j][a] - p[6][a];
                    let expected = (rel(next) - 2.0 * rel(cur) + rel(prev)) / 0.01;
                    let got = values[r * 33 + c];
                    let err = (got - expected).abs() / (1.0 + expected.abs());
                    worst = worst.max(err);
                    assert!(err < 1e-4, "track {} window at {start} row {r} channel {c}: {got} vs {expected}", w["track_id"]);
                    c += 1;
                }
            }
        }
    }
    eprintln!("{} windows checked, worst relative error {worst:.2e}", windows.len());
}

#[test]
fn bad_input_is_a_clear_error_or_a_counted_skip() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive.mcap");
    let out = dir.path().join("out.mcap");
    let o = path_str(&out);
    diverwatch_ok(&["simulate", "--seed", "5", "--duration", "20", "--out", path_str(&dive)]);

    // Truncated: the recorder died mid-file.
    let bytes = std::fs::read(&dive).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let e = diverwatch_err(&["features", "--in", path_str(&cut), "--out", o]);
    assert!(e.contains("cut.mcap") && e.contains("truncated"), "{e}");

    // Foreign: a PNG renamed .mcap.
    let foreign = dir.path().join("foreign.mcap");
    std::fs::write(&foreign, b"\x89PNG\r\n\x1a\n not mcap at all").unwrap();
    let e = diverwatch_err(&["features", "--in", path_str(&foreign), "--out", o]);
    assert!(e.contains("not an MCAP file"), "{e}");

    // Unknown layout.
    let e = diverwatch_err(&["features", "--in", path_str(&dive), "--layout", "quaternions", "--out", o]);
    assert!(e.contains("unknown feature layout `quaternions`"), "{e}");

    // A window longer than the data: 20 s of dive, 60 s window.
    let e = diverwatch_err(&["features", "--in", path_str(&dive), "--n", "600", "--out", o]);
    assert!(e.contains("no window fits") && e.contains("N = 600"), "{e}");

    // A dataset is not a recording: no poses in it.
    diverwatch_ok(&["features", "--in", path_str(&dive), "--out", o]);
    let e = diverwatch_err(&["features", "--in", o, "--out", path_str(&dir.path().join("again.mcap"))]);
    assert!(e.contains("no observed poses"), "{e}");
}

#[test]
fn nan_and_malformed_keypoints_are_counted_and_skipped() {
    // A recording whose every tenth pose has a NaN coordinate (null in JSON) or too few joints,
    // written with the mcap crate directly.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nan.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&path).unwrap())).unwrap();
    let schema = w.add_schema("diverwatch.Pose3d", "jsonschema", b"{}").unwrap();
    let pose_ch = w.add_channel(schema, "diverwatch/r/diver/0/truth/pose3d", "json", &Default::default()).unwrap();
    let label_ch = w.add_channel(schema, "diverwatch/r/diver/0/label", "json", &Default::default()).unwrap();
    for i in 0..200i64 {
        let t = i * 100_000_000;
        let s = (i as f64 * 0.1).sin();
        let mut joints: Vec<Value> = (0..12)
            .map(|j| {
                serde_json::json!([
                    0.1 * j as f64 + if j == 4 { 0.2 * s } else { 0.0 },
                    if j >= 6 { 0.5 } else { -0.5 } + 0.01 * j as f64,
                    4.0 + 0.01 * (j % 2) as f64
                ])
            })
            .collect();
        if i % 10 == 3 {
            joints[4] = serde_json::json!([null, 0.0, 4.0]);
        }
        if i % 10 == 7 {
            joints.pop();
        }
        let pose = serde_json::json!({"header": {"robot": "r", "seq": i, "capture_ns": t}, "track_id": 0, "source": "truth", "frame": "camera", "joints": joints, "confidence": vec![1.0; 12]});
        let label = serde_json::json!({"header": {"robot": "r", "seq": i, "capture_ns": t}, "track_id": 0, "swimming": 1, "activity": "flutter_kick", "posture": "prone_down", "in_view": true, "stop_ns": null});
        for (ch, v) in [(pose_ch, pose), (label_ch, label)] {
            let header = mcap::records::MessageHeader { channel_id: ch, sequence: i as u32, log_time: t as u64, publish_time: t as u64 };
            w.write_to_known_channel(&header, &serde_json::to_vec(&v).unwrap()).unwrap();
        }
    }
    w.finish().unwrap();
    let out = diverwatch(&["features", "--in", path_str(&path), "--source", "truth", "--n", "20", "--out", path_str(&dir.path().join("o.mcap"))]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    // 40 of 200 poses dropped (20 NaN, 20 short); the 0.2 s holes they leave are interpolated.
    assert!(stderr.contains("from 160 poses") && stderr.contains("40 malformed"), "{stderr}");
    assert!(stderr.contains("0 resets"), "{stderr}");
}
