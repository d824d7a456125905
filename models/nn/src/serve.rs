//! The serving path on the robot: an exported network run by ONNX Runtime, one window at a time.

use crate::onnx::{self, proto::ModelProto};
use crate::runtime;
use diverwatch_models::{Classifier, ModelError};
use ort::session::Session;
use ort::value::TensorRef;
use prost::Message;
use std::path::{Path, PathBuf};

/// File name of the network inside a model directory.
pub const ONNX_FILE: &str = "model.onnx";

/// Metadata keys written into every exported model.
pub mod meta {
    /// Architecture name (one of [`crate::ARCHITECTURES`]).
    pub const ARCHITECTURE: &str = "architecture";
    /// Window length.
    pub const N: &str = "n";
    /// Channels per time step.
    pub const CHANNELS: &str = "channels";
    /// Channel layout name (trans, rot, both) or "custom".
    pub const LAYOUT: &str = "layout";
}

/// Which form of the exported graph ONNX Runtime is given.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum OnnxGraph {
    /// The file as exported: 1D operators, as burn's layers.
    Exported,
    /// The same network restated for ONNX Runtime's CPU kernels
    /// ([`onnx::height_one`]: 2D operators over a height of one, the channel-wise first layer
    /// as a gather and a depthwise convolution); what the chain runs.
    #[default]
    HeightOne,
}

/// An exported network served by ONNX Runtime (batch 1, one intra-op thread by default).
pub struct OnnxClassifier {
    session: Session,
    bytes: Vec<u8>,
    architecture: String,
    n: usize,
    channels: usize,
    path: PathBuf,
}

impl std::fmt::Debug for OnnxClassifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxClassifier")
            .field("architecture", &self.architecture)
            .field("n", &self.n)
            .field("channels", &self.channels)
            .field("path", &self.path)
            .finish()
    }
}

fn model_file(dir_or_file: &Path) -> PathBuf {
    if dir_or_file.is_dir() { dir_or_file.join(ONNX_FILE) } else { dir_or_file.to_path_buf() }
}

impl OnnxClassifier {
    /// Loads `dir/model.onnx` (or the file itself) for windows `n x channels`, with one
    /// intra-op thread: on the robot, the other cores belong to the pose network.
    pub fn load(dir_or_file: &Path, n: usize, channels: usize) -> Result<Self, ModelError> {
        Self::load_with_threads(dir_or_file, n, channels, 1)
    }

    /// As [`OnnxClassifier::load`] with `threads` intra-op threads.
    pub fn load_with_threads(dir_or_file: &Path, n: usize, channels: usize, threads: usize) -> Result<Self, ModelError> {
        Self::load_graph(dir_or_file, n, channels, threads, OnnxGraph::default())
    }

    /// As [`OnnxClassifier::load_with_threads`], handing ONNX Runtime the graph in `form`.
    pub fn load_graph(dir_or_file: &Path, n: usize, channels: usize, threads: usize, form: OnnxGraph) -> Result<Self, ModelError> {
        let path = model_file(dir_or_file);
        let bytes = std::fs::read(&path).map_err(|source| ModelError::Io { path: path.clone(), source })?;
        let name = path.display().to_string();
        let invalid = |what: String| ModelError::Invalid { model: name.clone(), what };
        // Decoding ourselves first gives a clear error for a file that is not ONNX at all and
        // lets us check the window shape before ONNX Runtime sees it.
        let model = ModelProto::decode(bytes.as_slice()).map_err(|e| invalid(format!("not an ONNX model: {e}")))?;
        let graph = model.graph.as_ref().ok_or_else(|| invalid("ONNX model without a graph".into()))?;
        let get = |key: &str| model.metadata_props.iter().find(|p| p.key == key).map(|p| p.value.clone());
        let architecture = get(meta::ARCHITECTURE).unwrap_or_else(|| "onnx".into());
        let input = graph.input.iter().find(|i| i.name == onnx::INPUT).ok_or_else(|| invalid(format!("no graph input named `{}`", onnx::INPUT)))?;
        if !graph.output.iter().any(|o| o.name == onnx::OUTPUT) {
            return Err(invalid(format!("no graph output named `{}`", onnx::OUTPUT)));
        }
        let dims = input_dims(input);
        if let [_, Some(mn), Some(mc)] = dims[..] {
            if (mn, mc) != (n, channels) {
                return Err(ModelError::Layout { model: architecture, expected: format!("{mn} x {mc}"), got: format!("{n} x {channels}") });
            }
        } else {
            return Err(invalid(format!("input `{}` is not [batch, n, channels]", onnx::INPUT)));
        }
        let env = runtime::environment()?;
        let ort_err = |e: String| invalid(format!("ONNX Runtime refused the model: {e}"));
        // `bytes` stays the file as exported: `save` writes it back unchanged.
        let run_bytes = match form {
            OnnxGraph::HeightOne => onnx::height_one::height_one(&model).map(|(m, _)| m.encode_to_vec()),
            OnnxGraph::Exported => None,
        };
        let session = Session::builder(&env)
            .map_err(|e| ort_err(e.to_string()))?
            .with_intra_threads(threads.max(1))
            .map_err(|e| ort_err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| ort_err(e.to_string()))?
            .commit_from_memory(run_bytes.as_deref().unwrap_or(&bytes))
            .map_err(|e| ort_err(e.to_string()))?;
        Ok(OnnxClassifier { session, bytes, architecture, n, channels, path })
    }

