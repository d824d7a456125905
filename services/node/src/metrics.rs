//! Prometheus metrics of one stage: messages in, out and dropped per key kind, the per-hop
//! latency histogram, uptime; served as Prometheus text on `GET /metrics` by a tiny axum
//! server when the stage is given `--metrics <addr>`.

use axum::Router;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::get;
use diverwatch_proto::{KeyExpr, Topic};
use prometheus_client::encoding::prometheus_text;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::{Registry, Unit};
use std::borrow::Cow;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::time::Instant;

/// The label set of the per-kind families: `kind="pose3d"`.
type Kind = [(&'static str, &'static str); 1];
/// The label set of refusals: `kind="ack",reason="replayed"`.
type KindReason = [(&'static str, &'static str); 2];
/// The label set of a stage's own counts: `what="swap_guard_legs"`.
type What = [(&'static str, &'static str); 1];

/// The kind of stream a key carries, for metric labels: the leaf of the key scheme
/// (`pose3d`, `imu`, `state`, `health`, ...), or `foreign` for a key outside it.
pub fn kind_of(key: &str) -> &'static str {
    match KeyExpr::parse(key).map(|k| k.topic) {
        Some(Topic::CameraInfo { .. }) => "camera_info",
        Some(Topic::Frame { .. }) => "frame",
        Some(Topic::Detections { .. }) => "detections",
        Some(Topic::Pose2d { .. }) => "pose2d",
        Some(Topic::Pose3d { .. }) => "pose3d",
        Some(Topic::TruthPose3d { .. }) => "truth_pose3d",
        Some(Topic::Imu { .. }) => "imu",
        Some(Topic::Prediction { .. }) => "prediction",
        Some(Topic::State { .. }) => "state",
        Some(Topic::Label { .. }) => "label",
        Some(Topic::Alert) => "alert",
        Some(Topic::Ack) => "ack",
        Some(Topic::Led) => "led",
        Some(Topic::Health { .. }) => "health",
        None => "foreign",
    }
}

/// The metrics of one stage. Cheap to update from any task; always collected, served only when
/// asked.
pub struct Metrics {
    registry: Registry,
    messages_in: Family<Kind, Counter>,
    messages_out: Family<Kind, Counter>,
    dropped: Family<Kind, Counter>,
    unsent: Family<Kind, Counter>,
    refused: Family<KindReason, Counter>,
    hop_latency: Family<Kind, Histogram>,
    stage_events: Family<What, Counter>,
    uptime: Gauge<f64, AtomicU64>,
    started: Instant,
}

fn latency_histogram() -> Histogram {
    // 0.1 ms to about 3.3 s, doubling: loopback hops are sub-millisecond, a stalled stage seconds.
    Histogram::new(exponential_buckets(0.0001, 2.0, 16))
}

impl Metrics {
    /// Metrics of `stage` reporting for `robot`; every series carries both as labels.
    pub fn new(robot: &str, stage: &str) -> Metrics {
        let labels = [(Cow::Borrowed("robot"), Cow::Owned(robot.to_string())), (Cow::Borrowed("stage"), Cow::Owned(stage.to_string()))];
        let mut registry = Registry::with_prefix_and_labels("diverwatch", labels.into_iter());
        let messages_in = Family::<Kind, Counter>::default();
        let messages_out = Family::<Kind, Counter>::default();
        let dropped = Family::<Kind, Counter>::default();
        let unsent = Family::<Kind, Counter>::default();
        let refused = Family::<KindReason, Counter>::default();
        let hop_latency = Family::<Kind, Histogram>::new_with_constructor(latency_histogram as fn() -> Histogram);
        let stage_events = Family::<What, Counter>::default();
        let uptime = Gauge::<f64, AtomicU64>::default();
        registry.register("messages_in", "Messages received, by key kind", messages_in.clone());
        registry.register("messages_out", "Messages published, by key kind (heartbeats not counted)", messages_out.clone());
        registry.register("messages_dropped", "Messages received and dropped (malformed payload, foreign key, unusable content), by key kind", dropped.clone());
        // Zenoh does not report a droppable sample it dropped on a congested link (the put
        // answers Ok): these are the puts that failed outright.
        registry.register("messages_unsent", "Publishes Zenoh refused with an error, by key kind", unsent.clone());
        registry.register(
            "messages_refused",
            "Well-formed messages a stage refused (e.g. an unsigned or replayed acknowledgement), by key kind and reason; also counted as dropped",
            refused.clone(),
        );
        registry.register_with_unit(
            "hop_latency",
            "Per-hop latency: receive time minus the publisher's Zenoh timestamp, by key kind",
            Unit::Seconds,
            hop_latency.clone(),
        );
        registry.register(
            "stage_events",
            "What a stage's own logic counted, by what (the lift stage's swap guard: 2D poses seen, poses whose arms or legs it relabelled)",
            stage_events.clone(),
        );
        registry.register_with_unit("uptime", "Time since the stage opened its Zenoh session", Unit::Seconds, uptime.clone());
        Metrics { registry, messages_in, messages_out, dropped, unsent, refused, hop_latency, stage_events, uptime, started: Instant::now() }
    }

