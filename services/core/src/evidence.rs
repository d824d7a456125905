//! An evidence-accumulating decision rule, beside the paper's consistency check (issue 13).
//!
//! The paper's rule votes on stride-1 windows that share 49 of their 50 frames, so its 15 votes
//! are close to one vote. Here each window's calibrated probability becomes a log-likelihood
//! ratio (LLR) of "not swimming" against "swimming"; the LLRs of one sampling interval are
//! averaged into one sample (windows that far apart are much closer to independent), each sample
//! is clipped so that no single window decides alone, and two CUSUM statistics accumulate them:
//! one towards "stopped", one towards "swimming". A statistic that crosses its threshold decides.
//!
//! The stop threshold comes from a false-alarm budget, not from hand tuning: for a CUSUM of true
//! LLRs the mean run length to a false alarm is at least `e^h` samples (Lorden 1971), so
//! `h = ln(samples per hour / alarms per hour)` bounds the false-alarm rate by the budget when
//! the probabilities are calibrated and the samples independent. Neither holds exactly for a
//! real classifier, which is why `diverwatch eval` measures the rate this gives.

use thiserror::Error;

/// Settings of the evidence rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvidenceConfig {
    /// One evidence sample per this interval: the mean LLR of the window predictions in it, ns.
    pub sample_interval_ns: i64,
    /// Each sample's LLR is clipped to +-this, nats: one confident wrong window cannot alarm.
    pub llr_clip: f64,
    /// The stop statistic alarms at this, nats (see [`threshold_for_budget`]).
    pub stop_threshold: f64,
    /// The swimming statistic declares a diver swimming (again) at this, nats. Lower than the
    /// stop threshold: a false "swimming" only delays an alarm that the stop statistic still
    /// raises, a false "stopped" wakes the supervisor.
    pub swim_threshold: f64,
}

/// The false-alarm budget the default stop threshold is set from: alarms per diver-hour of
/// swimming (the goal of issue 13 is below 0.1).
pub const DEFAULT_FALSE_ALARMS_PER_HOUR: f64 = 0.1;

/// The default sampling interval: 0.5 s, a tenth of the 5 s window (measured: windows 0.5 s
/// apart still share 90 % of their frames, so the bound is optimistic; eval says by how much).
pub const DEFAULT_SAMPLE_INTERVAL_NS: i64 = 500_000_000;

/// The default clip of each sample's LLR: 6 nats (a mean p = 0.9975), so that at the default
/// budget (11.2 nats) at least two samples, 1 s of evidence, make an alarm. Why not 3 (p = 0.95),
/// the first choice: a limp diver's windows are surer than a glide's wrongly called ones, and a
/// clip at 3 made both count alike. On the tuning range (seeds 700000-700159, 20.1 swimming
/// diver-hours per path; README, "the operating curve") 6 against 3, at the default budget:
/// observation path median 3.9 s against 4.8 s, no false alarm either way; camera path 4.7 s
/// against 5.2 s, 54 false alarms either way. 10 did no better than 6 there.
pub const DEFAULT_LLR_CLIP: f64 = 6.0;

