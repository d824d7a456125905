//! Issue 14, bounded state, over real Zenoh on loopback (a router of ours, multicast scouting
//! off, every stage a process of the real binary): 20 000 distinct track keys of one robot used
//! to grow the features stage by 135 MB, make the idle monitor republish 20 000 states a second
//! and kill the recorder. Now each stage keeps at most `MAX_TRACKS_PER_ROBOT` divers of a
//! robot, refuses and counts the rest, and the recorder keeps its file within `MAX_CHANNELS`
//! channels and goes on recording the channels it accepted.

mod support;
use support::procs::*;
use support::*;

use diverwatch_core::limits::{MAX_CHANNELS, MAX_TRACKS_PER_ROBOT};
use diverwatch_proto::{DiverState, Header, Heartbeat, ImuWindow, KeyExpr, Pose3d, PoseFrame, PoseSource, Topic};
use diverwatch_recording::RecordingReader;
use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

const R: &str = "auv-flood";
const FLOOD: u32 = 20_000;
/// Divers fed enough poses for windows: more than the limit, so a stage without one windows
/// them all.
const FED: u32 = 400;
const N: usize = 10;
const STEP_NS: i64 = 100_000_000;
const T0: i64 = 1_000_000_000_000;

fn pose(track: u32, capture_ns: i64) -> Pose3d {
    // A body drifting sideways: every joint moves.
    let x = 0.01 * (capture_ns / STEP_NS) as f64;
    Pose3d {
        header: Header { robot: R.into(), seq: 0, capture_ns },
        track_id: track,
        source: PoseSource::SimulatedObservation,
        frame: PoseFrame::Camera,
        joints: (0..12).map(|j| [x + 0.1 * j as f64, 0.05 * j as f64, 2.0]).collect(),
        confidence: vec![0.9; 12],
        delay_ns: 0,
    }
}

