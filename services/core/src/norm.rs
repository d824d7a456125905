//! Normalisation with statistics of the training set, per channel (SPEC section 5). The
//! reference z-scored every window on its own, erasing motion amplitude, the very cue for
//! "not moving"; that survives only as [`zscore_per_window`], for comparison.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Standard deviations below this are treated as this (a constant channel).
const MIN_STD: f64 = 1e-6;

/// Per-channel mean and standard deviation of a training set. Travels inside a model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NormStats {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

#[derive(Debug, Error, PartialEq)]
pub enum NormError {
    #[error("normalisation: the statistics have {expected} channels but the window has {got}")]
    Channels { expected: usize, got: usize },
    #[error("normalisation: a window of {len} values is not a whole number of {channels}-channel rows")]
    Ragged { len: usize, channels: usize },
    #[error("normalisation: no training windows to fit statistics on")]
    Empty,
    #[error("normalisation: the window holds a non-finite value at index {0}")]
    NonFinite(usize),
}

impl NormStats {
    /// Fits statistics on time-major windows of `channels` channels.
    pub fn fit<'a>(windows: impl IntoIterator<Item = &'a [f32]>, channels: usize) -> Result<Self, NormError> {
        let (mut sum, mut sq, mut n) = (vec![0.0f64; channels], vec![0.0f64; channels], 0usize);
        for w in windows {
            if channels == 0 || w.len() % channels != 0 {
                return Err(NormError::Ragged { len: w.len(), channels });
            }
            for row in w.chunks_exact(channels) {
                for (c, &v) in row.iter().enumerate() {
                    sum[c] += v as f64;
                    sq[c] += v as f64 * v as f64;
                }
                n += 1;
            }
        }
        if n == 0 {
            return Err(NormError::Empty);
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n as f64).collect();
        let std = sq.iter().zip(&mean).map(|(q, m)| (q / n as f64 - m * m).max(0.0).sqrt().max(MIN_STD)).collect();
        Ok(NormStats { mean, std })
    }

    pub fn channels(&self) -> usize {
        self.mean.len()
    }

    /// Normalises a time-major window in place.
    pub fn apply(&self, window: &mut [f32]) -> Result<(), NormError> {
        let channels = self.channels();
        if channels == 0 || !window.len().is_multiple_of(channels) {
            return Err(NormError::Ragged { len: window.len(), channels });
        }
        if let Some(i) = window.iter().position(|v| !v.is_finite()) {
            return Err(NormError::NonFinite(i));
        }
        for row in window.chunks_exact_mut(channels) {
            for (c, v) in row.iter_mut().enumerate() {
                *v = ((*v as f64 - self.mean[c]) / self.std[c].max(MIN_STD)) as f32;
            }
        }
        Ok(())
    }

    /// Checks that a window of `channels` channels fits these statistics.
    pub fn check_channels(&self, channels: usize) -> Result<(), NormError> {
        if channels != self.channels() {
            return Err(NormError::Channels { expected: self.channels(), got: channels });
        }
        Ok(())
    }
}

/// The reference's per-window z-score, kept only to compare against.
pub fn zscore_per_window(window: &mut [f32], channels: usize) -> Result<(), NormError> {
    let stats = NormStats::fit([&*window], channels)?;
    stats.apply(window)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fitted_statistics_make_the_training_set_zero_mean_unit_variance() {
        let w1: Vec<f32> = (0..20).map(|i| if i % 2 == 0 { i as f32 } else { 5.0 }).collect();
        let w2: Vec<f32> = (0..20).map(|i| if i % 2 == 0 { -(i as f32) } else { 5.0 }).collect();
        let stats = NormStats::fit([&w1[..], &w2[..]], 2).unwrap();
        assert!((stats.mean[1] - 5.0).abs() < 1e-12);
        assert_eq!(stats.std[1], MIN_STD, "constant channel floored");
        let mut all: Vec<f32> = w1.iter().chain(&w2).copied().collect();
        stats.apply(&mut all).unwrap();
        let c0: Vec<f64> = all.iter().step_by(2).map(|&v| v as f64).collect();
        let mean = c0.iter().sum::<f64>() / c0.len() as f64;
        let var = c0.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / c0.len() as f64;
        assert!(mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-5, "{mean} {var}");
    }

    #[test]
    fn per_window_zscore_erases_amplitude_and_train_statistics_keep_it() {
        // A still window and a moving one with the same shape: the per-window z-score makes
        // them identical, which is why the reference could not see "not moving".
        let moving: Vec<f32> = (0..50).map(|i| 3.0 * (i as f32 * 0.7).sin()).collect();
        let still: Vec<f32> = moving.iter().map(|v| v * 0.01).collect();
        let (mut a, mut b) = (moving.clone(), still.clone());
        zscore_per_window(&mut a, 1).unwrap();
        zscore_per_window(&mut b, 1).unwrap();
        assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-3));
        let stats = NormStats::fit([&moving[..]], 1).unwrap();
        let (mut a, mut b) = (moving, still);
        stats.apply(&mut a).unwrap();
        stats.apply(&mut b).unwrap();
        let energy = |w: &[f32]| w.iter().map(|v| v * v).sum::<f32>();
        assert!(energy(&a) > 100.0 * energy(&b));
    }

    #[test]
    fn bad_windows_are_errors() {
        let stats = NormStats { mean: vec![0.0; 3], std: vec![1.0; 3] };
        assert_eq!(stats.apply(&mut [0.0; 4]), Err(NormError::Ragged { len: 4, channels: 3 }));
        assert_eq!(stats.apply(&mut [0.0, f32::NAN, 0.0]), Err(NormError::NonFinite(1)));
        assert_eq!(stats.check_channels(33), Err(NormError::Channels { expected: 3, got: 33 }));
        assert_eq!(NormStats::fit(std::iter::empty::<&[f32]>(), 3), Err(NormError::Empty));
    }
}
