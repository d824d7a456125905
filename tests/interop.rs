//! A Zenoh client that is not ours: the PyPI `eclipse-zenoh` package (installed by
//! scripts/setup.sh) subscribes to `diverwatch/*/diver/*/state` through our router on
//! loopback and decodes the DiverState messages the real `diverwatch monitor` publishes, fed
//! by this test's predictions. Every message Python printed must match, field by field, the
//! same message (same sequence number) decoded by our own Rust client.

mod support;
use support::procs::*;
use support::*;

use diverwatch_proto::{DiverState, Header, KeyExpr, Prediction, Topic};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const SUBSCRIBER: &str = r#"
import json, sys, time
import zenoh

ep, want = sys.argv[1], int(sys.argv[2])
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([ep]))
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("scouting/gossip/enabled", "false")
with zenoh.open(conf) as session:
    sub = session.declare_subscriber("diverwatch/*/diver/*/state")
    print("ready", flush=True)
    got, deadline = 0, time.time() + 40
    while got < want and time.time() < deadline:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        msg = json.loads(sample.payload.to_bytes())
        print(json.dumps({
            "key": str(sample.key_expr),
            "timestamped": sample.timestamp is not None,
            "robot": msg["header"]["robot"],
            "seq": msg["header"]["seq"],
            "track_id": msg["track_id"],
            "state": msg["state"],
            "since_ns": msg["since_ns"],
            "reason": msg["reason"],
            "recent_predictions": msg["recent_predictions"],
            "alert_latched": msg["alert_latched"],
        }), flush=True)
        got += 1
    sys.exit(0 if got >= want else 3)
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_pypi_zenoh_client_decodes_the_monitors_diver_states() {
    let dir = tempfile::tempdir().unwrap();
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    // The router may accept TCP before its Zenoh transport answers, and a stage whose first
    // connect fails exits (seen in a clean-clone CI run): the retrying test client joins first.
    let test = client(&ep, "test").await;
    children.spawn("monitor", &["monitor", "--mode", "client", "--connect", &ep]);
    let health = test.subscribe("diverwatch/*/health/monitor").await.unwrap();
    let states = test.subscribe(&KeyExpr::any_diver("state")).await.unwrap();
    wait_for_stages(&health, &["monitor"], Duration::from_secs(60)).await;

    let script = dir.path().join("subscriber.py");
    std::fs::write(&script, SUBSCRIBER).unwrap();
    let want = 4;
    let mut py =
        Command::new(python()).arg(&script).args([ep.as_str(), &want.to_string()]).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("python runs");
    let stdout = py.stdout.take().unwrap();
    let lines = std::thread::spawn(move || BufReader::new(stdout).lines().map(|l| l.unwrap()).collect::<Vec<String>>());

    // Predictions of a swimming diver at 10 Hz, on the robot's clock, until Python has its
    // messages (the monitor publishes a diver's state on every change and every second).
    let robot = "interop-auv";
    let key = KeyExpr::new(robot, Topic::Prediction { track: 0 });
    let mut ours: BTreeMap<u64, DiverState> = BTreeMap::new();
    let t0 = Instant::now();
    let mut seq = 0u64;
    while py.try_wait().unwrap().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(60), "python did not finish");
        let capture_ns = 1_000_000_000 + seq as i64 * 100_000_000;
        let p = Prediction {
            header: Header { robot: robot.into(), seq, capture_ns },
            track_id: 0,
            model: "test".into(),
            label: 1,
            probabilities: [0.1, 0.9],
            window_end_ns: capture_ns,
        };
        test.publish(&key, &p).await.unwrap();
        seq += 1;
        while let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(100), states.recv::<DiverState>()).await {
            ours.insert(m.msg.header.seq, m.msg);
        }
    }
    // Our client may be a little behind Python: take what is still queued.
    while let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(500), states.recv::<DiverState>()).await {
        ours.insert(m.msg.header.seq, m.msg);
    }
    let status = py.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut py.stderr.take().unwrap(), &mut err).unwrap();
    let lines = lines.join().unwrap();
    assert!(status.success(), "python subscriber exited with {status}:\n{}\n{err}", lines.join("\n"));
    assert_eq!(lines.first().map(String::as_str), Some("ready"), "{lines:?}");

    let decoded: Vec<serde_json::Value> = lines[1..].iter().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(decoded.len() >= want, "{decoded:?}");
    for d in &decoded {
        assert_eq!(d["key"], format!("diverwatch/{robot}/diver/0/state"), "{d}");
        assert_eq!(d["robot"], robot, "{d}");
        assert_eq!(d["timestamped"], true, "our samples carry their Zenoh timestamp: {d}");
        let seq = d["seq"].as_u64().unwrap();
        let m = ours.get(&seq).unwrap_or_else(|| panic!("python saw seq {seq}, our client did not: {:?}", ours.keys()));
        assert_eq!(d["track_id"], m.track_id, "{d}");
        assert_eq!(d["state"], serde_json::to_value(m.state).unwrap(), "{d}");
        assert_eq!(d["since_ns"], m.since_ns, "{d}");
        assert_eq!(d["reason"], m.reason.as_str(), "{d}");
        assert_eq!(d["recent_predictions"], serde_json::to_value(&m.recent_predictions).unwrap(), "{d}");
        assert_eq!(d["alert_latched"], m.alert_latched, "{d}");
    }
    // The diver was fed nothing but swimming predictions: Python saw it swimming.
    assert!(decoded.iter().any(|d| d["state"] == "SWIMMING"), "{decoded:?}");
    test.close().await;
}

/// `diverwatch source --as-robot` makes one recording act as another robot: every key and every
/// header says the new name (the scale benchmark runs N robots from simulated dives this way).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_source_rekeys_a_recording_under_another_robot() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive.mcap");
    diverwatch_ok(&["simulate", "--divers", "2", "--duration", "3", "--out", path_str(&dive)]);
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let test = client(&ep, "test").await;
    let all = test.subscribe("diverwatch/**").await.unwrap();
    children.spawn("source", &["source", "--recording", path_str(&dive), "--as-robot", "auv-9", "--speed", "2", "--mode", "client", "--connect", &ep]);
    let mut poses = 0;
    let mut tracks = std::collections::BTreeSet::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(30) && children.get("source").try_wait().unwrap().is_none() {
        let Ok(Some(s)) = tokio::time::timeout(Duration::from_millis(200), all.recv_raw()).await else { continue };
        let key = KeyExpr::parse(&s.key).unwrap_or_else(|| panic!("foreign key {}", s.key));
        if matches!(key.topic, Topic::Health { .. }) && key.robot != "auv-9" {
            continue; // the router's heartbeat
        }
        assert_eq!(key.robot, "auv-9", "{}", s.key);
        let v: serde_json::Value = serde_json::from_slice(&s.payload).unwrap();
        assert_eq!(v["header"]["robot"], "auv-9", "{}", s.key);
        if let Topic::Pose3d { track } = key.topic {
            poses += 1;
            tracks.insert(track);
        }
    }
    assert!(poses > 20, "only {poses} poses re-keyed");
    assert_eq!(tracks.len(), 2, "{tracks:?}");
    let err = diverwatch_err(&["source", "--recording", path_str(&dive), "--as-robot", "a/b"]);
    assert!(err.contains("--as-robot"), "{err}");
}
