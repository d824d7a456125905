//! `diverwatch simulate` writes MCAP that a reader nobody here wrote (PyPI `mcap`) opens.

mod support;
use std::collections::BTreeMap;
use support::*;

const LIST_CHANNELS: &str = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    channels = {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas[ch.schema_id]
        channels[ch.topic] = {
            "schema": schema.name,
            "schema_encoding": schema.encoding,
            "message_encoding": ch.message_encoding,
            "synthetic": ch.metadata.get("synthetic"),
            "messages": summary.statistics.channel_message_counts.get(cid, 0),
        }
    decoded = 0
    for schema, channel, message in reader.iter_messages():
        json.loads(message.data)
        decoded += 1
    meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
print(json.dumps({"channels": channels, "decoded": decoded, "metadata": meta}))
"#;

#[test]
fn the_pypi_mcap_reader_lists_every_channel_with_its_schema() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive.mcap");
    diverwatch_ok(&["simulate", "--seed", "7", "--divers", "2", "--duration", "120", "--out", path_str(&dive)]);
    let out = std::process::Command::new(python()).arg("-c").arg(LIST_CHANNELS).arg(&dive).output().unwrap();
    assert!(out.status.success(), "python mcap reader failed: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let channels = v["channels"].as_object().unwrap();
    let mut expected = BTreeMap::new();
    for (topic, schema) in
        [("camera/front/info", "diverwatch.CameraInfo"), ("camera/front/frame", "diverwatch.FrameMeta"), ("camera/front/detections", "diverwatch.Detections2d")]
    {
        expected.insert(format!("diverwatch/sim-auv/{topic}"), schema);
    }
    for track in 0..2 {
        for (leaf, schema) in [
            ("pose2d", "diverwatch.TrackedPose2d"),
            ("pose3d", "diverwatch.Pose3d"),
            ("truth/pose3d", "diverwatch.Pose3d"),
            ("label", "diverwatch.GroundTruthLabel"),
        ] {
            expected.insert(format!("diverwatch/sim-auv/diver/{track}/{leaf}"), schema);
        }
    }
    let got: BTreeMap<String, &str> = channels.iter().map(|(k, c)| (k.clone(), c["schema"].as_str().unwrap())).collect();
    assert_eq!(got, expected.iter().map(|(k, v)| (k.clone(), *v)).collect());
    let mut total = 0;
    for (topic, c) in channels {
        assert_eq!(c["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(c["message_encoding"], "json", "{topic}");
        assert_eq!(c["synthetic"], "true", "{topic} must be labelled synthetic");
        assert!(c["messages"].as_u64().unwrap() > 0, "{topic}");
        total += c["messages"].as_u64().unwrap();
    }
    // Every message decoded as JSON by Python; truth and labels every frame for both divers.
    assert_eq!(v["decoded"].as_u64().unwrap(), total);
    let frames = channels["diverwatch/sim-auv/camera/front/frame"]["messages"].as_u64().unwrap();
    assert!((1150..=1200).contains(&frames), "{frames} frames in 120 s at 10 fps");
    assert_eq!(channels["diverwatch/sim-auv/diver/1/label"]["messages"].as_u64().unwrap(), frames);
    let meta = &v["metadata"]["diverwatch.recording"];
    assert_eq!(meta["synthetic"], "true");
    assert_eq!(meta["seed"], "7");
}

#[test]
fn the_same_seed_gives_the_same_file_and_another_seed_another() {
    let dir = tempfile::tempdir().unwrap();
    let run = |seed: &str, name: &str| {
        let p = dir.path().join(name);
        diverwatch_ok(&["simulate", "--seed", seed, "--divers", "2", "--duration", "20", "--out", path_str(&p)]);
        std::fs::read(p).unwrap()
    };
    let a = run("11", "a.mcap");
    assert!(a == run("11", "b.mcap"), "same seed, different bytes");
    assert!(a != run("12", "c.mcap"));
}

#[test]
fn bad_simulation_settings_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.mcap");
    let o = path_str(&out);
    assert!(diverwatch_err(&["simulate", "--divers", "0", "--out", o]).contains("divers"));
    assert!(diverwatch_err(&["simulate", "--duration=-5", "--out", o]).contains("duration"));
    assert!(diverwatch_err(&["simulate", "--scenario", "party", "--out", o]).contains("party"));
    let e = diverwatch_err(&["simulate", "--out", "/nonexistent-dir/x.mcap"]);
    assert!(e.contains("/nonexistent-dir/x.mcap"), "{e}");
}
