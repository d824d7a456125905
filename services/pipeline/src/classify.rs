//! The classify stage: `ImuWindow` -> the model -> `Prediction`.

use crate::stage::{Output, Stage, StageError, Stamper};
use diverwatch_models::LoadedModel;
use diverwatch_proto::{ImuWindow, KeyExpr, Prediction, Topic};

pub struct ClassifyStage {
    model: LoadedModel,
    stamp: Stamper,
}

impl ClassifyStage {
    pub fn new(model: LoadedModel) -> Self {
        ClassifyStage { model, stamp: Stamper::default() }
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
        // A window of another layout or length (a misconfigured features stage) is refused by
        // the card check inside predict_raw.
        let p = self.model.predict_raw(&w.data).map_err(|e| StageError::Window { key: key.to_string(), reason: format!("{e:#}") })?;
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
