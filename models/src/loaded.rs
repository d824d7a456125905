//! A classifier with its card, fed raw windows: what serving runs (the classify stage, `score`).

use crate::{Classifier, ModelCard, ModelError};

/// A model with its card: feeds it raw (un-normalised) windows. Loading one from a directory
/// needs every architecture's serving path (ONNX Runtime for the networks, in another crate),
/// so the binary's model zoo builds it from the card and the loaded classifier.
pub struct LoadedModel {
    pub card: ModelCard,
    pub classifier: Box<dyn Classifier>,
    scratch: Vec<f32>,
}

impl LoadedModel {
    pub fn new(card: ModelCard, classifier: Box<dyn Classifier>) -> Self {
        LoadedModel { card, classifier, scratch: Vec::new() }
    }

    /// [p(not swimming), p(swimming)] of one raw window (n x channels, time-major).
    pub fn predict_raw(&mut self, window: &[f32]) -> Result<[f32; 2], ModelError> {
        self.card.check_window(window)?;
        self.scratch.clear();
        self.scratch.extend_from_slice(window);
        self.card.normalization.apply(&mut self.scratch).map_err(|e| ModelError::Invalid { model: self.card.model.clone(), what: e.to_string() })?;
        let p = self.classifier.predict_proba(&self.scratch)?;
        // A card calibrated by `diverwatch calibrate` serves calibrated probabilities.
        Ok(match &self.card.calibration {
            Some(c) => c.apply(p),
            None => p,
        })
    }
}
