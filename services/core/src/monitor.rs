//! The consistency check (SPEC section 7) and the diver state machine.
//!
//! A transition swimming -> not swimming is declared when, for some prediction y_j in the last
//! G, the mean of the delta predictions before it rounds to 1 and the mean of the delta after it
//! rounds to 0. Alerts latch until a person acknowledges them: the reference reset its flag on
//! every window, and never alarmed for a diver never seen swimming.

use crate::evidence::{Evidence, EvidenceConfig, EvidenceConfigError};
use crate::stream_clock::{ClockEvent, StreamClock, StreamClockStats};
pub use diverwatch_proto::{AlertKind, DiverStateKind, EvidenceReport, EvidenceRule, LedColor};
use std::collections::VecDeque;
use thiserror::Error;

/// Consistency-check window sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConsistencyConfig {
    /// Predictions kept (paper: G = 15).
    pub g: usize,
    /// Predictions on each side of the candidate transition (paper: delta = 7).
    pub delta: usize,
}

impl Default for ConsistencyConfig {
    fn default() -> Self {
        ConsistencyConfig { g: 15, delta: 7 }
    }
}

/// The most predictions a diver's consistency check keeps (G): 60 s of them at 10 Hz. Every
/// diver's state carries them all, and a G the history never fills silently disabled the
/// never-swimming alert (issue 14), so a larger G is refused rather than kept.
pub const MAX_G: usize = 600;

#[derive(Debug, Error, PartialEq)]
pub enum MonitorConfigError {
    #[error("consistency check: delta must be at least 1 and 2 * delta + 1 <= G; got G = {g}, delta = {delta}")]
    Window { g: usize, delta: usize },
    #[error("consistency check: G = {0} is more predictions than a diver's history keeps (at most {MAX_G})")]
    TooLong(usize),
    #[error("monitor: lost_alert_after ({alert_ns} ns) must not be shorter than lost_after ({lost_ns} ns), and both positive")]
    Lost { lost_ns: i64, alert_ns: i64 },
    #[error("monitor: the vote interval must not be negative, got {0} ns")]
    VoteInterval(i64),
    #[error(transparent)]
    Evidence(#[from] EvidenceConfigError),
}

impl ConsistencyConfig {
    pub fn validate(&self) -> Result<(), MonitorConfigError> {
        if self.g > MAX_G {
            return Err(MonitorConfigError::TooLong(self.g));
        }
        if self.delta == 0 || span(self.delta).is_none_or(|span| span > self.g) {
            return Err(MonitorConfigError::Window { g: self.g, delta: self.delta });
        }
        Ok(())
    }
}

/// `2 * delta + 1`, the predictions a transition needs; `None` past `usize`.
fn span(delta: usize) -> Option<usize> {
    delta.checked_mul(2)?.checked_add(1)
}

/// The rounded mean of binary predictions: `Some(1)` for more than half ones, `Some(0)` for
/// fewer than half, `None` for an exact tie or no predictions (a tie is no evidence either way).
pub fn rounded_mean(predictions: &[u8]) -> Option<u8> {
    let ones = predictions.iter().filter(|&&p| p != 0).count();
    match (2 * ones).cmp(&predictions.len()) {
        _ if predictions.is_empty() => None,
        std::cmp::Ordering::Greater => Some(1),
        std::cmp::Ordering::Less => Some(0),
        std::cmp::Ordering::Equal => None,
    }
}

/// Index j (oldest first) at which `history` shows a transition `from` -> `to`: the delta
/// predictions before j round to `from`, the delta after j round to `to`. The oldest such j.
pub fn find_transition(history: &[u8], delta: usize, from: u8, to: u8) -> Option<usize> {
    if delta == 0 || span(delta).is_none_or(|span| history.len() < span) {
        return None;
    }
    (delta..history.len() - delta).find(|&j| rounded_mean(&history[j - delta..j]) == Some(from) && rounded_mean(&history[j + 1..j + 1 + delta]) == Some(to))
}

/// Monitor settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitorConfig {
    pub consistency: ConsistencyConfig,
    /// A diver not observed for this long is LOST, ns.
    pub lost_after_ns: i64,
    /// A diver LOST for this long (since last observed) raises an alert, ns.
    pub lost_alert_after_ns: i64,
    /// The consistency check takes one vote per this interval: the majority of the window
    /// predictions in it (a tie votes not swimming). 0 = every prediction votes, as in the
    /// paper. Votes spaced in time make G = 15 span seconds, not 1.5 s of correlated windows
    /// (measured with `diverwatch eval`), ns.
    pub vote_interval_ns: i64,
    /// How window predictions become a stop decision.
    pub rule: DecisionRule,
}

/// The decision rule: the paper's consistency check (the baseline), or the evidence rule
/// (`crate::evidence`: a CUSUM of calibrated log-likelihood ratios, its threshold set from a
/// false-alarm budget). LOST, stale-pipeline and acknowledgement handling are the same for both.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum DecisionRule {
    #[default]
    Consistency,
    Evidence(EvidenceConfig),
}

impl Default for MonitorConfig {
    fn default() -> Self {
        MonitorConfig {
            consistency: ConsistencyConfig::default(),
            lost_after_ns: 1_000_000_000,
            lost_alert_after_ns: 10_000_000_000,
            vote_interval_ns: 0,
            rule: DecisionRule::Consistency,
        }
    }
}

impl MonitorConfig {
    pub fn validate(&self) -> Result<(), MonitorConfigError> {
        self.consistency.validate()?;
        if self.vote_interval_ns < 0 {
            return Err(MonitorConfigError::VoteInterval(self.vote_interval_ns));
        }
        if self.lost_after_ns <= 0 || self.lost_alert_after_ns < self.lost_after_ns {
            return Err(MonitorConfigError::Lost { lost_ns: self.lost_after_ns, alert_ns: self.lost_alert_after_ns });
        }
        if let DecisionRule::Evidence(e) = self.rule {
            e.validate()?;
        }
        Ok(())
    }
}

