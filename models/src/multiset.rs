//! Labelled windows of any number of classes, and the checks every native model makes of its
//! training set and of each window it is asked to classify.
//!
//! The [`Classifier`](crate::Classifier) trait is binary (swimming / not swimming), but the
//! UEA archive problems that let us check the native models against aeon have more classes
//! (BasicMotions: Standing, Running, Walking, Badminton). [`MultiSet`] carries such data, and
//! the native models train on it (`tsf::train_multiclass`, `minirocket::train_multiclass`);
//! their binary `train` converts a [`WindowSet`] to a two-class [`MultiSet`] ([`binary_set`]).

use crate::{CLASS_NAMES, ModelError, WindowSet};

/// Labelled windows of `classes()` classes, each `n x channels` values, time-major
/// (value of time step `t`, channel `c` at `t * channels + c`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MultiSet {
    /// Time steps per window.
    pub n: usize,
    /// Channels per time step.
    pub channels: usize,
    /// `len() x n x channels` values.
    pub data: Vec<f32>,
    /// Class index of each window, `< class_names.len()`.
    pub labels: Vec<usize>,
    /// Class names, in index order.
    pub class_names: Vec<String>,
}

impl MultiSet {
    /// Number of windows.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// True when there are no windows.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// Number of classes (declared, whether or not each occurs).
    pub fn classes(&self) -> usize {
        self.class_names.len()
    }

    /// Window `i`, `n x channels` values, time-major.
    pub fn window(&self, i: usize) -> &[f32] {
        let size = self.n * self.channels;
        &self.data[i * size..(i + 1) * size]
    }

    /// The binary set as a two-class one (label 0 = not swimming, 1 = swimming).
    pub fn from_window_set(set: &WindowSet) -> MultiSet {
        MultiSet {
            n: set.n,
            channels: set.channels,
            data: set.data.clone(),
            labels: set.labels.iter().map(|&l| usize::from(l != 0)).collect(),
            class_names: CLASS_NAMES.iter().map(|s| s.to_string()).collect(),
        }
    }

    /// Weights per class inversely proportional to their frequency (mean weight 1 over the
    /// windows); a class that does not occur gets weight 1.
    pub fn balanced_class_weights(&self) -> Vec<f64> {
        let k = self.classes();
        let mut counts = vec![0usize; k];
        for &l in &self.labels {
            if l < k {
                counts[l] += 1;
            }
        }
        let present = counts.iter().filter(|&&c| c > 0).count().max(1) as f64;
        counts.iter().map(|&c| if c == 0 { 1.0 } else { self.len() as f64 / (present * c as f64) }).collect()
    }

    /// Refuses a set a model cannot train on: inconsistent sizes, labels out of range,
    /// fewer than two classes present, non-finite values.
    pub(crate) fn validate(&self, model: &str) -> Result<(), ModelError> {
        let invalid = |what: String| ModelError::Invalid { model: model.to_string(), what };
        if self.n == 0 || self.channels == 0 {
            return Err(invalid(format!("windows of {} x {} values", self.n, self.channels)));
        }
        if self.is_empty() {
            return Err(invalid("no training windows".into()));
        }
        if self.data.len() != self.len() * self.n * self.channels {
            return Err(invalid(format!("{} values for {} windows of {} x {}", self.data.len(), self.len(), self.n, self.channels)));
        }
        if let Some(&bad) = self.labels.iter().find(|&&l| l >= self.classes()) {
            return Err(invalid(format!("label {bad} but only {} classes", self.classes())));
        }
        let mut seen = vec![false; self.classes()];
        for &l in &self.labels {
            seen[l] = true;
        }
        if seen.iter().filter(|&&s| s).count() < 2 {
            return Err(invalid("training windows of fewer than two classes".into()));
        }
        if let Some(index) = self.data.iter().position(|v| !v.is_finite()) {
            let size = self.n * self.channels;
            return Err(invalid(format!("training window {} holds a non-finite value", index / size)));
        }
        Ok(())
    }
}

/// Checks one window's size and values before prediction.
pub(crate) fn check_window(model: &str, n: usize, channels: usize, window: &[f32]) -> Result<(), ModelError> {
    if window.len() != n * channels {
        return Err(ModelError::Shape { model: model.to_string(), n, channels, got: window.len() });
    }
    if let Some(index) = window.iter().position(|v| !v.is_finite()) {
        return Err(ModelError::NonFinite { model: model.to_string(), index });
    }
    Ok(())
}

/// Checks class weights against a set's classes.
pub(crate) fn check_class_weights(model: &str, weights: &[f64], classes: usize) -> Result<(), ModelError> {
    if weights.len() != classes || weights.iter().any(|w| !w.is_finite() || *w <= 0.0) {
        return Err(ModelError::Invalid { model: model.to_string(), what: format!("class weights {weights:?}: need {classes} positive finite values") });
    }
    Ok(())
}

/// The binary training set of a native model: `train` as a two-class [`MultiSet`] with the
/// options' class weights, after checking that `validation` (unused by the native models, which
/// do not stop early) has the same window shape.
pub fn binary_set(
    model: &str,
    train: &crate::WindowSet,
    validation: Option<&crate::WindowSet>,
    opts: &crate::TrainOptions,
) -> Result<(MultiSet, Vec<f64>), crate::ModelError> {
    if let Some(v) = validation
        && (v.n, v.channels) != (train.n, train.channels)
    {
        return Err(crate::ModelError::Invalid {
            model: model.into(),
            what: format!("validation windows {} x {}, training {} x {}", v.n, v.channels, train.n, train.channels),
        });
    }
    let weights = opts.class_weights.iter().map(|&w| f64::from(w)).collect();
    Ok((MultiSet::from_window_set(train), weights))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn balanced_weights_have_mean_one() {
        let set = MultiSet { n: 1, channels: 1, data: vec![0.0; 4], labels: vec![0, 0, 0, 1], class_names: vec!["a".into(), "b".into()] };
        let w = set.balanced_class_weights();
        let mean = (3.0 * w[0] + w[1]) / 4.0;
        assert!((mean - 1.0).abs() < 1e-12 && w[1] > w[0]);
    }
}
