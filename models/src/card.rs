//! The model card: everything needed to feed a model correctly travels with it.

use diverwatch_core::norm::NormStats;
use diverwatch_proto::{FeatureLayout, LifterIdentity, PoseSource};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Version of the model directory format; loading another version is refused.
pub const FORMAT_VERSION: u32 = 1;
/// File name of the card inside a model directory.
pub const CARD_FILE: &str = "card.json";

#[derive(Debug, Error)]
pub enum ModelError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a model card: {source}")]
    Card { path: PathBuf, source: serde_json::Error },
    #[error("{path}: not written: the card would not read back ({source})")]
    Unreadable { path: PathBuf, source: serde_json::Error },
    #[error("{path}: model format version {found}, this build reads version {expected}: retrain or use a matching diverwatch")]
    Version { path: PathBuf, found: u32, expected: u32 },
    #[error("model `{model}` expects {expected} windows but got {got}")]
    Layout { model: String, expected: String, got: String },
    #[error("model `{model}`: window has {got} values, expected {n} x {channels} = {}", n * channels)]
    Shape { model: String, n: usize, channels: usize, got: usize },
    #[error("model `{model}`: window holds a non-finite value at index {index}")]
    NonFinite { model: String, index: usize },
    #[error("model `{model}`: {what}")]
    Invalid { model: String, what: String },
}

/// Where the training data came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingData {
    /// Synthetic (the simulator) or real measurements.
    pub synthetic: bool,
    pub datasets: Vec<String>,
    /// How train / validation / test were split (by recording and diver, never by window).
    pub split: String,
    pub train_windows: usize,
    pub validation_windows: usize,
    pub seed: u64,
    /// Seed of the split by diver when it is not `seed` (`train --split-seed`: training seeds
    /// compared on one split). Absent: `seed` made the split (and cards from before the field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split_seed: Option<u64>,
    /// Which 3D poses the training windows were computed from (the datasets' sources). The
    /// camera path feeds lifted poses, which move differently from the simulator's observation
    /// model: a model trained on one is warned about when fed the other. Empty: not recorded
    /// (cards from before the field).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pose_sources: Vec<PoseSource>,
    /// The lifters that made the lifted training windows (`dataset --lifter`): the camera path
    /// is warned about when it lifts with another one. Empty: none recorded (observed poses,
    /// or cards from before the field).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lifters: Vec<LifterIdentity>,
}

impl TrainingData {
    /// The seed that split the divers into training and validation.
    pub fn split_seed(&self) -> u64 {
        self.split_seed.unwrap_or(self.seed)
    }
}

/// Describes one trained model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    pub format_version: u32,
    /// Architecture name: tsf, minirocket, cnn, cnn_cw, cnn_lstm_dn, cnn_lstm_lw, transformer.
    pub model: String,
    pub layout: FeatureLayout,
    pub channels: Vec<String>,
    pub dt: f64,
    pub n: usize,
    pub normalization: NormStats,
    pub class_names: Vec<String>,
    pub training: TrainingData,
    /// Metric name -> value on the validation (and, where run, test) divers. NaN (a class the
    /// validation divers never show has no recall) is written as null and read back as NaN.
    #[serde(deserialize_with = "null_as_nan")]
    pub metrics: BTreeMap<String, f64>,
    /// Architecture settings, as trained.
    pub hyperparameters: BTreeMap<String, serde_json::Value>,
    /// Probability calibration fitted on the validation divers (`diverwatch calibrate`); the
    /// served probabilities are the calibrated ones. Absent: the raw probabilities are served.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<crate::calibration::Calibration>,
}