/// Something the monitor decided.
#[derive(Debug, Clone, PartialEq)]
pub enum MonitorEvent {
    StateChanged {
        from: DiverStateKind,
        to: DiverStateKind,
        at_ns: i64,
        reason: String,
    },
    AlertRaised {
        kind: AlertKind,
        at_ns: i64,
        reason: String,
    },
    /// The alert's condition ended (diver swims again, or back in view); it stays latched
    /// until acknowledged.
    AlertResolved {
        kind: AlertKind,
        raised_ns: i64,
        at_ns: i64,
        reason: String,
    },
    AlertAcknowledged {
        kind: AlertKind,
        raised_ns: i64,
        at_ns: i64,
        by: String,
    },
}

/// An alert that is latched (not yet acknowledged).
#[derive(Debug, Clone, PartialEq)]
pub struct LatchedAlert {
    pub kind: AlertKind,
    pub raised_ns: i64,
    pub reason: String,
    /// The condition has ended, but nobody acknowledged yet.
    pub resolved: bool,
}

/// State of one diver, driven by predictions, sightings and clock ticks.
#[derive(Debug, Clone)]
pub struct DiverMonitor {
    cfg: MonitorConfig,
    state: DiverStateKind,
    since_ns: i64,
    reason: String,
    /// Recent (window end time, prediction), oldest first, at most G.
    history: VecDeque<(i64, u8)>,
    last_seen_ns: Option<i64>,
    /// The open vote: (start ns, predictions, of which swimming).
    vote: Option<(i64, u32, u32)>,
    /// Why the pipeline upstream is down (no predictions can come), if it is.
    pipeline_down: Option<String>,
    alerts: Vec<LatchedAlert>,
    /// Guards on the sightings' and the predictions' capture times (two streams: a prediction
    /// is as old as its window, up to a lifter's delay behind the sightings). A far-future
    /// sighting kept the diver from ever going LOST; a far-future prediction froze the vote.
    seen_clock: StreamClock<()>,
    /// (label, p(not swimming)) of each prediction.
    prediction_clock: StreamClock<(u8, f32)>,
    /// The evidence rule's accumulator (`DecisionRule::Evidence` only).
    evidence: Option<Evidence>,
    /// The newest prediction that called the diver swimming, ns (the paper's rule; the
    /// evidence rule's accumulator keeps its own).
    last_moving_ns: Option<i64>,
    /// A supervisor acknowledged the lost alert of this absence: it is not raised again until
    /// the diver has been seen again (it was raised anew at the next tick, so a diver out of
    /// view could never be acknowledged, nor forgotten by the monitor stage).
    lost_acknowledged: bool,
}

fn secs(ns: i64) -> f64 {
    ns as f64 * 1e-9
}

impl DiverMonitor {
    pub fn new(cfg: MonitorConfig) -> Result<Self, MonitorConfigError> {
        cfg.validate()?;
        Ok(DiverMonitor {
            cfg,
            state: DiverStateKind::Unknown,
            since_ns: 0,
            reason: "no predictions yet".to_string(),
            // G comes from a configuration: reserve what the paper's needs, grow beyond it.
            history: VecDeque::with_capacity(cfg.consistency.g.min(64)),
            last_seen_ns: None,
            vote: None,
            pipeline_down: None,
            alerts: Vec::new(),
            seen_clock: StreamClock::default(),
            prediction_clock: StreamClock::default(),
            evidence: match cfg.rule {
                DecisionRule::Consistency => None,
                DecisionRule::Evidence(e) => Some(Evidence::new(e)?),
            },
            last_moving_ns: None,
            lost_acknowledged: false,
        })
    }

    pub fn state(&self) -> DiverStateKind {
        self.state
    }
    pub fn since_ns(&self) -> i64 {
        self.since_ns
    }
    pub fn reason(&self) -> &str {
        &self.reason
    }
    pub fn latched_alerts(&self) -> &[LatchedAlert] {
        &self.alerts
    }
    /// The evidence rule's statistics (`None` under the paper's rule).
    pub fn evidence(&self) -> Option<&Evidence> {
        self.evidence.as_ref()
    }
    /// What the dashboard's meter shows at `now_ns` (the robot's clock): how close the rule is
    /// to a stop, and the seconds since a prediction last called the diver moving. Read only:
    /// it decides nothing.
    pub fn evidence_report(&self, now_ns: i64) -> EvidenceReport {
        let (rule, statistic, threshold, last_moving) = match &self.evidence {
            Some(e) => (EvidenceRule::Evidence, e.stop_level(), e.config().stop_threshold, e.last_moving_ns()),
            None => {
                // The "after" side of the consistency check: the delta newest votes, which call
                // a stop once more than half of them are not swimming.
                let delta = self.cfg.consistency.delta;
                let still = self.history.iter().rev().take(delta).filter(|h| h.1 == 0).count();
                (EvidenceRule::Paper, still as f64, (delta / 2 + 1) as f64, self.last_moving_ns)
            }
        };
        // Not negative: a prediction may carry a stamp a little past the caller's clock.
        let seconds_since_moving = last_moving.map(|m| secs(now_ns.saturating_sub(m)).max(0.0));
        EvidenceReport { rule, statistic, threshold, seconds_since_moving }
    }

    /// Recent predictions, oldest first.
    pub fn recent_predictions(&self) -> Vec<u8> {
        self.history.iter().map(|h| h.1).collect()
    }
    /// Sightings and predictions dropped for a capture time far from the diver's (see
    /// [`crate::stream_clock`]; a held one counts once the diver went on without it), and clock
    /// jumps followed: the two streams' counts added.
    pub fn clock_stats(&self) -> StreamClockStats {
        self.seen_clock.stats() + self.prediction_clock.stats()
    }

