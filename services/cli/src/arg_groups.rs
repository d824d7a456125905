//! The argument groups several subcommands flatten into theirs (`#[command(flatten)]`): how
//! frames are read and people detected and tracked (`pose`, `analyse`), how 2D tracks are put on
//! the lifter's time base and which frame a lifter predicts (`lift`, `analyse`, `eval`,
//! `dataset`), and which rule turns predictions into a stop (`replay`, `eval`, `analyse`).
//! Subcommands take these from here, never from each other's modules.

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use diverwatch_core::evidence::EvidenceConfig;
use diverwatch_core::monitor::{DecisionRule, MonitorConfig};
use diverwatch_core::timebase::TimebaseConfig;
use diverwatch_lifter::swap::{SWAP_GUARD, SwapGuardConfig};
use diverwatch_lifter::{OnnxLifter, Variant};
use diverwatch_pipeline::lift::SERVING_TIMEBASE;
use diverwatch_vision::decode::{MoveNetConfig, YoloConfig};
use diverwatch_vision::source::{self, FrameSource, SourceOptions};
use diverwatch_vision::{Architecture, DetectorConfig, TrackerConfig, default_movenet_path};
use std::path::{Path, PathBuf};

/// The pose network and its decoding.
#[derive(Debug, Clone, Args)]
pub struct DetectorArgs {
    /// Network family: `movenet` (MoveNet multipose, COCO-17, up to 6 people) or `yolo` (a
    /// YOLOv8 / YOLO11-pose ONNX export, output [1, 5 + 3K, anchors]).
    #[arg(long, default_value = "movenet")]
    pub detector: String,
    /// ONNX model file. Default for movenet: the one `scripts/fetch_pose_model.sh` puts in
    /// $DIVERWATCH_CACHE/models (default ~/.cache/diverwatch/models). Required for yolo.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// yolo: keypoint layout name of the export (`coco17`, `diver20` = the paper's 20 points,
    /// or any other name together with --keypoints).
    #[arg(long, default_value = "coco17")]
    pub layout: String,
    /// yolo: keypoints per person (K); default: the layout's count.
    #[arg(long)]
    pub keypoints: Option<usize>,
    /// Network input size: movenet's longer side (multiple of 32, default 256); yolo's square
    /// side when the export's size is dynamic (default 640).
    #[arg(long)]
    pub input_size: Option<u32>,
    /// Person score threshold (default 0.2 for movenet, 0.25 for yolo).
    #[arg(long)]
    pub score: Option<f32>,
    /// yolo: IoU above which non-maximum suppression drops the lower-scoring box.
    #[arg(long, default_value_t = 0.45)]
    pub iou: f32,
    /// yolo: at most this many people per frame.
    #[arg(long, default_value_t = 20)]
    pub max_people: usize,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
}