impl ModelCard {
    /// Reads `dir/card.json`, refusing other format versions.
    pub fn load(dir: &Path) -> Result<Self, ModelError> {
        let path = dir.join(CARD_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| ModelError::Io { path: path.clone(), source })?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|source| ModelError::Card { path: path.clone(), source })?;
        let found = v.get("format_version").and_then(|x| x.as_u64()).unwrap_or(0) as u32;
        if found != FORMAT_VERSION {
            return Err(ModelError::Version { path, found, expected: FORMAT_VERSION });
        }
        serde_json::from_value(v).map_err(|source| ModelError::Card { path, source })
    }

    /// Writes `dir/card.json`. A card that would not read back (JSON has no NaN: serde writes
    /// it as null, which no f64 field but the metrics accepts) is refused rather than written,
    /// so that no model is left behind that nothing can load.
    pub fn save(&self, dir: &Path) -> Result<(), ModelError> {
        let path = dir.join(CARD_FILE);
        std::fs::create_dir_all(dir).map_err(|source| ModelError::Io { path: dir.into(), source })?;
        let text = serde_json::to_string_pretty(self).map_err(|source| ModelError::Card { path: path.clone(), source })?;
        if let Err(source) = serde_json::from_str::<ModelCard>(&text) {
            return Err(ModelError::Unreadable { path, source });
        }
        std::fs::write(&path, text).map_err(|source| ModelError::Io { path, source })
    }

    /// A warning when this model was trained on other poses than `fed` (the path a chain runs:
    /// lifted on the camera path, the simulator's observation model in `eval` without a lifter).
    /// None when the card does not say, or when it includes `fed`.
    pub fn pose_source_warning(&self, fed: PoseSource) -> Option<String> {
        if self.training.pose_sources.is_empty() || self.training.pose_sources.contains(&fed) {
            return None;
        }
        let trained: Vec<&str> = self.training.pose_sources.iter().map(|s| pose_source_name(*s)).collect();
        Some(format!(
            "model `{}` was trained on {} poses but is fed {} poses: expect worse figures than its card's (train it on this path's poses, e.g. `dataset --lifter`)",
            self.model,
            trained.join(" + "),
            pose_source_name(fed)
        ))
    }

    /// A warning when this model's lifted training windows came from other lifters than `fed`
    /// (compared by the ONNX file's SHA-256; the swap guard is not compared, since it changes a
    /// few frames in a thousand). None when the card names no lifter, or names `fed`'s.
    pub fn lifter_warning(&self, fed: &LifterIdentity) -> Option<String> {
        if self.training.lifters.is_empty() || self.training.lifters.iter().any(|l| l.sha256 == fed.sha256) {
            return None;
        }
        let short = |l: &LifterIdentity| format!("{} (sha256 {})", l.model, l.sha256.get(..12).unwrap_or(&l.sha256));
        let trained: Vec<String> = self.training.lifters.iter().map(short).collect();
        Some(format!(
            "model `{}` was trained on poses lifted by {} but is fed poses lifted by {}: expect other figures than its card's (train it on this lifter's poses: `dataset --lifter`)",
            self.model,
            trained.join(" + "),
            short(fed)
        ))
    }

    /// Refuses windows of another layout or length.
    pub fn check_input(&self, layout: FeatureLayout, n: usize) -> Result<(), ModelError> {
        if layout != self.layout || n != self.n {
            return Err(ModelError::Layout {
                model: self.model.clone(),
                expected: format!("{} x {} ({})", self.n, self.layout.channels(), self.layout.name()),
                got: format!("{} x {} ({})", n, layout.channels(), layout.name()),
            });
        }
        Ok(())
    }

    /// Checks a window's size and values.
    pub fn check_window(&self, window: &[f32]) -> Result<(), ModelError> {
        let channels = self.layout.channels();
        if window.len() != self.n * channels {
            return Err(ModelError::Shape { model: self.model.clone(), n: self.n, channels, got: window.len() });
        }
        if let Some(index) = window.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite { model: self.model.clone(), index });
        }
        Ok(())
    }
}

/// The snake-case name a pose source has in messages and cards.
pub fn pose_source_name(s: PoseSource) -> &'static str {
    match s {
        PoseSource::Truth => "truth",
        PoseSource::Lifted => "lifted",
        PoseSource::SimulatedObservation => "simulated_observation",
    }
}