    /// The robot's LED: red while a stop alert is latched or the diver is not swimming,
    /// amber while lost, green while swimming; blinking while any alert is latched.
    pub fn led(&self) -> (LedColor, bool) {
        let blink = !self.alerts.is_empty();
        let stop_latched = self.alerts.iter().any(|a| !matches!(a.kind, AlertKind::Lost | AlertKind::PipelineStale));
        let color = match self.state {
            _ if stop_latched => LedColor::Red,
            DiverStateKind::NotSwimming => LedColor::Red,
            DiverStateKind::Lost | DiverStateKind::Stale => LedColor::Amber,
            DiverStateKind::Swimming => LedColor::Green,
            DiverStateKind::Unknown => LedColor::Off,
        };
        (color, blink)
    }

    fn transition(&mut self, to: DiverStateKind, at_ns: i64, reason: String, out: &mut Vec<MonitorEvent>) {
        out.push(MonitorEvent::StateChanged { from: self.state, to, at_ns, reason: reason.clone() });
        self.state = to;
        self.since_ns = at_ns;
        self.reason = reason;
    }

    fn raise(&mut self, kind: AlertKind, at_ns: i64, reason: String, out: &mut Vec<MonitorEvent>) {
        if self.alerts.iter().any(|a| a.kind == kind && !a.resolved) {
            return; // already latched for this condition
        }
        out.push(MonitorEvent::AlertRaised { kind, at_ns, reason: reason.clone() });
        self.alerts.push(LatchedAlert { kind, raised_ns: at_ns, reason, resolved: false });
    }

    fn resolve(&mut self, kinds: &[AlertKind], at_ns: i64, reason: &str, out: &mut Vec<MonitorEvent>) {
        for a in self.alerts.iter_mut().filter(|a| kinds.contains(&a.kind) && !a.resolved) {
            a.resolved = true;
            out.push(MonitorEvent::AlertResolved { kind: a.kind, raised_ns: a.raised_ns, at_ns, reason: reason.to_string() });
        }
    }

    /// The diver was observed at `t_ns` (a pose arrived), whether or not a prediction followed.
    /// A `t_ns` far from the diver's sightings (and from the clock of [`Self::on_tick`]) is held
    /// until the sightings show whether the clock jumped (see [`crate::stream_clock`]).
    pub fn on_seen(&mut self, t_ns: i64) -> Vec<MonitorEvent> {
        let mut out = Vec::new();
        for ev in self.seen_clock.push(t_ns, ()) {
            match ev {
                ClockEvent::Use { t_ns, .. } => self.seen(t_ns, &mut out),
                // The old timeline's newest sighting would keep the diver in view (forward
                // jump: LOST at once) or out of it (backward: never LOST) on the new one.
                ClockEvent::Resync { .. } => self.last_seen_ns = None,
                ClockEvent::Dropped(_) => {}
            }
        }
        out
    }

    fn seen(&mut self, t_ns: i64, out: &mut Vec<MonitorEvent>) {
        self.last_seen_ns = Some(self.last_seen_ns.map_or(t_ns, |s| s.max(t_ns)));
        self.lost_acknowledged = false;
        if self.state == DiverStateKind::Lost {
            self.history.clear();
            self.vote = None;
            self.reset_evidence();
            self.transition(DiverStateKind::Unknown, t_ns, "back in view".to_string(), out);
            self.resolve(&[AlertKind::Lost], t_ns, "back in view", out);
        }
        // In view while nobody can judge: a diver who first appears, or comes back into view,
        // while the pipeline is down is STALE now, not at the pipeline's next change.
        if let Some(reason) = self.pipeline_down.clone()
            && self.state != DiverStateKind::Stale
        {
            self.history.clear();
            self.vote = None;
            self.reset_evidence();
            self.transition(DiverStateKind::Stale, t_ns, reason.clone(), out);
            self.raise(AlertKind::PipelineStale, t_ns, reason, out);
        }
    }

    /// A window prediction (1 swimming, 0 not) for the window ending at `t_ns`. A `t_ns` far
    /// from the diver's predictions is held like a sighting's in [`Self::on_seen`].
    pub fn on_prediction(&mut self, t_ns: i64, label: u8) -> Vec<MonitorEvent> {
        self.on_prediction_p(t_ns, label, if label != 0 { 0.0 } else { 1.0 })
    }

    /// A window prediction with its (calibrated) probability of "not swimming": what the
    /// evidence rule reads. The paper's rule reads only the label.
    pub fn on_prediction_p(&mut self, t_ns: i64, label: u8, p_not_swimming: f32) -> Vec<MonitorEvent> {
        let mut out = Vec::new();
        for ev in self.prediction_clock.push(t_ns, (label, p_not_swimming)) {
            match ev {
                ClockEvent::Use { t_ns, item: (label, p) } => {
                    self.seen(t_ns, &mut out);
                    if self.evidence.is_some() {
                        self.predicted_evidence(t_ns, label, p, &mut out);
                    } else {
                        self.predicted(t_ns, label, &mut out);
                    }
                }
                // The open vote started on the old timeline; the predictions of the consistency
                // check stay (they are in order, whatever their stamps).
                ClockEvent::Resync { .. } => {
                    self.vote = None;
                    self.last_seen_ns = None;
                }
                ClockEvent::Dropped(_) => {}
            }
        }
        out
    }

