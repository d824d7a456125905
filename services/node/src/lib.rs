//! The shared node runtime of diverwatch: a Zenoh session from a small config (or a Zenoh
//! configuration file), typed JSON publish/subscribe of the `diverwatch_proto` messages on
//! their key expressions, a heartbeat every second with the stage's counts, rates and per-hop
//! latency, Prometheus metrics ([`metrics`]), and graceful shutdown on Ctrl-C / SIGTERM.
//!
//! Every Zenoh call of the project lives in [`zenoh_io`]: Zenoh's API moves between versions
//! (STYLE.md), so a version bump touches one file. Services see only [`Node`],
//! [`Subscription`] and [`Incoming`].

pub mod ack_auth;
pub mod metrics;
pub mod period;
pub mod pipeline;
mod zenoh_io;

use diverwatch_proto::{Header, Heartbeat, KeyExpr, Topic};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::fmt;
use std::path::Path;
use std::str::FromStr;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use thiserror::Error;

pub use metrics::Metrics;
pub use period::{LatencySummary, LatencyWindow};
/// A queryable and the queries it receives (the recordings over Zenoh).
pub use zenoh_io::{Query, Queryable, Replies};
pub use zenoh_io::{zenoh_config, zenoh_config_from, zenoh_file_mode};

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

/// What a node needs to join the network. Scouting (multicast and gossip) is off unless a
/// Zenoh configuration file turns it on: every link is an explicit endpoint, so nothing is
/// opened that the configuration does not name.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct NodeConfig {
    pub mode: Mode,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447` (empty with a file: the file's).
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447` (empty with a file: the file's).
    pub listen: Vec<String>,
}

/// What a publish does when a link is congested (a subscriber, or a whole peer, that stops
/// reading). Chosen per topic by [`delivery_of`], the one place that decides it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Dropped on the congested link only, after a millisecond; every other subscriber still
    /// gets it. For streams where the next message supersedes the lost one.
    Droppable,
    /// Waits for room (Zenoh closes a link that stays full for its `wait_before_close`, 5 s by
    /// default). For the rare messages whose loss would change what a person is told or what
    /// the robot shows.
    Reliable,
}

/// The delivery of each topic. Data streams are droppable: a slow or stalled subscriber (a
/// dashboard, a recorder, a foreign client on `diverwatch/**`) must not freeze the chain for
/// everyone (issue 14: poses, windows and predictions went to 0/s for about 9 s behind one
/// client that stopped reading), and each of them is superseded within a frame or a second:
/// the monitor runs on the newest prediction, states are republished every second, a
/// heartbeat every second. Alerts, acknowledgements and LED commands are reliable: each is an
/// event sent once (an alert is not repeated until its status changes), rare, and tiny.
/// A key outside the scheme (replayed or test payloads) counts as data.
pub fn delivery_of(key: &str) -> Delivery {
    match KeyExpr::parse(key).map(|k| k.topic) {
        Some(Topic::Alert | Topic::Ack | Topic::Led) => Delivery::Reliable,
        Some(
            Topic::CameraInfo { .. }
            | Topic::Frame { .. }
            | Topic::Detections { .. }
            | Topic::Pose2d { .. }
            | Topic::Pose3d { .. }
            | Topic::TruthPose3d { .. }
            | Topic::Imu { .. }
            | Topic::Prediction { .. }
            | Topic::State { .. }
            | Topic::Label { .. }
            | Topic::Health { .. },
        )
        | None => Delivery::Droppable,
    }
}

/// How long a node keeps trying to open its session at start ([`Node::open_retrying`]): the
/// router may come up after the stage (systemd starts them together) or accept TCP before its
/// transport answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConnectRetry {
    /// Give up after this long (zero: one try, no time bound).
    pub within: Duration,
    /// The first wait between tries; doubled after each, up to `max_wait`.
    pub first_wait: Duration,
    pub max_wait: Duration,
}

impl ConnectRetry {
    /// The default bound of a stage's first connect.
    pub const DEFAULT_WITHIN: Duration = Duration::from_secs(10);
    /// The least time one try is given, even when the bound is nearly spent.
    pub const MIN_TRY: Duration = Duration::from_secs(1);

    /// Retries for up to `within`, from 250 ms between tries up to 2 s.
    pub fn within(within: Duration) -> ConnectRetry {
        ConnectRetry { within, first_wait: Duration::from_millis(250), max_wait: Duration::from_secs(2) }
    }
}

