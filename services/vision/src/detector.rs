//! A pose network served by ONNX Runtime (through `diverwatch_nn::runtime`, the one place the
//! library is found and loaded): letterbox, inference, decoding, each timed, batch 1, any frame
//! size.

use crate::decode::{self, DecodeError, MOVENET_VALUES, MoveNetConfig, YoloConfig};
use crate::letterbox::{self, Letterbox};
use diverwatch_proto::Detection2d;
use image::RgbImage;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// File name of the MoveNet multipose model that `scripts/fetch_pose_model.sh` writes.
pub const MOVENET_FILE: &str = "movenet-multipose.onnx";

/// Where `scripts/fetch_pose_model.sh` puts the MoveNet model: `$DIVERWATCH_CACHE` (default
/// `$HOME/.cache/diverwatch`)`/models/movenet-multipose.onnx`.
pub fn default_movenet_path() -> PathBuf {
    let cache = std::env::var_os("DIVERWATCH_CACHE")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/diverwatch")))
        .unwrap_or_else(|| PathBuf::from(".cache/diverwatch"));
    cache.join("models").join(MOVENET_FILE)
}

/// Which family of network, and so which input and output contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Architecture {
    /// MoveNet multipose: int32 `[1, H, W, 3]` in 0..=255, H and W multiples of 32; `[1, 6, 56]` out.
    MoveNet,
    /// YOLOv8 / YOLO11-pose export: float `[1, 3, H, W]` in [0, 1]; `[1, 5 + 3K, anchors]` out.
    Yolo,
}

impl std::str::FromStr for Architecture {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "movenet" => Ok(Architecture::MoveNet),
            "yolo" => Ok(Architecture::Yolo),
            other => Err(format!("unknown detector `{other}`: expected movenet or yolo")),
        }
    }
}

/// Settings of a [`PoseDetector`].
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorConfig {
    pub architecture: Architecture,
    /// MoveNet: the input's longer side (rounded up to a multiple of 32; default 256, the size
    /// it was trained at). YOLO: the square input side when the model's input size is dynamic
    /// (default 640); a model with a fixed size uses its own.
    pub input_size: Option<u32>,
    /// YOLO decoding (keypoint count and layout, thresholds).
    pub yolo: YoloConfig,
    /// MoveNet decoding (person score threshold).
    pub movenet: MoveNetConfig,
    /// ONNX Runtime intra-op threads.
    pub threads: usize,
}

impl DetectorConfig {
    /// MoveNet multipose with its defaults.
    pub fn movenet() -> Self {
        DetectorConfig { architecture: Architecture::MoveNet, input_size: None, yolo: YoloConfig::default(), movenet: MoveNetConfig::default(), threads: 2 }
    }

    /// A YOLO-pose export decoded with `yolo`.
    pub fn yolo(yolo: YoloConfig) -> Self {
        DetectorConfig { architecture: Architecture::Yolo, yolo, ..DetectorConfig::movenet() }
    }
}

/// Why the detector failed; every variant names the model file.
#[derive(Debug, thiserror::Error)]
pub enum DetectorError {
    #[error("pose model {path}: not found (MoveNet: run scripts/fetch_pose_model.sh; YOLO: pass your export with --model)")]
    Missing { path: PathBuf },
    #[error("pose model {path}: {what}")]
    Model { path: PathBuf, what: String },
    #[error("pose model {path}: ONNX Runtime: {what}")]
    Runtime { path: PathBuf, what: String },
    #[error("pose model {path}: {source}")]
    Decode { path: PathBuf, source: DecodeError },
    #[error("ONNX Runtime: {0}")]
    Environment(String),
}

/// Wall time of the three steps of one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    /// Letterbox and tensor fill.
    pub preprocess: Duration,
    /// ONNX Runtime's `run`, nothing else.
    pub inference: Duration,
    /// Decoding (and NMS) into detections.
    pub decode: Duration,
}

/// A loaded pose network.
pub struct PoseDetector {
    session: Session,
    cfg: DetectorConfig,
    path: PathBuf,
    input_name: String,
    output_name: String,
    /// Input height and width when the model fixes them.
    fixed_hw: Option<(u32, u32)>,
    floats: Vec<f32>,
    ints: Vec<i32>,
}