impl DetectorArgs {
    /// The detector configuration and the model path.
    pub fn config(&self) -> Result<(DetectorConfig, PathBuf)> {
        let arch: Architecture = self.detector.parse().map_err(|e: String| anyhow!("--detector: {e}"))?;
        if let Some(s) = self.score
            && !(0.0..=1.0).contains(&s)
        {
            bail!("--score {s} must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.iou) {
            bail!("--iou {} must be in [0, 1]", self.iou);
        }
        if self.input_size == Some(0) {
            bail!("--input-size must be positive");
        }
        let mut cfg = match arch {
            Architecture::MoveNet => {
                if self.keypoints.is_some_and(|k| k != 17) || self.layout != "coco17" {
                    bail!("movenet emits the 17 COCO keypoints: --layout and --keypoints are for yolo");
                }
                let mut c = DetectorConfig::movenet();
                c.movenet = MoveNetConfig { score_threshold: self.score.unwrap_or(MoveNetConfig::default().score_threshold) };
                c
            }
            Architecture::Yolo => {
                let known = diverwatch_core::layout::KeypointLayout::by_name(&self.layout).ok();
                let k = match (known, self.keypoints) {
                    (Some(l), Some(k)) if k != l.points => bail!("--layout {} has {} keypoints, not --keypoints {k}", l.name, l.points),
                    (Some(l), _) => l.points,
                    (None, Some(k)) if k > 0 => k,
                    (None, _) => bail!("--layout {} is not a known layout (coco17, diver20, blazepose33, canonical12): give --keypoints K too", self.layout),
                };
                DetectorConfig::yolo(YoloConfig {
                    keypoints: k,
                    layout: self.layout.clone(),
                    score_threshold: self.score.unwrap_or(YoloConfig::default().score_threshold),
                    iou_threshold: self.iou,
                    max_detections: self.max_people.max(1),
                })
            }
        };
        cfg.input_size = self.input_size;
        cfg.threads = self.threads.max(1);
        let model = match (&self.model, arch) {
            (Some(m), _) => m.clone(),
            (None, Architecture::MoveNet) => default_movenet_path(),
            (None, Architecture::Yolo) => bail!("--detector yolo needs --model FILE (your YOLOv8/YOLO11-pose ONNX export)"),
        };
        Ok((cfg, model))
    }
}

/// The diver tracker.
#[derive(Debug, Clone, Args)]
pub struct TrackerArgs {
    /// Consecutive detections before a person gets a track identity.
    #[arg(long, default_value_t = 3)]
    pub birth_hits: u32,
    /// Consecutive frames without a detection after which a track ends (its identity is not reused).
    #[arg(long, default_value_t = 5)]
    pub death_misses: u32,
    /// Largest assignment cost accepted (0 = same place, 1 = nothing in common).
    #[arg(long, default_value_t = 0.8)]
    pub max_cost: f32,
}

impl TrackerArgs {
    pub fn config(&self) -> Result<TrackerConfig> {
        let c = TrackerConfig { birth_hits: self.birth_hits, death_misses: self.death_misses, max_cost: self.max_cost, ..TrackerConfig::default() };
        c.validate().map_err(|e| anyhow!("tracker: {e}"))?;
        Ok(c)
    }
}

/// Where frames come from.
#[derive(Debug, Clone, Args)]
pub struct FramesArgs {
    /// Frames: a directory of PNG/JPEG images (file-name order), a video file (decoded by the
    /// ffmpeg command), an MCAP file with foxglove.CompressedImage or foxglove.RawImage
    /// channels, or a V4L2 camera /dev/videoN (read through ffmpeg, frames stamped with the wall clock).
    #[arg(long)]
    pub source: PathBuf,
    /// Frame rate of image directories; with --resample, the rate a video is resampled to.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Resample a video to --fps (the method runs at 10 Hz).
    #[arg(long)]
    pub resample: bool,
    /// MCAP sources: only this image topic.
    #[arg(long)]
    pub topic: Option<String>,
    /// Stop after this many frames.
    #[arg(long)]
    pub max_frames: Option<u64>,
}

impl FramesArgs {
    pub fn open(&self) -> Result<FrameSource> {
        let opts = SourceOptions { fps: self.fps, resample: self.resample, topic: self.topic.clone() };
        source::open(&self.source, &opts).with_context(|| format!("--source {}", self.source.display()))
    }
}

/// Frames -> pose network -> tracker: what `pose` and `analyse` share.
#[derive(Debug, Clone, Args)]
pub struct VisionArgs {
    #[command(flatten)]
    pub source: FramesArgs,
    #[command(flatten)]
    pub detector: DetectorArgs,
    #[command(flatten)]
    pub tracker: TrackerArgs,
    /// Camera name in the keys (`diverwatch/<robot>/camera/<cam>/...`).
    #[arg(long, default_value = "front")]
    pub camera: String,
    /// Calibration: a Kalibr camchain or ROS camera_info YAML, published as the camera info
    /// (the lifter undistorts with it). Without it: a nominal pinhole, no distortion, fx = fy =
    /// the frame width (about 53 degrees across), principal point at the centre.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Kalibr camchains: which camera (default: the first, cam0).
    #[arg(long)]
    pub calibration_camera: Option<String>,
    /// Also draw every frame's skeletons (colour = track) as PNGs into this directory.
    #[arg(long)]
    pub draw: Option<PathBuf>,
}

#[derive(Debug, Clone, Args)]
pub struct VariantArg {
    /// Which frame the model predicts, for an ONNX file without `variant` metadata (a user's own
    /// export): `centred` (the clip's centre frame) or `causal` (its last frame).
    #[arg(long)]
    pub variant: Option<String>,
}

/// Whether the detector's left/right swaps are undone before lifting ([`SwapGuard`]).
///
/// [`SwapGuard`]: diverwatch_lifter::swap::SwapGuard
#[derive(Debug, Clone, Args)]
pub struct SwapGuardArg {
    /// `on`: a relabelling of the arms or the legs that explains a 2D pose far better than the
    /// detector's labels is undone before the lifter sees it (at most 5 frames in a row);
    /// `off`: the detector's labels as they come.
    #[arg(long, value_enum, default_value_t = OnOff::On)]
    pub swap_guard: OnOff,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OnOff {
    On,
    Off,
}

impl SwapGuardArg {
    pub fn config(&self) -> Option<SwapGuardConfig> {
        (self.swap_guard == OnOff::On).then_some(SWAP_GUARD)
    }
}

/// How 2D tracks are put on the lifter's 10 Hz grid (SPEC section 3's time base): joints and
/// frames the detector missed are interpolated across short gaps instead of restarting the
/// 27-frame buffer.
#[derive(Debug, Clone, Args)]
pub struct TimebaseArgs {
    /// Joints below this detector confidence count as missing (interpolated across short gaps).
    #[arg(long, default_value_t = SERVING_TIMEBASE.min_confidence)]
    pub min_confidence: f32,
    /// Longest gap, seconds, of a joint or a whole track that is interpolated; a longer one
    /// restarts the track's buffer.
    #[arg(long, default_value_t = SERVING_TIMEBASE.max_gap_ns as f64 / 1e9)]
    pub max_gap_s: f64,
    #[command(flatten)]
    pub swap: SwapGuardArg,
    /// `on`: after a track (re)starts, a lifted pose from its first frame, the clip's older
    /// frames not yet held filled with its oldest one (edge padding, as VideoPose3D pads a
    /// sequence's start); `off`: no pose until the whole clip is held (2.7 s at 27 frames).
    #[arg(long, value_enum, default_value_t = OnOff::On)]
    pub edge_padding: OnOff,
}

impl TimebaseArgs {
    /// Whether the lift stage pads a track's first clips (`--edge-padding`).
    pub fn edge_padding(&self) -> bool {
        self.edge_padding == OnOff::On
    }

