//! Every Zenoh call of diverwatch (zenoh =1.10.2). Zenoh's API moves between versions: keep
//! this file the only one that names it. Zenoh errors become strings here, so the rest of the
//! crate has typed errors that do not depend on Zenoh's types.

use crate::{Delivery, Mode, NodeConfig, NodeError, RawSample};
use std::time::SystemTime;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

/// Samples a subscription buffers before Zenoh's receive thread waits for the stage: large,
/// because a replay at 20x speed sends bursts and a full FIFO blocks the whole session.
const SUBSCRIBER_QUEUE: usize = 16_384;

/// The Zenoh configuration of a node without a file: [`zenoh_config_from`] with none.
pub fn zenoh_config(cfg: &NodeConfig) -> Result<zenoh::Config, NodeError> {
    zenoh_config_from(cfg, None)
}

/// The Zenoh configuration of a node: the file `zenoh_file` if there is one (loaded with
/// Zenoh's own `Config::from_file`), else Zenoh's defaults; then the node's mode, and its
/// endpoints where it names any (a file's endpoints stay when the node names none). Our
/// defaults apply to what the file leaves unset: multicast scouting and gossip off (DESIGN.md
/// set-up facts, so links are exactly the named endpoints) and timestamping on, so every
/// sample carries its publisher's HLC time and a subscriber can measure the hop's latency.
pub fn zenoh_config_from(cfg: &NodeConfig, zenoh_file: Option<&std::path::Path>) -> Result<zenoh::Config, NodeError> {
    let err = |what: &str, e: zenoh::Error| NodeError::Config(format!("{what}: {e}"));
    let json = |v: &[String]| serde_json::to_string(v).map_err(|e| NodeError::Config(e.to_string()));
    let mut z = match zenoh_file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| err(&format!("--zenoh-config {}", path.display()), e))?,
        None => zenoh::Config::default(),
    };
    let from_file = zenoh_file.is_some();
    z.insert_json5("mode", &format!("\"{}\"", cfg.mode.as_str())).map_err(|e| err("mode", e))?;
    for (key, value) in [("scouting/multicast/enabled", "false"), ("scouting/gossip/enabled", "false"), ("timestamping/enabled", "true")] {
        let unset = z.get_json(key).map_or(true, |v| v == "null");
        if unset {
            z.insert_json5(key, value).map_err(|e| err(key, e))?;
        }
    }
    // A router reads its own access-control refusals in its admin space
    // ([`Session::access_control_refusals`]); read only, as Zenoh's default permissions have it.
    if cfg.mode == Mode::Router {
        z.insert_json5("adminspace/enabled", "true").map_err(|e| err("adminspace", e))?;
    }
    if !from_file || !cfg.connect.is_empty() {
        z.insert_json5("connect/endpoints", &json(&cfg.connect)?).map_err(|e| err("connect endpoints", e))?;
    }
    if !from_file || !cfg.listen.is_empty() {
        z.insert_json5("listen/endpoints", &json(&cfg.listen)?).map_err(|e| err("listen endpoints", e))?;
    }
    Ok(z)
}

/// The endpoints a node connects to (else listens on), for error messages: the node's own, or
/// the configuration file's.
pub fn endpoints(cfg: &NodeConfig, zenoh_file: Option<&std::path::Path>) -> String {
    let from = |key: &str| -> Vec<String> {
        zenoh_config_from(cfg, zenoh_file)
            .ok()
            .and_then(|z| z.get_json(key).ok())
            .and_then(|v| serde_json::from_str::<Vec<String>>(&v).ok())
            .unwrap_or_default()
    };
    let connect = if cfg.connect.is_empty() { from("connect/endpoints") } else { cfg.connect.clone() };
    if !connect.is_empty() {
        return connect.join(", ");
    }
    let listen = if cfg.listen.is_empty() { from("listen/endpoints") } else { cfg.listen.clone() };
    if listen.is_empty() { "no endpoint (peer scouting only)".to_string() } else { format!("listening on {}", listen.join(", ")) }
}

/// The mode a Zenoh configuration file sets, if it sets one.
pub fn zenoh_file_mode(path: &std::path::Path) -> Result<Option<Mode>, NodeError> {
    let z = zenoh::Config::from_file(path).map_err(|e| NodeError::Config(format!("--zenoh-config {}: {e}", path.display())))?;
    match z.get_json("mode") {
        Ok(v) if v != "null" => {
            let s: String = serde_json::from_str(&v).map_err(|e| NodeError::Config(format!("--zenoh-config {}: mode {v}: {e}", path.display())))?;
            Ok(Some(s.parse()?))
        }
        _ => Ok(None),
    }
}