    pub fn received(&self, kind: &'static str) {
        self.messages_in.get_or_create(&[("kind", kind)]).inc();
    }
    pub fn published(&self, kind: &'static str) {
        self.messages_out.get_or_create(&[("kind", kind)]).inc();
    }
    pub fn dropped(&self, kind: &'static str) {
        self.dropped.get_or_create(&[("kind", kind)]).inc();
    }
    pub fn unsent(&self, kind: &'static str) {
        self.unsent.get_or_create(&[("kind", kind)]).inc();
    }
    pub fn refused(&self, kind: &'static str, reason: &'static str) {
        self.refused.get_or_create(&[("kind", kind), ("reason", reason)]).inc();
    }
    /// `n` messages refused at once (a router's access-control count): refused and dropped.
    pub fn refused_n(&self, kind: &'static str, reason: &'static str, n: u64) {
        self.dropped.get_or_create(&[("kind", kind)]).inc_by(n);
        self.refused.get_or_create(&[("kind", kind), ("reason", reason)]).inc_by(n);
    }
    /// Raises the stage's own count `what` to `total` (the stage keeps the totals; a total
    /// below the counter's, after the stage forgot a track, leaves the counter as it is).
    pub fn stage_count(&self, what: &'static str, total: u64) {
        let c = self.stage_events.get_or_create(&[("what", what)]);
        let now = c.get();
        if total > now {
            c.inc_by(total - now);
        }
    }
    pub fn hop_latency(&self, kind: &'static str, seconds: f64) {
        self.hop_latency.get_or_create(&[("kind", kind)]).observe(seconds);
    }

    /// Prometheus text format (version 0.0.4) of every metric, uptime as of now.
    pub fn encode(&self) -> Result<String, std::fmt::Error> {
        self.uptime.set(self.started.elapsed().as_secs_f64());
        let mut out = String::new();
        prometheus_text::encode(&mut out, &self.registry)?;
        Ok(out)
    }
}

/// The HTTP app: `GET /metrics`, nothing else.
pub fn app(metrics: Arc<Metrics>) -> Router {
    Router::new().route("/metrics", get(scrape)).with_state(metrics)
}

async fn scrape(State(m): State<Arc<Metrics>>) -> impl IntoResponse {
    match m.encode() {
        Ok(text) => (StatusCode::OK, [(header::CONTENT_TYPE, prometheus_text::CONTENT_TYPE)], text).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, format!("cannot encode the metrics: {e}")).into_response(),
    }
}

/// Binds `addr` now (so a taken port is an error at start, naming the address) and serves the
/// metrics until the returned task is aborted. Returns the bound address (port 0 picks one).
pub async fn serve(addr: SocketAddr, metrics: Arc<Metrics>) -> std::io::Result<(SocketAddr, tokio::task::JoinHandle<()>)> {
    let listener = tokio::net::TcpListener::bind(addr).await?;
    let bound = listener.local_addr()?;
    let task = tokio::spawn(async move {
        if let Err(e) = axum::serve(listener, app(metrics)).await {
            eprintln!("metrics server on {bound} stopped: {e}");
        }
    });
    Ok((bound, task))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_are_the_key_leaves() {
        assert_eq!(kind_of("diverwatch/auv/diver/3/pose3d"), "pose3d");
        assert_eq!(kind_of("diverwatch/auv/diver/3/truth/pose3d"), "truth_pose3d");
        assert_eq!(kind_of("diverwatch/auv/health/features"), "health");
        assert_eq!(kind_of("other/thing"), "foreign");
    }

    #[test]
    fn the_text_names_every_family_with_its_labels() {
        let m = Metrics::new("auv-1", "features");
        m.received("pose3d");
        m.received("pose3d");
        m.dropped("pose3d");
        m.published("imu");
        m.hop_latency("pose3d", 0.0007);
        m.refused("ack", "replayed");
        m.unsent("alert");
        let text = m.encode().unwrap();
        for line in [
            r#"diverwatch_messages_in_total{robot="auv-1",stage="features",kind="pose3d"} 2"#,
            r#"diverwatch_messages_dropped_total{robot="auv-1",stage="features",kind="pose3d"} 1"#,
            r#"diverwatch_messages_out_total{robot="auv-1",stage="features",kind="imu"} 1"#,
            r#"diverwatch_hop_latency_seconds_count{robot="auv-1",stage="features",kind="pose3d"} 1"#,
            r#"diverwatch_messages_refused_total{robot="auv-1",stage="features",kind="ack",reason="replayed"} 1"#,
            r#"diverwatch_messages_unsent_total{robot="auv-1",stage="features",kind="alert"} 1"#,
            r#"diverwatch_hop_latency_seconds_bucket{robot="auv-1",stage="features",kind="pose3d",le="0.0008"} 1"#,
        ] {
            assert!(text.lines().any(|l| l == line), "no line {line} in:\n{text}");
        }
        assert!(text.contains("# TYPE diverwatch_uptime_seconds gauge"), "{text}");
    }
}