impl Default for ConnectRetry {
    fn default() -> Self {
        ConnectRetry::within(ConnectRetry::DEFAULT_WITHIN)
    }
}

/// Errors of the node runtime; each names the stage that failed.
#[derive(Debug, Error)]
pub enum NodeError {
    #[error("zenoh configuration: {0}")]
    Config(String),
    #[error("stage {stage}: cannot open the zenoh session: {what}")]
    Open { stage: String, what: String },
    #[error("stage {stage}: cannot join the zenoh network through {endpoints}: still failing after {tries} tries in {seconds:.1} s: {what}")]
    Connect { stage: String, endpoints: String, tries: u32, seconds: f64, what: String },
    #[error("stage {stage}: cannot subscribe to `{key}`: {what}")]
    Subscribe { stage: String, key: String, what: String },
    #[error("stage {stage}: cannot publish on `{key}`: {what}")]
    Publish { stage: String, key: String, what: String },
    #[error("stage {stage}: cannot encode a message for `{key}`: {source}")]
    Encode { stage: String, key: String, source: serde_json::Error },
    #[error("stage {stage}: cannot install the signal handler: {source}")]
    Signal { stage: String, source: std::io::Error },
    #[error("stage {stage}: query on `{key}` failed: {what}")]
    Query { stage: String, key: String, what: String },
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
    /// The current heartbeat period: its latencies and the counts at its start.
    period: Mutex<(LatencyWindow, period::PeriodStart)>,
}

impl Counters {
    fn next_seq(&self) -> u64 {
        self.seq.fetch_add(1, Ordering::Relaxed)
    }
    fn saw_capture(&self, capture_ns: i64) {
        self.newest_capture_ns.fetch_max(capture_ns, Ordering::Relaxed);
    }
    fn saw_latency(&self, seconds: f64) {
        if let Ok(mut p) = self.period.lock() {
            p.0.record(seconds * 1e3);
        }
    }
    /// Ends the current period at `now` (time since the node opened): its latencies and rates.
    fn roll_period(&self, now: Duration) -> (Option<LatencySummary>, period::Rates) {
        let (i, o) = (self.messages_in.load(Ordering::Relaxed), self.messages_out.load(Ordering::Relaxed));
        match self.period.lock() {
            Ok(mut p) => {
                let latency = p.0.take();
                let (rates, next) = p.1.roll(i, o, now);
                p.1 = next;
                (latency, rates)
            }
            Err(_) => (None, period::Rates::default()),
        }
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
    metrics: Arc<Metrics>,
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
        Node::open_from(cfg, None, robot, stage).await
    }

    /// Opens the session of stage `stage` from a Zenoh configuration file (JSON5) with `cfg`
    /// applied over it (see [`zenoh_config_from`]). One try: see [`Node::open_retrying`].
    pub async fn open_from(cfg: &NodeConfig, zenoh_file: Option<&Path>, robot: &str, stage: &str) -> Result<Node, NodeError> {
        let session = zenoh_io::Session::open(cfg, zenoh_file, stage).await?;
        Ok(Node::with_session(session, robot, stage))
    }

    /// Like [`Node::open_from`], but a session that cannot open (a client whose router is not
    /// up yet, or accepts TCP before its transport answers) is retried with backoff for up to
    /// `retry.within`, each retry said on stderr; then the error names the endpoints. A
    /// configuration error is not retried.
    pub async fn open_retrying(cfg: &NodeConfig, zenoh_file: Option<&Path>, robot: &str, stage: &str, retry: ConnectRetry) -> Result<Node, NodeError> {
        let t0 = Instant::now();
        let mut wait = retry.first_wait;
        let mut tries = 0u32;
        loop {
            tries += 1;
            let left = retry.within.saturating_sub(t0.elapsed());
            // One try may hang on a router that accepts TCP but does not answer: bounded too.
            let attempt = zenoh_io::Session::open(cfg, zenoh_file, stage);
            let r = if retry.within.is_zero() {
                attempt.await
            } else {
                match tokio::time::timeout(left.max(ConnectRetry::MIN_TRY), attempt).await {
                    Ok(r) => r,
                    Err(_) => Err(NodeError::Open {
                        stage: stage.to_string(),
                        what: format!("no answer within {:.1} s", left.max(ConnectRetry::MIN_TRY).as_secs_f64()),
                    }),
                }
            };
            let what = match r {
                Ok(session) => {
                    if tries > 1 {
                        eprintln!("{stage}: joined the zenoh network through {} after {tries} tries", zenoh_io::endpoints(cfg, zenoh_file));
                    }
                    return Ok(Node::with_session(session, robot, stage));
                }
                Err(NodeError::Open { what, .. }) => what,
                Err(e) => return Err(e),
            };
            let elapsed = t0.elapsed();
            if elapsed + wait > retry.within {
                return Err(NodeError::Connect {
                    stage: stage.to_string(),
                    endpoints: zenoh_io::endpoints(cfg, zenoh_file),
                    tries,
                    seconds: elapsed.as_secs_f64(),
                    what,
                });
            }
            eprintln!(
                "{stage}: cannot join the zenoh network through {} yet (try {tries}, {:.1} s of {:.1} s): {what}; retrying in {:.2} s",
                zenoh_io::endpoints(cfg, zenoh_file),
                elapsed.as_secs_f64(),
                retry.within.as_secs_f64(),
                wait.as_secs_f64()
            );
            tokio::time::sleep(wait).await;
            wait = (wait * 2).min(retry.max_wait);
        }
    }