/// Zenoh's congestion control for a delivery class. `Drop` gives up on one congested link
/// after `wait_before_drop` (1 ms by default) and keeps serving the others; `Block` waits for
/// room, up to `wait_before_close` (5 s by default), after which Zenoh closes the stalled link.
fn congestion_control(delivery: Delivery) -> CongestionControl {
    match delivery {
        Delivery::Droppable => CongestionControl::Drop,
        Delivery::Reliable => CongestionControl::Block,
    }
}

/// An open Zenoh session.
pub struct Session(zenoh::Session);

impl Session {
    pub async fn open(cfg: &NodeConfig, zenoh_file: Option<&std::path::Path>, stage: &str) -> Result<Session, NodeError> {
        let z = zenoh_config_from(cfg, zenoh_file)?;
        let s = zenoh::open(z).await.map_err(|e| NodeError::Open { stage: stage.to_string(), what: e.to_string() })?;
        Ok(Session(s))
    }

    /// Puts one payload, with the congestion control its [`Delivery`] asks for (see
    /// [`crate::delivery_of`]). Zenoh does not report a droppable sample it dropped on a
    /// congested link (the put still answers `Ok`): only errors come back.
    pub async fn put(&self, key: &str, bytes: Vec<u8>, delivery: Delivery) -> Result<(), String> {
        self.0.put(key, bytes).congestion_control(congestion_control(delivery)).await.map_err(|e| e.to_string())
    }

    pub async fn subscribe(&self, key_expr: &str) -> Result<Subscriber, String> {
        let s = self.0.declare_subscriber(key_expr.to_string()).with(FifoChannel::new(SUBSCRIBER_QUEUE)).await.map_err(|e| e.to_string())?;
        Ok(Subscriber(s))
    }

    /// Closes the session (Zenoh also closes it when dropped, on error paths); an error while closing is only reported, the process is ending.
    pub async fn close(self) {
        if let Err(e) = self.0.close().await {
            eprintln!("closing the zenoh session: {e}");
        }
    }
}

/// A subscription's receiving end.
pub struct Subscriber(zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>);

impl Subscriber {
    /// The next sample and its per-hop latency in seconds: now minus the publisher's HLC
    /// timestamp (every process here reads one clock; `None` for an untimestamped sample or a
    /// timestamp ahead of this clock). `None` once the session is closed.
    pub async fn recv(&self) -> Option<(RawSample, Option<f64>)> {
        let s = self.0.recv_async().await.ok()?;
        let latency = s.timestamp().and_then(|t| SystemTime::now().duration_since(t.get_time().to_system_time()).ok()).map(|d| d.as_secs_f64());
        Some((RawSample { key: s.key_expr().as_str().to_string(), payload: s.payload().to_bytes().into_owned() }, latency))
    }
}

/// Queries a queryable buffers before the stage takes them.
const QUERY_QUEUE: usize = 64;

impl Session {
    /// Declares a queryable on `key_expr` (wildcards allowed).
    pub async fn queryable(&self, key_expr: &str) -> Result<Queryable, String> {
        let q = self.0.declare_queryable(key_expr.to_string()).with(FifoChannel::new(QUERY_QUEUE)).await.map_err(|e| e.to_string())?;
        Ok(Queryable(q))
    }

    /// Sends a query (`key?params`) and collects every reply until all answered or `timeout`:
    /// each a sample, or the error a queryable replied with.
    pub async fn get(&self, selector: &str, timeout: std::time::Duration) -> Result<Vec<Result<RawSample, String>>, String> {
        let replies = self.0.get(selector.to_string()).timeout(timeout).await.map_err(|e| e.to_string())?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            out.push(sample_of(&reply));
        }
        Ok(out)
    }

    /// Sends a query whose replies are taken one by one as they arrive, every one of them:
    /// no consolidation (Zenoh's default keeps only the latest reply per key, and a queryable
    /// that answers in several parts replies on one key), at most [`REPLY_QUEUE`] waiting.
    pub async fn get_replies(&self, selector: &str, timeout: std::time::Duration) -> Result<Replies, String> {
        let replies = self
            .0
            .get(selector.to_string())
            .consolidation(zenoh::query::ConsolidationMode::None)
            .with(FifoChannel::new(REPLY_QUEUE))
            .timeout(timeout)
            .await
            .map_err(|e| e.to_string())?;
        Ok(Replies(replies))
    }
}

