//! The recorder as a separate OS process behind a router on loopback: killed with SIGKILL
//! mid-run it leaves a file that `diverwatch recover` (and the PyPI `mcap` reader after it)
//! reads, missing at most the last second; with --dir it rotates by time and by size into
//! complete, named files. The test publishes synthetic 3D poses stamped with the wall clock at
//! 20 Hz, so "what was lost" is the wall time between the newest pose in the file and the
//! newest pose published before the kill.

mod support;
use support::procs::*;
use support::*;

use diverwatch_proto::{Header, KeyExpr, Pose3d, PoseFrame, PoseSource, RECORDING_METADATA, Topic};
use diverwatch_recording::{RecordingError, RecordingReader};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

fn wall_ns() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).expect("the clock is after 1970").as_nanos() as i64
}

fn pose(seq: u64, capture_ns: i64) -> Pose3d {
    let s = seq as f64 * 0.01;
    Pose3d {
        header: Header { robot: "auv1".into(), seq, capture_ns },
        track_id: 0,
        source: PoseSource::SimulatedObservation,
        frame: PoseFrame::Camera,
        joints: (0..12).map(|j| [j as f64 * 0.05 + s, 0.1 * (j % 3) as f64, 3.0]).collect(),
        confidence: vec![0.9; 12],
        delay_ns: 0,
    }
}

const POSE_TOPIC: &str = "diverwatch/auv1/diver/0/pose3d";

/// Publishes poses at 20 Hz until `until` returns true; returns every capture time published.
async fn publish_poses(node: &diverwatch_node::Node, mut until: impl FnMut(u64) -> bool) -> Vec<i64> {
    let key = KeyExpr::new("auv1", Topic::Pose3d { track: 0 });
    let mut every = tokio::time::interval(Duration::from_millis(50));
    let mut sent = Vec::new();
    let mut seq = 0u64;
    while !until(seq) {
        every.tick().await;
        let t = wall_ns();
        node.publish(&key, &pose(seq, t)).await.expect("cannot publish a pose");
        sent.push(t);
        seq += 1;
    }
    sent
}

