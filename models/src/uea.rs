//! Multi-class windows, the sktime/aeon `.ts` reader and the comparison against aeon on the
//! UEA BasicMotions problem.
//!
//! The [`Classifier`](crate::Classifier) trait is binary (swimming / not swimming), but the
//! UEA archive problems that let us check the native models against aeon have more classes
//! (BasicMotions: Standing, Running, Walking, Badminton). [`MultiSet`] carries such data, and
//! the native models train on it (`tsf::train_multiclass`, `minirocket::train_multiclass`);
//! their binary `train` converts a [`WindowSet`] to a two-class [`MultiSet`].

use crate::{CLASS_NAMES, ModelError, WindowSet};
use std::path::{Path, PathBuf};
use std::time::Instant;
use thiserror::Error;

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
            return Err(invalid(format!(
                "{} values for {} windows of {} x {}",
                self.data.len(),
                self.len(),
                self.n,
                self.channels
            )));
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
        return Err(ModelError::Invalid {
            model: model.to_string(),
            what: format!("class weights {weights:?}: need {classes} positive finite values"),
        });
    }
    Ok(())
}

/// Reads a versioned model file: checks `format` and `version` before the body, so that a
/// file of another version is refused with a clear message rather than a serde error.
pub(crate) fn read_model_file(model: &str, path: &Path, format: &str, version: u32) -> Result<serde_json::Value, ModelError> {
    let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io { path: path.to_path_buf(), source })?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| ModelError::Invalid {
        model: model.to_string(),
        what: format!("{}: corrupt model file: {e}", path.display()),
    })?;
    let found_format = value.get("format").and_then(|f| f.as_str()).unwrap_or("");
    if found_format != format {
        return Err(ModelError::Invalid {
            model: model.to_string(),
            what: format!("{}: format `{found_format}`, expected `{format}`", path.display()),
        });
    }
    let found = value.get("version").and_then(|v| v.as_u64()).unwrap_or(0);
    if found != u64::from(version) {
        return Err(ModelError::Version { path: path.to_path_buf(), found: found.min(u64::from(u32::MAX)) as u32, expected: version });
    }
    Ok(value)
}

/// Writes a model file, creating `dir`.
pub(crate) fn write_model_file(dir: &Path, file: &str, value: &impl serde::Serialize) -> Result<(), ModelError> {
    std::fs::create_dir_all(dir).map_err(|source| ModelError::Io { path: dir.to_path_buf(), source })?;
    let path = dir.join(file);
    let text = serde_json::to_string(value).map_err(|e| ModelError::Invalid { model: file.to_string(), what: format!("cannot serialise: {e}") })?;
    std::fs::write(&path, text).map_err(|source| ModelError::Io { path, source })
}