    fn with_session(session: zenoh_io::Session, robot: &str, stage: &str) -> Node {
        let metrics = Arc::new(Metrics::new(robot, stage));
        Node { session, robot: robot.to_string(), stage: stage.to_string(), counters: Arc::default(), metrics, started: Instant::now() }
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
    /// The stage's Prometheus metrics ([`metrics::serve`] serves them over HTTP).
    pub fn metrics(&self) -> &Arc<Metrics> {
        &self.metrics
    }

    /// A header from the node's own sequence, shared by its tasks: for the node's own messages
    /// (its heartbeats, the topside's acknowledgements). A stage numbers what it publishes with
    /// its own stamper (`diverwatch_pipeline::Stamper`), so a replay numbers alike.
    pub fn header(&self, robot: &str, capture_ns: i64) -> Header {
        Header { robot: robot.to_string(), seq: self.counters.next_seq(), capture_ns }
    }

    /// A stage whose input is no subscription (the pose stage's camera) produced a message
    /// captured at `capture_ns`: the heartbeat's clock moves there if that is newer.
    pub fn produced(&self, capture_ns: i64) {
        self.counters.saw_capture(capture_ns);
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
        self.publish_raw_as(key, bytes, delivery_of(key)).await
    }

    /// Publishes bytes on `key` with the given [`Delivery`] instead of the topic's own. A replay
    /// of a file as fast as possible sends everything `Reliable`: nothing in it is stale, so it
    /// goes at the pace of its slowest subscriber instead of losing samples on a congested link.
    pub async fn publish_raw_as(&self, key: &str, bytes: Vec<u8>, delivery: Delivery) -> Result<(), NodeError> {
        self.put_as(key, bytes, delivery).await?;
        self.counters.messages_out.fetch_add(1, Ordering::Relaxed);
        self.metrics.published(metrics::kind_of(key));
        Ok(())
    }

    /// Every put of the node goes here: the topic's [`Delivery`], and a failure counted.
    async fn put(&self, key: &str, bytes: Vec<u8>) -> Result<(), NodeError> {
        self.put_as(key, bytes, delivery_of(key)).await
    }

    async fn put_as(&self, key: &str, bytes: Vec<u8>, delivery: Delivery) -> Result<(), NodeError> {
        self.session.put(key, bytes, delivery).await.map_err(|what| {
            self.metrics.unsent(metrics::kind_of(key));
            NodeError::Publish { stage: self.stage.clone(), key: key.to_string(), what }
        })
    }

    /// Declares a queryable (answers `get`s) on a key expression (wildcards allowed).
    pub async fn queryable(&self, key_expr: &str) -> Result<Queryable, NodeError> {
        self.session.queryable(key_expr).await.map_err(|what| NodeError::Query { stage: self.stage.clone(), key: key_expr.to_string(), what })
    }

    /// Queries `selector` (`key?params`), collecting the replies that arrive within `timeout`.
    pub async fn get(&self, selector: &str, timeout: Duration) -> Result<Vec<Result<RawSample, String>>, NodeError> {
        self.session.get(selector, timeout).await.map_err(|what| NodeError::Query { stage: self.stage.clone(), key: selector.to_string(), what })
    }

    /// Queries `selector` and hands over its replies one by one as they arrive, every one
    /// (for answers sent in parts); see [`Replies`].
    pub async fn get_replies(&self, selector: &str, timeout: Duration) -> Result<Replies, NodeError> {
        self.session.get_replies(selector, timeout).await.map_err(|what| NodeError::Query { stage: self.stage.clone(), key: selector.to_string(), what })
    }

    /// Subscribes to a key expression (wildcards allowed, e.g. [`KeyExpr::any_diver`]).
    pub async fn subscribe(&self, key_expr: &str) -> Result<Subscription, NodeError> {
        let inner =
            self.session.subscribe(key_expr).await.map_err(|what| NodeError::Subscribe { stage: self.stage.clone(), key: key_expr.to_string(), what })?;
        Ok(Subscription { inner, counters: self.counters.clone(), metrics: self.metrics.clone(), last_kind: Mutex::new("foreign") })
    }

    /// The heartbeat that ends the current period: totals, and the period's rates and per-hop
    /// latencies (a new period starts). Latency is measured from Zenoh's timestamps, not from
    /// capture times: those of a replayed dive are not wall-clock times.
    pub fn heartbeat(&self) -> Heartbeat {
        let c = &self.counters;
        let uptime = self.started.elapsed();
        let (latency, rates) = c.roll_period(uptime);
        Heartbeat {
            header: self.header(&self.robot, c.newest_capture_ns.load(Ordering::Relaxed)),
            stage: self.stage.clone(),
            uptime_s: uptime.as_secs_f64(),
            messages_in: c.messages_in.load(Ordering::Relaxed),
            messages_out: c.messages_out.load(Ordering::Relaxed),
            dropped: c.dropped.load(Ordering::Relaxed),
            latency_ms_p50: latency.map_or(0.0, |l| l.p50_ms),
            latency_ms_p99: latency.map_or(0.0, |l| l.p99_ms),
            latency_samples: latency.map_or(0, |l| l.count),
            rate_in_hz: rates.in_hz,
            rate_out_hz: rates.out_hz,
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
        self.put(&key, bytes).await
    }

    /// On a router: what its access control refused at ingress so far, by message kind (see
    /// [`zenoh_io::Session::access_control_refusals`]).
    pub async fn access_control_refusals(&self) -> Result<std::collections::BTreeMap<String, u64>, NodeError> {
        self.session.access_control_refusals().await.map_err(|what| NodeError::Query { stage: self.stage.clone(), key: "@/<zid>/router/metrics".into(), what })
    }

    /// Counts `n` more messages of `kind` refused for `reason` by the Zenoh layer under this
    /// node (a router's access control), also as dropped: they reach its heartbeat and metrics.
    pub fn count_refused(&self, kind: &str, reason: &'static str, n: u64) {
        const KINDS: [&str; 7] = ["put", "delete", "query", "reply", "declare", "interest", "oam"];
        let kind = KINDS.into_iter().find(|k| *k == kind).unwrap_or("other");
        self.counters.dropped.fetch_add(n, Ordering::Relaxed);
        self.metrics.refused_n(kind, reason, n);
    }

    /// Closes the session (undeclares everything it declared).
    pub async fn close(self) {
        self.session.close().await;
    }
}

/// A subscription that decodes, counts, measures each hop's latency and drops.
pub struct Subscription {
    inner: zenoh_io::Subscriber,
    counters: Arc<Counters>,
    metrics: Arc<Metrics>,
    /// Kind of the last key received, for [`Subscription::drop_one`]'s metric label.
    last_kind: Mutex<&'static str>,
}

impl Subscription {
    /// The next sample, raw. `None` once the session is closed.
    pub async fn recv_raw(&self) -> Option<RawSample> {
        let (s, latency) = self.inner.recv().await?;
        let kind = metrics::kind_of(&s.key);
        if let Ok(mut k) = self.last_kind.lock() {
            *k = kind;
        }
        self.counters.messages_in.fetch_add(1, Ordering::Relaxed);
        self.metrics.received(kind);
        if let Some(seconds) = latency {
            self.counters.saw_latency(seconds);
            self.metrics.hop_latency(kind, seconds);
        }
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
                _ => self.drop_one(),
            }
        }
    }

