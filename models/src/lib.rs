//! The classifier zoo: one model format on disk (a model card plus the network or the native
//! model), the split of a dataset by recording and by diver, and the metrics of Table 1 with
//! the two the paper lacked (balanced accuracy, not-swimming recall).
//!
//! Every model trains on [`WindowSet`]s of windows already normalised with the training set's
//! statistics (the caller does it with `diverwatch_core::norm`), and serves through
//! [`Classifier`]. [`LoadedModel`] wraps one with its card and normalises raw windows itself.

pub mod backend;
pub mod calibration;
pub mod card;
pub mod loaded;
pub mod metrics;
pub mod minirocket;
pub mod model_file;
pub mod multiset;
pub mod ridge;
pub mod split;
pub mod ts;
pub mod tsf;
pub mod uea;

pub use backend::TrainBackend;
pub use card::{ModelCard, ModelError};
pub use loaded::{EnsembleFile, LoadedModel};
pub use metrics::Metrics;

/// Label of "swimming".
pub const SWIMMING: u8 = 1;
/// Label of "not swimming".
pub const NOT_SWIMMING: u8 = 0;
/// Class names, in label order.
pub const CLASS_NAMES: [&str; 2] = ["not_swimming", "swimming"];

/// The label a probability pair stands for: swimming when p(swimming) > p(not swimming).
/// Every consumer of a prediction (evaluation, the chain, the classify service) uses this.
pub fn label_of(p: &[f32; 2]) -> u8 {
    u8::from(p[1] > p[0])
}

/// Labelled windows, each `n x channels` values, time-major, normalised.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WindowSet {
    pub n: usize,
    pub channels: usize,
    /// `len() x n x channels` values.
    pub data: Vec<f32>,
    pub labels: Vec<u8>,
}

impl WindowSet {
    pub fn new(n: usize, channels: usize) -> Self {
        WindowSet { n, channels, data: Vec::new(), labels: Vec::new() }
    }
    pub fn len(&self) -> usize {
        self.labels.len()
    }
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }
    /// Window `i`, `n x channels` values.
    pub fn window(&self, i: usize) -> &[f32] {
        let size = self.n * self.channels;
        &self.data[i * size..(i + 1) * size]
    }
    pub fn push(&mut self, window: &[f32], label: u8) {
        debug_assert_eq!(window.len(), self.n * self.channels);
        self.data.extend_from_slice(window);
        self.labels.push(label);
    }
    /// Weights per class inversely proportional to their frequency (mean weight 1).
    pub fn class_weights(&self) -> [f32; 2] {
        let ones = self.labels.iter().filter(|&&l| l != 0).count() as f32;
        let zeros = self.len() as f32 - ones;
        let total = self.len() as f32;
        if ones == 0.0 || zeros == 0.0 {
            return [1.0, 1.0];
        }
        [total / (2.0 * zeros), total / (2.0 * ones)]
    }
}

/// Report of one training epoch, for progress bars.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochReport {
    pub epoch: usize,
    pub epochs: usize,
    pub train_loss: f64,
    /// Balanced accuracy on the validation set (NaN in pre-training epochs).
    pub validation_balanced_accuracy: f64,
    /// Pre-training: the masked-value MSE on the validation set, which early stopping judges
    /// pre-training by (NaN in classification epochs).
    pub validation_loss: f64,
    /// Pre-training (masked-value) epoch of the transformer rather than classification.
    pub pretraining: bool,
    /// The best epoch of its phase so far, whose weights the trainer keeps (the last such
    /// report of a phase names the epoch kept).
    pub kept: bool,
    /// Seconds of the epoch's training batches (forward, backward, optimiser step), without the
    /// validation pass: what `bench-train` compares across backends.
    pub train_seconds: f64,
}

/// Settings shared by every trainer; each model documents which it uses.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    pub seed: u64,
    pub epochs: usize,
    /// Transformer only: masked-value pre-training epochs before fine-tuning.
    pub pretrain_epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    pub weight_decay: f64,
    /// Stop after this many epochs without validation improvement (pre-training and training
    /// each; 0 = never stop early).
    pub patience: usize,
    /// Loss weight per class, [not swimming, swimming].
    pub class_weights: [f32; 2],
    /// Trees of the time series forest (paper: 500).
    pub trees: usize,
    /// MiniRocket features (Dempster et al.: about 10 000).
    pub minirocket_features: usize,
    /// The burn backend the networks train on.
    pub backend: TrainBackend,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            seed: 0,
            epochs: 50,
            pretrain_epochs: 300,
            batch_size: 32,
            learning_rate: 1e-3,
            weight_decay: 1e-4,
            patience: 10,
            class_weights: [1.0, 1.0],
            trees: 500,
            minirocket_features: 10_000,
            backend: TrainBackend::Flex,
        }
    }
}

/// A trained classifier of pseudo-IMU windows.
pub trait Classifier: Send {
    /// Architecture name, as in the model card.
    fn name(&self) -> &str;
    /// [p(not swimming), p(swimming)] for one normalised window (n x channels, time-major).
    fn predict_proba(&mut self, window: &[f32]) -> Result<[f32; 2], ModelError>;
    /// Writes the model's own files (not the card) into `dir`.
    fn save(&self, dir: &std::path::Path) -> Result<(), ModelError>;
}
