//! The 2D-to-3D lifter of diverwatch (SPEC section 4): a VideoPose3D-style temporal convolution
//! network (receptive field 27 frames by default, filter widths 3, 3, 3, 12 canonical joints) trained in
//! Rust with burn on the simulator's noisy 2D observations and 3D ground truth, exported to ONNX
//! through the project's own writer, and served on the robot by ONNX Runtime.
//!
//! ```text
//! 2D keypoints --clip::undistorted--> LiftBuffer (time base, 27 frames) --normalise--> clip
//!   clip --OnnxLifter::lift--> root-relative 3D pose of the predicted frame
//! TrackData (2D + truth) --clip::track_clips--> ClipSet --train::train--> Tcn --TrainedLifter::export--> model.onnx
//! ```
//! Two variants: [`Variant::Centred`] predicts the centre frame of the clip (13 frames, 1.3 s, of
//! latency at 10 Hz), [`Variant::Causal`] the newest frame (no latency, less context).

pub mod clip;
pub mod metrics;
pub mod net;
pub mod serve;
pub mod swap;
pub mod train;

pub use clip::{ClipSet, LiftBuffer, TrackData};
pub use metrics::{MotionError, Mpjpe};
pub use serve::{ONNX_FILE, OnnxLifter};

use diverwatch_core::layout;
use prost::Message;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Canonical joints the lifter takes and gives.
pub const JOINTS: usize = layout::JOINTS;
/// The root joint (left hip): every output joint is relative to it.
pub const ROOT: usize = layout::ROOT;
/// File name of the model card inside a model directory.
pub const CARD_FILE: &str = "card.json";
/// Format version of the card.
pub const CARD_VERSION: u32 = 1;

/// Metadata keys written into every exported lifter.
pub mod meta {
    /// `centred` or `causal`: which frame of the clip is predicted.
    pub const VARIANT: &str = "variant";
    /// Frames per clip.
    pub const FRAMES: &str = "frames";
    /// Hidden channels.
    pub const CHANNELS: &str = "channels";
    /// The input normalisation, in words.
    pub const INPUT: &str = "input";
    /// The output, in words.
    pub const OUTPUT: &str = "output";
    /// `true` when the graph also reads the clip's log scale (input `log_scale`).
    pub const SCALE_INPUT: &str = "scale_input";
}

/// Which frame of the clip the lifter predicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// The centre frame: `frames / 2` frames of latency (13 at 27 frames, 1.3 s at 10 Hz).
    Centred,
    /// The newest frame: no latency.
    Causal,
}

impl Variant {
    /// Index inside a clip of `frames` frames of the predicted frame.
    pub fn target(self, frames: usize) -> usize {
        match self {
            Variant::Centred => frames / 2,
            Variant::Causal => frames.saturating_sub(1),
        }
    }

    /// Frames between the predicted frame and the newest one.
    pub fn latency_frames(self, frames: usize) -> usize {
        frames.saturating_sub(1) - self.target(frames)
    }

    /// The name `FromStr` accepts.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Centred => "centred",
            Variant::Causal => "causal",
        }
    }
}

impl std::str::FromStr for Variant {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "centred" | "centered" => Ok(Variant::Centred),
            "causal" => Ok(Variant::Causal),
            other => Err(format!("unknown lifter variant `{other}`: expected centred or causal")),
        }
    }
}

/// Why a lifter could not be loaded, saved or run.
#[derive(Debug, thiserror::Error)]
pub enum LiftError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("lifter {path}: {what}")]
    Model { path: PathBuf, what: String },
    #[error("lifter training: {0}")]
    Train(String),
}

/// The words written into the ONNX metadata and the card about the input.
pub const INPUT_CONTRACT: &str = "[1, frames, 12, 2] float32: 10 Hz frames of the 12 canonical joints (COCO body order) in undistorted normalised image coordinates ((u - cx) / fx, (v - cy) / fy), minus the predicted frame's left hip, divided by the Frobenius norm of the predicted frame's centred 12 x 2 pose";
/// The words about the second input of a lifter with a scale input.
pub const SCALE_INPUT_CONTRACT: &str = "; and [1, 1] float32 `log_scale`: the natural log of that Frobenius norm (the predicted frame's 2D size in normalised image coordinates, which falls with the diver's range)";
/// The words about the output.
pub const OUTPUT_CONTRACT: &str = "[1, 1, 12, 3] float32: the predicted frame's joints in the camera frame (x right, y down, z forward), metres, relative to the left hip after subtracting the output's left hip";

