//! Back-pressure with a real stalled subscriber (issue 14, item 3): a plain Zenoh client that is
//! not ours (the PyPI `eclipse-zenoh` package of the project's set-up) subscribes to
//! `diverwatch/**` through a router on loopback and then never returns from its callback, so
//! its link stops being read. Data streams are droppable (`diverwatch_node::delivery_of`): a
//! healthy subscriber must keep receiving at the publishing rate. With blocking congestion
//! control the router waits on the stalled link and the healthy rate fell to 0/s for seconds.

use diverwatch_node::{Delivery, Mode, Node, NodeConfig, Subscription, delivery_of};
use diverwatch_proto::{KeyExpr, Topic};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Subscribes to everything, says so, and blocks forever in the first callback: Zenoh's
/// receive thread of this session never reads its link again.
const STALLED: &str = r#"
import json, sys, threading
import zenoh

conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("scouting/gossip/enabled", "false")
never = threading.Event()

def stall(sample):
    print("stalled", flush=True)
    never.wait()

with zenoh.open(conf) as session:
    sub = session.declare_subscriber("diverwatch/**", stall)
    print("ready", flush=True)
    never.wait()
"#;

/// The Python of the project's set-up (scripts/setup.sh), as the other interop tests find it.
fn python() -> PathBuf {
    let p = std::env::var_os("DIVERWATCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache/diverwatch/venv/bin/python"));
    assert!(p.exists(), "{} is missing: run scripts/setup.sh (or scripts/test.sh) first", p.display());
    p
}

/// Kills the Python client however the test ends.
struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Waits for the Python client to print `want`; gives the lines back for the next wait.
fn wait_line(lines: std::sync::mpsc::Receiver<String>, want: &str, within: Duration) -> std::sync::mpsc::Receiver<String> {
    let deadline = Instant::now() + within;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match lines.recv_timeout(left) {
            Ok(l) if l == want => return lines,
            Ok(_) => {}
            Err(e) => panic!("the Python client never said `{want}`: {e}"),
        }
    }
}

fn client(ep: &str) -> NodeConfig {
    NodeConfig { mode: Mode::Client, connect: vec![ep.to_string()], ..NodeConfig::default() }
}

/// Publishing rate, per second, and payload size: 6.4 MB/s fills the stalled link's socket
/// buffers and Zenoh's queue within a couple of seconds.
const RATE_HZ: u64 = 200;
const PAYLOAD: usize = 32 * 1024;
const SECONDS: usize = 10;

/// Publishes `payload` on `key` at [`RATE_HZ`] for `seconds` while counting what `sub` gets in
/// each second of wall time: (published, per second).
async fn measure(publisher: &Arc<Node>, sub: &Subscription, key: &str, payload: &[u8], seconds: usize) -> (u64, Vec<u64>) {
    let sent = Arc::new(AtomicU64::new(0));
    let pace = {
        let (publisher, sent, key, payload) = (publisher.clone(), sent.clone(), key.to_string(), payload.to_vec());
        tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_micros(1_000_000 / RATE_HZ));
            every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            let end = Instant::now() + Duration::from_secs(seconds as u64 + 1);
            while Instant::now() < end {
                every.tick().await;
                if publisher.publish_raw(&key, payload.clone()).await.is_ok() {
                    sent.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
    };
    let start = Instant::now();
    let mut per_second = vec![0u64; seconds];
    while start.elapsed() < Duration::from_secs(seconds as u64) {
        if let Ok(Some(_)) = tokio::time::timeout(Duration::from_millis(100), sub.recv_raw()).await
            && let Some(n) = per_second.get_mut(start.elapsed().as_secs() as usize)
        {
            *n += 1;
        }
    }
    pace.abort();
    let _ = pace.await;
    (sent.load(Ordering::Relaxed), per_second)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_subscriber_leaves_the_healthy_rate_unchanged() {
    let data = KeyExpr::new("bp", Topic::Pose3d { track: 0 }).to_string();
    assert_eq!(delivery_of(&data), Delivery::Droppable);

    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let router = Node::open(&NodeConfig { mode: Mode::Router, listen: vec![ep.clone()], ..NodeConfig::default() }, "bp", "router").await.unwrap();
    let healthy = Node::open(&client(&ep), "bp", "healthy").await.unwrap();
    let publisher = Arc::new(Node::open(&client(&ep), "bp", "publisher").await.unwrap());
    let sub = healthy.subscribe(&KeyExpr::all()).await.unwrap();

    let dir = std::env::temp_dir().join(format!("diverwatch-backpressure-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let script = dir.join("stalled.py");
    std::fs::write(&script, STALLED).unwrap();
    let mut py = Killed(Command::new(python()).arg(&script).arg(&ep).stdout(Stdio::piped()).stderr(Stdio::inherit()).spawn().expect("python runs"));
    let (lines_tx, lines_rx) = std::sync::mpsc::channel::<String>();
    let stdout = py.0.stdout.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = lines_tx.send(l);
        }
    });
    let lines_rx = tokio::task::spawn_blocking(move || wait_line(lines_rx, "ready", Duration::from_secs(30))).await.unwrap();

    // Until both subscribers have one sample: the healthy one is counted from then on, the
    // Python one is then stuck in its callback for good.
    let payload = vec![b'x'; PAYLOAD];
    let got_first = tokio::time::timeout(Duration::from_secs(20), async {
        loop {
            publisher.publish_raw(&data, payload.clone()).await.unwrap();
            if let Ok(Some(_)) = tokio::time::timeout(Duration::from_millis(100), sub.recv_raw()).await {
                return;
            }
        }
    })
    .await;
    assert!(got_first.is_ok(), "the healthy subscriber got nothing");
    let stalled = tokio::task::spawn_blocking(move || wait_line(lines_rx, "stalled", Duration::from_secs(20)));
    // The stalled link's buffers fill while the publisher runs; `stalled` only says the
    // callback has been entered.

    stalled.await.unwrap();
    let (sent, per_second) = measure(&publisher, &sub, &data, &payload, SECONDS).await;
    eprintln!("droppable {data}: published {sent} samples of {PAYLOAD} B at {RATE_HZ}/s; the healthy subscriber got, per second: {per_second:?}");
    assert!(py.0.try_wait().unwrap().is_none(), "the stalled client must still be connected and stuck");
    // Generous: a quarter of the rate in every second. Blocking publishers gave seconds at 0.
    for (s, n) in per_second.iter().enumerate() {
        assert!(*n >= RATE_HZ / 4, "second {s}: {n} samples, at {RATE_HZ}/s published ({per_second:?})");
    }

    // The control: the same stream on a reliable key (the LED's) is held back by the same
    // stalled client, until Zenoh closes its link (`wait_before_close`, 5 s). Without this the
    // first half could pass with a client that was never stalled at all.
    let reliable = KeyExpr::new("bp", Topic::Led).to_string();
    assert_eq!(delivery_of(&reliable), Delivery::Reliable);
    let (sent, per_second) = measure(&publisher, &sub, &reliable, &payload, 7).await;
    eprintln!("reliable {reliable}: published {sent}; the healthy subscriber got, per second: {per_second:?}");
    assert!(per_second.iter().any(|n| *n < RATE_HZ / 4), "a reliable stream was never held back: was the client stalled? {per_second:?}");
    drop(py);
    let _ = std::fs::remove_dir_all(&dir);
    healthy.close().await;
    if let Ok(p) = Arc::try_unwrap(publisher) {
        p.close().await;
    }
    router.close().await;
}