    fn predicted(&mut self, t_ns: i64, label: u8, out: &mut Vec<MonitorEvent>) {
        if self.pipeline_down.is_some() {
            return; // stragglers of a pipeline that is down decide nothing
        }
        if label != 0 {
            self.last_moving_ns = Some(self.last_moving_ns.map_or(t_ns, |m| m.max(t_ns)));
        }
        // One vote per interval: the majority of its predictions, a tie votes not swimming.
        let swim = u32::from(label != 0);
        let vote = match self.vote {
            Some((start, n, ones)) if t_ns.saturating_sub(start) < self.cfg.vote_interval_ns => {
                self.vote = Some((start, n.saturating_add(1), ones.saturating_add(swim)));
                return;
            }
            Some((_, n, ones)) if self.cfg.vote_interval_ns > 0 => {
                self.vote = Some((t_ns, 1, swim));
                u8::from(2 * u64::from(ones) > u64::from(n))
            }
            _ if self.cfg.vote_interval_ns > 0 => {
                self.vote = Some((t_ns, 1, swim));
                return;
            }
            _ => u8::from(label != 0),
        };
        let ConsistencyConfig { g, delta } = self.cfg.consistency;
        if self.history.len() == g {
            self.history.pop_front();
        }
        self.history.push_back((t_ns, vote));
        let labels = self.recent_predictions();
        match self.state {
            DiverStateKind::Unknown | DiverStateKind::Lost | DiverStateKind::Stale => {
                if labels.len() >= delta && rounded_mean(&labels[labels.len() - delta..]) == Some(1) {
                    let reason = format!("{delta} most recent predictions mostly swimming");
                    self.transition(DiverStateKind::Swimming, t_ns, reason.clone(), out);
                    // Swimming again, by whatever path (a stopped diver who drifted out of view
                    // and came back swimming): the stop condition ended. Left open, it would
                    // swallow the next stop's alert (`raise` keeps one per open condition).
                    self.resolve(&[AlertKind::Stopped, AlertKind::NeverSwimming], t_ns, &reason, out);
                } else if labels.len() == g && rounded_mean(&labels) == Some(0) {
                    let reason = format!("never seen swimming: {g} predictions mostly not swimming");
                    self.transition(DiverStateKind::NotSwimming, t_ns, reason.clone(), out);
                    self.raise(AlertKind::NeverSwimming, t_ns, reason, out);
                }
            }
            DiverStateKind::Swimming => {
                if let Some(j) = find_transition(&labels, delta, 1, 0) {
                    let at = self.history[j].0;
                    let reason = format!("consistency check: swimming for {delta} predictions, then not swimming for {delta}, around t = {:.1} s", secs(at));
                    self.transition(DiverStateKind::NotSwimming, t_ns, reason.clone(), out);
                    self.raise(AlertKind::Stopped, t_ns, reason, out);
                }
            }
            DiverStateKind::NotSwimming => {
                if find_transition(&labels, delta, 0, 1).is_some() {
                    let reason = format!("consistency check: not swimming for {delta} predictions, then swimming for {delta}");
                    self.transition(DiverStateKind::Swimming, t_ns, reason.clone(), out);
                    self.resolve(&[AlertKind::Stopped, AlertKind::NeverSwimming], t_ns, &reason, out);
                }
            }
        }
    }

    /// The evidence rule: the accumulator decides when a statistic crosses its threshold; the
    /// G most recent labels are still kept for display.
    fn predicted_evidence(&mut self, t_ns: i64, label: u8, p_not_swimming: f32, out: &mut Vec<MonitorEvent>) {
        if self.pipeline_down.is_some() {
            return;
        }
        let g = self.cfg.consistency.g;
        if self.history.len() >= g {
            self.history.pop_front();
        }
        self.history.push_back((t_ns, label));
        let Some(e) = self.evidence.as_mut() else { return };
        if e.push(t_ns, f64::from(p_not_swimming)).is_none() {
            return;
        }
        let (stopped, swimming) = (e.stopped(), e.swimming());
        let (stop, swim, since) = (e.stop_statistic(), e.swim_statistic(), e.stop_since_ns());
        let threshold = e.config().stop_threshold;
        // What a supervisor asks first: how long since the limbs last moved.
        let still_s = e.last_moving_ns().map(|m| secs(t_ns.saturating_sub(m)));
        let stop_reason = |what: &str| {
            format!(
                "evidence rule: {what}: {stop:.1} nats of evidence for a stop (threshold {threshold:.1}) since t = {:.1} s; {}",
                since.map_or(f64::NAN, secs),
                still_s.map_or_else(|| "never seen moving".to_string(), |s| format!("last window called moving {s:.1} s ago"))
            )
        };
        match self.state {
            DiverStateKind::Unknown | DiverStateKind::Lost | DiverStateKind::Stale => {
                if swimming {
                    let reason = format!("evidence rule: {swim:.1} nats of evidence for swimming");
                    self.transition(DiverStateKind::Swimming, t_ns, reason.clone(), out);
                    self.resolve(&[AlertKind::Stopped, AlertKind::NeverSwimming], t_ns, &reason, out);
                    self.restart_evidence();
                } else if stopped {
                    let reason = stop_reason("never seen swimming");
                    self.transition(DiverStateKind::NotSwimming, t_ns, reason.clone(), out);
                    self.raise(AlertKind::NeverSwimming, t_ns, reason, out);
                    self.restart_evidence();
                }
            }
            DiverStateKind::Swimming => {
                if stopped {
                    let reason = stop_reason("stopped");
                    self.transition(DiverStateKind::NotSwimming, t_ns, reason.clone(), out);
                    self.raise(AlertKind::Stopped, t_ns, reason, out);
                    self.restart_evidence();
                }
            }
            DiverStateKind::NotSwimming => {
                if swimming {
                    let reason = format!("evidence rule: {swim:.1} nats of evidence for swimming again");
                    self.transition(DiverStateKind::Swimming, t_ns, reason.clone(), out);
                    self.resolve(&[AlertKind::Stopped, AlertKind::NeverSwimming], t_ns, &reason, out);
                    self.restart_evidence();
                }
            }
        }
    }

    /// A gap (LOST, back in view, pipeline down): the evidence and its meter start from 0.
    fn reset_evidence(&mut self) {
        if let Some(e) = self.evidence.as_mut() {
            e.reset();
        }
    }

    /// A decision: the decision statistics start afresh, the meter goes on (see
    /// [`Evidence::stop_level`]).
    fn restart_evidence(&mut self) {
        if let Some(e) = self.evidence.as_mut() {
            e.restart();
        }
    }

