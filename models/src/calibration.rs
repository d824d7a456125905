//! Probability calibration of a classifier (issue 13): temperature scaling fitted on the
//! validation divers, and the figures that show whether it helped (expected calibration error,
//! negative log-likelihood, a reliability table for the diagram).
//!
//! The evidence rule (`diverwatch_core::evidence`) reads each window's probability as a
//! likelihood ratio, so the probabilities must mean what they say: of the windows given
//! p(not swimming) = 0.9, about 90 % must really be not swimming. Networks trained with
//! cross-entropy and early stopping are usually over-confident; one temperature on the logit
//! (Guo et al. 2017) corrects most of it without changing any decision (the argmax is kept).

use serde::{Deserialize, Serialize};

/// Bins of the reliability table and of the expected calibration error.
pub const RELIABILITY_BINS: usize = 10;

/// One bin of p(not swimming).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReliabilityBin {
    pub lo: f64,
    pub hi: f64,
    pub windows: usize,
    /// Mean predicted p(not swimming) of the bin's windows; None for an empty bin (null in the
    /// card: a NaN there was written as null and could not be read back, so calibrating a model
    /// whose validation windows left a bin empty made its card unreadable).
    pub mean_p: Option<f64>,
    /// Fraction of them truly not swimming; None for an empty bin.
    pub observed: Option<f64>,
}

/// How the card's probabilities are calibrated, and what it changed on the validation divers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// `temperature`: p = sigmoid(logit / T) on the logit of p(not swimming).
    pub method: String,
    pub temperature: f64,
    /// The windows it was fitted on (the validation divers of the training split).
    pub windows: usize,
    pub ece_before: f64,
    pub ece_after: f64,
    pub nll_before: f64,
    pub nll_after: f64,
    pub reliability_before: Vec<ReliabilityBin>,
    pub reliability_after: Vec<ReliabilityBin>,
}

impl Calibration {
    /// `p` ([p(not swimming), p(swimming)]) with the temperature applied; the decision (which
    /// class is larger) never changes for T > 0.
    pub fn apply(&self, p: [f32; 2]) -> [f32; 2] {
        scale(p, self.temperature)
    }
}

fn logit_not_swimming(p: [f32; 2]) -> f64 {
    let a = f64::from(p[0]).clamp(1e-7, 1.0);
    let b = f64::from(p[1]).clamp(1e-7, 1.0);
    (a / b).ln()
}

/// [p(not), p(swim)] from a logit of "not swimming" divided by `t`.
fn scale(p: [f32; 2], t: f64) -> [f32; 2] {
    let z = logit_not_swimming(p) / t;
    let q = 1.0 / (1.0 + (-z).exp());
    [q as f32, (1.0 - q) as f32]
}

/// Mean negative log-likelihood of the true labels (1 = swimming) under `p` scaled by `t`.
pub fn nll(probs: &[[f32; 2]], labels: &[u8], t: f64) -> f64 {
    let n = probs.len().min(labels.len());
    if n == 0 {
        return f64::NAN;
    }
    let sum: f64 = probs
        .iter()
        .zip(labels)
        .map(|(&p, &y)| {
            let z = logit_not_swimming(p) / t;
            // -log sigmoid(+-z), computed without overflow.
            let s = if y == 0 { z } else { -z };
            if s > 0.0 { (-s).exp().ln_1p() } else { -s + s.exp().ln_1p() }
        })
        .sum();
    sum / n as f64
}

/// The reliability table of p(not swimming), `bins` equal-width bins (empty bins included).
pub fn reliability(probs: &[[f32; 2]], labels: &[u8], bins: usize) -> Vec<ReliabilityBin> {
    let bins = bins.max(1);
    let mut acc = vec![(0usize, 0.0f64, 0usize); bins];
    for (&p, &y) in probs.iter().zip(labels) {
        let q = f64::from(p[0]).clamp(0.0, 1.0);
        let i = ((q * bins as f64) as usize).min(bins - 1);
        acc[i].0 += 1;
        acc[i].1 += q;
        acc[i].2 += usize::from(y == 0);
    }
    acc.into_iter()
        .enumerate()
        .map(|(i, (n, sum, not))| ReliabilityBin {
            lo: i as f64 / bins as f64,
            hi: (i + 1) as f64 / bins as f64,
            windows: n,
            mean_p: (n > 0).then(|| sum / n as f64),
            observed: (n > 0).then(|| not as f64 / n as f64),
        })
        .collect()
}

/// Expected calibration error of p(not swimming): the window-weighted mean gap between the
/// predicted probability and the observed frequency over the reliability bins.
pub fn ece(table: &[ReliabilityBin]) -> f64 {
    let total: usize = table.iter().map(|b| b.windows).sum();
    if total == 0 {
        return f64::NAN;
    }
    table.iter().filter_map(|b| Some(b.windows as f64 * (b.mean_p? - b.observed?).abs())).sum::<f64>() / total as f64
}