impl std::fmt::Debug for PoseDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PoseDetector").field("path", &self.path).field("cfg", &self.cfg).field("fixed_hw", &self.fixed_hw).finish()
    }
}

fn tensor_info(v: &ValueType) -> Option<(TensorElementType, Vec<i64>)> {
    match v {
        ValueType::Tensor { ty, shape, .. } => Some((*ty, shape.iter().copied().collect())),
        _ => None,
    }
}

impl PoseDetector {
    /// Loads the model at `path` for `cfg`, checking its input and output against the
    /// architecture's contract.
    pub fn load(path: &Path, cfg: DetectorConfig) -> Result<PoseDetector, DetectorError> {
        if !path.is_file() {
            return Err(DetectorError::Missing { path: path.into() });
        }
        let model_err = |what: String| DetectorError::Model { path: path.into(), what };
        let rt_err = |e: &dyn std::fmt::Display| DetectorError::Runtime { path: path.into(), what: e.to_string() };
        if cfg.architecture == Architecture::Yolo && cfg.yolo.keypoints == 0 {
            return Err(model_err("a YOLO-pose model needs at least one keypoint".into()));
        }
        let env = diverwatch_nn::runtime::environment().map_err(|e| DetectorError::Environment(e.to_string()))?;
        let session = Session::builder(&env)
            .map_err(|e| rt_err(&e))?
            .with_intra_threads(cfg.threads.max(1))
            .map_err(|e| rt_err(&e))?
            .with_inter_threads(1)
            .map_err(|e| rt_err(&e))?
            .commit_from_file(path)
            .map_err(|e| rt_err(&e))?;
        let [input] = session.inputs() else {
            return Err(model_err(format!("{} inputs; a pose network has one image input", session.inputs().len())));
        };
        let [output] = session.outputs() else {
            return Err(model_err(format!("{} outputs; expected one", session.outputs().len())));
        };
        let (in_ty, in_shape) = tensor_info(input.dtype()).ok_or_else(|| model_err("the input is not a tensor".into()))?;
        let (_, out_shape) = tensor_info(output.dtype()).ok_or_else(|| model_err("the output is not a tensor".into()))?;
        let fixed = |a: i64, b: i64| (a > 0 && b > 0).then_some((a as u32, b as u32));
        let fixed_hw = match (cfg.architecture, in_ty, in_shape.as_slice()) {
            (Architecture::MoveNet, TensorElementType::Int32, [_, h, w, 3]) => fixed(*h, *w),
            (Architecture::Yolo, TensorElementType::Float32, [_, 3, h, w]) => fixed(*h, *w),
            (arch, ty, shape) => {
                let want = match arch {
                    Architecture::MoveNet => "int32 [1, H, W, 3] (MoveNet)",
                    Architecture::Yolo => "float32 [1, 3, H, W] (YOLO-pose)",
                };
                return Err(model_err(format!("input `{}` is {ty:?} {shape:?}, expected {want}", input.name())));
            }
        };
        match (cfg.architecture, out_shape.as_slice()) {
            (Architecture::MoveNet, [_, _, v]) if *v == MOVENET_VALUES as i64 || *v < 0 => {}
            (Architecture::Yolo, [_, c, a]) => {
                let want = (5 + 3 * cfg.yolo.keypoints) as i64;
                if *c != want && *a != want && *c > 0 && *a > 0 {
                    let k_of = |v: i64| if v >= 5 && (v - 5) % 3 == 0 { format!("{} keypoints", (v - 5) / 3) } else { "no whole keypoint count".into() };
                    return Err(model_err(format!(
                        "output `{}` is {out_shape:?}: {c} rows ({}), but the configuration says {} keypoints ({want} rows)",
                        output.name(),
                        k_of(*c),
                        cfg.yolo.keypoints
                    )));
                }
            }
            (arch, shape) => {
                let want = match arch {
                    Architecture::MoveNet => format!("[1, 6, {MOVENET_VALUES}]"),
                    Architecture::Yolo => format!("[1, {}, anchors]", 5 + 3 * cfg.yolo.keypoints),
                };
                return Err(model_err(format!("output `{}` is {shape:?}, expected {want}", output.name())));
            }
        }
        let input_name = input.name().to_string();
        let output_name = output.name().to_string();
        Ok(PoseDetector { session, cfg, path: path.into(), input_name, output_name, fixed_hw, floats: Vec::new(), ints: Vec::new() })
    }