    /// Counts a well-formed message the stage refused, with a fixed `reason` label (e.g. an
    /// acknowledgement refused by [`ack_auth::AckVerifier`]: `acks.refuse(e.reason())`). It is
    /// also counted as dropped.
    pub fn refuse(&self, reason: &'static str) {
        self.drop_one();
        let kind = self.last_kind.lock().map_or("foreign", |k| *k);
        self.metrics.refused(kind, reason);
    }

    /// Counts a message the stage received but could not use (e.g. a pose with the wrong
    /// number of joints).
    pub fn drop_one(&self) {
        self.counters.dropped.fetch_add(1, Ordering::Relaxed);
        let kind = self.last_kind.lock().map_or("foreign", |k| *k);
        self.metrics.dropped(kind);
    }
}

/// What `now` (running totals by kind, as [`Node::access_control_refusals`] reads them) adds
/// to `seen`, which is updated; a total that went down (counters of closed sessions folded
/// together) is not counted again when it comes back up.
pub fn new_refusals(seen: &mut std::collections::BTreeMap<String, u64>, now: &std::collections::BTreeMap<String, u64>) -> Vec<(String, u64)> {
    let mut new = Vec::new();
    for (kind, &n) in now {
        let before = seen.entry(kind.clone()).or_insert(0);
        if n > *before {
            new.push((kind.clone(), n - *before));
            *before = n;
        }
    }
    new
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
    tokio::spawn(heartbeat_loop(node))
}