fn mcap_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("cannot list the recordings directory")
        .map(|e| e.expect("cannot read a directory entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    v.sort();
    v
}

/// Capture times on the pose topic, in file order.
fn pose_times(path: &Path) -> Vec<i64> {
    let r = RecordingReader::open(path).expect("cannot open the recording");
    r.messages()
        .expect("cannot read the recording")
        .map(|m| m.expect("an unreadable message"))
        .filter(|m| m.topic == POSE_TOPIC)
        .map(|m| m.log_ns as i64)
        .collect()
}

/// What the PyPI `mcap` reader sees: messages per topic, schema per topic, newest log time, and
/// whether the file has a summary with statistics.
fn python_view(path: &Path) -> serde_json::Value {
    let script = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    s = r.get_summary()
    counts, schemas, newest = {}, {}, 0
    for schema, channel, message in r.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        schemas[channel.topic] = schema.name if schema else ""
        newest = max(newest, message.log_time)
        if schema is not None and schema.name == "foxglove.SceneUpdate":
            json.loads(message.data)["entities"][0]["spheres"]
    print(json.dumps({"counts": counts, "schemas": schemas, "newest": newest,
                      "summary_messages": s.statistics.message_count if s and s.statistics else None}))
"#;
    let out = Command::new(python()).args(["-c", script, path_str(path)]).output().expect("cannot run python");
    assert!(out.status.success(), "python mcap reader failed on {}: {}", path.display(), String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("the python mcap reader prints JSON")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorder_killed_with_sigkill_leaves_a_readable_file_missing_at_most_one_second() {
    let dir = tempfile::tempdir().unwrap();
    let rec_dir = dir.path().join("recordings");
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    children.spawn("recorder", &["recorder", "--dir", path_str(&rec_dir), "--synthetic", "--robot", "auv1", "--mode", "client", "--connect", &ep]);
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/recorder").await.unwrap();
    wait_for_stages(&health, &["recorder"], Duration::from_secs(60)).await;

    // 3 s of poses, then SIGKILL, taking the wall time just before it.
    let t0 = Instant::now();
    let sent = publish_poses(&test, |_| t0.elapsed() >= Duration::from_secs(3)).await;
    let kill_ns = wall_ns();
    children.get("recorder").kill().unwrap(); // SIGKILL
    children.get("recorder").wait().unwrap();
    test.close().await;
    let last_sent = *sent.last().unwrap();
    assert!(last_sent <= kill_ns);

    let files = mcap_files(&rec_dir);
    assert_eq!(files.len(), 1, "{files:?}");
    let name = files[0].file_name().unwrap().to_str().unwrap().to_string();
    assert!(name.starts_with("auv1_") && name.ends_with("_0000.mcap"), "{name}");
    // The file really is cut: no summary, refused with the way out named.
    let err = RecordingReader::open(&files[0]).err().expect("a SIGKILLed recording has no footer");
    assert!(matches!(err, RecordingError::Truncated { .. }) && err.to_string().contains("diverwatch recover"), "{err}");

    let fixed = dir.path().join("fixed.mcap");
    let out = diverwatch_ok(&["recover", path_str(&files[0]), "--out", path_str(&fixed)]);
    assert!(out.contains("truncated"), "{out}");
    let times = pose_times(&fixed);
    let newest = *times.last().expect("poses recorded before the kill");
    let lost_ms = (last_sent - newest) as f64 * 1e-6;
    // Every pose from the first recorded to the newest recorded is there, in order.
    let first = sent.iter().position(|&t| t == times[0]).expect("recorded poses are published ones");
    let upto = sent.iter().position(|&t| t == newest).unwrap();
    assert_eq!(times, sent[first..=upto].to_vec(), "poses missing in the middle of the recording");
    assert!(lost_ms <= 1000.0, "lost {lost_ms:.0} ms of poses on SIGKILL (newest kept {newest}, last sent {last_sent})");

    // The recording's own metadata survived, and the display channel sits beside the poses.
    let r = RecordingReader::open(&fixed).unwrap();
    assert_eq!(r.metadata(RECORDING_METADATA).unwrap().unwrap()["robot"], "auv1");
    let py = python_view(&fixed);
    assert_eq!(py["counts"][POSE_TOPIC].as_u64(), Some(times.len() as u64), "{py}");
    assert_eq!(py["schemas"][format!("{POSE_TOPIC}/foxglove")], "foxglove.SceneUpdate", "{py}");
    assert_eq!(py["counts"][format!("{POSE_TOPIC}/foxglove")].as_u64(), Some(times.len() as u64), "{py}");
    assert!(py["summary_messages"].as_u64().unwrap() >= times.len() as u64, "{py}");
    eprintln!(
        "SIGKILL after {} poses: {} kept ({} before the recorder's route was up), lost {lost_ms:.0} ms; \
         cut file {} bytes, recovered {} bytes; {}",
        sent.len(),
        times.len(),
        first,
        std::fs::metadata(&files[0]).unwrap().len(),
        std::fs::metadata(&fixed).unwrap().len(),
        out.lines().last().unwrap_or("").trim()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_recorder_rotates_by_time_and_by_size_into_complete_named_files() {
    let dir = tempfile::tempdir().unwrap();
    let (by_time, by_size) = (dir.path().join("by_time"), dir.path().join("by_size"));
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let common = ["--robot", "auv1", "--mode", "client", "--connect", ep.as_str()];
    let args = |d: &Path, rot: [&str; 3]| -> Vec<String> {
        ["recorder", "--dir", path_str(d)].iter().chain(rot.iter().filter(|s| !s.is_empty())).chain(common.iter()).map(|s| s.to_string()).collect()
    };
    // The time-rotated recorder is not told the data is synthetic: it must find out from the
    // poses' source (simulated observation) and mark its files so (issue 14).
    for (name, a) in [("time", args(&by_time, ["--rotate-s", "1", ""])), ("size", args(&by_size, ["--rotate-mb", "0.01", "--synthetic"]))] {
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        children.spawn(name, &a);
    }
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/recorder").await.unwrap();
    // Both recorders report as stage `recorder` of robot auv1: wait for two heartbeats' worth.
    wait_for_stages(&health, &["recorder"], Duration::from_secs(60)).await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let t0 = Instant::now();
    let sent = publish_poses(&test, |_| t0.elapsed() >= Duration::from_millis(3500)).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    for name in ["time", "size"] {
        let status = children.terminate(name, Duration::from_secs(20));
        assert!(status.success(), "recorder {name} exited with {status}");
    }
    test.close().await;

    for (d, min_files) in [(&by_time, 3), (&by_size, 2)] {
        let files = mcap_files(d);
        assert!(files.len() >= min_files, "{}: {files:?}", d.display());
        let mut all = Vec::new();
        for (i, f) in files.iter().enumerate() {
            let name = f.file_name().unwrap().to_str().unwrap();
            // auv1_YYYYMMDDTHHMMSSZ_NNNN.mcap, sequence in order.
            let parts: Vec<&str> = name.trim_end_matches(".mcap").split('_').collect();
            assert_eq!(parts.len(), 3, "{name}");
            assert_eq!(parts[0], "auv1");
            assert!(parts[1].len() == 16 && parts[1].ends_with('Z') && &parts[1][8..9] == "T", "{name}");
            assert_eq!(parts[2], format!("{i:04}"), "{name}");
            // Complete: opens without recovery.
            let r = RecordingReader::open(f).unwrap();
            let meta = r.metadata(RECORDING_METADATA).unwrap().unwrap();
            assert_eq!(meta["sequence"], i.to_string());
            let poses = pose_times(f);
            assert!(poses.is_empty() || meta["synthetic"] == "true", "{name} holds simulated poses but is marked {meta:?}");
            all.extend(poses);
        }
        // Nothing lost or doubled across rotations.
        let set: BTreeSet<i64> = all.iter().copied().collect();
        assert_eq!(set.len(), all.len(), "a pose in two files");
        let first = sent.iter().position(|&t| t == all[0]).unwrap();
        assert_eq!(all, sent[first..].to_vec(), "{}: poses lost across rotations", d.display());
        let sizes: Vec<u64> = files.iter().map(|f| std::fs::metadata(f).unwrap().len()).collect();
        eprintln!("{}: {} files, sizes {sizes:?} bytes, {} poses", d.display(), files.len(), all.len());
    }
}

#[test]
fn recover_refuses_foreign_files_and_keeps_complete_ones_whole() {
    let dir = tempfile::tempdir().unwrap();
    let foreign = dir.path().join("photo.mcap");
    std::fs::write(&foreign, b"\xff\xd8\xff\xe0 a jpeg, not a recording").unwrap();
    let e = diverwatch_err(&["recover", path_str(&foreign)]);
    assert!(e.contains("not an MCAP file"), "{e}");
    let e = diverwatch_err(&["recover", path_str(&dir.path().join("missing.mcap"))]);
    assert!(e.contains("no such file"), "{e}");
    let dive = dir.path().join("dive.mcap");
    diverwatch_ok(&["simulate", "--seed", "2", "--duration", "5", "--out", path_str(&dive)]);
    let out = diverwatch_ok(&["recover", path_str(&dive)]);
    assert!(out.contains("complete (nothing lost)"), "{out}");
    let a = RecordingReader::open(&dive).unwrap();
    let b = RecordingReader::open(&dir.path().join("dive.recovered.mcap")).unwrap();
    assert_eq!(a.channels().unwrap(), b.channels().unwrap());
    assert_eq!(a.stats().unwrap(), b.stats().unwrap());
    // Cut anywhere, it recovers the complete chunks before the cut: more the later the cut.
    let long = dir.path().join("long.mcap");
    diverwatch_ok(&["simulate", "--seed", "2", "--duration", "40", "--out", path_str(&long)]);
    let total = RecordingReader::open(&long).unwrap().stats().unwrap().messages;
    let bytes = std::fs::read(&long).unwrap();
    let mut counts = Vec::new();
    for frac in [0.2, 0.5, 0.8] {
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..(bytes.len() as f64 * frac) as usize]).unwrap();
        diverwatch_ok(&["recover", path_str(&cut), "--out", path_str(&dir.path().join("cut_fixed.mcap"))]);
        counts.push(RecordingReader::open(&dir.path().join("cut_fixed.mcap")).unwrap().stats().unwrap().messages);
    }
    assert!(counts[0] > 0 && counts.windows(2).all(|w| w[0] < w[1]) && counts[2] < total, "{counts:?} of {total}");
}