    /// The keypoint layout of the detections (`coco17` for MoveNet).
    pub fn layout(&self) -> &str {
        match self.cfg.architecture {
            Architecture::MoveNet => "coco17",
            Architecture::Yolo => &self.cfg.yolo.layout,
        }
    }

    /// The configuration the detector was loaded with.
    pub fn config(&self) -> &DetectorConfig {
        &self.cfg
    }

    /// Where the network input sits for a frame of `w x h`.
    pub fn letterbox_for(&self, w: u32, h: u32) -> Letterbox {
        match (self.cfg.architecture, self.fixed_hw) {
            (_, Some((ih, iw))) => Letterbox::fit(w, h, iw, ih),
            (Architecture::MoveNet, None) => Letterbox::fit_longer_side(w, h, self.cfg.input_size.unwrap_or(256), 32),
            (Architecture::Yolo, None) => {
                // YOLO exports stride 32 too.
                let s = self.cfg.input_size.unwrap_or(640).div_ceil(32).max(1) * 32;
                Letterbox::fit(w, h, s, s)
            }
        }
    }

    /// Every person in `img`, in frame pixels, highest score first, with the time of each step.
    pub fn detect(&mut self, img: &RgbImage) -> Result<(Vec<Detection2d>, Timings), DetectorError> {
        let (w, h) = img.dimensions();
        if w == 0 || h == 0 {
            return Err(DetectorError::Model { path: self.path.clone(), what: "empty frame (0 pixels)".into() });
        }
        let t0 = Instant::now();
        let lb = self.letterbox_for(w, h);
        let shape_hw = (lb.height as usize, lb.width as usize);
        match self.cfg.architecture {
            Architecture::MoveNet => letterbox::fill_nhwc_i32(img, &lb, 0, &mut self.ints),
            Architecture::Yolo => letterbox::fill_nchw_unit(img, &lb, 114, &mut self.floats),
        }
        let t1 = Instant::now();
        let rt_err = |what: String| DetectorError::Runtime { path: self.path.clone(), what };
        let outputs = match self.cfg.architecture {
            Architecture::MoveNet => {
                let t = TensorRef::from_array_view(([1usize, shape_hw.0, shape_hw.1, 3], self.ints.as_slice())).map_err(|e| rt_err(e.to_string()))?;
                self.session.run(ort::inputs![self.input_name.as_str() => t])
            }
            Architecture::Yolo => {
                let t = TensorRef::from_array_view(([1usize, 3, shape_hw.0, shape_hw.1], self.floats.as_slice())).map_err(|e| rt_err(e.to_string()))?;
                self.session.run(ort::inputs![self.input_name.as_str() => t])
            }
        }
        .map_err(|e| rt_err(e.to_string()))?;
        let t2 = Instant::now();
        let value = outputs.get(self.output_name.as_str()).ok_or_else(|| rt_err(format!("no output `{}`", self.output_name)))?;
        let (shape, data) = value.try_extract_tensor::<f32>().map_err(|e| rt_err(e.to_string()))?;
        let shape: Vec<usize> = shape.iter().map(|&d| d.max(0) as usize).collect();
        let detections = match self.cfg.architecture {
            Architecture::MoveNet => decode::decode_movenet(data, &shape, &self.cfg.movenet, &lb, w, h),
            Architecture::Yolo => decode::decode_yolo(data, &shape, &self.cfg.yolo, &lb, w, h),
        }
        .map_err(|source| DetectorError::Decode { path: self.path.clone(), source })?;
        let t3 = Instant::now();
        Ok((detections, Timings { preprocess: t1 - t0, inference: t2 - t1, decode: t3 - t2 }))
    }
}
