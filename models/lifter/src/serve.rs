//! The serving path: a lifter ONNX graph (ours, or a user's own VideoPose3D-style export with
//! the same contract) run by ONNX Runtime, one clip at a time.
//!
//! The contract, checked when the file is loaded:
//! - one float input `[1 or batch, frames, 12, 2]`: `frames` consecutive 10 Hz frames (odd,
//!   fixed in the graph) of the 12 canonical joints, normalised as [`crate::clip::normalise`]
//!   says (undistorted normalised image coordinates, minus the predicted frame's left hip,
//!   divided by the Frobenius norm of the predicted frame's centred pose);
//! - optionally a second float input `[1 or batch, 1]`: the clip's log scale (see
//!   [`crate::clip::normalise`]), for a lifter trained with a scale input;
//! - one float output `[1 or batch, 1, 12, 3]`: the predicted frame's 3D joints, camera frame
//!   (x right, y down, z forward), metres up to scale; made root-relative after the run;
//! - which frame is predicted: metadata `variant` = `centred` (frame `frames / 2`) or `causal`
//!   (the last frame); a file without it needs the variant from the caller.

use crate::{JOINTS, LiftError, Variant, meta};
use diverwatch_nn::onnx::proto::{DimensionValue, ModelProto, ValueInfoProto};
use diverwatch_nn::runtime;
use ort::session::Session;
use ort::value::TensorRef;
use prost::Message;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// File name of the network inside a model directory.
pub const ONNX_FILE: &str = "model.onnx";

/// `dir/model.onnx`, or the file itself.
pub fn model_file(dir_or_file: &Path) -> PathBuf {
    if dir_or_file.is_dir() { dir_or_file.join(ONNX_FILE) } else { dir_or_file.to_path_buf() }
}

/// What the contract check found in a lifter graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Contract {
    pub input: String,
    pub output: String,
    /// Frames per clip (the receptive field).
    pub frames: usize,
    pub variant: Variant,
    /// The second input's name when the graph reads the clip's log scale.
    pub log_scale_input: Option<String>,
}

fn dims(v: &ValueInfoProto) -> Option<(i32, Vec<Option<i64>>)> {
    let t = v.r#type.as_ref()?.tensor_type.as_ref()?;
    let shape = t.shape.as_ref()?;
    let d = shape
        .dim
        .iter()
        .map(|d| match &d.value {
            Some(DimensionValue::DimValue(v)) => Some(*v),
            _ => None,
        })
        .collect();
    Some((t.elem_type, d))
}

fn show(d: &[Option<i64>]) -> String {
    let parts: Vec<String> = d.iter().map(|x| x.map_or("?".into(), |v| v.to_string())).collect();
    format!("[{}]", parts.join(", "))
}

