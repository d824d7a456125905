//! The chain as Zenoh microservices, end to end: every stage a separate OS process of the real
//! binary, all joined as clients through a router of ours on loopback, fed by `diverwatch
//! source` replaying a simulated dive (synthetic), recorded by `diverwatch recorder`.

mod support;
use support::procs::*;
use support::*;

use diverwatch_proto::{Alert, AlertKind, AlertStatus, DiverState, DiverStateKind, GroundTruthLabel, Heartbeat, KeyExpr, Topic};
use diverwatch_recording::RecordingReader;
use std::collections::BTreeMap;
use std::process::Command;
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_chain_as_separate_processes_alerts_on_the_stop_of_diver_0() {
    let t_start = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive.mcap");
    let rec = dir.path().join("recorded.mcap");
    diverwatch_ok(&["simulate", "--stop-at", "40", "--duration", "70", "--out", path_str(&dive)]);

    // The true stop, from the dive's ground-truth labels.
    let stop_ns = {
        let r = RecordingReader::open(&dive).unwrap();
        let mut stop = None;
        for m in r.messages().unwrap() {
            let m = m.unwrap();
            if let Some(KeyExpr { topic: Topic::Label { track: 0 }, .. }) = KeyExpr::parse(&m.topic) {
                let l: GroundTruthLabel = r.decode(&m).unwrap();
                if l.stop_ns.is_some() {
                    stop = l.stop_ns;
                    break;
                }
            }
        }
        stop.expect("the simulated dive has a stop for diver 0")
    };

    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let model = repo("models/default/cnn_cw-trans");
    let client_args = ["--mode", "client", "--connect", ep.as_str()];
    let with = |args: &[&str]| -> Vec<String> { args.iter().chain(client_args.iter()).map(|s| s.to_string()).collect() };
    for (name, args) in [
        ("recorder", with(&["recorder", "--synthetic", "--out", path_str(&rec)])),
        ("monitor", with(&["monitor"])),
        ("classify", with(&["classify", "--model", path_str(&model)])),
        ("features", with(&["imu", "--layout", "trans", "--n", "50"])),
    ] {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        children.spawn(name, &args);
    }

    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/*").await.unwrap();
    let alerts = test.subscribe("diverwatch/*/alert").await.unwrap();
    wait_for_stages(&health, &["recorder", "monitor", "classify", "features"], Duration::from_secs(90)).await;
    let t_up = t_start.elapsed();

    // 70 s of dive at 20x: about 3.5 s.
    let mut source = Command::new(env!("CARGO_BIN_EXE_diverwatch"));
    source.args(["source", "--recording", path_str(&dive), "--speed", "20"]).args(client_args);
    let out = tokio::task::spawn_blocking(move || source.output().unwrap()).await.unwrap();
    assert!(out.status.success(), "source failed: {}", String::from_utf8_lossy(&out.stderr));
    let t_replayed = t_start.elapsed();

    // The stop alert comes within seconds of the replay's end (the chain lags a little).
    let raised = tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            let Some(m) = alerts.recv::<Alert>().await else { panic!("test session closed") };
            let a = m.msg;
            if a.track_id == 0 && a.kind == AlertKind::Stopped && a.status == AlertStatus::Raised && a.raised_ns >= stop_ns {
                return a;
            }
        }
    })
    .await
    .expect("a raised `stopped` alert for diver 0 after the true stop, seen live");
    // Let the recorder take in the last state messages, then stop it as systemd would.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let status = children.terminate("recorder", Duration::from_secs(20));
    assert!(status.success(), "recorder exited with {status}");
    test.close().await;

    let r = RecordingReader::open(&rec).expect("the recorder finished its MCAP file cleanly");
    let mut not_swimming = false;
    let mut stop_alerts = Vec::new();
    let mut topics = BTreeMap::<String, u64>::new();
    for m in r.messages().unwrap() {
        let m = m.unwrap();
        *topics.entry(m.topic.clone()).or_default() += 1;
        match KeyExpr::parse(&m.topic).map(|k| k.topic) {
            Some(Topic::State { track: 0 }) => {
                let s: DiverState = r.decode(&m).unwrap();
                not_swimming |= s.state == DiverStateKind::NotSwimming;
            }
            Some(Topic::Alert) => {
                let a: Alert = r.decode(&m).unwrap();
                if a.track_id == 0 && a.kind == AlertKind::Stopped && a.status == AlertStatus::Raised && a.raised_ns >= stop_ns {
                    stop_alerts.push(a);
                }
            }
            _ => {}
        }
    }
    assert!(not_swimming, "no NOT_SWIMMING state of diver 0 recorded; topics: {topics:?}");
    assert!(!stop_alerts.is_empty(), "no raised stopped alert of diver 0 after {stop_ns} ns recorded; topics: {topics:?}");
    for t in ["diver/0/pose3d", "diver/0/imu", "diver/0/prediction", "diver/0/state", "alert", "led", "health/features"] {
        assert!(topics.keys().any(|k| k.ends_with(t)), "nothing recorded on .../{t}: {topics:?}");
    }
    eprintln!(
        "stages up after {t_up:?}, replay done after {t_replayed:?}; stop at {:.1} s alerted at {:.1} s ({:.1} s later); total {:?}",
        stop_ns as f64 * 1e-9,
        raised.raised_ns as f64 * 1e-9,
        (raised.raised_ns - stop_ns) as f64 * 1e-9,
        t_start.elapsed()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_a_pose_key_is_dropped_and_counted_and_the_features_stage_lives_on() {
    let dir = tempfile::tempdir().unwrap();
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    children.spawn("features", &["imu", "--mode", "client", "--connect", &ep]);
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/features").await.unwrap();
    let before = wait_for_stages(&health, &["features"], Duration::from_secs(60)).await["features"].dropped;

    let key = KeyExpr::new("sim-auv", Topic::Pose3d { track: 0 }).to_string();
    let garbage: [&[u8]; 3] = [
        b"\xff\xfe not json",
        b"{\"header\": 1}",
        b"{\"header\":{\"robot\":\"r\",\"seq\":0,\"capture_ns\":0},\"track_id\":0,\"source\":\"TRUTH\",\"frame\":\"CAMERA\",\"joints\":[],\"confidence\":[]}",
    ];
    let t0 = Instant::now();
    let after = loop {
        for g in garbage {
            test.publish_raw(&key, g.to_vec()).await.unwrap();
        }
        if let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(1500), health.recv::<Heartbeat>()).await
            && m.msg.dropped > before
        {
            break m.msg;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "the features heartbeat's dropped count never rose above {before}");
    };
    assert!(after.messages_in >= after.dropped, "{after:?}");
    assert_eq!(after.messages_out, 0, "garbage made windows: {after:?}");
    assert!(children.get("features").try_wait().unwrap().is_none(), "the features stage died on garbage");
    // And it still answers to SIGTERM cleanly.
    let status = children.terminate("features", Duration::from_secs(20));
    assert!(status.success(), "features exited with {status}");
    test.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killing_the_features_stage_makes_the_monitor_publish_stale_within_2_s() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive.mcap");
    diverwatch_ok(&["simulate", "--duration", "120", "--out", path_str(&dive)]);
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let model = repo("models/default/cnn_cw-trans");
    let c = ["--mode", "client", "--connect", ep.as_str()];
    let with = |args: &[&str]| -> Vec<String> { args.iter().chain(c.iter()).map(|s| s.to_string()).collect() };
    for (name, args) in
        [("monitor", with(&["monitor"])), ("classify", with(&["classify", "--model", path_str(&model)])), ("features", with(&["imu", "--layout", "trans"]))]
    {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        children.spawn(name, &args);
    }
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/*").await.unwrap();
    let states = test.subscribe("diverwatch/*/diver/*/state").await.unwrap();
    wait_for_stages(&health, &["monitor", "classify", "features"], Duration::from_secs(90)).await;
    // Real time (speed 1), so the pipeline's lag is what it would be on the robot.
    let source = with(&["source", "--recording", path_str(&dive)]);
    let source: Vec<&str> = source.iter().map(String::as_str).collect();
    children.spawn("source", &source);

    // Wait until a diver is judged (predictions flow through every stage).
    tokio::time::timeout(Duration::from_secs(60), async {
        loop {
            let m = states.recv::<DiverState>().await.expect("test session open");
            if matches!(m.msg.state, DiverStateKind::Swimming | DiverStateKind::NotSwimming) {
                return;
            }
        }
    })
    .await
    .expect("a diver judged SWIMMING or NOT_SWIMMING while the pipeline is whole");

    let killed = Instant::now();
    let pid = children.get("features").id().to_string();
    assert!(Command::new("kill").args(["-KILL", &pid]).status().unwrap().success());
    let stale = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            let m = states.recv::<DiverState>().await.expect("test session open");
            if m.msg.state == DiverStateKind::Stale {
                return (killed.elapsed(), m.msg);
            }
        }
    })
    .await
    .expect("a STALE diver state after the features stage was killed");
    eprintln!("STALE {:?} after SIGKILL of the features stage: {}", stale.0, stale.1.reason);
    assert!(stale.0 <= Duration::from_secs(2), "STALE only {:?} after the kill", stale.0);
    assert!(stale.1.reason.contains("features"), "the reason names the stage: {}", stale.1.reason);
    assert!(children.get("monitor").try_wait().unwrap().is_none(), "the monitor lives on");
    test.close().await;
}

/// Issue 14: with `--ack-keys`, an acknowledgement that the topside did not sign with the robot's
/// key (any client on the router can publish one) leaves a latched stop alarm latched, and is
/// counted; the signed one silences it (replays, staleness and the rest: `ack_auth`'s unit tests).
/// Diver 0's window predictions on robot `sim-auv`, one per 0.1 s of capture time, `windows` of
/// them: "swimming" for the first 3 s, then "not swimming", each class called with probability
/// `sure`. Returns the last capture time, ns.
async fn publish_swimming_then_still(test: &diverwatch_node::Node, windows: u64, sure: f32) -> i64 {
    use diverwatch_proto::{Header, Prediction};
    let key = KeyExpr::new("sim-auv", Topic::Prediction { track: 0 });
    let mut t = 0i64;
    for k in 0..windows {
        t = k as i64 * 100_000_000;
        let label = u8::from(k < 30);
        let p = Prediction {
            header: Header { robot: "sim-auv".into(), seq: k, capture_ns: t },
            track_id: 0,
            model: "test".into(),
            label,
            probabilities: if label == 1 { [1.0 - sure, sure] } else { [sure, 1.0 - sure] },
            window_end_ns: t,
        };
        test.publish(&key, &p).await.expect("cannot publish a prediction");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    t
}

/// The first stop alarm raised for diver 0 on `alerts`, within 20 s.
async fn stop_alarm(alerts: &diverwatch_node::Subscription) -> Alert {
    tokio::time::timeout(Duration::from_secs(20), async {
        loop {
            let Some(m) = alerts.recv::<Alert>().await else { panic!("test session closed") };
            if (m.msg.track_id, m.msg.kind, m.msg.status) == (0, AlertKind::Stopped, AlertStatus::Raised) {
                return m.msg;
            }
        }
    })
    .await
    .expect("the monitor raised the stop alarm")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_a_signed_acknowledgement_silences_the_alarm() {
    use diverwatch_node::ack_auth::{AckKey, sign};
    use diverwatch_proto::{AlertAck, Header};
    const KEY: &str = "0b1c2d3e4f5a6b7c8d9e0f1a2b3c4d5e6f7a8b9c0d1e2f3a4b5c6d7e8f9a0b1c";
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("ack-keys.toml");
    std::fs::write(&keys, format!("[robots.sim-auv]\nkey = \"{KEY}\"\n")).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&keys, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    // The retrying test client joins first: a stage whose first connect fails exits.
    let test = client(&ep, "test").await;
    children.spawn("monitor", &["monitor", "--ack-keys", path_str(&keys), "--mode", "client", "--connect", ep.as_str()]);
    let health = test.subscribe("diverwatch/*/health/*").await.unwrap();
    let alerts = test.subscribe("diverwatch/*/alert").await.unwrap();
    wait_for_stages(&health, &["monitor"], Duration::from_secs(90)).await;

    // 3 s of "swimming" predictions, then 3 s of "not swimming": the paper's rule alarms.
    let t = publish_swimming_then_still(&test, 60, 0.9).await;
    let raised = stop_alarm(&alerts).await;

    let ack_key = KeyExpr::new("sim-auv", Topic::Ack);
    let ack =
        |by: &str| AlertAck { header: Header { robot: "sim-auv".into(), seq: 1, capture_ns: t }, track_id: 0, kind: None, by: by.into(), signature: None };
    // Unsigned, and signed with another key: refused.
    test.publish(&ack_key, &ack("mallory")).await.unwrap();
    let mut forged = ack("mallory");
    sign(&AckKey::from_hex("7e2f9a41c3b85d06e1f47a2c9b3d58e0a6f12c7d4e9b03a8f5c61d2e7b4a9c30").unwrap(), &mut forged);
    test.publish(&ack_key, &forged).await.unwrap();
    let silenced = tokio::time::timeout(Duration::from_secs(3), async {
        loop {
            let m = alerts.recv::<Alert>().await?;
            if m.msg.status == AlertStatus::Acknowledged {
                return Some(m.msg);
            }
        }
    })
    .await;
    assert!(matches!(silenced, Err(_) | Ok(None)), "a forged acknowledgement silenced the alarm: {silenced:?}");

    // Signed with the robot's key: acknowledged, by the signed name.
    let mut signed = ack("supervisor");
    sign(&AckKey::from_hex(KEY).unwrap(), &mut signed);
    test.publish(&ack_key, &signed).await.unwrap();
    let acked = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            let Some(m) = alerts.recv::<Alert>().await else { panic!("test session closed") };
            if m.msg.status == AlertStatus::Acknowledged {
                return m.msg;
            }
        }
    })
    .await
    .expect("the signed acknowledgement was obeyed");
    assert_eq!((acked.alert_id.as_str(), acked.by.as_deref()), (raised.alert_id.as_str(), Some("supervisor")));
    test.close().await;
    let status = children.terminate("monitor", Duration::from_secs(20));
    let log = std::fs::read_to_string(dir.path().join("monitor.log")).unwrap_or_default();
    assert!(status.success(), "monitor exited with {status}: {log}");
    assert_eq!(log.matches("acknowledgement for sim-auv diver 0 refused").count(), 2, "both forgeries refused and said so: {log}");
}