    pub fn config(&self) -> Result<TimebaseConfig> {
        if !(0.0..=1.0).contains(&self.min_confidence) {
            bail!("--min-confidence {} is not between 0 and 1", self.min_confidence);
        }
        if !(self.max_gap_s.is_finite() && (0.0..=5.0).contains(&self.max_gap_s)) {
            bail!("--max-gap-s {} is not between 0 and 5 seconds", self.max_gap_s);
        }
        Ok(TimebaseConfig { max_gap_ns: (self.max_gap_s * 1e9).round() as i64, min_confidence: self.min_confidence, ..SERVING_TIMEBASE })
    }
}

impl VariantArg {
    pub fn get(&self) -> Result<Option<Variant>> {
        self.variant.as_deref().map(|v| v.parse::<Variant>().map_err(|e| anyhow!("--variant: {e}"))).transpose()
    }
}

/// The lifter at `model` (a model directory or an ONNX file), its variant from `variant` where
/// the file does not say; errors name `flag` (`--model` of `lift`, `--lifter` of `analyse`).
pub fn load_lifter(flag: &str, model: &Path, variant: &VariantArg) -> Result<OnnxLifter> {
    OnnxLifter::load(model, variant.get()?).map_err(|e| anyhow!("{flag} {}: {e}", model.display()))
}

/// How window predictions become a stop decision (flattened into replay, eval and analyse).
#[derive(Debug, Clone, Args)]
pub struct RuleArgs {
    /// Decision rule: `paper` (the G = 15 / delta = 7 consistency check, the baseline) or
    /// `evidence` (a CUSUM of the predictions' log-likelihood ratios whose threshold is set
    /// from --false-alarms-per-hour; see diverwatch_core::evidence).
    #[arg(long, default_value = "paper", value_parser = ["paper", "evidence"])]
    pub rule: String,
    /// The evidence rule's false-alarm budget, alarms per diver-hour of swimming: its stop
    /// threshold is ln(samples per hour / budget) nats.
    #[arg(long, default_value_t = diverwatch_core::evidence::DEFAULT_FALSE_ALARMS_PER_HOUR)]
    pub false_alarms_per_hour: f64,
    /// The evidence rule's sampling interval, seconds (one evidence sample per interval).
    #[arg(long, default_value_t = 0.5)]
    pub evidence_interval_s: f64,
    /// The evidence rule's clip of each sample's log-likelihood ratio, nats (+-): the most one
    /// sample can add, so that threshold / clip samples at least make an alarm.
    #[arg(long, default_value_t = diverwatch_core::evidence::DEFAULT_LLR_CLIP)]
    pub evidence_llr_clip: f64,
}

impl RuleArgs {
    /// `cfg` with the chosen rule.
    pub fn apply(&self, mut cfg: MonitorConfig) -> Result<MonitorConfig> {
        if self.rule == "evidence" {
            cfg.rule = DecisionRule::Evidence(self.evidence(self.false_alarms_per_hour).context("--rule evidence")?);
        }
        cfg.validate().context("monitor configuration")?;
        Ok(cfg)
    }

    /// The evidence rule with these flags' interval and clip, its threshold set from `budget`
    /// (alarms per diver-hour); errors name the flag.
    pub fn evidence(&self, budget: f64) -> Result<EvidenceConfig> {
        evidence_config(budget, self.evidence_interval_s, self.evidence_llr_clip, ["--false-alarms-per-hour", "--evidence-interval-s", "--evidence-llr-clip"])
    }