/// Checks a decoded graph against the lifter contract. `variant` is used when the file has no
/// `variant` metadata and must agree with it when it has.
pub fn check_contract(model: &ModelProto, variant: Option<Variant>) -> Result<Contract, String> {
    let graph = model.graph.as_ref().ok_or("the ONNX model has no graph")?;
    // Old exporters list initializers among the inputs: those are not fed.
    let inputs: Vec<&ValueInfoProto> = graph.input.iter().filter(|i| !graph.initializer.iter().any(|t| t.name == i.name)).collect();
    let (input, log_scale) = match inputs[..] {
        [input] => (input, None),
        [input, log_scale] => (input, Some(log_scale)),
        _ => return Err(format!("a lifter has one input [1, frames, {JOINTS}, 2] (and a second [1, 1], the log scale); this model has {}", inputs.len())),
    };
    let [output] = &graph.output[..] else {
        return Err(format!("a lifter has one output [1, 1, {JOINTS}, 3]; this model has {}", graph.output.len()));
    };
    let float = diverwatch_nn::onnx::proto::FLOAT;
    let (ti, di) = dims(input).ok_or_else(|| format!("input `{}` has no tensor shape", input.name))?;
    let (to, d_o) = dims(output).ok_or_else(|| format!("output `{}` has no tensor shape", output.name))?;
    if ti != float || to != float {
        return Err(format!("input and output must be float32 tensors (ONNX type {float}); got {ti} and {to}"));
    }
    let batch_ok = |d: Option<i64>| d.is_none_or(|v| v == 1);
    let frames = match di[..] {
        [b, Some(t), Some(j), Some(2)] if batch_ok(b) && t >= 1 && t % 2 == 1 && j == JOINTS as i64 => t as usize,
        _ => {
            return Err(format!(
                "input `{}` has shape {}; a lifter takes [1, frames, {JOINTS}, 2]: one clip of an odd, fixed number of frames of the {JOINTS} canonical joints (x, y)",
                input.name,
                show(&di)
            ));
        }
    };
    if let Some(ls) = log_scale {
        match dims(ls) {
            Some((t, d)) if t == float && matches!(d[..], [b, Some(1)] if batch_ok(b)) => {}
            found => {
                return Err(format!(
                    "second input `{}` has {}; a lifter's second input is the clip's log scale, a float32 [1, 1]",
                    ls.name,
                    found.map_or("no tensor shape".into(), |(t, d)| format!("type {t}, shape {}", show(&d)))
                ));
            }
        }
    }
    if !matches!(d_o[..], [b, Some(1), Some(j), Some(3)] if batch_ok(b) && j == JOINTS as i64) {
        return Err(format!(
            "output `{}` has shape {}; a lifter gives [1, 1, {JOINTS}, 3]: the 3D pose of the {JOINTS} canonical joints in one frame",
            output.name,
            show(&d_o)
        ));
    }
    let declared = model.metadata_props.iter().find(|p| p.key == meta::VARIANT).map(|p| p.value.clone());
    let variant = match (declared, variant) {
        (Some(v), given) => {
            let v: Variant = v.parse().map_err(|e| format!("metadata `{}`: {e}", meta::VARIANT))?;
            if let Some(g) = given.filter(|g| *g != v) {
                return Err(format!("the model is {} (metadata `{}`), but {} was asked for", v.name(), meta::VARIANT, g.name()));
            }
            v
        }
        (None, Some(g)) => g,
        (None, None) => {
            return Err(format!("the model has no `{}` metadata saying which frame it predicts: give the variant (centred or causal)", meta::VARIANT));
        }
    };
    Ok(Contract { input: input.name.clone(), output: output.name.clone(), frames, variant, log_scale_input: log_scale.map(|l| l.name.clone()) })
}

/// A lifter served by ONNX Runtime (batch 1).
pub struct OnnxLifter {
    session: Session,
    contract: Contract,
    metadata: Vec<(String, String)>,
    path: PathBuf,
    /// SHA-256 of the ONNX file, hex: the lifter's identity on classifier cards.
    sha256: String,
}

impl std::fmt::Debug for OnnxLifter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxLifter").field("contract", &self.contract).field("path", &self.path).finish()
    }
}

impl OnnxLifter {
    /// Loads `dir/model.onnx` (or the file) with one intra-op thread. `variant` is needed for
    /// a file without `variant` metadata (a user's own export) and checked against it otherwise.
    pub fn load(dir_or_file: &Path, variant: Option<Variant>) -> Result<Self, LiftError> {
        Self::load_with_threads(dir_or_file, variant, 1)
    }