/// `[monitor] rule = "evidence"` in the configuration file: the deployed monitor decides by the
/// evidence rule (its alarm carries the CUSUM's statistic and threshold), not by the paper's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_monitor_service_decides_by_the_rule_its_configuration_file_names() {
    use diverwatch_proto::EvidenceRule;
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("monitor.toml");
    std::fs::write(&config, "[monitor]\nrule = \"evidence\"\nfalse_alarms_per_hour = 0.01\n").unwrap();
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let test = client(&ep, "test").await;
    children.spawn("monitor", &["monitor", "--config", path_str(&config), "--mode", "client", "--connect", ep.as_str()]);
    let health = test.subscribe("diverwatch/*/health/*").await.unwrap();
    let alerts = test.subscribe("diverwatch/*/alert").await.unwrap();
    wait_for_stages(&health, &["monitor"], Duration::from_secs(90)).await;

    // 3 s of confident "swimming", then 8 s of confident "not swimming".
    publish_swimming_then_still(&test, 110, 0.999).await;
    let raised = stop_alarm(&alerts).await;
    let e = raised.evidence.clone().expect("the alarm carries the evidence");
    // ln(7200 samples per hour / 0.01) = 13.5 nats: the file's budget, not the default 0.1's 11.2.
    let want = (7200.0f64 / 0.01).ln();
    assert_eq!(e.rule, EvidenceRule::Evidence, "{e:?}");
    assert!((e.threshold - want).abs() < 1e-9 && e.statistic >= e.threshold - 1e-9, "{e:?}");
    // Raised by the third 0.5 s sample after the stop at 3 s (each clipped to 6 nats): not by
    // the paper's 8th vote (3.7 s), nor by the default budget's second sample (4 s).
    assert!(raised.raised_ns >= 4_400_000_000, "{raised:?}");
    test.close().await;
    let status = children.terminate("monitor", Duration::from_secs(20));
    assert!(status.success(), "monitor exited with {status}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_monitor_service_keeps_a_diver_tracked_in_2d_in_view() {
    use diverwatch_proto::{Header, Keypoint2d, Pose3d, PoseFrame, PoseSource, TrackedPose2d};
    let dir = tempfile::tempdir().unwrap();
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let test = client(&ep, "test").await;
    children.spawn("monitor", &["monitor", "--mode", "client", "--connect", ep.as_str()]);
    let health = test.subscribe("diverwatch/*/health/*").await.unwrap();
    let states = test.subscribe("diverwatch/*/diver/*/state").await.unwrap();
    wait_for_stages(&health, &["monitor"], Duration::from_secs(90)).await;

    // Diver 1 lifted all along (the robot's clock); diver 0 lifted for 1 s, then only tracked in
    // 2D until 4.9 s (the lift buffer refilling, say), then gone: LOST once unseen for over 1 s
    // after 4.9 s, not after 0.9 s.
    let header = |k: u64| Header { robot: "sim-auv".into(), seq: k, capture_ns: k as i64 * 100_000_000 };
    let pose3d = |track: u32, k: u64| Pose3d {
        header: header(k),
        track_id: track,
        source: PoseSource::Lifted,
        frame: PoseFrame::Camera,
        joints: vec![[0.0, 0.0, 2.0]; 12],
        confidence: vec![0.9; 12],
        delay_ns: 0,
    };
    let pose2d = |k: u64| TrackedPose2d {
        header: header(k),
        camera: "cam0".into(),
        track_id: 0,
        layout: "canonical12".into(),
        bbox: [0.0, 0.0, 10.0, 10.0],
        score: 0.9,
        keypoints: vec![Keypoint2d { x: 5.0, y: 5.0, confidence: 0.9 }; 12],
    };
    for k in 0..80u64 {
        test.publish(&KeyExpr::new("sim-auv", Topic::Pose3d { track: 1 }), &pose3d(1, k)).await.unwrap();
        if k < 10 {
            test.publish(&KeyExpr::new("sim-auv", Topic::Pose3d { track: 0 }), &pose3d(0, k)).await.unwrap();
        } else if k < 50 {
            test.publish(&KeyExpr::new("sim-auv", Topic::Pose2d { track: 0 }), &pose2d(k)).await.unwrap();
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let lost_since = tokio::time::timeout(Duration::from_secs(20), async {
        loop {
            let Some(m) = states.recv::<DiverState>().await else { panic!("test session closed") };
            if m.msg.track_id == 0 && m.msg.state == DiverStateKind::Lost {
                return m.msg.since_ns;
            }
        }
    })
    .await
    .expect("diver 0 went LOST once its 2D track ended");
    // Measured: 6.1-6.2 s with the 2D feed, 3.0 s without it (the monitor's ticks decide when
    // within the robot's clock the change is seen; its clock ends at 7.9 s).
    assert!((5_900_000_000..=7_900_000_000).contains(&lost_since), "LOST at {lost_since} ns: the 2D track kept diver 0 in view until 4.9 s");
    test.close().await;
    let status = children.terminate("monitor", Duration::from_secs(20));
    assert!(status.success(), "monitor exited with {status}");
}