/// The model card of a lifter, saved as `card.json` beside `model.onnx`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LifterCard {
    pub format_version: u32,
    pub model: String,
    pub variant: Variant,
    pub frames: usize,
    pub channels: usize,
    pub parameters: usize,
    pub input: String,
    pub output: String,
    /// Synthetic (simulated) or real training data.
    pub synthetic: bool,
    /// What the network was trained on, in words (recordings, seeds, clips).
    pub training_data: String,
    pub options: train::LiftTrainOptions,
    pub train_clips: usize,
    pub validation_clips: usize,
    pub epochs: Vec<train::LiftEpoch>,
    pub train_seconds: f64,
    /// Errors on the validation clips of the kept epoch's network, through the trainer.
    pub validation: Option<Mpjpe>,
}

impl LifterCard {
    /// Reads `dir/card.json`.
    pub fn load(dir: &Path) -> Result<Self, LiftError> {
        let path = dir.join(CARD_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| LiftError::Io { path: path.clone(), source })?;
        let card: LifterCard = serde_json::from_str(&text).map_err(|e| LiftError::Model { path: path.clone(), what: format!("not a lifter card: {e}") })?;
        if card.format_version != CARD_VERSION {
            return Err(LiftError::Model { path, what: format!("card format version {}, this build reads {CARD_VERSION}", card.format_version) });
        }
        Ok(card)
    }

    /// Writes `dir/card.json`.
    pub fn save(&self, dir: &Path) -> Result<(), LiftError> {
        std::fs::create_dir_all(dir).map_err(|source| LiftError::Io { path: dir.into(), source })?;
        let path = dir.join(CARD_FILE);
        let text = serde_json::to_string_pretty(self).map_err(|e| LiftError::Model { path: path.clone(), what: e.to_string() })?;
        std::fs::write(&path, text + "\n").map_err(|source| LiftError::Io { path, source })
    }
}

/// A trained lifter in eval mode.
#[derive(Debug, Clone)]
pub struct TrainedLifter {
    pub variant: Variant,
    pub net: net::Tcn,
}

impl TrainedLifter {
    /// The input contract in words (the card's and the ONNX metadata's).
    pub fn input_contract(&self) -> String {
        if self.net.takes_log_scale() { format!("{INPUT_CONTRACT}{SCALE_INPUT_CONTRACT}") } else { INPUT_CONTRACT.to_string() }
    }

    /// The network as a serialised ONNX model (see [`serve`] for the contract).
    pub fn to_onnx_bytes(&self) -> Vec<u8> {
        let (g, last) = self.net.export();
        let scale = self.net.takes_log_scale();
        let mut metadata = vec![
            (meta::VARIANT, self.variant.name().to_string()),
            (meta::FRAMES, self.net.frames().to_string()),
            (meta::CHANNELS, self.net.channels().to_string()),
            (meta::INPUT, self.input_contract()),
            (meta::OUTPUT, OUTPUT_CONTRACT.to_string()),
        ];
        if scale {
            metadata.push((meta::SCALE_INPUT, "true".to_string()));
        }
        let input = [None, Some(self.net.frames()), Some(JOINTS), Some(2)];
        let log_scale = [None, Some(1)];
        let output = [None, Some(1), Some(JOINTS), Some(3)];
        let inputs: Vec<(&str, &[Option<usize>])> =
            if scale { vec![(net::INPUT, &input), (net::LOG_SCALE_INPUT, &log_scale)] } else { vec![(net::INPUT, &input)] };
        g.finish_inputs(&inputs, &last, (net::OUTPUT, &output), &metadata).encode_to_vec()
    }

    /// Writes `dir/model.onnx`.
    pub fn export(&self, dir: &Path) -> Result<(), LiftError> {
        std::fs::create_dir_all(dir).map_err(|source| LiftError::Io { path: dir.into(), source })?;
        let path = dir.join(ONNX_FILE);
        std::fs::write(&path, self.to_onnx_bytes()).map_err(|source| LiftError::Io { path, source })
    }

    /// Root-relative poses of every clip by the trainer's own forward.
    pub fn predict(&self, set: &ClipSet) -> Vec<[[f32; 3]; JOINTS]> {
        train::predict(&self.net, set)
    }
}