/// The loop of [`spawn_heartbeat`], for a caller that spawns it with more in the same task.
pub async fn heartbeat_loop(node: Arc<Node>) {
    let mut every = tokio::time::interval(Duration::from_secs(1));
    // The first tick is immediate: it ends a period that began when the node opened.
    loop {
        every.tick().await;
        if let Err(e) = node.send_heartbeat().await {
            eprintln!("{e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_are_counted_once_each() {
        let totals = |v: &[(&str, u64)]| v.iter().map(|(k, n)| (k.to_string(), *n)).collect::<std::collections::BTreeMap<_, _>>();
        let mut seen = Default::default();
        assert_eq!(new_refusals(&mut seen, &totals(&[("put", 3)])), [("put".to_string(), 3)]);
        assert_eq!(new_refusals(&mut seen, &totals(&[("put", 3)])), []);
        assert_eq!(new_refusals(&mut seen, &totals(&[("put", 5), ("query", 1)])), [("put".to_string(), 2), ("query".to_string(), 1)]);
        // A total that drops and comes back is not counted twice.
        assert_eq!(new_refusals(&mut seen, &totals(&[("put", 1), ("query", 1)])), []);
        assert_eq!(new_refusals(&mut seen, &totals(&[("put", 6), ("query", 1)])), [("put".to_string(), 1)]);
    }

    #[test]
    fn ingress_access_control_drops_are_read_from_zenohs_metrics() {
        // Lines as a zenoh 1.10.2 router wrote them (the shipped secure file, five refused puts),
        // with a refused query, another reason and the egress direction added.
        let l = "local_id=\"c07f10a826f1d0478bbda776c104e841\",local_whatami=\"router\"";
        let text = [
            format!("zenoh_rx_network_message_dropped_payload_bytes_bucket{{{l},le=\"+Inf\",priority=\"data\",message=\"put\",protocol=\"\",reason=\"access-control\"}} 5"),
            format!("zenoh_rx_network_message_dropped_payload_bytes_count{{{l},priority=\"data\",message=\"put\",protocol=\"\",reason=\"access-control\"}} 5"),
            format!("zenoh_rx_network_message_dropped_payload_bytes_sum{{{l},priority=\"data\",message=\"put\",protocol=\"\",reason=\"access-control\"}} 66.0"),
            format!("zenoh_rx_network_message_dropped_payload_bytes_count{{{l},priority=\"control\",message=\"query\",protocol=\"\",reason=\"access-control\"}} 1"),
            format!("zenoh_rx_network_message_dropped_payload_bytes_count{{{l},priority=\"data\",message=\"put\",protocol=\"\",reason=\"congestion\"}} 9"),
            format!("zenoh_tx_network_message_dropped_payload_bytes_count{{{l},priority=\"data\",message=\"put\",protocol=\"\",reason=\"access-control\"}} 7"),
            "# EOF".to_string(),
        ]
        .join("\n");
        let got = zenoh_io::access_control_refusals_in(&text);
        assert_eq!(got.into_iter().collect::<Vec<_>>(), [("put".to_string(), 5), ("query".to_string(), 1)]);
    }

    #[test]
    fn modes_parse_and_print() {
        for m in [Mode::Peer, Mode::Client, Mode::Router] {
            assert_eq!(m.as_str().parse::<Mode>().unwrap(), m);
        }
        assert!("broker".parse::<Mode>().is_err());
    }

    #[test]
    fn data_streams_are_droppable_events_reliable() {
        for topic in [Topic::Alert, Topic::Ack, Topic::Led] {
            assert_eq!(delivery_of(&KeyExpr::new("r", topic.clone()).to_string()), Delivery::Reliable, "{topic:?}");
        }
        let data = [
            Topic::Pose2d { track: 1 },
            Topic::Pose3d { track: 1 },
            Topic::Imu { track: 1 },
            Topic::Prediction { track: 1 },
            Topic::State { track: 1 },
            Topic::Health { stage: "features".into() },
            Topic::Frame { camera: "front".into() },
        ];
        for topic in data {
            assert_eq!(delivery_of(&KeyExpr::new("r", topic.clone()).to_string()), Delivery::Droppable, "{topic:?}");
        }
        assert_eq!(delivery_of("elsewhere/thing"), Delivery::Droppable);
    }

    #[test]
    fn config_turns_scouting_off_and_names_endpoints() {
        let cfg = NodeConfig { mode: Mode::Client, connect: vec!["tcp/127.0.0.1:7447".into()], ..NodeConfig::default() };
        let z = zenoh_config(&cfg).unwrap();
        let text = z.get_json("connect/endpoints").unwrap();
        assert!(text.contains("tcp/127.0.0.1:7447"), "{text}");
        assert!(zenoh_config(&NodeConfig { connect: vec!["not an endpoint".into()], ..cfg }).is_err());
    }

    #[test]
    fn our_defaults_fill_what_a_zenoh_file_leaves_unset_and_flags_override_it() {
        let dir = std::env::temp_dir().join(format!("diverwatch-node-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bare = dir.join("bare.json5");
        std::fs::write(&bare, r#"{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7000"] } }"#).unwrap();
        let cfg = NodeConfig { mode: Mode::Client, ..NodeConfig::default() };
        let z = zenoh_config_from(&cfg, Some(&bare)).unwrap();
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(z.get_json("scouting/gossip/enabled").unwrap(), "false");
        assert_eq!(z.get_json("timestamping/enabled").unwrap(), "true");
        assert!(z.get_json("connect/endpoints").unwrap().contains("7000"), "the file's endpoints stay");
        assert_eq!(zenoh_file_mode(&bare).unwrap(), Some(Mode::Client));
        // Endpoints named by the node replace the file's.
        let z = zenoh_config_from(&NodeConfig { connect: vec!["tcp/127.0.0.1:7001".into()], ..cfg }, Some(&bare)).unwrap();
        let eps = z.get_json("connect/endpoints").unwrap();
        assert!(eps.contains("7001") && !eps.contains("7000"), "{eps}");

        let chatty = dir.join("chatty.json5");
        std::fs::write(&chatty, r#"{ scouting: { multicast: { enabled: true } } }"#).unwrap();
        let z = zenoh_config_from(&NodeConfig::default(), Some(&chatty)).unwrap();
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "true", "a file that sets scouting keeps it");
        assert_eq!(zenoh_file_mode(&chatty).unwrap(), None);

        let broken = dir.join("broken.json5");
        std::fs::write(&broken, "{ mode: ").unwrap();
        let e = zenoh_config_from(&NodeConfig::default(), Some(&broken)).unwrap_err().to_string();
        assert!(e.contains("broken.json5"), "{e}");
        let e = zenoh_config_from(&NodeConfig::default(), Some(&dir.join("missing.json5"))).unwrap_err().to_string();
        assert!(e.contains("missing.json5"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn two_peers_exchange_typed_messages_and_drop_garbage() {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let ep = format!("tcp/127.0.0.1:{port}");
        let a = Node::open(&NodeConfig { mode: Mode::Peer, listen: vec![ep.clone()], ..NodeConfig::default() }, "r", "a").await.unwrap();
        let b = Node::open(&NodeConfig { mode: Mode::Peer, connect: vec![ep], ..NodeConfig::default() }, "r", "b").await.unwrap();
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
        // Every sample was timestamped by its publisher: the period's hop latencies and rates
        // are in a's heartbeat, and a loopback hop takes well under a second.
        let hb = a.heartbeat();
        assert!(hb.latency_samples >= 2, "{hb:?}");
        assert!(hb.latency_ms_p50 > 0.0 && hb.latency_ms_p50 <= hb.latency_ms_p99 && hb.latency_ms_p99 < 1000.0, "{hb:?}");
        assert!(hb.rate_in_hz > 0.0, "{hb:?}");
        assert_eq!(a.heartbeat().latency_samples, 0, "a new period starts empty");
        let text = a.metrics().encode().unwrap();
        assert!(text.contains(r#"diverwatch_messages_dropped_total{robot="r",stage="a",kind="health"}"#), "{text}");
        b.close().await;
        a.close().await;
    }
}