    /// As [`OnnxLifter::load`] with `threads` intra-op threads.
    pub fn load_with_threads(dir_or_file: &Path, variant: Option<Variant>, threads: usize) -> Result<Self, LiftError> {
        let path = model_file(dir_or_file);
        let bytes = std::fs::read(&path).map_err(|source| LiftError::Io { path: path.clone(), source })?;
        let invalid = |what: String| LiftError::Model { path: path.clone(), what };
        let model = ModelProto::decode(bytes.as_slice()).map_err(|e| invalid(format!("not an ONNX model: {e}")))?;
        let contract = check_contract(&model, variant).map_err(invalid)?;
        let env = runtime::environment().map_err(|e| invalid(e.to_string()))?;
        let ort_err = |e: String| invalid(format!("ONNX Runtime refused the model: {e}"));
        let session = Session::builder(&env)
            .map_err(|e| ort_err(e.to_string()))?
            .with_intra_threads(threads.max(1))
            .map_err(|e| ort_err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| ort_err(e.to_string()))?
            .commit_from_memory(&bytes)
            .map_err(|e| ort_err(e.to_string()))?;
        let metadata = model.metadata_props.iter().map(|p| (p.key.clone(), p.value.clone())).collect();
        let sha256 = format!("{:x}", Sha256::digest(&bytes));
        Ok(OnnxLifter { session, contract, metadata, path, sha256 })
    }

    /// SHA-256 of the ONNX file the lifter was loaded from, hex.
    pub fn sha256(&self) -> &str {
        &self.sha256
    }

    /// What the contract check found.
    pub fn contract(&self) -> &Contract {
        &self.contract
    }

    /// Frames per clip.
    pub fn frames(&self) -> usize {
        self.contract.frames
    }

    /// Which frame the model predicts.
    pub fn variant(&self) -> Variant {
        self.contract.variant
    }

    /// A metadata value of the file.
    pub fn metadata(&self, key: &str) -> Option<&str> {
        self.metadata.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
    }

    /// Whether the model reads the clips' log scale.
    pub fn takes_log_scale(&self) -> bool {
        self.contract.log_scale_input.is_some()
    }

    /// The root-relative 3D pose of one normalised clip (`frames x 12 x 2`) of log scale
    /// `log_scale` (see [`crate::clip::normalise`]; read only by a lifter with a scale input).
    pub fn lift(&mut self, clip: &[f32], log_scale: f32) -> Result<[[f32; 3]; JOINTS], LiftError> {
        let frames = self.contract.frames;
        let invalid = |what: String| LiftError::Model { path: self.path.clone(), what };
        if clip.len() != frames * JOINTS * 2 {
            return Err(invalid(format!("clip of {} values; the model takes {frames} x {JOINTS} x 2 = {}", clip.len(), frames * JOINTS * 2)));
        }
        if let Some(i) = clip.iter().position(|v| !v.is_finite()) {
            return Err(invalid(format!("non-finite value at index {i} of the clip")));
        }
        let input = TensorRef::from_array_view(([1usize, frames, JOINTS, 2], clip)).map_err(|e| invalid(e.to_string()))?;
        let outputs = match &self.contract.log_scale_input {
            Some(name) => {
                if !log_scale.is_finite() {
                    return Err(invalid(format!("non-finite log scale {log_scale}")));
                }
                let scale = [log_scale];
                let scale = TensorRef::from_array_view(([1usize, 1], &scale[..])).map_err(|e| invalid(e.to_string()))?;
                self.session.run(ort::inputs![self.contract.input.as_str() => input, name.as_str() => scale])
            }
            None => self.session.run(ort::inputs![self.contract.input.as_str() => input]),
        }
        .map_err(|e| invalid(e.to_string()))?;
        let value = outputs.get(self.contract.output.as_str()).ok_or_else(|| invalid(format!("no output `{}`", self.contract.output)))?;
        let (_, data) = value.try_extract_tensor::<f32>().map_err(|e| invalid(e.to_string()))?;
        if data.len() != JOINTS * 3 {
            return Err(invalid(format!("{} output values, expected {}", data.len(), JOINTS * 3)));
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(invalid(format!("the model gave a non-finite value at output index {i}")));
        }
        let pose: [[f32; 3]; JOINTS] = std::array::from_fn(|j| [data[3 * j], data[3 * j + 1], data[3 * j + 2]]);
        Ok(crate::clip::root_relative(&pose))
    }
}