/// Resident memory of a process, kB (Linux), for the log.
fn rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// Collects what `f` makes of each message on `sub` until told to stop; the collection.
fn collect<T, F>(sub: diverwatch_node::Subscription, mut f: F) -> (tokio::sync::oneshot::Sender<()>, tokio::task::JoinHandle<BTreeSet<u32>>)
where
    T: serde::de::DeserializeOwned + Send + 'static,
    F: FnMut(&KeyExpr, &T) -> Option<u32> + Send + 'static,
{
    let (stop, mut stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        let mut seen = BTreeSet::new();
        loop {
            tokio::select! {
                m = sub.recv::<T>() => match m {
                    Some(m) => seen.extend(f(&m.key, &m.msg)),
                    None => return seen,
                },
                _ = &mut stopped => return seen,
            }
        }
    });
    (stop, task)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_thousand_track_keys_are_refused_beyond_the_limit_and_the_recorder_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("flood.mcap");
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/*").await.unwrap();
    let c = ["--mode", "client", "--connect", ep.as_str()];
    let with = |args: &[&str]| -> Vec<String> { args.iter().chain(c.iter()).map(|s| s.to_string()).collect() };
    let n = N.to_string();
    let mut pids = BTreeMap::new();
    for (name, args) in [
        ("features", with(&["imu", "--robot", R, "--layout", "trans", "--n", &n])),
        ("monitor", with(&["monitor", "--robot", "topside"])),
        ("recorder", with(&["recorder", "--robot", "topside", "--out", path_str(&file), "--flush-ms", "200"])),
    ] {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        pids.insert(name, children.spawn(name, &args));
    }
    wait_for_stages(&health, &["features", "monitor", "recorder"], Duration::from_secs(90)).await;
    let rss_before: BTreeMap<&str, Option<u64>> = pids.iter().map(|(n, &p)| (*n, rss_kb(p))).collect();

    let (stop_windows, windows) = collect(test.subscribe(&KeyExpr::any_diver("imu")).await.unwrap(), |k: &KeyExpr, _: &ImuWindow| {
        let Topic::Imu { track } = k.topic else { return None };
        (k.robot == R).then_some(track)
    });
    // Diver 0 is known to every stage before the flood: the recorder must go on with it.
    let put = async |track: u32, t: i64| test.publish(&KeyExpr::new(R, Topic::Pose3d { track }), &pose(track, t)).await.unwrap();
    put(0, T0).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    // The flood: one pose each of 20 000 divers, then N + 2 poses each of the first FED.
    for track in 0..FLOOD {
        put(track, T0 + STEP_NS).await;
        if track % 500 == 499 {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
    for k in 2..(N as i64 + 4) {
        for track in 0..FED {
            put(track, T0 + k * STEP_NS).await;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // Then diver 0 goes on, in order, after everything else, for 5 s: the recorder sheds what
    // overflows its queue while it works through the flood, which on a loaded machine (CI
    // beside a training) took longer than the 0.5 s this once allowed.
    let late = T0 + 100 * STEP_NS;
    for k in 0..25 {
        put(0, late + k * STEP_NS).await;
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    // The monitor's states, over three of its one-second snapshots.
    let (stop_states, states) = collect(test.subscribe(&KeyExpr::any_diver("state")).await.unwrap(), |k: &KeyExpr, _: &DiverState| {
        let Topic::State { track } = k.topic else { return None };
        (k.robot == R).then_some(track)
    });
    tokio::time::sleep(Duration::from_secs(3)).await;
    let _ = stop_states.send(());
    let _ = stop_windows.send(());
    let states = states.await.unwrap();
    let windows = windows.await.unwrap();
    // The newest heartbeat of each stage: the queue holds every one since the start, so read
    // on for 2.5 s (two more heartbeats each) and keep the last.
    let mut beats: BTreeMap<String, Heartbeat> = BTreeMap::new();
    let until = tokio::time::Instant::now() + Duration::from_millis(2500);
    while beats.len() < 3 || tokio::time::Instant::now() < until {
        let m = tokio::time::timeout(Duration::from_secs(10), health.recv::<Heartbeat>()).await.expect("heartbeats go on").expect("test session open");
        if ["features", "monitor", "recorder"].contains(&m.msg.stage.as_str()) {
            beats.insert(m.msg.stage.clone(), m.msg);
        }
    }
    let rss_after: BTreeMap<&str, Option<u64>> = pids.iter().map(|(n, &p)| (*n, rss_kb(p))).collect();
    eprintln!(
        "divers windowed: {}, divers in states: {}; dropped: features {}, monitor {}, recorder {}; RSS kB before {rss_before:?}, after {rss_after:?}",
        windows.len(),
        states.len(),
        beats["features"].dropped,
        beats["monitor"].dropped,
        beats["recorder"].dropped
    );
    for name in ["features", "monitor", "recorder"] {
        assert!(children.get(name).try_wait().unwrap().is_none(), "{name} died in the flood");
    }
    // Windows only of the divers the features stage holds, though FED were fed whole.
    assert!(!windows.is_empty() && windows.len() <= MAX_TRACKS_PER_ROBOT, "{} divers windowed", windows.len());
    assert!(windows.contains(&0), "diver 0, held from the start, is windowed");
    // The monitor's snapshots name only the divers it holds.
    assert!(states.len() <= MAX_TRACKS_PER_ROBOT, "{} divers in the monitor's states (limit {MAX_TRACKS_PER_ROBOT})", states.len());
    assert!(states.contains(&0), "diver 0 is still reported");
    // The refused poses are counted (as dropped, in the heartbeat).
    let refused_at_least = u64::from(FED) - MAX_TRACKS_PER_ROBOT as u64;
    assert!(beats["features"].dropped >= refused_at_least, "features dropped {}", beats["features"].dropped);
    assert!(beats["monitor"].dropped >= refused_at_least, "monitor dropped {}", beats["monitor"].dropped);
    assert!(beats["recorder"].dropped >= 1, "the recorder counts what it refused");
    for (name, needle) in [("features", "features: diver"), ("monitor", "monitor: diver"), ("recorder", "channel `diverwatch/")] {
        let log = std::fs::read_to_string(dir.path().join(format!("{name}.log"))).unwrap();
        assert!(log.contains(needle) && log.contains("refused"), "{name} says what it refused: {log}");
    }

    // The recording is whole, within the channel limit, and diver 0 was recorded to the end.
    let status = children.terminate("recorder", Duration::from_secs(30));
    assert!(status.success(), "recorder exited with {status}");
    let r = RecordingReader::open(&file).unwrap_or_else(|e| panic!("{e}"));
    let channels = r.channels().unwrap();
    assert!(channels.len() <= MAX_CHANNELS, "{} channels", channels.len());
    let diver0 = format!("diverwatch/{R}/diver/0/pose3d");
    let mut late_poses = 0;
    for m in r.messages().unwrap() {
        let m = m.unwrap();
        if m.topic == diver0 && m.log_ns >= late as u64 {
            late_poses += 1;
        }
    }
    assert!(late_poses >= 1, "diver 0's poses after the flood are recorded ({} channels)", channels.len());
    test.close().await;
}