    /// Time passes without input: goes LOST, and raises the lost alert, when due.
    pub fn on_tick(&mut self, now_ns: i64) -> Vec<MonitorEvent> {
        let mut out = Vec::new();
        // The caller's clock runs on while the diver is out of view: a sighting soon after it is
        // on the timeline however long the diver was away.
        self.seen_clock.note_now(now_ns);
        self.prediction_clock.note_now(now_ns);
        let Some(seen) = self.last_seen_ns else { return out };
        let unseen = now_ns.saturating_sub(seen);
        if unseen > self.cfg.lost_after_ns && self.state != DiverStateKind::Lost {
            self.history.clear();
            self.reset_evidence();
            let reason = format!("not observed for {:.1} s", secs(unseen));
            self.transition(DiverStateKind::Lost, now_ns, reason, &mut out);
        }
        if self.state == DiverStateKind::Lost && unseen > self.cfg.lost_alert_after_ns && !self.lost_acknowledged {
            let reason = format!("diver out of view for {:.1} s", secs(unseen));
            self.raise(AlertKind::Lost, now_ns, reason, &mut out);
        }
        out
    }

    /// The pipeline upstream (features, classify) went down (`Some(reason)`) or came back
    /// (`None`): a diver still in view is STALE meanwhile, with an alert, since nobody watches.
    pub fn on_pipeline(&mut self, down: Option<&str>, now_ns: i64) -> Vec<MonitorEvent> {
        let mut out = Vec::new();
        match down {
            Some(reason) => {
                self.pipeline_down = Some(reason.to_string());
                if !matches!(self.state, DiverStateKind::Lost | DiverStateKind::Stale) && self.last_seen_ns.is_some() {
                    self.history.clear();
                    self.vote = None;
                    self.reset_evidence();
                    self.transition(DiverStateKind::Stale, now_ns, reason.to_string(), &mut out);
                    self.raise(AlertKind::PipelineStale, now_ns, reason.to_string(), &mut out);
                }
            }
            None => {
                self.pipeline_down = None;
                if self.state == DiverStateKind::Stale {
                    self.transition(DiverStateKind::Unknown, now_ns, "pipeline back".to_string(), &mut out);
                    self.resolve(&[AlertKind::PipelineStale], now_ns, "pipeline back", &mut out);
                }
            }
        }
        out
    }

