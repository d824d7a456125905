//! Accuracy, balanced accuracy and per-class recall: the paper reported accuracy only, and the
//! reference's best model recalled 43 % of the "not moving" windows, the class that matters.

use serde::{Deserialize, Serialize};

/// Binary classification metrics; label 1 = swimming, 0 = not swimming.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub n: usize,
    pub accuracy: f64,
    pub balanced_accuracy: f64,
    pub recall_not_swimming: f64,
    pub recall_swimming: f64,
}

impl Metrics {
    /// Metrics of `predicted` against `truth` (equal lengths). A class absent from the truth
    /// has recall NaN and is left out of the balanced accuracy.
    pub fn compute(truth: &[u8], predicted: &[u8]) -> Metrics {
        let n = truth.len().min(predicted.len());
        let mut c = [[0usize; 2]; 2]; // c[truth][predicted]
        for (&t, &p) in truth.iter().zip(predicted) {
            c[usize::from(t != 0)][usize::from(p != 0)] += 1;
        }
        let recall = |k: usize| {
            let total = c[k][0] + c[k][1];
            if total == 0 { f64::NAN } else { c[k][k] as f64 / total as f64 }
        };
        let (r0, r1) = (recall(0), recall(1));
        let present: Vec<f64> = [r0, r1].into_iter().filter(|r| !r.is_nan()).collect();
        Metrics {
            n,
            accuracy: if n == 0 { f64::NAN } else { (c[0][0] + c[1][1]) as f64 / n as f64 },
            balanced_accuracy: if present.is_empty() { f64::NAN } else { present.iter().sum::<f64>() / present.len() as f64 },
            recall_not_swimming: r0,
            recall_swimming: r1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_worked_confusion() {
        // truth: 6 swimming, 4 not; predicted: 5/6 swimming right, 1/4 not-swimming right.
        let truth = [1, 1, 1, 1, 1, 1, 0, 0, 0, 0];
        let pred = [1, 1, 1, 1, 1, 0, 0, 1, 1, 1];
        let m = Metrics::compute(&truth, &pred);
        assert!((m.accuracy - 0.6).abs() < 1e-12);
        assert!((m.recall_swimming - 5.0 / 6.0).abs() < 1e-12);
        assert!((m.recall_not_swimming - 0.25).abs() < 1e-12);
        assert!((m.balanced_accuracy - (5.0 / 6.0 + 0.25) / 2.0).abs() < 1e-12);
    }

    #[test]
    fn an_absent_class_is_nan_not_a_perfect_score() {
        let m = Metrics::compute(&[1, 1], &[1, 0]);
        assert!(m.recall_not_swimming.is_nan());
        assert!((m.balanced_accuracy - 0.5).abs() < 1e-12);
    }
}
