//! The neural classifiers of diverwatch (SPEC section 6): five networks trained in Rust with burn
//! on the CPU, exported to ONNX graphs written from the trained weights, and served on the robot by
//! ONNX Runtime through `ort` ([`OnnxClassifier`]).
//!
//! ```text
//! train(arch, train, validation, opts, on_epoch) -> TrainedNetwork --export_onnx--> model.onnx
//!                                                                   OnnxClassifier::load(model.onnx)
//! ```
//! The ONNX graph computes the trainer's eval-mode forward to 1e-4 (the parity tests). ONNX
//! Runtime is loaded at run time from `ORT_DYLIB_PATH` or the cache that
//! `scripts/fetch_onnxruntime.sh` fills ([`runtime::library_path`]).

pub mod backend;
pub mod nets;
pub mod onnx;
pub mod runtime;
pub mod serve;
pub mod train;

pub use backend::{TrainBackend, device};
pub use serve::{ONNX_FILE, OnnxClassifier, OnnxGraph};

use diverwatch_models::{Classifier, EpochReport, ModelError, TrainOptions, WindowSet};
use diverwatch_proto::FeatureLayout;
use nets::{Cnn, CnnCw, CnnLstmDn, CnnLstmLw, Network, Tst};
use prost::Message;
use std::path::Path;

/// Names of the five architectures, as in the model card.
pub const ARCHITECTURES: [&str; 5] = ["cnn", "cnn_cw", "cnn_lstm_dn", "cnn_lstm_lw", "transformer"];

/// The trained module of one architecture, in eval mode.
// One value per trained network, never moved in a loop: boxing the transformer buys nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Model {
    Cnn(Cnn),
    CnnCw(CnnCw),
    CnnLstmDn(CnnLstmDn),
    CnnLstmLw(CnnLstmLw),
    Transformer(Tst),
}

/// Runs `$body` with `$m` bound to the concrete network inside a [`Model`].
macro_rules! with_net {
    ($model:expr, $m:ident => $body:expr) => {
        match $model {
            Model::Cnn($m) => $body,
            Model::CnnCw($m) => $body,
            Model::CnnLstmDn($m) => $body,
            Model::CnnLstmLw($m) => $body,
            Model::Transformer($m) => $body,
        }
    };
}

/// A network trained by [`train`]: the best epoch's weights, in eval mode.
#[derive(Debug, Clone)]
pub struct TrainedNetwork {
    architecture: &'static str,
    n: usize,
    channels: usize,
    model: Model,
    best_epoch: usize,
    history: Vec<EpochReport>,
}

/// Trains architecture `arch` (one of [`ARCHITECTURES`]) on normalised windows.
///
/// Uses `opts.seed`, `epochs`, `batch_size`, `learning_rate`, `weight_decay` (Adam with L2),
/// `patience` (early stopping on validation balanced accuracy; 0 = never stop early),
/// `class_weights` (cross entropy) and, for the transformer, `pretrain_epochs` of masked-value
/// pre-training (stopped early by `patience` too, on the validation set's masked-value MSE, the
/// best epoch's weights fine-tuned). The returned network holds the best validation epoch's weights (the training
/// set judges when `validation` is empty). `on_epoch` hears every epoch, pre-training included.
///
/// burn's CPU backend has one random generator per process: two trainings running at once in
/// one process draw from it in turn and are then not reproducible.
pub fn train(
    arch: &str,
    train: &WindowSet,
    validation: &WindowSet,
    opts: &TrainOptions,
    on_epoch: &mut dyn FnMut(EpochReport),
) -> Result<TrainedNetwork, ModelError> {
    let invalid = |what: String| ModelError::Invalid { model: arch.to_string(), what };
    let architecture = ARCHITECTURES
        .iter()
        .copied()
        .find(|a| *a == arch)
        .ok_or_else(|| invalid(format!("unknown architecture; expected one of {}", ARCHITECTURES.join(", "))))?;
    let (n, channels) = (train.n, train.channels);
    if train.len() < 2 {
        return Err(invalid(format!("{} training windows; at least 2 are needed", train.len())));
    }
    if n < 4 || channels == 0 {
        return Err(invalid(format!("windows {n} x {channels}; at least 4 x 1 are needed")));
    }
    if train.data.len() != train.len() * n * channels {
        return Err(invalid("training data does not hold len x n x channels values".into()));
    }
    if !validation.is_empty() && (validation.n, validation.channels) != (n, channels) {
        return Err(ModelError::Layout {
            model: arch.into(),
            expected: format!("{n} x {channels}"),
            got: format!("{} x {}", validation.n, validation.channels),
        });
    }
    if validation.data.len() != validation.len() * validation.n * validation.channels {
        return Err(invalid("validation data does not hold len x n x channels values".into()));
    }
    if let Some(index) = train.data.iter().chain(&validation.data).position(|v| !v.is_finite()) {
        return Err(ModelError::NonFinite { model: arch.into(), index });
    }
    let device = backend::device(opts.backend)?.autodiff();
    // Weight initialisation and dropout draw from burn's generator.
    device.seed(opts.seed);
    let mut history = Vec::new();
    let mut record = |r: EpochReport| {
        history.push(r);
        on_epoch(r);
    };
    let (model, best_epoch) = match architecture {
        "cnn" => {
            let (m, e) = train::fit(Cnn::new(channels, &device), &device, train, validation, opts, &mut record);
            (Model::Cnn(m), e)
        }
        "cnn_cw" => {
            let (m, e) = train::fit(CnnCw::new(n, channels, &device), &device, train, validation, opts, &mut record);
            (Model::CnnCw(m), e)
        }
        "cnn_lstm_dn" => {
            let (m, e) = train::fit(CnnLstmDn::new(channels, &device), &device, train, validation, opts, &mut record);
            (Model::CnnLstmDn(m), e)
        }
        "cnn_lstm_lw" => {
            let (m, e) = train::fit(CnnLstmLw::new(channels, &device), &device, train, validation, opts, &mut record);
            (Model::CnnLstmLw(m), e)
        }
        _ => {
            let (tst, _) = train::pretrain(Tst::new(n, channels, &device), &device, train, validation, opts, &mut record);
            let (m, e) = train::fit(tst, &device, train, validation, opts, &mut record);
            (Model::Transformer(m), e)
        }
    };
    Ok(TrainedNetwork { architecture, n, channels, model, best_epoch, history })
}

