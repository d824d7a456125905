//! The comparison against aeon on the UEA BasicMotions problem (or any equal-length UEA / UCR
//! classification problem): our native TSF and MiniRocket trained and tested on the archive's
//! split. The `.ts` reader ([`crate::ts`]) and the multi-class windows ([`crate::multiset`])
//! sit below both models and this comparison, so neither model depends on it.

use crate::ModelError;
pub use crate::multiset::{MultiSet, binary_set};
pub use crate::ts::{UeaError, format_ts, parse_ts, read_ts, write_ts};
use std::path::Path;
use std::time::Instant;

/// Accuracy and wall times of one model on a train / test split.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Figures {
    /// Fraction of test cases classified correctly.
    pub accuracy: f64,
    /// Seconds to train on the training cases.
    pub fit_s: f64,
    /// Seconds to predict every test case.
    pub predict_s: f64,
}

/// Trains the native TSF (500 trees, seed 0) and MiniRocket (10 000 features, seed 0) on
/// `dir/BasicMotions_TRAIN.ts` and tests them on `dir/BasicMotions_TEST.ts`, with the values as
/// they are (aeon does not normalise them either) and unweighted classes (aeon's default).
/// Returns `{"tsf": {"accuracy", "fit_s", "predict_s"}, "minirocket": {...}}`, the shape
/// `scripts/uea_basicmotions.py` prints for aeon.
pub fn compare_basicmotions(dir: &Path) -> Result<String, UeaError> {
    compare_problem(dir, "BasicMotions")
}

/// [`compare_basicmotions`] for any equal-length classification problem of the UEA / UCR
/// archive whose `PROBLEM_TRAIN.ts` and `PROBLEM_TEST.ts` are in `dir`.
pub fn compare_problem(dir: &Path, problem: &str) -> Result<String, UeaError> {
    let train = read_ts(&dir.join(format!("{problem}_TRAIN.ts")))?;
    let test = read_ts(&dir.join(format!("{problem}_TEST.ts")))?;
    compare(&train, &test)
}

/// The comparison of [`compare_basicmotions`] on any train / test pair of one problem.
pub fn compare(train: &MultiSet, test: &MultiSet) -> Result<String, UeaError> {
    if train.n != test.n || train.channels != test.channels || train.class_names != test.class_names {
        return Err(UeaError::Mismatch(format!(
            "train is {} x {} with classes {:?}, test {} x {} with classes {:?}",
            train.n, train.channels, train.class_names, test.n, test.channels, test.class_names
        )));
    }
    let opts = crate::TrainOptions { seed: 0, trees: 500, minirocket_features: 10_000, ..Default::default() };
    let uniform = vec![1.0; train.classes()];
    let accuracy = |predict: &mut dyn FnMut(&[f32]) -> Result<usize, ModelError>| -> Result<(f64, f64), ModelError> {
        let start = Instant::now();
        let mut right = 0usize;
        for i in 0..test.len() {
            if predict(test.window(i))? == test.labels[i] {
                right += 1;
            }
        }
        Ok((right as f64 / test.len() as f64, start.elapsed().as_secs_f64()))
    };

    let start = Instant::now();
    let tsf = crate::tsf::train_multiclass(train, &uniform, &opts)?;
    let fit_s = start.elapsed().as_secs_f64();
    let (acc, predict_s) = accuracy(&mut |w| tsf.predict_class(w))?;
    let tsf_figures = Figures { accuracy: acc, fit_s, predict_s };

    let start = Instant::now();
    let rocket = crate::minirocket::train_multiclass(train, &uniform, &opts)?;
    let fit_s = start.elapsed().as_secs_f64();
    // aeon transforms the whole test set at once; batch prediction is the fair comparison.
    let start = Instant::now();
    let predicted = rocket.predict_classes(&test.data, test.len())?;
    let predict_s = start.elapsed().as_secs_f64();
    let right = predicted.iter().zip(&test.labels).filter(|(p, t)| p == t).count();
    let rocket_figures = Figures { accuracy: right as f64 / test.len() as f64, fit_s, predict_s };

    let json = serde_json::json!({ "tsf": tsf_figures, "minirocket": rocket_figures });
    Ok(json.to_string())
}
