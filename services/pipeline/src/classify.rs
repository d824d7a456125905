//! The classify stage: `ImuWindow` -> the model -> `Prediction`.

use crate::stage::{Output, Stage, StageError, Stamper};
use diverwatch_core::limits::{TrackLimits, TrackSet};
use diverwatch_models::LoadedModel;
use diverwatch_proto::{ImuWindow, KeyExpr, Prediction, Topic};

pub struct ClassifyStage {
    model: LoadedModel,
    /// The divers whose windows are classified: as many as the features and monitor stages
    /// keep state for, so a flood of new track keys costs the model no work downstream of
    /// the limit either.
    tracks: TrackSet,
    stamp: Stamper,
}

impl ClassifyStage {
    pub fn new(model: LoadedModel) -> Self {
        ClassifyStage { model, tracks: TrackSet::new(TrackLimits::default()), stamp: Stamper::default() }
    }

    /// The stage with other bounds on robots and divers than [`TrackLimits::default`].
    pub fn with_limits(mut self, limits: TrackLimits) -> Self {
        self.tracks = TrackSet::new(limits);
        self
    }

    /// Divers whose windows the stage classifies, over every robot.
    pub fn tracks_held(&self) -> usize {
        self.tracks.tracks()
    }

    /// Windows refused because their robot or diver was beyond the limits.
    pub fn refused(&self) -> u64 {
        self.tracks.refused()
    }

    pub fn model(&self) -> &LoadedModel {
        &self.model
    }
}

impl Stage for ClassifyStage {
    type Input = ImuWindow;

    fn name(&self) -> &'static str {
        "classify"
    }

    fn on_input(&mut self, key: &KeyExpr, w: &ImuWindow, out: &mut Vec<Output>) -> Result<(), StageError> {
        let Topic::Imu { track } = key.topic else { return Err(StageError::WrongKey(key.to_string())) };
        // Admitted before the model runs: a refused window costs no inference.
        self.tracks.admit(&key.robot, track).map_err(|why| StageError::limit(self.name(), key, why, &self.tracks))?;
        // A window of another layout or length (a misconfigured features stage) is refused by
        // the card check inside predict_raw.
        // An ensemble answers with one member per window, in turn (LoadedModel::predict_window).
        let p = self.model.predict_window(&w.data, w.end_ns).map_err(|e| StageError::Window { key: key.to_string(), reason: format!("{e:#}") })?;
        let msg = Prediction {
            header: self.stamp.header(&key.robot, w.header.capture_ns),
            track_id: track,
            model: self.model.card.model.clone(),
            label: diverwatch_models::label_of(&p),
            probabilities: p,
            window_end_ns: w.end_ns,
        };
        out.push(Output::Prediction(KeyExpr::new(key.robot.clone(), Topic::Prediction { track }), msg));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_core::limits::TrackLimits;
    use diverwatch_models::{Classifier, ModelCard, ModelError};
    use diverwatch_proto::{FeatureLayout, Header};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering};

    const N: usize = 4;

    /// Says "swimming" to every window and counts them.
    struct Counting(Arc<AtomicUsize>);

    impl Classifier for Counting {
        fn name(&self) -> &str {
            "counting"
        }
        fn predict_proba(&mut self, _window: &[f32]) -> Result<[f32; 2], ModelError> {
            self.0.fetch_add(1, Ordering::Relaxed);
            Ok([0.1, 0.9])
        }
        fn save(&self, _dir: &std::path::Path) -> Result<(), ModelError> {
            Ok(())
        }
    }

    fn stage(calls: &Arc<AtomicUsize>) -> ClassifyStage {
        let card: ModelCard = serde_json::from_value(serde_json::json!({
            "format_version": diverwatch_models::card::FORMAT_VERSION,
            "model": "counting",
            "layout": "trans",
            "channels": (0..33).map(|c| format!("c{c}")).collect::<Vec<_>>(),
            "dt": 0.1,
            "n": N,
            "normalization": { "mean": vec![0.0; 33], "std": vec![1.0; 33] },
            "class_names": ["not_swimming", "swimming"],
            "training": { "synthetic": true, "datasets": [], "split": "none", "train_windows": 0, "validation_windows": 0, "seed": 0 },
            "metrics": {},
            "hyperparameters": {},
        }))
        .unwrap();
        ClassifyStage::new(LoadedModel::new(card, Box::new(Counting(calls.clone()))))
    }

    fn window(robot: &str, track: u32) -> ImuWindow {
        ImuWindow {
            header: Header { robot: robot.into(), seq: 0, capture_ns: 0 },
            track_id: track,
            layout: FeatureLayout::Trans,
            n: N,
            dt: 0.1,
            start_ns: 0,
            end_ns: 0,
            data: vec![0.0; N * 33],
        }
    }

    #[test]
    fn windows_of_divers_beyond_the_limits_are_refused_before_the_model_runs() {
        let calls = Arc::new(AtomicUsize::new(0));
        let mut s = stage(&calls).with_limits(TrackLimits { robots: 1, tracks_per_robot: 3, tracks: 100 });
        let mut out = Vec::new();
        for track in 0..20_000 {
            let r = s.on_input(&KeyExpr::new("r", Topic::Imu { track }), &window("r", track), &mut out);
            assert_eq!(r.is_ok(), track < 3, "diver {track}: {r:?}");
        }
        let r = s.on_input(&KeyExpr::new("other", Topic::Imu { track: 0 }), &window("other", 0), &mut out);
        assert!(r.as_ref().is_err_and(|e| e.to_string().contains("robot `other` refused")), "{r:?}");
        // Held divers go on being classified.
        s.on_input(&KeyExpr::new("r", Topic::Imu { track: 1 }), &window("r", 1), &mut out).unwrap();
        assert_eq!((s.tracks_held(), s.refused(), calls.load(Ordering::Relaxed), out.len()), (3, 20_000 - 3 + 1, 4, 4));
    }
}