/// Layout name of a channel count, for the ONNX metadata.
fn layout_name(channels: usize) -> &'static str {
    FeatureLayout::ALL.into_iter().find(|l| l.channels() == channels).map_or("custom", |l| l.name())
}

impl TrainedNetwork {
    /// Architecture name.
    pub fn architecture(&self) -> &'static str {
        self.architecture
    }

    /// Window length trained on.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Channels per time step trained on.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Epoch (1-based, fine-tuning epochs for the transformer) whose weights were kept.
    pub fn best_epoch(&self) -> usize {
        self.best_epoch
    }

    /// Every epoch's report, pre-training first.
    pub fn history(&self) -> &[EpochReport] {
        &self.history
    }

    /// Trainable parameters.
    pub fn parameters(&self) -> usize {
        use burn::module::Module;
        with_net!(&self.model, m => m.num_params())
    }

    /// Architecture settings, for the model card's hyperparameters.
    pub fn hyperparameters(&self) -> Vec<(&'static str, serde_json::Value)> {
        use serde_json::json;
        match &self.model {
            Model::Cnn(_) => vec![("filters", json!(Cnn::FILTERS)), ("kernel", json!(3)), ("dropout", json!(0.2))],
            Model::CnnCw(_) => {
                vec![("maps_per_channel", json!([CnnCw::MAPS1, CnnCw::MAPS2])), ("kernel", json!(5)), ("hidden", json!(CnnCw::HIDDEN)), ("dropout", json!(0.5))]
            }
            Model::CnnLstmDn(_) => vec![("filters", json!(CnnLstmDn::FILTERS)), ("lstm_hidden", json!(CnnLstmDn::HIDDEN))],
            Model::CnnLstmLw(_) => vec![("filters", json!(CnnLstmLw::FILTERS)), ("lstm_hidden", json!(CnnLstmLw::HIDDEN))],
            Model::Transformer(_) => vec![
                ("d_model", json!(Tst::D_MODEL)),
                ("heads", json!(Tst::HEADS)),
                ("layers", json!(Tst::LAYERS)),
                ("d_ff", json!(Tst::D_FF)),
                ("dropout", json!(Tst::DROPOUT)),
                ("norm", json!("batch")),
            ],
        }
    }

    /// The network as a serialised ONNX model (input `window` `[batch, n, channels]`, output
    /// `logits` `[batch, 2]`, metadata architecture / n / channels / layout).
    pub fn to_onnx_bytes(&self) -> Result<Vec<u8>, ModelError> {
        let mut g = onnx::GraphBuilder::new();
        let logits =
            with_net!(&self.model, m => m.export(&mut g, onnx::INPUT)).map_err(|what| ModelError::Invalid { model: self.architecture.into(), what })?;
        let metadata = [
            (serve::meta::ARCHITECTURE, self.architecture.to_string()),
            (serve::meta::N, self.n.to_string()),
            (serve::meta::CHANNELS, self.channels.to_string()),
            (serve::meta::LAYOUT, layout_name(self.channels).to_string()),
            ("classes", diverwatch_models::CLASS_NAMES.join(",")),
            ("input_order", "time-major [batch, n, channels], normalised".to_string()),
        ];
        Ok(g.finish(&logits, self.n, self.channels, 2, &metadata).encode_to_vec())
    }

    /// Writes the ONNX model to `path`.
    pub fn export_onnx(&self, path: &Path) -> Result<(), ModelError> {
        let bytes = self.to_onnx_bytes()?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| ModelError::Io { path: dir.into(), source })?;
        }
        std::fs::write(path, bytes).map_err(|source| ModelError::Io { path: path.into(), source })
    }

    /// Logits of every window by the trainer's own forward, eval mode (windows must be `n x
    /// channels`; a set of another shape gives no logits).
    pub fn predict_logits(&self, windows: &WindowSet) -> Vec<[f32; 2]> {
        if (windows.n, windows.channels) != (self.n, self.channels) || windows.data.len() != windows.len() * self.n * self.channels {
            return Vec::new();
        }
        with_net!(&self.model, m => train::logits(m, windows))
    }
}

impl Classifier for TrainedNetwork {
    fn name(&self) -> &str {
        self.architecture
    }

    fn predict_proba(&mut self, window: &[f32]) -> Result<[f32; 2], ModelError> {
        serve::check_window(self.architecture, window, self.n, self.channels)?;
        let mut set = WindowSet::new(self.n, self.channels);
        set.push(window, 0);
        let logits = self.predict_logits(&set);
        logits.first().copied().map(serve::proba).ok_or_else(|| ModelError::Invalid { model: self.architecture.into(), what: "no output".into() })
    }

    /// Writes `dir/model.onnx`.
    fn save(&self, dir: &Path) -> Result<(), ModelError> {
        self.export_onnx(&dir.join(ONNX_FILE))
    }
}