    /// Window length the model was loaded for.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Channels per time step the model was loaded for.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Logits `[not swimming, swimming]` of one window (`n x channels`, time-major, normalised).
    pub fn logits(&mut self, window: &[f32]) -> Result<[f32; 2], ModelError> {
        check_window(&self.architecture, window, self.n, self.channels)?;
        let invalid = |what: String| ModelError::Invalid { model: self.architecture.clone(), what };
        let input = TensorRef::from_array_view(([1usize, self.n, self.channels], window)).map_err(|e| invalid(e.to_string()))?;
        let outputs = self.session.run(ort::inputs![onnx::INPUT => input]).map_err(|e| invalid(e.to_string()))?;
        let value = outputs.get(onnx::OUTPUT).ok_or_else(|| invalid(format!("no output `{}`", onnx::OUTPUT)))?;
        let (_, data) = value.try_extract_tensor::<f32>().map_err(|e| invalid(e.to_string()))?;
        match data {
            [a, b] => Ok([*a, *b]),
            other => Err(invalid(format!("{} logits, expected 2", other.len()))),
        }
    }
}

fn input_dims(input: &onnx::proto::ValueInfoProto) -> Vec<Option<usize>> {
    use onnx::proto::DimensionValue;
    input
        .r#type
        .as_ref()
        .and_then(|t| t.tensor_type.as_ref())
        .and_then(|t| t.shape.as_ref())
        .map(|s| {
            s.dim
                .iter()
                .map(|d| match d.value {
                    Some(DimensionValue::DimValue(v)) if v > 0 => Some(v as usize),
                    _ => None,
                })
                .collect()
        })
        .unwrap_or_default()
}

/// Refuses windows of the wrong size or with non-finite values.
pub(crate) fn check_window(model: &str, window: &[f32], n: usize, channels: usize) -> Result<(), ModelError> {
    if window.len() != n * channels {
        return Err(ModelError::Shape { model: model.into(), n, channels, got: window.len() });
    }
    if let Some(index) = window.iter().position(|v| !v.is_finite()) {
        return Err(ModelError::NonFinite { model: model.into(), index });
    }
    Ok(())
}

/// Softmax of two logits.
pub(crate) fn proba(logits: [f32; 2]) -> [f32; 2] {
    let m = logits[0].max(logits[1]);
    let e = [(logits[0] - m).exp(), (logits[1] - m).exp()];
    let s = e[0] + e[1];
    [e[0] / s, e[1] / s]
}

impl Classifier for OnnxClassifier {
    fn name(&self) -> &str {
        &self.architecture
    }

    fn predict_proba(&mut self, window: &[f32]) -> Result<[f32; 2], ModelError> {
        self.logits(window).map(proba)
    }

    /// Writes the ONNX file as loaded into `dir/model.onnx`.
    fn save(&self, dir: &Path) -> Result<(), ModelError> {
        std::fs::create_dir_all(dir).map_err(|source| ModelError::Io { path: dir.into(), source })?;
        let path = dir.join(ONNX_FILE);
        std::fs::write(&path, &self.bytes).map_err(|source| ModelError::Io { path, source })
    }
}