impl Default for EvidenceConfig {
    fn default() -> Self {
        EvidenceConfig {
            sample_interval_ns: DEFAULT_SAMPLE_INTERVAL_NS,
            llr_clip: DEFAULT_LLR_CLIP,
            stop_threshold: threshold_for_budget(DEFAULT_FALSE_ALARMS_PER_HOUR, DEFAULT_SAMPLE_INTERVAL_NS),
            swim_threshold: 3.0,
        }
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum EvidenceConfigError {
    #[error("evidence rule: the sample interval must be positive, got {0} ns")]
    Interval(i64),
    #[error("evidence rule: {name} must be a finite number > 0, got {value}")]
    NotPositive { name: &'static str, value: f64 },
}

impl EvidenceConfig {
    /// The default settings with the stop threshold set from `alarms_per_hour`.
    pub fn for_budget(alarms_per_hour: f64, sample_interval_ns: i64) -> Result<Self, EvidenceConfigError> {
        let cfg = EvidenceConfig { sample_interval_ns, stop_threshold: threshold_for_budget(alarms_per_hour, sample_interval_ns), ..EvidenceConfig::default() };
        cfg.validate()?;
        Ok(cfg)
    }

    /// These settings with each sample's LLR clipped to +-`llr_clip` nats.
    pub fn with_llr_clip(self, llr_clip: f64) -> Result<Self, EvidenceConfigError> {
        let cfg = EvidenceConfig { llr_clip, ..self };
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), EvidenceConfigError> {
        if self.sample_interval_ns <= 0 {
            return Err(EvidenceConfigError::Interval(self.sample_interval_ns));
        }
        for (name, value) in [("llr_clip", self.llr_clip), ("stop_threshold", self.stop_threshold), ("swim_threshold", self.swim_threshold)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(EvidenceConfigError::NotPositive { name, value });
            }
        }
        Ok(())
    }
}

/// The CUSUM threshold, nats, whose false-alarm rate is at most `alarms_per_hour` for one
/// sample per `sample_interval_ns` of calibrated, independent LLRs (Lorden's bound
/// `ARL0 >= e^h`). NaN for a budget or interval that is not positive.
pub fn threshold_for_budget(alarms_per_hour: f64, sample_interval_ns: i64) -> f64 {
    if alarms_per_hour.is_nan() || alarms_per_hour <= 0.0 || sample_interval_ns <= 0 {
        return f64::NAN;
    }
    let samples_per_hour = 3600e9 / sample_interval_ns as f64;
    (samples_per_hour / alarms_per_hour).ln().max(f64::MIN_POSITIVE)
}

/// Log-likelihood ratio of "not swimming" for a calibrated `p_not_swimming`, nats. The
/// classifiers are trained class-weighted, so their posteriors carry even priors and the
/// posterior odds are the likelihood ratio. Probabilities are kept off 0 and 1 (and NaN reads
/// as no evidence).
pub fn llr_not_swimming(p_not_swimming: f64) -> f64 {
    if p_not_swimming.is_nan() {
        return 0.0;
    }
    let p = p_not_swimming.clamp(1e-6, 1.0 - 1e-6);
    (p / (1.0 - p)).ln()
}

/// One closed evidence sample and the statistics after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvidenceSample {
    /// Start of the sampling interval, ns.
    pub start_ns: i64,
    /// The clipped mean LLR of the interval, nats.
    pub llr: f64,
    /// The stop statistic after this sample, nats.
    pub stop: f64,
    /// The swimming statistic after this sample, nats.
    pub swim: f64,
}

/// The accumulator for one diver. Pure: time is the capture time of each prediction.
#[derive(Debug, Clone)]
pub struct Evidence {
    cfg: EvidenceConfig,
    /// The open interval: (start ns, sum of LLRs, predictions).
    open: Option<(i64, f64, u32)>,
    stop: f64,
    swim: f64,
    /// When the stop statistic last left zero: where the evidence of a stop begins.
    stop_since_ns: Option<i64>,
    /// The newest window whose prediction was "moving" (p(swimming) > 0.5), ns.
    last_moving_ns: Option<i64>,
    /// The stop statistic as the dashboard's meter shows it (see [`Evidence::stop_level`]).
    level: f64,
}

impl Evidence {
    pub fn new(cfg: EvidenceConfig) -> Result<Self, EvidenceConfigError> {
        cfg.validate()?;
        Ok(Evidence { cfg, open: None, stop: 0.0, swim: 0.0, stop_since_ns: None, last_moving_ns: None, level: 0.0 })
    }

    pub fn config(&self) -> &EvidenceConfig {
        &self.cfg
    }

    /// The statistic towards "stopped", nats (0 = no evidence of a stop).
    pub fn stop_statistic(&self) -> f64 {
        self.stop
    }

    /// The statistic towards "swimming", nats.
    pub fn swim_statistic(&self) -> f64 {
        self.swim
    }

    /// When the evidence of the current stop began (the stop statistic's last departure from 0).
    pub fn stop_since_ns(&self) -> Option<i64> {
        self.stop_since_ns
    }

    /// The newest window predicted moving, ns.
    pub fn last_moving_ns(&self) -> Option<i64> {
        self.last_moving_ns
    }

    /// The stop statistic for display, nats: the same CUSUM, but a decision
    /// ([`Evidence::restart`]) does not empty it, so it stays full while a stopped diver stays
    /// still instead of dropping to 0 at the alarm. Capped at the stop threshold: a diver still
    /// for an hour must not need an hour of swimming to empty it. Equal to
    /// `stop_statistic().min(threshold)` until a decision.
    pub fn stop_level(&self) -> f64 {
        self.level
    }

    /// Forget the evidence (after a gap, or the pipeline going down); the time the diver last
    /// moved is kept.
    pub fn reset(&mut self) {
        self.restart();
        self.level = 0.0;
    }

    /// Start the decision statistics afresh after a decision: as [`Evidence::reset`], but the
    /// display level ([`Evidence::stop_level`]) goes on.
    pub fn restart(&mut self) {
        self.open = None;
        self.stop = 0.0;
        self.swim = 0.0;
        self.stop_since_ns = None;
    }

