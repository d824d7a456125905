//! The shared node runtime of diverwatch: a Zenoh session from a small config, typed JSON
//! publish/subscribe of the `diverwatch_proto` messages on their key expressions, a heartbeat
//! every second with the stage's counts, and graceful shutdown on Ctrl-C / SIGTERM.
//!
//! Every Zenoh call of the project lives in [`zenoh_io`]: Zenoh's API moves between versions
//! (STYLE.md), so a version bump touches one file. Services see only [`Node`],
//! [`Subscription`] and [`Incoming`].

mod zenoh_io;

use diverwatch_proto::{Header, Heartbeat, KeyExpr, Topic};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use thiserror::Error;

pub use zenoh_io::zenoh_config;

/// How a node joins the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// Talks to other peers directly (and to routers).
    #[default]
    Peer,
    /// Talks only through one router.
    Client,
    /// Routes for clients and peers (the topside's role).
    Router,
}

impl Mode {
    /// The name Zenoh's configuration uses.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Mode {
    type Err = NodeError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "peer" => Ok(Mode::Peer),
            "client" => Ok(Mode::Client),
            "router" => Ok(Mode::Router),
            other => Err(NodeError::Config(format!("unknown mode `{other}` (peer, client or router)"))),
        }
    }
}

/// What a node needs to join the network. Scouting (multicast and gossip) is always off: every
/// link is an explicit endpoint, so nothing is opened that the configuration does not name.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct NodeConfig {
    pub mode: Mode,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
}

/// Errors of the node runtime; each names the stage that failed.
#[derive(Debug, Error)]
pub enum NodeError {
    #[error("zenoh configuration: {0}")]
    Config(String),
    #[error("stage {stage}: cannot open the zenoh session: {what}")]
    Open { stage: String, what: String },
    #[error("stage {stage}: cannot subscribe to `{key}`: {what}")]
    Subscribe { stage: String, key: String, what: String },
    #[error("stage {stage}: cannot publish on `{key}`: {what}")]
    Publish { stage: String, key: String, what: String },
    #[error("stage {stage}: cannot encode a message for `{key}`: {source}")]
    Encode { stage: String, key: String, source: serde_json::Error },
    #[error("stage {stage}: cannot install the signal handler: {source}")]
    Signal { stage: String, source: std::io::Error },
}

/// Message counts of one stage, shared by its subscriptions, its publishes and its heartbeat.
#[derive(Debug, Default)]
pub struct Counters {
    pub messages_in: AtomicU64,
    pub messages_out: AtomicU64,
    /// Malformed payloads or foreign keys, dropped without a panic.
    pub dropped: AtomicU64,
    /// Newest capture time of any message received, ns: the heartbeat's time base, so a
    /// recording of a replayed dive keeps one clock.
    pub newest_capture_ns: AtomicI64,
    seq: AtomicU64,
}

impl Counters {
    fn next_seq(&self) -> u64 {
        self.seq.fetch_add(1, Ordering::Relaxed)
    }
    fn saw_capture(&self, capture_ns: i64) {
        self.newest_capture_ns.fetch_max(capture_ns, Ordering::Relaxed);
    }
}

/// A message received: its parsed key and its decoded payload.
#[derive(Debug, Clone, PartialEq)]
pub struct Incoming<T> {
    pub key: KeyExpr,
    pub msg: T,
}

/// A raw sample: key string and payload bytes, for stages that do not decode (the recorder).
#[derive(Debug, Clone, PartialEq)]
pub struct RawSample {
    pub key: String,
    pub payload: Vec<u8>,
}

/// One running stage: a Zenoh session, the robot it reports for and its counters.
pub struct Node {
    session: zenoh_io::Session,
    robot: String,
    stage: String,
    counters: Arc<Counters>,
    started: Instant,
}

/// Every message type has a header; this reads its capture time without knowing the type.
#[derive(serde::Deserialize)]
struct HeaderOnly {
    header: Header,
}