    /// A person acknowledged the latched alerts (of one kind, or all): they stop latching.
    pub fn acknowledge(&mut self, kind: Option<AlertKind>, by: &str, at_ns: i64) -> Vec<MonitorEvent> {
        let mut out = Vec::new();
        let lost = self.state == DiverStateKind::Lost;
        let mut lost_acknowledged = false;
        self.alerts.retain(|a| {
            let hit = kind.is_none_or(|k| k == a.kind);
            if hit {
                lost_acknowledged |= lost && a.kind == AlertKind::Lost;
                out.push(MonitorEvent::AlertAcknowledged { kind: a.kind, raised_ns: a.raised_ns, at_ns, by: by.to_string() });
            }
            !hit
        });
        self.lost_acknowledged |= lost_acknowledged;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use DiverStateKind::*;

    const S: i64 = 1_000_000_000;

    fn bits(s: &str) -> Vec<u8> {
        s.bytes().filter(|b| !b.is_ascii_whitespace()).map(|b| b - b'0').collect()
    }

    #[test]
    fn rounded_mean_follows_the_majority_and_refuses_ties() {
        assert_eq!(rounded_mean(&bits("1111000")), Some(1));
        assert_eq!(rounded_mean(&bits("1110000")), Some(0));
        assert_eq!(rounded_mean(&bits("1100")), None);
        assert_eq!(rounded_mean(&[]), None);
    }

    #[test]
    fn hand_worked_histories_for_g15_delta7() {
        // Only j = 7 (the middle) has 7 on each side when G = 15.
        assert_eq!(find_transition(&bits("1111111 x 0000000".replace('x', "0").as_str()), 7, 1, 0), Some(7));
        assert_eq!(find_transition(&bits("1111111 1 0000000"), 7, 1, 0), Some(7));
        // Noisy but clear: 5 of 7 swimming before, 2 of 7 after.
        assert_eq!(find_transition(&bits("1101101 0 0100100"), 7, 1, 0), Some(7));
        // Before rounds to 0 (3 of 7): no transition.
        assert_eq!(find_transition(&bits("1001001 0 0000000"), 7, 1, 0), None);
        // After rounds to 1 (4 of 7): no transition.
        assert_eq!(find_transition(&bits("1111111 0 0011110"), 7, 1, 0), None);
        // Too short.
        assert_eq!(find_transition(&bits("1111111 0000000"), 7, 1, 0), None);
        // The reverse transition.
        assert_eq!(find_transition(&bits("0000000 1 1111111"), 7, 0, 1), Some(7));
        // Longer histories with smaller delta: the oldest j wins.
        assert_eq!(find_transition(&bits("111 0 000 0000"), 3, 1, 0), Some(3));
    }

    fn feed(m: &mut DiverMonitor, start_s: f64, labels: &str) -> Vec<MonitorEvent> {
        bits(labels).into_iter().enumerate().flat_map(|(i, l)| m.on_prediction(((start_s + i as f64 * 0.1) * S as f64) as i64, l)).collect()
    }

    fn raised(events: &[MonitorEvent]) -> Vec<AlertKind> {
        events.iter().filter_map(|e| if let MonitorEvent::AlertRaised { kind, .. } = e { Some(*kind) } else { None }).collect()
    }

    #[test]
    fn an_acknowledged_lost_alert_stays_quiet_until_the_diver_is_seen_and_lost_again() {
        let mut m = DiverMonitor::new(MonitorConfig::default()).unwrap();
        m.on_seen(0);
        let lost_alerts = |ev: &[MonitorEvent]| raised(ev).iter().filter(|k| **k == AlertKind::Lost).count();
        let tick = |m: &mut DiverMonitor, from_s: i64, to_s: i64| (from_s * 10..to_s * 10).flat_map(|k| m.on_tick(k * S / 10)).collect::<Vec<_>>();
        assert_eq!(lost_alerts(&tick(&mut m, 0, 20)), 1);
        m.acknowledge(Some(AlertKind::Lost), "sup", 20 * S);
        assert!(m.latched_alerts().is_empty());
        assert_eq!(lost_alerts(&tick(&mut m, 20, 120)), 0, "acknowledged: not raised again while the diver stays away");
        assert_eq!(m.state(), Lost);
        // Back, then away again: a new absence, a new alert.
        m.on_seen(120 * S);
        assert_eq!(lost_alerts(&tick(&mut m, 120, 140)), 1);
    }

    #[test]
    fn swimming_then_stopping_raises_one_latched_alert() {
        let mut m = DiverMonitor::new(MonitorConfig::default()).unwrap();
        let ev = feed(&mut m, 0.0, "111111111111111");
        assert_eq!(m.state(), Swimming);
        assert!(raised(&ev).is_empty());
        // The middle of the last 15 is still swimming; the 7 after it round to 0 once 4 are 0.
        let ev = feed(&mut m, 1.5, "000");
        assert_eq!(m.state(), Swimming, "{ev:?}");
        let ev = feed(&mut m, 1.8, "0");
        assert_eq!(m.state(), NotSwimming);
        assert_eq!(raised(&ev), vec![AlertKind::Stopped]);
        // Staying still for a long time keeps one alert, and the state, latched.
        let ev = feed(&mut m, 1.8, &"0".repeat(200));
        assert!(raised(&ev).is_empty());
        assert_eq!(m.state(), NotSwimming);
        assert_eq!(m.led(), (LedColor::Red, true));
        assert_eq!(m.latched_alerts().len(), 1);
    }

    #[test]
    fn the_alert_stays_latched_after_the_diver_swims_again_until_acknowledged() {
        let mut m = DiverMonitor::new(MonitorConfig::default()).unwrap();
        feed(&mut m, 0.0, "11111111 00000000");
        assert_eq!(m.state(), NotSwimming);
        let ev = feed(&mut m, 2.0, "11111111");
        assert_eq!(m.state(), Swimming);
        assert!(ev.iter().any(|e| matches!(e, MonitorEvent::AlertResolved { kind: AlertKind::Stopped, .. })));
        assert_eq!(m.latched_alerts().len(), 1);
        assert_eq!(m.led(), (LedColor::Red, true));
        let ev = m.acknowledge(None, "supervisor", 3 * S);
        assert!(matches!(ev[..], [MonitorEvent::AlertAcknowledged { kind: AlertKind::Stopped, .. }]));
        assert!(m.latched_alerts().is_empty());
        assert_eq!(m.led(), (LedColor::Green, false));
    }

    #[test]
    fn a_stopped_diver_back_in_view_swimming_ends_the_condition_and_a_new_stop_alerts_again() {
        let mut m = DiverMonitor::new(MonitorConfig::default()).unwrap();
        let ev = feed(&mut m, 0.0, "11111111 00000000");
        assert_eq!((m.state(), raised(&ev)), (NotSwimming, vec![AlertKind::Stopped]));
        // Out of view (LOST), then back and swimming: through UNKNOWN, not NOT_SWIMMING.
        m.on_tick(10 * S);
        assert_eq!(m.state(), DiverStateKind::Lost);
        let ev = feed(&mut m, 12.0, "11111111");
        assert_eq!(m.state(), Swimming);
        assert!(ev.iter().any(|e| matches!(e, MonitorEvent::AlertResolved { kind: AlertKind::Stopped, .. })), "{ev:?}");
        // Not acknowledged yet, so still latched; a new stop is a new alert all the same.
        let ev = feed(&mut m, 13.0, "11111111 00000000");
        assert_eq!((m.state(), raised(&ev)), (NotSwimming, vec![AlertKind::Stopped]), "{ev:?}");
        assert_eq!(m.latched_alerts().iter().filter(|a| a.kind == AlertKind::Stopped).count(), 2);
    }

    #[test]
    fn a_diver_never_seen_swimming_is_alarmed_once_the_window_is_full() {
        let mut m = DiverMonitor::new(MonitorConfig::default()).unwrap();
        let ev = feed(&mut m, 0.0, "00000000000000");
        assert_eq!(m.state(), Unknown);
        assert!(raised(&ev).is_empty());
        let ev = feed(&mut m, 1.4, "0");
        assert_eq!(m.state(), NotSwimming);
        assert_eq!(raised(&ev), vec![AlertKind::NeverSwimming]);
    }

    #[test]
    fn oscillating_predictions_never_alarm() {
        let mut m = DiverMonitor::new(MonitorConfig::default()).unwrap();
        let ev = feed(&mut m, 0.0, &"1101".repeat(60));
        assert!(raised(&ev).is_empty(), "{ev:?}");
        assert_eq!(m.state(), Swimming);
        let mut m = DiverMonitor::new(MonitorConfig::default()).unwrap();
        let ev = feed(&mut m, 0.0, &"1100".repeat(60));
        assert!(raised(&ev).is_empty(), "{ev:?}");
    }

    #[test]
    fn alternating_single_predictions_can_alarm_only_where_the_rule_says() {
        // "1010101 0 0101010": before = 4/7 -> 1, after = 3/7 -> 0: the rule fires. A strictly
        // alternating history never does: its two sides always round alike.
        assert_eq!(find_transition(&bits("1010101 0 0101010"), 7, 1, 0), Some(7));
        assert_eq!(find_transition(&bits("0101010 1 0101010"), 7, 1, 0), None);
        assert_eq!(find_transition(&bits("1010101 0 1010101"), 7, 1, 0), None);
        let mut m = DiverMonitor::new(MonitorConfig::default()).unwrap();
        let ev = feed(&mut m, 0.0, &"10".repeat(50));
        assert!(raised(&ev).is_empty(), "{ev:?}");
        assert_eq!(m.state(), Swimming);
    }

    #[test]
    fn losing_the_diver_goes_lost_then_alarms_and_coming_back_resolves() {
        let mut m = DiverMonitor::new(MonitorConfig::default()).unwrap();
        feed(&mut m, 0.0, "11111111");
        assert!(m.on_tick((0.7 + 1.0) as i64 * S).is_empty());
        let ev = m.on_tick(2 * S);
        assert_eq!(m.state(), Lost, "{ev:?}");
        assert_eq!(m.led(), (LedColor::Amber, false));
        assert!(raised(&m.on_tick(5 * S)).is_empty());
        assert_eq!(raised(&m.on_tick(11 * S)), vec![AlertKind::Lost]);
        assert!(raised(&m.on_tick(12 * S)).is_empty(), "latched once");
        let ev = m.on_seen(13 * S);
        assert_eq!(m.state(), Unknown);
        assert!(ev.iter().any(|e| matches!(e, MonitorEvent::AlertResolved { kind: AlertKind::Lost, .. })));
        assert!(m.recent_predictions().is_empty(), "predictions from before the gap are forgotten");
    }

    #[test]
    fn a_pipeline_going_down_makes_seen_divers_stale_until_it_is_back() {
        let mut m = DiverMonitor::new(MonitorConfig::default()).unwrap();
        feed(&mut m, 0.0, "111111111");
        let ev = m.on_pipeline(Some("no heartbeat from features for 1.6 s"), S);
        assert_eq!(m.state(), Stale);
        assert_eq!(raised(&ev), vec![AlertKind::PipelineStale]);
        assert_eq!(m.led().0, LedColor::Amber);
        // Stragglers decide nothing while it is down; it stays one alert.
        assert!(feed(&mut m, 1.0, "0000000000000000").is_empty());
        assert!(raised(&m.on_pipeline(Some("still down"), 2 * S)).is_empty());
        let ev = m.on_pipeline(None, 3 * S);
        assert_eq!(m.state(), Unknown);
        assert!(ev.iter().any(|e| matches!(e, MonitorEvent::AlertResolved { kind: AlertKind::PipelineStale, .. })));
        // A diver never seen is not stale.
        let mut fresh = DiverMonitor::new(MonitorConfig::default()).unwrap();
        assert!(fresh.on_pipeline(Some("down"), S).is_empty());
    }

    #[test]
    fn votes_take_the_majority_of_each_interval() {
        let cfg = MonitorConfig { vote_interval_ns: S / 2, ..Default::default() };
        let mut m = DiverMonitor::new(cfg).unwrap();
        // 0.1 s predictions, 5 per vote: "11011" votes 1, "00100" votes 0.
        feed(&mut m, 0.0, &"11011".repeat(8));
        assert_eq!(m.recent_predictions(), vec![1; 7], "the open interval has not voted yet");
        assert_eq!(m.state(), Swimming);
        let ev = feed(&mut m, 4.0, &"00100".repeat(6));
        assert_eq!(m.state(), Swimming, "8 one votes and 5 zero votes (one open): not yet, {ev:?}");
        let ev = feed(&mut m, 7.0, "0000000000");
        assert_eq!(m.state(), NotSwimming, "8 ones then 7 zeros: {ev:?}");
        // A tie (even count) votes not swimming.
        let mut t = DiverMonitor::new(cfg).unwrap();
        feed(&mut t, 0.0, "1010");
        feed(&mut t, 0.5, "1");
        assert_eq!(t.recent_predictions(), vec![0]);
    }

    #[test]
    fn bad_configurations_are_refused() {
        let bad = MonitorConfig { vote_interval_ns: -1, ..Default::default() };
        assert!(DiverMonitor::new(bad).is_err());
        let bad = MonitorConfig { consistency: ConsistencyConfig { g: 14, delta: 7 }, ..Default::default() };
        assert!(DiverMonitor::new(bad).is_err());
        let bad = MonitorConfig { consistency: ConsistencyConfig { g: 15, delta: 0 }, ..Default::default() };
        assert!(DiverMonitor::new(bad).is_err());
        let bad = MonitorConfig { lost_after_ns: 5 * S, lost_alert_after_ns: S, ..Default::default() };
        assert!(DiverMonitor::new(bad).is_err());
        // Issue 14: a G the history never fills (it kept none of the never-swimming alerts).
        for g in [MAX_G + 1, 1_000_000_000, usize::MAX] {
            let bad = MonitorConfig { consistency: ConsistencyConfig { g, delta: 7 }, ..Default::default() };
            assert_eq!(DiverMonitor::new(bad).err(), Some(MonitorConfigError::TooLong(g)));
        }
        let most = MonitorConfig { consistency: ConsistencyConfig { g: MAX_G, delta: 7 }, ..Default::default() };
        assert!(DiverMonitor::new(most).is_ok());
    }

    fn evidence_monitor() -> DiverMonitor {
        let rule = DecisionRule::Evidence(EvidenceConfig::default());
        DiverMonitor::new(MonitorConfig { rule, ..Default::default() }).unwrap()
    }

    fn feed_p(m: &mut DiverMonitor, start_s: f64, secs_long: f64, p_not: f32) -> Vec<MonitorEvent> {
        let n = (secs_long * 10.0).round() as usize;
        (0..n)
            .flat_map(|i| {
                let t = ((start_s + i as f64 * 0.1) * S as f64) as i64;
                m.on_prediction_p(t, u8::from(p_not < 0.5), p_not)
            })
            .collect()
    }

    #[test]
    fn the_evidence_rule_alarms_on_a_clear_stop_and_not_on_a_short_pause() {
        let mut m = evidence_monitor();
        feed_p(&mut m, 0.0, 30.0, 0.1);
        assert_eq!(m.state(), Swimming);
        // A 1.5 s pause of confident "not swimming" windows: 3 samples of 2.2 nats, under the
        // 11.2-nat threshold of 0.1 alarms an hour.
        let ev = feed_p(&mut m, 30.0, 1.5, 0.9);
        assert!(raised(&ev).is_empty(), "{ev:?}");
        feed_p(&mut m, 31.5, 10.0, 0.1);
        assert_eq!(m.evidence().map(|e| e.stop_statistic()), Some(0.0), "swimming again cleared the evidence");
        // A real stop: alarmed once the evidence reaches the threshold (about 2.5-3 s).
        let ev = feed_p(&mut m, 41.5, 10.0, 0.9);
        assert_eq!(raised(&ev), vec![AlertKind::Stopped], "{ev:?}");
        let at = ev.iter().find_map(|e| if let MonitorEvent::AlertRaised { at_ns, .. } = e { Some(*at_ns) } else { None }).unwrap();
        let after = at as f64 / S as f64 - 41.5;
        assert!((2.0..4.0).contains(&after), "alerted {after} s after the stop");
        assert_eq!(m.state(), NotSwimming);
        // Swimming again resolves the condition; the alert stays latched.
        let ev = feed_p(&mut m, 51.5, 5.0, 0.1);
        assert_eq!(m.state(), Swimming, "{ev:?}");
        assert_eq!(m.latched_alerts().len(), 1);
    }

    #[test]
    fn the_evidence_rule_ignores_uncertain_windows_and_alarms_a_diver_never_seen_swimming() {
        let mut m = evidence_monitor();
        feed_p(&mut m, 0.0, 10.0, 0.1);
        // An hour of predictions that are no evidence either way never alarms.
        let ev = feed_p(&mut m, 10.0, 3600.0, 0.5);
        assert!(raised(&ev).is_empty());
        let mut fresh = evidence_monitor();
        let ev = feed_p(&mut fresh, 0.0, 10.0, 0.95);
        assert_eq!(raised(&ev), vec![AlertKind::NeverSwimming]);
    }

    #[test]
    fn the_paper_rules_report_counts_the_newest_not_swimming_votes_and_the_time_since_moving() {
        let mut m = DiverMonitor::new(MonitorConfig::default()).unwrap();
        let r = m.evidence_report(0);
        assert_eq!((r.rule, r.statistic, r.threshold, r.seconds_since_moving), (EvidenceRule::Paper, 0.0, 4.0, None));
        feed(&mut m, 0.0, "111111111111111");
        // The last swimming prediction ends at 1.4 s.
        let r = m.evidence_report(14 * S / 10);
        assert_eq!((r.statistic, r.seconds_since_moving), (0.0, Some(0.0)));
        // Still: one vote more per prediction, and the seconds grow, up to the alarm.
        let mut last = (0.0, 0.0);
        for (i, l) in bits("0000").into_iter().enumerate() {
            let t = 15 * S / 10 + i as i64 * S / 10;
            let ev = m.on_prediction(t, l);
            let r = m.evidence_report(t);
            let now = (r.statistic, r.seconds_since_moving.unwrap());
            assert!(now.0 > last.0 && now.1 > last.1, "{now:?} after {last:?}");
            last = now;
            assert_eq!(raised(&ev).is_empty(), r.statistic < r.threshold, "the alarm comes as the count reaches it: {r:?}");
        }
        assert_eq!(m.state(), NotSwimming);
        // Staying still keeps the count at delta; the seconds keep growing.
        feed(&mut m, 1.9, &"0".repeat(30));
        let r = m.evidence_report(5 * S);
        assert_eq!(r.statistic, 7.0);
        assert!((r.seconds_since_moving.unwrap() - 3.6).abs() < 1e-9, "{r:?}");
        // Later than the newest prediction, the caller's clock counts too; never negative.
        assert!(m.evidence_report(10 * S).seconds_since_moving.unwrap() > 8.0);
        assert_eq!(m.evidence_report(0).seconds_since_moving, Some(0.0));
    }

    #[test]
    fn the_evidence_rules_report_rises_while_still_and_stays_full_after_the_alarm() {
        let mut m = evidence_monitor();
        let h = EvidenceConfig::default().stop_threshold;
        feed_p(&mut m, 0.0, 30.0, 0.1);
        let r = m.evidence_report(30 * S);
        assert_eq!((r.rule, r.statistic, r.threshold), (EvidenceRule::Evidence, 0.0, h));
        let mut prev = 0.0;
        let mut alarm = None;
        for k in 0..100 {
            let t = 30 * S + k * S / 10;
            let ev = m.on_prediction_p(t, 0, 0.9);
            let r = m.evidence_report(t);
            assert!(r.statistic >= prev, "the statistic only rises while the diver is still: {r:?}");
            prev = r.statistic;
            if !raised(&ev).is_empty() {
                alarm = Some(r);
            }
        }
        let at_alarm = alarm.expect("alarmed within 10 s");
        assert_eq!(at_alarm.statistic, h, "the alarm's report shows the threshold reached: {at_alarm:?}");
        assert!(at_alarm.seconds_since_moving.unwrap() > 2.0);
        // The decision restarted the rule's statistic, not the meter; the seconds grow on.
        let r = m.evidence_report(40 * S);
        assert_eq!(r.statistic, h);
        assert!(r.seconds_since_moving.unwrap() > at_alarm.seconds_since_moving.unwrap());
        assert!((r.seconds_since_moving.unwrap() - (40.0 - 29.9)).abs() < 1e-9, "{r:?}");
        // Swimming again empties it; going out of view forgets it.
        feed_p(&mut m, 40.0, 5.0, 0.1);
        assert_eq!(m.evidence_report(45 * S).statistic, 0.0);
        feed_p(&mut m, 45.0, 3.0, 0.9);
        assert!(m.evidence_report(48 * S).statistic > 0.0);
        m.on_tick(60 * S);
        assert_eq!(m.state(), Lost);
        assert_eq!(m.evidence_report(60 * S).statistic, 0.0);
    }

    #[test]
    fn the_paper_rule_is_unchanged_when_probabilities_are_given() {
        let mut a = DiverMonitor::new(MonitorConfig::default()).unwrap();
        let mut b = DiverMonitor::new(MonitorConfig::default()).unwrap();
        for (i, l) in bits("11111111111111111 0000000000 11").into_iter().enumerate() {
            let t = i as i64 * S / 10;
            assert_eq!(a.on_prediction(t, l), b.on_prediction_p(t, l, if l == 1 { 0.3 } else { 0.6 }));
        }
    }
}