    /// A window prediction ending at `t_ns`. Returns the sample this closes, if any: a sample
    /// closes when a prediction arrives `sample_interval_ns` or more after its interval opened,
    /// and that prediction opens the next interval.
    pub fn push(&mut self, t_ns: i64, p_not_swimming: f64) -> Option<EvidenceSample> {
        let llr = llr_not_swimming(p_not_swimming);
        if p_not_swimming < 0.5 {
            self.last_moving_ns = Some(self.last_moving_ns.map_or(t_ns, |m| m.max(t_ns)));
        }
        match self.open {
            Some((start, sum, n)) if t_ns.saturating_sub(start) < self.cfg.sample_interval_ns => {
                self.open = Some((start, sum + llr, n + 1));
                None
            }
            Some((start, sum, n)) => {
                self.open = Some((t_ns, llr, 1));
                Some(self.add(start, sum / f64::from(n.max(1))))
            }
            None => {
                self.open = Some((t_ns, llr, 1));
                None
            }
        }
    }

    fn add(&mut self, start_ns: i64, mean_llr: f64) -> EvidenceSample {
        let c = self.cfg.llr_clip;
        let llr = mean_llr.clamp(-c, c);
        let was_zero = self.stop <= 0.0;
        self.stop = (self.stop + llr).max(0.0);
        if self.stop <= 0.0 {
            self.stop_since_ns = None;
        } else if was_zero {
            self.stop_since_ns = Some(start_ns);
        }
        self.swim = (self.swim - llr).max(0.0);
        self.level = (self.level + llr).clamp(0.0, self.cfg.stop_threshold);
        EvidenceSample { start_ns, llr, stop: self.stop, swim: self.swim }
    }

    /// The stop statistic has reached its threshold.
    pub fn stopped(&self) -> bool {
        self.stop >= self.cfg.stop_threshold
    }

