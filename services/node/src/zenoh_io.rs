//! Every Zenoh call of diverwatch (zenoh =1.10.2). Zenoh's API moves between versions: keep
//! this file the only one that names it. Zenoh errors become strings here, so the rest of the
//! crate has typed errors that do not depend on Zenoh's types.

use crate::{NodeConfig, NodeError, RawSample};
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

/// Samples a subscription buffers before Zenoh's receive thread waits for the stage: large,
/// because a replay at 20x speed sends bursts and a full FIFO blocks the whole session.
const SUBSCRIBER_QUEUE: usize = 16_384;

/// The Zenoh configuration of a node: its mode and endpoints, with multicast scouting and
/// gossip off (DESIGN.md set-up facts), so links are exactly the named endpoints.
pub fn zenoh_config(cfg: &NodeConfig) -> Result<zenoh::Config, NodeError> {
    let err = |what: &str, e: zenoh::Error| NodeError::Config(format!("{what}: {e}"));
    let json = |v: &[String]| serde_json::to_string(v).map_err(|e| NodeError::Config(e.to_string()));
    let mut z = zenoh::Config::default();
    z.insert_json5("mode", &format!("\"{}\"", cfg.mode.as_str())).map_err(|e| err("mode", e))?;
    z.insert_json5("scouting/multicast/enabled", "false").map_err(|e| err("scouting/multicast/enabled", e))?;
    z.insert_json5("scouting/gossip/enabled", "false").map_err(|e| err("scouting/gossip/enabled", e))?;
    z.insert_json5("connect/endpoints", &json(&cfg.connect)?).map_err(|e| err("connect endpoints", e))?;
    z.insert_json5("listen/endpoints", &json(&cfg.listen)?).map_err(|e| err("listen endpoints", e))?;
    Ok(z)
}

/// An open Zenoh session.
pub struct Session(zenoh::Session);

impl Session {
    pub async fn open(cfg: &NodeConfig, stage: &str) -> Result<Session, NodeError> {
        let z = zenoh_config(cfg)?;
        let s = zenoh::open(z).await.map_err(|e| NodeError::Open { stage: stage.to_string(), what: e.to_string() })?;
        Ok(Session(s))
    }

    /// Puts one payload. Blocking congestion control: a stage's outputs are not optional, and
    /// a slow consumer should slow the replay rather than lose the stop of a diver.
    pub async fn put(&self, key: &str, bytes: Vec<u8>) -> Result<(), String> {
        self.0.put(key, bytes).congestion_control(CongestionControl::Block).await.map_err(|e| e.to_string())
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
    /// The next sample; `None` once the session is closed.
    pub async fn recv(&self) -> Option<RawSample> {
        let s = self.0.recv_async().await.ok()?;
        Some(RawSample { key: s.key_expr().as_str().to_string(), payload: s.payload().to_bytes().into_owned() })
    }
}
