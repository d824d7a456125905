//! The topside's Prometheus metrics, named once here (`GET /metrics`, text format).

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct OutcomeLabel {
    pub outcome: String,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ReasonLabel {
    pub reason: String,
}

/// Every metric of the server.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    /// Browsers connected to the event stream now.
    pub clients: Gauge,
    /// Zenoh samples by what became of them: forwarded, ignored, dropped.
    pub samples: Family<OutcomeLabel, Counter>,
    /// Events a slow browser missed (it then re-reads the snapshot).
    pub lagged: Counter,
    /// Requests refused, by reason: missing, malformed, unknown, forbidden, token_in_url.
    pub refused: Family<ReasonLabel, Counter>,
    /// Acknowledgements published to robots.
    pub acks: Counter,
    /// Of those, sent unsigned: no acknowledgement key for the robot (a monitor with a key
    /// refuses them).
    pub acks_unsigned: Counter,
}

impl Default for Metrics {
    fn default() -> Self {
        let mut registry = Registry::with_prefix("diverwatch_topside");
        let m = Metrics {
            registry: Registry::default(),
            clients: Gauge::default(),
            samples: Family::default(),
            lagged: Counter::default(),
            refused: Family::default(),
            acks: Counter::default(),
            acks_unsigned: Counter::default(),
        };
        registry.register("clients", "Browsers connected to the event stream", m.clients.clone());
        registry.register("samples", "Zenoh samples received, by outcome", m.samples.clone());
        registry.register("lagged_events", "Events slow browsers missed", m.lagged.clone());
        registry.register("refused_requests", "Requests refused, by reason", m.refused.clone());
        registry.register("acks", "Acknowledgements published to robots", m.acks.clone());
        registry.register("acks_unsigned", "Acknowledgements published unsigned (no key for the robot)", m.acks_unsigned.clone());
        Metrics { registry, ..m }
    }
}

impl Metrics {
    pub fn sample(&self, outcome: &str) {
        self.samples.get_or_create(&OutcomeLabel { outcome: outcome.to_string() }).inc();
    }

    pub fn refuse(&self, reason: &str) {
        self.refused.get_or_create(&ReasonLabel { reason: reason.to_string() }).inc();
    }

    /// The Prometheus text exposition (version 0.0.4, as the node's metrics beside it: one
    /// format per scrape, no OpenMetrics `# EOF` in the middle).
    pub fn encode(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::prometheus_text::encode(&mut out, &self.registry);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_appear_in_the_text_format() {
        let m = Metrics::default();
        m.sample("dropped");
        m.sample("dropped");
        m.refuse("forbidden");
        m.clients.set(3);
        let text = m.encode();
        assert!(text.contains("diverwatch_topside_samples_total{outcome=\"dropped\"} 2"), "{text}");
        assert!(text.contains("diverwatch_topside_refused_requests_total{reason=\"forbidden\"} 1"), "{text}");
        assert!(text.contains("diverwatch_topside_clients 3"), "{text}");
    }
}