/// The temperature that minimises the NLL on (`probs`, `labels`). The NLL is convex in 1/T, so
/// a golden-section search over 1/T in [0.02, 50] finds it.
pub fn fit_temperature(probs: &[[f32; 2]], labels: &[u8]) -> f64 {
    let f = |inv_t: f64| nll(probs, labels, 1.0 / inv_t);
    let (mut a, mut b) = (0.02f64, 50.0f64);
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..100 {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    2.0 / (a + b)
}

/// Fits temperature scaling on validation windows' raw probabilities and true labels
/// (1 = swimming), with the before / after figures. `None` without windows.
pub fn calibrate(probs: &[[f32; 2]], labels: &[u8]) -> Option<Calibration> {
    let n = probs.len().min(labels.len());
    if n == 0 {
        return None;
    }
    let (probs, labels) = (&probs[..n], &labels[..n]);
    let t = fit_temperature(probs, labels);
    let after: Vec<[f32; 2]> = probs.iter().map(|&p| scale(p, t)).collect();
    let before_table = reliability(probs, labels, RELIABILITY_BINS);
    let after_table = reliability(&after, labels, RELIABILITY_BINS);
    Some(Calibration {
        method: "temperature".to_string(),
        temperature: t,
        windows: n,
        ece_before: ece(&before_table),
        ece_after: ece(&after_table),
        nll_before: nll(probs, labels, 1.0),
        nll_after: nll(probs, labels, t),
        reliability_before: before_table,
        reliability_after: after_table,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Windows whose true logit is z, reported by an over-confident model as 3 z.
    fn overconfident(n: usize, factor: f64) -> (Vec<[f32; 2]>, Vec<u8>) {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut probs = Vec::new();
        let mut labels = Vec::new();
        for _ in 0..n {
            let z: f64 = rng.random_range(-3.0..3.0);
            let p_not = 1.0 / (1.0 + (-z).exp());
            let y = u8::from(rng.random::<f64>() >= p_not);
            let q = 1.0 / (1.0 + (-factor * z).exp());
            probs.push([q as f32, (1.0 - q) as f32]);
            labels.push(y);
        }
        (probs, labels)
    }

    #[test]
    fn an_overconfident_model_gets_its_temperature_back() {
        let (probs, labels) = overconfident(20_000, 3.0);
        let c = calibrate(&probs, &labels).unwrap();
        assert!((c.temperature - 3.0).abs() < 0.25, "T = {}", c.temperature);
        assert!(c.ece_after < c.ece_before / 3.0, "ECE {} -> {}", c.ece_before, c.ece_after);
        assert!(c.nll_after < c.nll_before);
        // A calibrated model stays (about) where it is.
        let (probs, labels) = overconfident(20_000, 1.0);
        let t = fit_temperature(&probs, &labels);
        assert!((t - 1.0).abs() < 0.1, "T = {t}");
    }

    #[test]
    fn scaling_keeps_every_decision() {
        let (probs, _) = overconfident(1000, 2.0);
        let c = calibrate(&probs, &vec![1; 1000]).unwrap();
        for p in probs {
            let q = c.apply(p);
            assert_eq!(p[1] > p[0], q[1] > q[0], "{p:?} -> {q:?}");
            assert!((q[0] + q[1] - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn the_reliability_table_counts_every_window() {
        let probs = [[0.05, 0.95], [0.95, 0.05], [0.96, 0.04], [1.0, 0.0]];
        let labels = [1, 0, 1, 0];
        let t = reliability(&probs, &labels, 10);
        assert_eq!(t.len(), 10);
        assert_eq!(t.iter().map(|b| b.windows).sum::<usize>(), 4);
        assert_eq!(t[0].windows, 1);
        assert_eq!(t[9].windows, 3, "p = 1.0 falls in the last bin");
        assert!((t[9].observed.unwrap() - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!((t[4].mean_p, t[4].observed), (None, None), "an empty bin");
        // ECE: bin 0 gap 0.05 (1 window), bin 9 gap |0.97 - 0.667| (3 windows).
        let want = (0.05 + 3.0 * ((0.95 + 0.96 + 1.0) / 3.0 - 2.0 / 3.0)) / 4.0;
        assert!((ece(&t) - want).abs() < 1e-6, "{} vs {want}", ece(&t));
        assert!(calibrate(&[], &[]).is_none());
    }

    #[test]
    fn a_calibration_with_empty_bins_reads_back_from_json() {
        // Every window sure of one class: eight of the ten bins are empty.
        let probs: Vec<[f32; 2]> = (0..50).map(|i| if i % 2 == 0 { [0.97, 0.03] } else { [0.02, 0.98] }).collect();
        let labels: Vec<u8> = (0..50).map(|i| u8::from(i % 2 == 1)).collect();
        let c = calibrate(&probs, &labels).unwrap();
        assert!(c.reliability_before.iter().any(|b| b.windows == 0));
        let json = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<Calibration>(&json).unwrap(), c, "{json}");
    }
}