    /// The swimming statistic has reached its threshold.
    pub fn swimming(&self) -> bool {
        self.swim >= self.cfg.swim_threshold
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const MS: i64 = 1_000_000;

    #[test]
    fn the_threshold_follows_the_budget() {
        // 0.5 s samples: 7200 an hour; 0.1 alarms an hour -> e^h = 72 000.
        let h = threshold_for_budget(0.1, 500 * MS);
        assert!((h - 72_000f64.ln()).abs() < 1e-12, "{h}");
        assert!(threshold_for_budget(0.01, 500 * MS) > h, "a smaller budget needs more evidence");
        assert!(threshold_for_budget(0.0, 500 * MS).is_nan());
        assert!(threshold_for_budget(0.1, 0).is_nan());
        assert!(EvidenceConfig::for_budget(-1.0, 500 * MS).is_err());
        assert!(EvidenceConfig::for_budget(0.1, 0).is_err());
    }

    #[test]
    fn llrs_are_finite_and_signed() {
        assert_eq!(llr_not_swimming(0.5), 0.0);
        assert!(llr_not_swimming(0.9) > 2.0);
        assert!(llr_not_swimming(0.1) < -2.0);
        assert!(llr_not_swimming(1.0).is_finite() && llr_not_swimming(0.0).is_finite());
        assert_eq!(llr_not_swimming(f64::NAN), 0.0);
    }

    /// Predictions every 0.1 s with a fixed probability: the sample count until the stop
    /// statistic crosses is exactly ceil(h / llr).
    #[test]
    fn a_clear_stop_crosses_after_h_over_llr_samples() {
        let cfg = EvidenceConfig::default();
        let mut e = Evidence::new(cfg).unwrap();
        for k in 0..300 {
            e.push(k * 100 * MS, 0.05);
        }
        assert_eq!(e.stop_statistic(), 0.0, "30 s of swimming leaves no evidence of a stop");
        assert!(e.swimming());
        let llr = llr_not_swimming(0.95);
        let need = (cfg.stop_threshold / llr).ceil() as i64;
        let mut samples = 0;
        let mut k = 300;
        while !e.stopped() {
            if e.push(k * 100 * MS, 0.95).is_some() {
                samples += 1;
            }
            k += 1;
            assert!(k < 10_000, "never crossed");
        }
        // The first sample after the change still holds the last swimming interval.
        assert_eq!(samples, need + 1, "h = {}, llr = {llr}", cfg.stop_threshold);
        assert_eq!(e.stop_since_ns(), Some(300 * 100 * MS), "the evidence starts at the change");
        assert_eq!(e.last_moving_ns(), Some(299 * 100 * MS));
        e.reset();
        assert_eq!((e.stop_statistic(), e.swim_statistic(), e.stop_since_ns()), (0.0, 0.0, None));
    }

    #[test]
    fn the_display_level_survives_a_decision_and_empties_when_swimming_again() {
        let cfg = EvidenceConfig::default();
        let h = cfg.stop_threshold;
        let mut e = Evidence::new(cfg).unwrap();
        let mut k = 0;
        let mut push = |e: &mut Evidence, p: f64, secs: i64| {
            for _ in 0..secs * 10 {
                e.push(k * 100 * MS, p);
                k += 1;
            }
        };
        push(&mut e, 0.05, 10);
        assert_eq!(e.stop_level(), 0.0);
        // Still: the level follows the statistic up to the threshold.
        push(&mut e, 0.95, 2);
        assert!(e.stop_level() > 0.0 && e.stop_level() < h);
        assert_eq!(e.stop_level(), e.stop_statistic());
        push(&mut e, 0.95, 10);
        assert!(e.stopped());
        assert_eq!(e.stop_level(), h, "capped at the threshold");
        // The decision restarts the statistic, not the level.
        e.restart();
        assert_eq!((e.stop_statistic(), e.stop_level()), (0.0, h));
        push(&mut e, 0.95, 60);
        assert_eq!(e.stop_level(), h, "a minute still keeps it full");
        // Swimming again empties it in about h / clip samples, not a minute.
        push(&mut e, 0.05, 4);
        assert_eq!(e.stop_level(), 0.0);
        push(&mut e, 0.95, 2);
        e.reset();
        assert_eq!(e.stop_level(), 0.0, "a gap forgets it");
    }

    #[test]
    fn one_confident_window_cannot_alarm_alone() {
        let cfg = EvidenceConfig { stop_threshold: 5.0, ..EvidenceConfig::default() };
        let mut e = Evidence::new(cfg).unwrap();
        // A swimming diver with one window of p = 1 - 1e-9 every 2 s: clipped, then cancelled
        // by the swimming windows of its own interval.
        for k in 0..1000 {
            let p = if k % 20 == 0 { 1.0 - 1e-9 } else { 0.2 };
            e.push(k * 100 * MS, p);
            assert!(!e.stopped(), "alarmed at window {k}: {}", e.stop_statistic());
        }
    }

    /// Monte Carlo of the bound: calibrated, independent LLRs under "swimming" (Gaussian with
    /// mean -m and variance 2m, so that E[e^llr] = 1 as for any true likelihood ratio). The
    /// false alarms per hour, restarting after each, stay under the budget; with the threshold
    /// halved, they do not (so the test can fail).
    #[test]
    fn calibrated_independent_evidence_keeps_the_false_alarm_budget() {
        let budget = 20.0; // per hour: large, so that an hour of samples shows alarms at all
        let interval = 500 * MS;
        let run = |h: f64| {
            let cfg = EvidenceConfig { stop_threshold: h, llr_clip: 50.0, ..EvidenceConfig::default() };
            let mut e = Evidence::new(cfg).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let m = 0.5f64;
            let normal = Normal::new(-m, (2.0 * m).sqrt()).unwrap();
            let hours = 20.0;
            let samples = (hours * 3600e9 / interval as f64) as i64;
            let mut alarms = 0;
            for k in 0..=samples {
                // One prediction per interval carries the sample's LLR as its probability.
                let llr: f64 = normal.sample(&mut rng);
                let p = 1.0 / (1.0 + (-llr).exp());
                e.push(k * interval, p);
                if e.stopped() {
                    alarms += 1;
                    e.reset();
                    e.push(k * interval, p);
                }
            }
            alarms as f64 / hours
        };
        let h = threshold_for_budget(budget, interval);
        let rate = run(h);
        assert!(rate <= budget, "{rate} alarms per hour over the budget {budget} at h = {h}");
        let loose = run(h / 2.0);
        assert!(loose > budget, "half the threshold should break the budget: {loose}");
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(Evidence::new(EvidenceConfig { sample_interval_ns: 0, ..Default::default() }).is_err());
        assert!(Evidence::new(EvidenceConfig { llr_clip: f64::NAN, ..Default::default() }).is_err());
        assert!(Evidence::new(EvidenceConfig { swim_threshold: -1.0, ..Default::default() }).is_err());
    }

    #[test]
    fn extreme_times_do_not_panic() {
        let mut e = Evidence::new(EvidenceConfig::default()).unwrap();
        for t in [i64::MIN, 0, i64::MAX, i64::MIN, -5, i64::MAX] {
            e.push(t, 0.9);
        }
    }
}