/// Replies a streamed query ([`Session::get_replies`]) buffers before the asker takes them.
pub const REPLY_QUEUE: usize = 64;

fn sample_of(reply: &zenoh::query::Reply) -> Result<RawSample, String> {
    match reply.result() {
        Ok(s) => Ok(RawSample { key: s.key_expr().as_str().to_string(), payload: s.payload().to_bytes().into_owned() }),
        Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
    }
}

/// The replies of a streamed query, in the order they arrive.
pub struct Replies(FifoChannelHandler<zenoh::query::Reply>);

impl Replies {
    /// The next reply (a sample, or the error a queryable replied with); `None` once every
    /// queryable has finished answering or the query's timeout has passed.
    pub async fn recv(&self) -> Option<Result<RawSample, String>> {
        self.0.recv_async().await.ok().map(|r| sample_of(&r))
    }
}

impl Session {
    /// Messages this router's access control refused at ingress so far, by message kind
    /// (`put`, `query`, `declare`, ...): Zenoh's own counts (its `stats` feature), read from this
    /// router's admin space, summed over every session it ever had, closed ones included. Zenoh
    /// drops a refused message silently; this is how the refusal becomes a number.
    pub async fn access_control_refusals(&self) -> Result<std::collections::BTreeMap<String, u64>, String> {
        let selector =
            format!("@/{}/router/metrics?per_transport=false;per_link=false;per_key=false;disconnected=true;compression=false;descriptors=false", self.0.zid());
        let replies = self.get(&selector, std::time::Duration::from_secs(2)).await?;
        let sample = replies.into_iter().flatten().next().ok_or_else(|| format!("no answer to {selector} (is the admin space enabled?)"))?;
        let text = String::from_utf8(sample.payload).map_err(|e| format!("{selector}: not text: {e}"))?;
        Ok(access_control_refusals_in(&text))
    }
}

/// The ingress access-control drops in a Zenoh router's OpenMetrics text, by message kind:
/// the `_count` of each `zenoh_rx_network_message_dropped_payload` histogram with
/// `reason="access-control"`.
pub fn access_control_refusals_in(metrics: &str) -> std::collections::BTreeMap<String, u64> {
    let mut by_kind = std::collections::BTreeMap::new();
    for line in metrics.lines().filter(|l| !l.starts_with('#')) {
        let Some((name, rest)) = line.split_once('{') else { continue };
        let Some((labels, value)) = rest.rsplit_once('}') else { continue };
        if !(name.starts_with("zenoh_rx_network_message_dropped_payload") && name.ends_with("_count") && labels.contains("reason=\"access-control\"")) {
            continue;
        }
        let kind = labels.split(',').find_map(|l| l.trim().strip_prefix("message=\"")).map_or("other", |k| k.trim_end_matches('"'));
        let n = value.split_whitespace().next().and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
        *by_kind.entry(kind.to_string()).or_insert(0) += n.max(0.0) as u64;
    }
    by_kind
}

/// A queryable's receiving end.
pub struct Queryable(zenoh::query::Queryable<FifoChannelHandler<zenoh::query::Query>>);

impl Queryable {
    /// The next query; `None` once the session is closed.
    pub async fn recv(&self) -> Option<Query> {
        self.0.recv_async().await.ok().map(Query)
    }
}

/// One query received.
pub struct Query(zenoh::query::Query);

impl Query {
    /// The key expression asked for.
    pub fn key(&self) -> &str {
        self.0.key_expr().as_str()
    }

    /// The selector's parameters, as sent (`a=1;b=2`).
    pub fn parameters(&self) -> &str {
        self.0.parameters().as_str()
    }

    /// Answers with `bytes` on the asked key.
    pub async fn reply(&self, bytes: Vec<u8>) -> Result<(), String> {
        self.0.reply(self.0.key_expr().clone(), bytes).await.map_err(|e| e.to_string())
    }

    /// Answers with an error message.
    pub async fn reply_err(&self, message: String) -> Result<(), String> {
        self.0.reply_err(message.into_bytes()).await.map_err(|e| e.to_string())
    }
}