/// Errors of the `.ts` reader and the UEA comparison.
#[derive(Debug, Error)]
pub enum UeaError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// The file is not a `.ts` file this reader understands; `line` counts from 1.
    #[error("{path}:{line}: {what}")]
    Parse { path: PathBuf, line: usize, what: String },
    /// Train and test files do not describe the same problem.
    #[error("{0}")]
    Mismatch(String),
    /// A model failed to train or predict.
    #[error(transparent)]
    Model(#[from] ModelError),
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

/// Parses a `.ts` file (sktime / aeon format) of a classification problem, multivariate or
/// univariate, of equal length and without missing values or time stamps, into time-major
/// windows. Class indices follow the order of the `@classLabel` header.
pub fn read_ts(path: &Path) -> Result<MultiSet, UeaError> {
    let text = std::fs::read_to_string(path).map_err(|source| UeaError::Io { path: path.to_path_buf(), source })?;
    parse_ts(&text, path)
}

/// [`read_ts`] of text already read; `path` only names the source in errors.
pub fn parse_ts(text: &str, path: &Path) -> Result<MultiSet, UeaError> {
    let err = |line: usize, what: String| UeaError::Parse { path: path.to_path_buf(), line, what };
    let mut dimensions: Option<usize> = None;
    let mut series_length: Option<usize> = None;
    let mut class_names: Option<Vec<String>> = None;
    let mut in_data = false;
    let mut set = MultiSet::default();
    let parse_bool = |line: usize, tag: &str, v: Option<&str>| match v.map(str::to_ascii_lowercase).as_deref() {
        Some("true") => Ok(true),
        Some("false") => Ok(false),
        other => Err(err(line, format!("@{tag} needs true or false, got {other:?}"))),
    };
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if !in_data {
            if !line.starts_with('@') {
                return Err(err(line_no, "expected a @header or @data before data lines".into()));
            }
            let mut words = line.split_whitespace();
            let tag = words.next().unwrap_or("").to_ascii_lowercase();
            let value = words.next();
            match tag.as_str() {
                "@problemname" => {}
                "@timestamps" => {
                    if parse_bool(line_no, "timeStamps", value)? {
                        return Err(err(line_no, "time-stamped series are not supported".into()));
                    }
                }
                "@missing" => {
                    // Declared missing values are refused when one is met: the models take
                    // finite windows only.
                    parse_bool(line_no, "missing", value)?;
                }
                "@univariate" => {
                    if parse_bool(line_no, "univariate", value)? {
                        dimensions.get_or_insert(1);
                    }
                }
                "@dimensions" | "@dimension" => {
                    let d = value.and_then(|v| v.parse::<usize>().ok()).filter(|&d| d > 0);
                    dimensions = Some(d.ok_or_else(|| err(line_no, format!("@dimensions needs a positive integer, got {value:?}")))?);
                }
                "@equallength" => {
                    if !parse_bool(line_no, "equalLength", value)? {
                        return Err(err(line_no, "series of unequal length are not supported".into()));
                    }
                }
                "@serieslength" => {
                    let l = value.and_then(|v| v.parse::<usize>().ok()).filter(|&l| l > 0);
                    series_length = Some(l.ok_or_else(|| err(line_no, format!("@seriesLength needs a positive integer, got {value:?}")))?);
                }
                "@classlabel" => {
                    if !parse_bool(line_no, "classLabel", value)? {
                        return Err(err(line_no, "problems without class labels are not supported".into()));
                    }
                    let names: Vec<String> = words.map(str::to_string).collect();
                    if names.is_empty() {
                        return Err(err(line_no, "@classLabel true lists no class".into()));
                    }
                    class_names = Some(names);
                }
                "@targetlabel" => return Err(err(line_no, "regression problems (@targetLabel) are not supported".into())),
                "@data" => {
                    if class_names.is_none() {
                        return Err(err(line_no, "@data before @classLabel".into()));
                    }
                    in_data = true;
                }
                other => return Err(err(line_no, format!("unknown header {other}"))),
            }
            continue;
        }
        let classes = class_names.as_deref().unwrap_or(&[]);
        let fields: Vec<&str> = line.split(':').collect();
        let (label, dims) = match fields.split_last() {
            Some((label, dims)) if !dims.is_empty() => (label.trim(), dims),
            _ => return Err(err(line_no, "a case needs dimensions and a class label separated by `:`".into())),
        };
        let d = *dimensions.get_or_insert(dims.len());
        if dims.len() != d {
            return Err(err(line_no, format!("{} dimensions, expected {d}", dims.len())));
        }
        let mut values: Vec<Vec<f32>> = Vec::with_capacity(d);
        for (k, dim) in dims.iter().enumerate() {
            let mut series = Vec::new();
            for (t, v) in dim.split(',').enumerate() {
                let v = v.trim();
                if v == "?" || v.eq_ignore_ascii_case("nan") {
                    return Err(err(line_no, format!("missing value in dimension {k}, time step {t}: not supported")));
                }
                let x: f32 = v.parse().map_err(|_| err(line_no, format!("dimension {k}, time step {t}: `{v}` is not a number")))?;
                if !x.is_finite() {
                    return Err(err(line_no, format!("dimension {k}, time step {t}: `{v}` is not finite")));
                }
                series.push(x);
            }
            values.push(series);
        }
        let length = *series_length.get_or_insert(values[0].len());
        if let Some((k, s)) = values.iter().enumerate().find(|(_, s)| s.len() != length) {
            return Err(err(line_no, format!("dimension {k} has {} values, expected {length}", s.len())));
        }
        let class = classes
            .iter()
            .position(|c| c == label)
            .ok_or_else(|| err(line_no, format!("class label `{label}` is not declared in @classLabel")))?;
        // Time-major, as every diverwatch window.
        for t in 0..length {
            for series in &values {
                set.data.push(series[t]);
            }
        }
        set.labels.push(class);
    }
    if !in_data {
        return Err(err(text.lines().count(), "no @data section".into()));
    }
    set.n = series_length.unwrap_or(0);
    set.channels = dimensions.unwrap_or(0);
    set.class_names = class_names.unwrap_or_default();
    if set.is_empty() {
        return Err(err(text.lines().count(), "no cases after @data".into()));
    }
    Ok(set)
}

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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const TINY: &str = "# a comment\n@problemName Tiny\n@timeStamps false\n@missing false\n@univariate false\n@dimensions 2\n@equalLength true\n@seriesLength 3\n@classLabel true up down\n@data\n1,2,3:10,20,30:up\n3,2,1:30,20,10:down\n\n0.5,1e1,-2:0,0,0:up\n";

    #[test]
    fn tiny_multivariate_file_becomes_time_major() {
        let set = parse_ts(TINY, Path::new("tiny.ts")).unwrap();
        assert_eq!((set.n, set.channels, set.len()), (3, 2, 3));
        assert_eq!(set.class_names, ["up", "down"]);
        assert_eq!(set.labels, [0, 1, 0]);
        // Time-major: t0 c0, t0 c1, t1 c0, ...
        assert_eq!(set.window(0), [1.0, 10.0, 2.0, 20.0, 3.0, 30.0]);
        assert_eq!(set.window(2), [0.5, 0.0, 10.0, 0.0, -2.0, 0.0]);
    }

    #[test]
    fn univariate_without_dimension_header() {
        let text = "@problemName U\n@univariate true\n@equalLength true\n@classLabel true a b\n@data\n1,2,3,4:a\n4,3,2,1:b\n";
        let set = parse_ts(text, Path::new("u.ts")).unwrap();
        assert_eq!((set.n, set.channels, set.len()), (4, 1, 2));
    }

    fn parse_error(text: &str) -> (usize, String) {
        match parse_ts(text, Path::new("bad.ts")) {
            Err(UeaError::Parse { line, what, .. }) => (line, what),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn malformed_files_name_the_line() {
        let head = "@dimensions 2\n@seriesLength 3\n@classLabel true up down\n@data\n";
        let (line, what) = parse_error(&format!("{head}1,2,3:4,5,6:up\n1,2,3:up\n"));
        assert_eq!(line, 6);
        assert!(what.contains("1 dimensions, expected 2"), "{what}");
        let (line, what) = parse_error(&format!("{head}1,2:4,5:up\n"));
        assert_eq!(line, 5);
        assert!(what.contains("expected 3"), "{what}");
        let (_, what) = parse_error(&format!("{head}1,x,3:4,5,6:up\n"));
        assert!(what.contains("`x` is not a number"), "{what}");
        let (_, what) = parse_error(&format!("{head}1,?,3:4,5,6:up\n"));
        assert!(what.contains("missing value"), "{what}");
        let (_, what) = parse_error(&format!("{head}1,2,3:4,5,6:sideways\n"));
        assert!(what.contains("not declared"), "{what}");
        let (line, what) = parse_error("@timeStamps true\n@classLabel true a\n@data\n");
        assert_eq!(line, 1);
        assert!(what.contains("time-stamped"), "{what}");
        let (_, what) = parse_error("@classLabel true a b\n");
        assert!(what.contains("no @data"), "{what}");
        let (line, _) = parse_error("1,2,3:a\n");
        assert_eq!(line, 1);
        let (_, what) = parse_error("@equalLength false\n");
        assert!(what.contains("unequal length"), "{what}");
    }

    #[test]
    fn missing_file_is_an_io_error() {
        assert!(matches!(read_ts(Path::new("/nonexistent/x.ts")), Err(UeaError::Io { .. })));
    }

    #[test]
    fn balanced_weights_have_mean_one() {
        let set = MultiSet { n: 1, channels: 1, data: vec![0.0; 4], labels: vec![0, 0, 0, 1], class_names: vec!["a".into(), "b".into()] };
        let w = set.balanced_class_weights();
        let mean = (3.0 * w[0] + w[1]) / 4.0;
        assert!((mean - 1.0).abs() < 1e-12 && w[1] > w[0]);
    }
}
