//! What a heartbeat reports about its last period, as pure code: the per-hop latencies seen
//! since the previous heartbeat (p50, p99) and the message rates in and out.

use std::time::Duration;

/// Latencies kept per period: a stage at 10 Hz x 8 robots x 2 divers sees 160 a second; far
/// more than that in one second is a burst (a fast replay), and the first ones describe it well
/// enough. The count of all of them is kept.
const MAX_SAMPLES: usize = 16_384;

/// The per-hop latencies (ms) of one heartbeat period.
#[derive(Debug, Clone, Default)]
pub struct LatencyWindow {
    samples: Vec<f64>,
    seen: u64,
}

/// Percentiles of one period; `None` when the period saw no timestamped message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatencySummary {
    pub p50_ms: f64,
    pub p99_ms: f64,
    /// Messages the summary describes (all of the period's, even past the sample cap).
    pub count: u64,
}

impl LatencyWindow {
    /// Records one message's latency. Negative or non-finite values (a clock step between
    /// processes) are ignored rather than reported as a latency nobody had.
    pub fn record(&mut self, ms: f64) {
        if !(ms.is_finite() && ms >= 0.0) {
            return;
        }
        self.seen += 1;
        if self.samples.len() < MAX_SAMPLES {
            self.samples.push(ms);
        }
    }

    /// The period's percentiles, and a fresh period.
    pub fn take(&mut self) -> Option<LatencySummary> {
        let mut s = std::mem::take(&mut self.samples);
        let count = std::mem::take(&mut self.seen);
        if s.is_empty() {
            return None;
        }
        s.sort_by(f64::total_cmp);
        Some(LatencySummary { p50_ms: percentile(&s, 50.0), p99_ms: percentile(&s, 99.0), count })
    }
}

/// Nearest-rank percentile of sorted, non-empty values: the smallest value with at least `p`
/// percent of the values at or below it.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    debug_assert!(!sorted.is_empty());
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Message rates over one period from the counters at its start and end.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Rates {
    pub in_hz: f64,
    pub out_hz: f64,
}

/// Counter values at the start of the current period.
#[derive(Debug, Clone, Copy, Default)]
pub struct PeriodStart {
    pub messages_in: u64,
    pub messages_out: u64,
    /// Time since the node opened.
    pub at: Duration,
}

impl PeriodStart {
    /// Rates from this start to `now`, and the start of the next period.
    pub fn roll(self, messages_in: u64, messages_out: u64, now: Duration) -> (Rates, PeriodStart) {
        let dt = now.saturating_sub(self.at).as_secs_f64();
        let rate = |a: u64, b: u64| if dt > 0.0 { b.saturating_sub(a) as f64 / dt } else { 0.0 };
        (
            Rates { in_hz: rate(self.messages_in, messages_in), out_hz: rate(self.messages_out, messages_out) },
            PeriodStart { messages_in, messages_out, at: now },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_one_to_a_hundred_are_the_ranks() {
        let mut w = LatencyWindow::default();
        // Out of order on purpose: the window sorts.
        for i in (1..=100).rev() {
            w.record(i as f64);
        }
        let s = w.take().unwrap();
        assert_eq!(s, LatencySummary { p50_ms: 50.0, p99_ms: 99.0, count: 100 });
        // The next period starts empty.
        assert_eq!(w.take(), None);
    }

    #[test]
    fn one_slow_message_in_a_small_period_is_its_p99() {
        let mut w = LatencyWindow::default();
        for _ in 0..9 {
            w.record(1.0);
        }
        w.record(40.0);
        let s = w.take().unwrap();
        assert_eq!((s.p50_ms, s.p99_ms, s.count), (1.0, 40.0, 10));
        w.record(3.0);
        assert_eq!(w.take().unwrap(), LatencySummary { p50_ms: 3.0, p99_ms: 3.0, count: 1 });
    }

    #[test]
    fn clock_steps_are_ignored_and_bursts_are_counted_past_the_cap() {
        let mut w = LatencyWindow::default();
        w.record(-2.0);
        w.record(f64::NAN);
        assert_eq!(w.take(), None);
        for _ in 0..MAX_SAMPLES + 10 {
            w.record(2.0);
        }
        let s = w.take().unwrap();
        assert_eq!(s.count as usize, MAX_SAMPLES + 10);
        assert_eq!(s.p50_ms, 2.0);
    }

    #[test]
    fn rates_are_counts_over_the_period() {
        let start = PeriodStart { messages_in: 10, messages_out: 4, at: Duration::from_secs(3) };
        let (r, next) = start.roll(30, 9, Duration::from_millis(5000));
        assert_eq!(r, Rates { in_hz: 10.0, out_hz: 2.5 });
        assert_eq!((next.messages_in, next.messages_out, next.at), (30, 9, Duration::from_secs(5)));
        // A zero-length period has no rate rather than a division by zero.
        assert_eq!(next.roll(31, 9, Duration::from_secs(5)).0, Rates::default());
    }
}