/// The metrics map with null values read as NaN (what serde writes a NaN as).
fn null_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<BTreeMap<String, f64>, D::Error> {
    let map = BTreeMap::<String, Option<f64>>::deserialize(d)?;
    Ok(map.into_iter().map(|(k, v)| (k, v.unwrap_or(f64::NAN))).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped_card() -> ModelCard {
        let dir = Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR")).join("default/cnn_cw-trans");
        ModelCard::load(&dir).expect("the shipped card loads")
    }

    #[test]
    fn a_card_warns_only_when_fed_poses_it_was_not_trained_on() {
        let mut card = shipped_card();
        // Cards from before the field say nothing, so nothing is warned about.
        card.training.pose_sources.clear();
        assert_eq!(card.pose_source_warning(PoseSource::Lifted), None);
        card.training.pose_sources = vec![PoseSource::SimulatedObservation];
        assert_eq!(card.pose_source_warning(PoseSource::SimulatedObservation), None);
        let w = card.pose_source_warning(PoseSource::Lifted).expect("a warning");
        assert!(w.contains("trained on simulated_observation poses but is fed lifted poses"), "{w}");
        card.training.pose_sources.push(PoseSource::Lifted);
        assert_eq!(card.pose_source_warning(PoseSource::Lifted), None);
        // The field round-trips and is left out when empty.
        let text = serde_json::to_string(&card).unwrap();
        assert!(text.contains(r#""pose_sources":["simulated_observation","lifted"]"#), "{text}");
        card.training.pose_sources.clear();
        assert!(!serde_json::to_string(&card).unwrap().contains("pose_sources"));
    }

    #[test]
    fn a_card_warns_only_when_fed_by_another_lifter_than_it_names() {
        let mut card = shipped_card();
        let lifter = |model: &str, sha: &str, swap_guard| LifterIdentity { model: model.into(), sha256: sha.into(), swap_guard, edge_padding: false };
        let shipped = lifter("models/default/lifter-causal", "ab12cd34ef56ab12cd34ef56", false);
        card.training.lifters.clear();
        assert_eq!(card.lifter_warning(&shipped), None, "a card that names no lifter warns about none");
        card.training.lifters = vec![shipped.clone()];
        assert_eq!(card.lifter_warning(&shipped), None);
        // The swap guard alone is not a different lifter.
        assert_eq!(card.lifter_warning(&lifter("elsewhere/lifter-causal", &shipped.sha256, true)), None);
        let w = card.lifter_warning(&lifter("out/w2", "9999aaaa9999aaaa", true)).expect("a warning");
        assert!(
            w.contains("lifted by models/default/lifter-causal (sha256 ab12cd34ef56)") && w.contains("fed poses lifted by out/w2 (sha256 9999aaaa9999)"),
            "{w}"
        );
        // The field round-trips and is left out when empty.
        let back: ModelCard = serde_json::from_str(&serde_json::to_string(&card).unwrap()).unwrap();
        assert_eq!(back.training.lifters, vec![shipped]);
        card.training.lifters.clear();
        assert!(!serde_json::to_string(&card).unwrap().contains("lifters"));
    }

    #[test]
    fn a_nan_metric_saves_and_loads_and_an_unreadable_card_is_not_written() {
        let dir = tempfile::tempdir().unwrap();
        let mut card = shipped_card();
        // Validation divers that never stop: no recall of not swimming.
        card.metrics.insert("validation_recall_not_swimming".into(), f64::NAN);
        card.save(dir.path()).unwrap();
        let back = ModelCard::load(dir.path()).unwrap();
        assert!(back.metrics["validation_recall_not_swimming"].is_nan());
        assert_eq!(back.metrics["validation_accuracy"], card.metrics["validation_accuracy"]);
        // A NaN where no null is read back: refused, and nothing written.
        let other = dir.path().join("other");
        card.dt = f64::NAN;
        let err = card.save(&other).unwrap_err().to_string();
        assert!(err.contains("would not read back"), "{err}");
        assert!(!other.join(CARD_FILE).exists());
    }
}