    /// A line saying which rule decides, for reports.
    pub fn describe(cfg: &MonitorConfig) -> Option<String> {
        match cfg.rule {
            DecisionRule::Consistency => None,
            DecisionRule::Evidence(e) => Some(format!(
                "evidence rule: one sample per {:.2} s, LLR clip {:.1} nats, stop threshold {:.2} nats, swimming threshold {:.1} nats",
                e.sample_interval_ns as f64 * 1e-9,
                e.llr_clip,
                e.stop_threshold,
                e.swim_threshold
            )),
        }
    }
}

/// The evidence rule for a false-alarm `budget` (alarms per diver-hour), one sample per
/// `interval_s`, each clipped to +-`llr_clip` nats; an error names the flag or key of the bad
/// value (`names`: budget, interval, clip), so `--rule evidence` and the `[monitor]` section of
/// a configuration file check the same way.
pub fn evidence_config(budget: f64, interval_s: f64, llr_clip: f64, names: [&str; 3]) -> Result<EvidenceConfig> {
    let [budget_name, interval_name, clip_name] = names;
    if !(budget.is_finite() && budget > 0.0) {
        anyhow::bail!("{budget_name} must be a number > 0, got {budget}");
    }
    if !(interval_s.is_finite() && interval_s > 0.0 && interval_s <= 60.0) {
        anyhow::bail!("{interval_name} must be a number of seconds > 0 and at most 60, got {interval_s}");
    }
    if !(llr_clip.is_finite() && llr_clip > 0.0) {
        anyhow::bail!("{clip_name} must be a number of nats > 0, got {llr_clip}");
    }
    Ok(EvidenceConfig::for_budget(budget, (interval_s * 1e9).round() as i64)?.with_llr_clip(llr_clip)?)
}

/// Which burn backend trains the networks (`train`, `bench`, `bench-train`, `lift train`).
#[derive(Debug, Clone, Args)]
pub struct BackendArgs {
    /// Training backend: `flex` (default), `ndarray` (built with `--features ndarray`),
    /// `libtorch` (`--features tch`) or `cuda` / `cuda:INDEX` (`--features cuda`, needs an
    /// NVIDIA GPU). Trained networks are exported to ONNX and served by ONNX Runtime whichever
    /// trained them.
    #[arg(long, default_value = "flex")]
    pub backend: String,
}

impl BackendArgs {
    /// The backend, checked: parsed, compiled into this binary, its device answering.
    pub fn backend(&self) -> Result<diverwatch_nn::TrainBackend> {
        let backend: diverwatch_nn::TrainBackend = self.backend.parse().map_err(|e: String| anyhow!("--backend: {e}"))?;
        diverwatch_nn::device(backend).map_err(|e| anyhow!("--backend: {e}"))?;
        Ok(backend)
    }
}

/// The networks' training schedule (`train`, `bench`): each flag left out keeps the trainer's
/// default, so a card or a bench row says what ran.
#[derive(Debug, Clone, Default, Args)]
pub struct ScheduleArgs {
    /// Training epochs of the networks (early stopping may end sooner) [default: 50, the
    /// paper's; 5 with `bench --quick`].
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Masked-value pre-training epochs of the transformer (early stopping may end sooner)
    /// [default: 300, the paper's; 3 with `bench --quick`].
    #[arg(long)]
    pub pretrain_epochs: Option<usize>,
    /// Early stopping of the networks: end training after this many epochs without a better
    /// validation balanced accuracy, and the transformer's pre-training after this many without
    /// a lower validation masked-value MSE; the best epoch is kept (0: run every epoch)
    /// [default: 10].
    #[arg(long)]
    pub patience: Option<usize>,
    /// Adam's learning rate of the networks, pre-training and fine-tuning alike [default: 1e-3].
    #[arg(long)]
    pub learning_rate: Option<f64>,
}

impl ScheduleArgs {
    /// `opts` with every flag given, checked.
    pub fn apply(&self, opts: &mut diverwatch_models::TrainOptions) -> Result<()> {
        if let Some(lr) = self.learning_rate {
            if !(lr.is_finite() && lr > 0.0 && lr <= 1.0) {
                bail!("--learning-rate must be a number > 0 and at most 1, got {lr}");
            }
            opts.learning_rate = lr;
        }
        opts.epochs = self.epochs.unwrap_or(opts.epochs);
        opts.pretrain_epochs = self.pretrain_epochs.unwrap_or(opts.pretrain_epochs);
        opts.patience = self.patience.unwrap_or(opts.patience);
        Ok(())
    }
}