impl Node {
    /// Opens the session of stage `stage` reporting for `robot`.
    pub async fn open(cfg: &NodeConfig, robot: &str, stage: &str) -> Result<Node, NodeError> {
        let session = zenoh_io::Session::open(cfg, stage).await?;
        Ok(Node { session, robot: robot.to_string(), stage: stage.to_string(), counters: Arc::default(), started: Instant::now() })
    }

    pub fn robot(&self) -> &str {
        &self.robot
    }
    pub fn stage(&self) -> &str {
        &self.stage
    }
    pub fn counters(&self) -> &Arc<Counters> {
        &self.counters
    }

    /// A header for a message derived from a frame captured at `capture_ns`.
    pub fn header(&self, robot: &str, capture_ns: i64) -> Header {
        Header { robot: robot.to_string(), seq: self.counters.next_seq(), capture_ns }
    }

    /// Publishes `msg` as JSON on `key`.
    pub async fn publish<T: Serialize>(&self, key: &KeyExpr, msg: &T) -> Result<(), NodeError> {
        let key = key.to_string();
        let bytes = serde_json::to_vec(msg).map_err(|source| NodeError::Encode { stage: self.stage.clone(), key: key.clone(), source })?;
        self.publish_raw(&key, bytes).await
    }

    /// Publishes bytes as they are on `key` (the source replays recorded payloads; tests send
    /// garbage).
    pub async fn publish_raw(&self, key: &str, bytes: Vec<u8>) -> Result<(), NodeError> {
        self.session.put(key, bytes).await.map_err(|what| NodeError::Publish { stage: self.stage.clone(), key: key.to_string(), what })?;
        self.counters.messages_out.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Subscribes to a key expression (wildcards allowed, e.g. [`KeyExpr::any_diver`]).
    pub async fn subscribe(&self, key_expr: &str) -> Result<Subscription, NodeError> {
        let inner = self.session.subscribe(key_expr).await.map_err(|what| NodeError::Subscribe {
            stage: self.stage.clone(),
            key: key_expr.to_string(),
            what,
        })?;
        Ok(Subscription { inner, counters: self.counters.clone() })
    }

    /// The heartbeat this stage would send now.
    pub fn heartbeat(&self) -> Heartbeat {
        let c = &self.counters;
        Heartbeat {
            header: self.header(&self.robot, c.newest_capture_ns.load(Ordering::Relaxed)),
            stage: self.stage.clone(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            messages_in: c.messages_in.load(Ordering::Relaxed),
            messages_out: c.messages_out.load(Ordering::Relaxed),
            dropped: c.dropped.load(Ordering::Relaxed),
            // Capture times of replayed dives are not wall-clock times, so a latency from them
            // would be meaningless; measured latency is later work.
            latency_ms_p50: 0.0,
        }
    }

    /// Key of this stage's heartbeat: `diverwatch/<robot>/health/<stage>`.
    pub fn health_key(&self) -> KeyExpr {
        KeyExpr::new(self.robot.clone(), Topic::Health { stage: self.stage.clone() })
    }

    /// Publishes the heartbeat. It is not counted in `messages_out`, which counts the stage's work.
    pub async fn send_heartbeat(&self) -> Result<(), NodeError> {
        let hb = self.heartbeat();
        let key = self.health_key().to_string();
        let bytes = serde_json::to_vec(&hb).map_err(|source| NodeError::Encode { stage: self.stage.clone(), key: key.clone(), source })?;
        self.session.put(&key, bytes).await.map_err(|what| NodeError::Publish { stage: self.stage.clone(), key, what })
    }

    /// Closes the session (undeclares everything it declared).
    pub async fn close(self) {
        self.session.close().await;
    }
}

/// A subscription that decodes, counts and drops.
pub struct Subscription {
    inner: zenoh_io::Subscriber,
    counters: Arc<Counters>,
}

impl Subscription {
    /// The next sample, raw. `None` once the session is closed.
    pub async fn recv_raw(&self) -> Option<RawSample> {
        let s = self.inner.recv().await?;
        self.counters.messages_in.fetch_add(1, Ordering::Relaxed);
        if let Ok(h) = serde_json::from_slice::<HeaderOnly>(&s.payload) {
            self.counters.saw_capture(h.header.capture_ns);
        }
        Some(s)
    }

    /// The next well-formed message: a key that [`KeyExpr::parse`] accepts and a payload that
    /// decodes as `T`. Anything else is counted in `dropped` and skipped. `None` once closed.
    pub async fn recv<T: DeserializeOwned>(&self) -> Option<Incoming<T>> {
        loop {
            let s = self.recv_raw().await?;
            let key = KeyExpr::parse(&s.key);
            match (key, serde_json::from_slice::<T>(&s.payload)) {
                (Some(key), Ok(msg)) => return Some(Incoming { key, msg }),
                _ => {
                    self.counters.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Counts a message the stage received but could not use (e.g. a pose with the wrong
    /// number of joints).
    pub fn drop_one(&self) {
        self.counters.dropped.fetch_add(1, Ordering::Relaxed);
    }
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal(stage: &str) -> Result<(), NodeError> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).map_err(|source| NodeError::Signal { stage: stage.to_string(), source })?;
    tokio::select! {
        r = tokio::signal::ctrl_c() => r.map_err(|source| NodeError::Signal { stage: stage.to_string(), source }),
        _ = term.recv() => Ok(()),
    }
}

/// Sends `node`'s heartbeat every second until the returned handle is aborted. A failed send
/// is skipped: the next second tries again, and a stage must not die of a missed heartbeat.
pub fn spawn_heartbeat(node: Arc<Node>) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut every = tokio::time::interval(Duration::from_secs(1));
        loop {
            every.tick().await;
            if let Err(e) = node.send_heartbeat().await {
                eprintln!("{e}");
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_parse_and_print() {
        for m in [Mode::Peer, Mode::Client, Mode::Router] {
            assert_eq!(m.as_str().parse::<Mode>().unwrap(), m);
        }
        assert!("broker".parse::<Mode>().is_err());
    }

    #[test]
    fn config_turns_scouting_off_and_names_endpoints() {
        let cfg = NodeConfig { mode: Mode::Client, connect: vec!["tcp/127.0.0.1:7447".into()], listen: vec![] };
        let z = zenoh_config(&cfg).unwrap();
        let text = z.get_json("connect/endpoints").unwrap();
        assert!(text.contains("tcp/127.0.0.1:7447"), "{text}");
        assert!(zenoh_config(&NodeConfig { connect: vec!["not an endpoint".into()], ..cfg }).is_err());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn two_peers_exchange_typed_messages_and_drop_garbage() {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let ep = format!("tcp/127.0.0.1:{port}");
        let a = Node::open(&NodeConfig { mode: Mode::Peer, connect: vec![], listen: vec![ep.clone()] }, "r", "a").await.unwrap();
        let b = Node::open(&NodeConfig { mode: Mode::Peer, connect: vec![ep], listen: vec![] }, "r", "b").await.unwrap();
        let sub = a.subscribe(&KeyExpr::all()).await.unwrap();
        let key = b.health_key();
        // Declarations travel asynchronously: repeat until the first arrives.
        let got = tokio::time::timeout(Duration::from_secs(10), async {
            loop {
                b.publish_raw(&key.to_string(), b"garbage".to_vec()).await.unwrap();
                b.send_heartbeat().await.unwrap();
                if let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(200), sub.recv::<Heartbeat>()).await {
                    return m;
                }
            }
        })
        .await
        .unwrap();
        assert_eq!(got.key, key);
        assert_eq!(got.msg.stage, "b");
        // The subscription may have come up between a garbage and a heartbeat message: now that
        // it is up, garbage must be dropped and counted.
        tokio::time::timeout(Duration::from_secs(10), async {
            while a.counters().dropped.load(Ordering::Relaxed) == 0 {
                b.publish_raw(&key.to_string(), b"garbage".to_vec()).await.unwrap();
                b.send_heartbeat().await.unwrap();
                let _ = tokio::time::timeout(Duration::from_millis(200), sub.recv::<Heartbeat>()).await;
            }
        })
        .await
        .unwrap();
        assert!(a.counters().dropped.load(Ordering::Relaxed) >= 1);
        b.close().await;
        a.close().await;
    }
}
