//! `diverwatch lift`: the 2D-to-3D lifter (SPEC section 4).
//!
//! - `diverwatch lift [--model DIR|FILE] [node options]`: the lift service stage. Subscribes to
//!   every diver's `.../pose2d` and every camera's `.../info`, keeps one 27-frame buffer per
//!   (robot, track), and publishes `Pose3d` with source `lifted` on the same track's
//!   `.../pose3d`, which the `imu` stage reads unchanged.
//! - `diverwatch lift train`: trains the network on recordings (2D observations, 3D truth,
//!   calibration), exports `model.onnx` and `card.json`.
//! - `diverwatch lift eval`: MPJPE (raw and scale-aligned) and the error of the lifted
//!   acceleration (what the pseudo-IMU reads) of one or more models on recordings, through the
//!   serving path (ONNX Runtime).
//! - `diverwatch lift run`: lifts a recording offline into a new recording whose `.../pose3d`
//!   channels hold the lifted poses (for `features`, `source`, `demo`-style chains).
//! - `diverwatch lift bench`: cost per frame (normalisation plus ONNX Runtime, one thread), medians.

use crate::service_node::NodeArgs;
use crate::shared::DEFAULT_LIFTER;
use crate::stage_service::{self, Feed, Route, Shell};
use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Subcommand};
use diverwatch_core::camera::PinholeCamera;
use diverwatch_core::timebase::TimebaseConfig;
use diverwatch_lifter::clip::{self, ClipSet, TrackData};
use diverwatch_lifter::train::{LiftTrainOptions, parameters};
use diverwatch_lifter::{JOINTS, LifterCard, MotionError, Mpjpe, OnnxLifter, TrainedLifter, Variant, net};
use diverwatch_pipeline::lift::{LiftInput, LiftStage, Lifted, SERVING_TIMEBASE, camera_of, canonical, lifted_msg};
use diverwatch_pipeline::{KeyedStamper, StageError};
use diverwatch_proto::{CameraInfo, KeyExpr, Pose3d, PoseFrame, RECORDING_METADATA, Topic, TrackedPose2d};
use diverwatch_recording::{RecordingReader, RecordingWriter};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Clone, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct LiftArgs {
    #[command(subcommand)]
    pub command: Option<LiftCommand>,
    #[command(flatten)]
    pub serve: ServeArgs,
}

#[derive(Debug, Clone, Subcommand)]
pub enum LiftCommand {
    /// Train a lifter on recordings with 2D observations, 3D ground truth and calibration
    /// (e.g. from `diverwatch simulate`), export it to ONNX with its model card.
    Train(TrainArgs),
    /// MPJPE of lifters on recordings through ONNX Runtime: raw and after scale alignment.
    Eval(EvalArgs),
    /// Lift a recording offline: copy it with its `.../pose3d` channels replaced by lifted poses.
    Run(RunArgs),
    /// Cost per frame of lifters (clip normalisation plus ONNX Runtime, batch 1, one thread).
    Bench(BenchArgs),
}

/// The service: `diverwatch lift --model DIR`.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Lifter: a model directory (`model.onnx` + `card.json`) or an ONNX file with the lifter
    /// contract (input [1, frames, 12, 2], output [1, 1, 12, 3]; see the README).
    #[arg(long, default_value = DEFAULT_LIFTER)]
    pub model: PathBuf,
    #[command(flatten)]
    pub variant: VariantArg,
    #[command(flatten)]
    pub timebase: TimebaseArgs,
}

#[derive(Debug, Clone, Args)]
pub struct VariantArg {
    /// Which frame the model predicts, for an ONNX file without `variant` metadata (a user's own
    /// export): `centred` (the clip's centre frame) or `causal` (its last frame).
    #[arg(long)]
    pub variant: Option<String>,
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
}

impl TimebaseArgs {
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
    fn get(&self) -> Result<Option<Variant>> {
        self.variant.as_deref().map(|v| v.parse::<Variant>().map_err(|e| anyhow!("--variant: {e}"))).transpose()
    }
}

#[derive(Debug, Clone, Args)]
pub struct TrainArgs {
    /// Training recordings (MCAP with `.../pose2d`, `.../truth/pose3d` and camera info).
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Validation recordings (other divers); the best epoch on them is kept.
    #[arg(long, num_args = 1..)]
    pub validation: Vec<PathBuf>,
    /// `centred` (predicts the centre frame, 13 frames of latency) or `causal` (the last frame).
    #[arg(long, default_value = "centred")]
    pub variant: String,
    /// Hidden channels.
    #[arg(long, default_value_t = 128)]
    pub channels: usize,
    #[arg(long, default_value_t = 10)]
    pub epochs: usize,
    #[arg(long, default_value_t = 256)]
    pub batch_size: usize,
    #[arg(long, default_value_t = 1e-3)]
    pub learning_rate: f64,
    /// Keep every stride-th training clip of each continuous run (clips overlap by 26 frames).
    #[arg(long, default_value_t = 2)]
    pub stride: usize,
    /// No horizontal-flip augmentation.
    #[arg(long)]
    pub no_flip: bool,
    /// Weight of the acceleration loss: the error of the second difference of three consecutive
    /// predictions against the truth's, added to the MPJPE (both metres). 0: MPJPE alone.
    /// Above 0 every stride-th clip comes with its two grid neighbours.
    #[arg(long, default_value_t = 0.0)]
    pub motion_weight: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output model directory.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    /// Lifters (directories or ONNX files), each evaluated on the same clips.
    #[arg(long, required = true, num_args = 1..)]
    pub model: Vec<PathBuf>,
    /// Recordings with 2D observations, 3D truth and calibration.
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    #[command(flatten)]
    pub variant: VariantArg,
    /// Also write the figures as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    #[arg(long, default_value = DEFAULT_LIFTER)]
    pub model: PathBuf,
    #[command(flatten)]
    pub variant: VariantArg,
    #[command(flatten)]
    pub timebase: TimebaseArgs,
    /// Input recording (its `.../pose2d` and camera info are lifted).
    #[arg(long = "in")]
    pub input: PathBuf,
    /// Output recording: every message of the input except `.../pose3d`, plus the lifted poses.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Lifters to time.
    #[arg(long, required = true, num_args = 1..)]
    pub model: Vec<PathBuf>,
    #[command(flatten)]
    pub variant: VariantArg,
    /// Frames timed per model (after 50 warm-up frames).
    #[arg(long, default_value_t = 2000)]
    pub frames: usize,
    /// Recording whose clips are timed (default: a fixed pseudo-random clip).
    #[arg(long)]
    pub data: Option<PathBuf>,
}

pub fn run(a: LiftArgs) -> Result<()> {
    match a.command {
        None => serve(a.serve),
        Some(LiftCommand::Train(t)) => train(t),
        Some(LiftCommand::Eval(e)) => eval(e),
        Some(LiftCommand::Run(r)) => run_offline(r),
        Some(LiftCommand::Bench(b)) => bench(b),
    }
}

// ---------------------------------------------------------------------------------------------
// Reading recordings.

/// Counted skips while reading a recording.
#[derive(Debug, Clone, Copy, Default)]
struct ReadStats {
    poses_2d: u64,
    truth: u64,
    /// 2D poses of a camera whose calibration had not been seen yet.
    uncalibrated: u64,
    malformed: u64,
}

/// Every diver track of one recording: undistorted 2D observations and camera-frame truth.
fn read_tracks(path: &Path) -> Result<(BTreeMap<u32, TrackData>, ReadStats, bool)> {
    let reader = RecordingReader::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let synthetic = reader.metadata(RECORDING_METADATA)?.is_some_and(|m| m.get("synthetic").is_some_and(|v| v == "true"));
    let mut cameras: HashMap<String, PinholeCamera> = HashMap::new();
    let mut tracks: BTreeMap<u32, TrackData> = BTreeMap::new();
    let mut stats = ReadStats::default();
    for m in reader.messages()? {
        let m = m?;
        let Some(key) = KeyExpr::parse(&m.topic) else { continue };
        match key.topic {
            Topic::CameraInfo { camera } => match reader.decode::<CameraInfo>(&m).ok().as_ref().and_then(camera_of) {
                Some(c) => {
                    cameras.insert(camera, c);
                }
                None => stats.malformed += 1,
            },
            Topic::Pose2d { track } => {
                let Ok(p) = reader.decode::<TrackedPose2d>(&m) else {
                    stats.malformed += 1;
                    continue;
                };
                let Some(cam) = cameras.get(&p.camera) else {
                    stats.uncalibrated += 1;
                    continue;
                };
                let Ok(kp) = canonical(&p) else {
                    stats.malformed += 1;
                    continue;
                };
                stats.poses_2d += 1;
                tracks.entry(track).or_default().observations.push(clip::undistorted(cam, p.header.capture_ns, &kp));
            }
            Topic::TruthPose3d { track } => {
                let Ok(p) = reader.decode::<Pose3d>(&m) else {
                    stats.malformed += 1;
                    continue;
                };
                if p.frame != PoseFrame::Camera || p.joints.len() != JOINTS {
                    stats.malformed += 1;
                    continue;
                }
                stats.truth += 1;
                let joints = std::array::from_fn(|j| p.joints[j]);
                tracks.entry(track).or_default().truth.push((p.header.capture_ns, joints));
            }
            _ => {}
        }
    }
    Ok((tracks, stats, synthetic))
}

/// Which clips [`clips_of`] takes from each track.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Clips {
    /// Every stride-th clip of each continuous run.
    Single { stride: usize },
    /// Every stride-th clip with its two grid neighbours, in triples
    /// ([`clip::track_motion_clips`]).
    Triples { stride: usize },
}

/// The clips of every track of every recording, with a line per recording.
fn clips_of(paths: &[PathBuf], variant: Variant, frames: usize, which: Clips) -> Result<(ClipSet, Vec<String>, bool)> {
    let mut all = ClipSet::new(frames);
    let mut names = Vec::new();
    let mut synthetic = false;
    for p in paths {
        let (tracks, stats, syn) = read_tracks(p)?;
        synthetic |= syn;
        let before = all.len();
        for t in tracks.values() {
            all.extend(&match which {
                Clips::Single { stride } => clip::track_clips(t, variant, frames, stride, TimebaseConfig::default()),
                Clips::Triples { stride } => clip::track_motion_clips(t, variant, frames, stride, TimebaseConfig::default()),
            });
        }
        if stats.poses_2d == 0 || stats.truth == 0 {
            bail!(
                "{}: {} usable 2D poses and {} ground-truth poses ({} before any camera calibration, {} malformed); lifting needs `.../pose2d`, `.../truth/pose3d` (camera frame) and `camera/<cam>/info` channels",
                p.display(),
                stats.poses_2d,
                stats.truth,
                stats.uncalibrated,
                stats.malformed
            );
        }
        eprintln!(
            "{}: {} clips from {} tracks ({} 2D poses, {} before calibration, {} malformed)",
            p.display(),
            all.len() - before,
            tracks.len(),
            stats.poses_2d,
            stats.uncalibrated,
            stats.malformed
        );
        names.push(p.file_name().map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into_owned()));
    }
    Ok((all, names, synthetic))
}

// ---------------------------------------------------------------------------------------------
// train / eval / bench / run.

fn train(a: TrainArgs) -> Result<()> {
    let variant: Variant = a.variant.parse().map_err(|e| anyhow!("--variant: {e}"))?;
    let frames = net::FRAMES;
    if !(a.motion_weight.is_finite() && a.motion_weight >= 0.0) {
        bail!("--motion-weight {}: must be 0 or more", a.motion_weight);
    }
    let motion = a.motion_weight > 0.0;
    let (train_which, val_which) = if motion {
        // Validation triples at stride 3 tile each run: every clip counted once.
        (Clips::Triples { stride: a.stride }, Clips::Triples { stride: 3 })
    } else {
        (Clips::Single { stride: a.stride }, Clips::Single { stride: 1 })
    };
    let (train_set, train_names, synthetic) = clips_of(&a.data, variant, frames, train_which)?;
    // Flipped clips are appended in the same order: triples stay triples.
    let train_set = if a.no_flip { train_set } else { train_set.with_flips() };
    let (val_set, val_names, _) =
        if a.validation.is_empty() { (ClipSet::new(frames), Vec::new(), false) } else { clips_of(&a.validation, variant, frames, val_which)? };
    let opts = LiftTrainOptions {
        seed: a.seed,
        epochs: a.epochs,
        batch_size: a.batch_size,
        learning_rate: a.learning_rate,
        channels: a.channels,
        motion_weight: a.motion_weight,
        ..LiftTrainOptions::default()
    };
    let dt_s = TimebaseConfig::default().dt_ns as f64 * 1e-9;
    eprintln!(
        "training a {} lifter ({} channels) on {} clips{}, validating on {} clips, {} epochs",
        variant.name(),
        a.channels,
        train_set.len(),
        if a.no_flip { "" } else { " (flips included)" },
        val_set.len(),
        a.epochs
    );
    let t0 = Instant::now();
    let (net, epochs) = diverwatch_lifter::train::train(variant, &train_set, &val_set, &opts, dt_s, &mut |e| {
        let accel = e.validation_accel_error_ms2.map_or(String::new(), |a| format!(", acceleration error {a:.2} m/s^2"));
        println!(
            "epoch {:>3}: train loss {:.1} mm, validation MPJPE {:.1} mm{accel}, {:.1} s",
            e.epoch,
            e.train_loss * 1e3,
            e.validation_mpjpe * 1e3,
            e.seconds
        );
    })
    .map_err(|e| anyhow!("lift train: {e}"))?;
    let train_seconds = t0.elapsed().as_secs_f64();
    let lifter = TrainedLifter { variant, net };
    let validation = (!val_set.is_empty()).then(|| diverwatch_lifter::train::evaluate(&lifter.net, &val_set));
    lifter.export(&a.out)?;
    let card = LifterCard {
        format_version: diverwatch_lifter::CARD_VERSION,
        model: format!("tcn{}-{}", a.channels, variant.name()),
        variant,
        frames,
        channels: a.channels,
        parameters: parameters(&lifter.net),
        input: diverwatch_lifter::INPUT_CONTRACT.into(),
        output: diverwatch_lifter::OUTPUT_CONTRACT.into(),
        synthetic,
        training_data: format!(
            "train: {} (every {}th clip{}{}); validation: {}",
            train_names.join(", "),
            a.stride,
            if motion { format!(" with its two neighbours, acceleration loss weight {}", a.motion_weight) } else { String::new() },
            if a.no_flip { "" } else { ", plus horizontal flips" },
            if val_names.is_empty() { "none".into() } else { val_names.join(", ") }
        ),
        options: opts,
        train_clips: train_set.len(),
        validation_clips: val_set.len(),
        epochs,
        train_seconds,
        validation,
    };
    card.save(&a.out)?;
    match validation {
        Some(v) => println!(
            "wrote {} ({} parameters, {:.0} s): validation MPJPE {:.1} mm, scale-aligned {:.1} mm on {} clips",
            a.out.display(),
            card.parameters,
            train_seconds,
            v.raw_m * 1e3,
            v.aligned_m * 1e3,
            v.poses
        ),
        None => println!("wrote {} ({} parameters, {:.0} s)", a.out.display(), card.parameters, train_seconds),
    }
    Ok(())
}

pub(crate) fn load(model: &Path, variant: &VariantArg) -> Result<OnnxLifter> {
    load_as("--model", model, variant)
}

/// [`load`] for a command whose flag for the lifter is `flag` (`--lifter` of `analyse`, `eval`).
pub(crate) fn load_as(flag: &str, model: &Path, variant: &VariantArg) -> Result<OnnxLifter> {
    OnnxLifter::load(model, variant.get()?).map_err(|e| anyhow!("{flag} {}: {e}", model.display()))
}

/// A served lifter's poses of every clip of `set`.
fn served_poses(lifter: &mut OnnxLifter, set: &ClipSet) -> Result<Vec<[[f32; 3]; JOINTS]>> {
    (0..set.len()).map(|i| Ok(lifter.lift(set.input(i))?)).collect()
}

fn eval(a: EvalArgs) -> Result<()> {
    let mut rows = Vec::new();
    // Per (variant, frames): every clip, and the clips in triples for the acceleration figures.
    let mut cache: HashMap<(Variant, usize), (ClipSet, ClipSet)> = HashMap::new();
    let dt_s = TimebaseConfig::default().dt_ns as f64 * 1e-9;
    println!("| model | variant | channels | clips | MPJPE mm | scale-aligned MPJPE mm | acceleration error m/s^2 | lifted / true acceleration m/s^2 |");
    println!("|---|---|---|---|---|---|---|---|");
    for model in &a.model {
        let mut lifter = load(model, &a.variant)?;
        let key = (lifter.variant(), lifter.frames());
        if let std::collections::hash_map::Entry::Vacant(e) = cache.entry(key) {
            let (set, _, _) = clips_of(&a.data, key.0, key.1, Clips::Single { stride: 1 })?;
            let (triples, _, _) = clips_of(&a.data, key.0, key.1, Clips::Triples { stride: 1 })?;
            e.insert((set, triples));
        }
        let (set, triples) = &cache[&key];
        if set.is_empty() || triples.is_empty() {
            bail!("no clips in the evaluation recordings (too short, or divers never in view for {} frames)", key.1 + 2);
        }
        let m = Mpjpe::of(&served_poses(&mut lifter, set)?, (0..set.len()).map(|i| set.target(i)));
        let targets: Vec<&[f32]> = (0..triples.len()).map(|i| triples.target(i)).collect();
        let motion = MotionError::of(&served_poses(&mut lifter, triples)?, &targets, dt_s);
        let channels = lifter.metadata(diverwatch_lifter::meta::CHANNELS).unwrap_or("?").to_string();
        println!(
            "| {} | {} | {channels} | {} | {:.1} | {:.1} | {:.2} | {:.2} / {:.2} |",
            model.display(),
            key.0.name(),
            m.poses,
            m.raw_m * 1e3,
            m.aligned_m * 1e3,
            motion.accel_error_ms2,
            motion.predicted_accel_ms2,
            motion.true_accel_ms2
        );
        rows.push(serde_json::json!({
            "model": model.display().to_string(),
            "variant": key.0.name(),
            "channels": channels,
            "clips": m.poses,
            "mpjpe_mm": m.raw_m * 1e3,
            "aligned_mpjpe_mm": m.aligned_m * 1e3,
            "accel_error_ms2": motion.accel_error_ms2,
            "lifted_accel_ms2": motion.predicted_accel_ms2,
            "true_accel_ms2": motion.true_accel_ms2,
            "accel_triples": motion.triples,
        }));
    }
    if let Some(path) = &a.json {
        let data: Vec<String> = a.data.iter().map(|p| p.display().to_string()).collect();
        let v = serde_json::json!({ "data": data, "models": rows });
        std::fs::write(path, serde_json::to_string_pretty(&v)? + "\n").with_context(|| format!("--json {}", path.display()))?;
    }
    Ok(())
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bench(a: BenchArgs) -> Result<()> {
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    println!("| model | channels | parameters | median ms/frame | p90 ms/frame |");
    println!("|---|---|---|---|---|");
    for model in &a.model {
        let mut lifter = load(model, &a.variant)?;
        let frames = lifter.frames();
        // Raw 2D points of one clip: the cost timed includes the normalisation.
        let raw: Vec<[[f64; 2]; JOINTS]> = match &a.data {
            Some(p) => {
                let (tracks, _, _) = read_tracks(p)?;
                let obs = tracks.values().flat_map(|t| t.observations.iter()).take(frames).map(|o| o.points).collect::<Vec<_>>();
                if obs.len() < frames || obs.iter().flatten().flatten().any(|v| !v.is_finite()) {
                    bail!("--data {}: no {frames} consecutive complete 2D poses at its start", p.display());
                }
                obs
            }
            None => {
                let mut rng = diverwatch_nn::train::SplitMix64::new(5);
                (0..frames).map(|_| std::array::from_fn(|_| [rng.next_f64() - 0.5, rng.next_f64() - 0.5])).collect()
            }
        };
        let target = lifter.variant().target(frames);
        let mut times = Vec::with_capacity(a.frames);
        for i in 0..a.frames + 50 {
            let t0 = Instant::now();
            let input = clip::normalise(&raw, target).ok_or_else(|| anyhow!("degenerate bench clip"))?;
            let pose = lifter.lift(&input)?;
            std::hint::black_box(pose);
            if i >= 50 {
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        let mut sorted = times.clone();
        let med = median(&mut sorted);
        let p90 = sorted[(sorted.len() * 9 / 10).min(sorted.len() - 1)];
        let channels = lifter.metadata(diverwatch_lifter::meta::CHANNELS).unwrap_or("?").to_string();
        let params = LifterCard::load(model).map(|c| c.parameters.to_string()).unwrap_or_else(|_| "?".into());
        println!("| {} | {channels} | {params} | {med:.4} | {p90:.4} |", model.display());
    }
    Ok(())
}

fn run_offline(a: RunArgs) -> Result<()> {
    let timebase = a.timebase.config()?;
    let mut stage = LiftStage::new(load(&a.model, &a.variant)?, timebase);
    let (lifted, skipped) = lift_recording(&mut stage, &a.model.display().to_string(), &a.input, &a.out)?;
    println!(
        "wrote {}: {lifted} lifted poses ({} variant), {skipped} 2D poses skipped (no calibration yet, or malformed)",
        a.out.display(),
        stage.lifter().variant().name()
    );
    Ok(())
}

/// A lifter applied to whole simulated recordings: what `eval --lifter`, `eval --sweep --lifter`
/// and `dataset --lifter` feed the classifier instead of the simulator's observation model.
pub struct RecordingLifter {
    stage: LiftStage,
    name: String,
}

impl RecordingLifter {
    /// Loads the lifter of `--lifter` (a model directory or ONNX file).
    pub fn open(lifter: &Path, timebase: &TimebaseArgs) -> Result<Self> {
        let stage = LiftStage::new(load_as("--lifter", lifter, &VariantArg { variant: None })?, timebase.config()?);
        Ok(RecordingLifter { stage, name: lifter.display().to_string() })
    }

    /// Writes `input` with lifted poses to `output` (see [`lift_recording`]) and returns `output`.
    pub fn lift(&mut self, input: &Path, output: PathBuf) -> Result<PathBuf> {
        lift_recording(&mut self.stage, &self.name, input, &output)?;
        Ok(output)
    }
}

/// Copies `input` to `output` with its `.../pose3d` channels replaced by the stage's poses of
/// its `.../pose2d` tracks (what `lift run` and `eval --lifter` do); (lifted, skipped).
pub fn lift_recording(stage: &mut LiftStage, model_name: &str, input: &Path, output: &Path) -> Result<(u64, u64)> {
    stage.clear();
    let reader = RecordingReader::open(input).with_context(|| format!("--in {}", input.display()))?;
    let meta = reader.metadata(RECORDING_METADATA)?;
    let synthetic = meta.as_ref().is_some_and(|m| m.get("synthetic").is_some_and(|v| v == "true"));
    let mut w = RecordingWriter::create(output, synthetic).with_context(|| format!("--out {}", output.display()))?;
    let mut stamp = KeyedStamper::default();
    let (mut lifted, mut skipped) = (0u64, 0u64);
    for m in reader.messages()? {
        let m = m?;
        let Some(key) = KeyExpr::parse(&m.topic) else { continue };
        if matches!(key.topic, Topic::Pose3d { .. }) {
            continue;
        }
        let value: serde_json::Value = serde_json::from_slice(&m.data).with_context(|| format!("{}: message on {} is not JSON", input.display(), m.topic))?;
        w.write_key(&key, m.log_ns as i64, &value)?;
        match &key.topic {
            Topic::CameraInfo { camera } => {
                if let Ok(info) = reader.decode::<CameraInfo>(&m) {
                    stage.on_camera_info(&key.robot, camera, &info);
                }
            }
            Topic::Pose2d { track } => {
                let Ok(p) = reader.decode::<TrackedPose2d>(&m) else {
                    skipped += 1;
                    continue;
                };
                let done = match stage.on_pose2d(&key.robot, *track, &p) {
                    Ok(done) => done,
                    Err(StageError::Lift { reason, .. }) => bail!("{}: {reason}", input.display()),
                    Err(_) => {
                        skipped += 1;
                        continue;
                    }
                };
                for Lifted { clip: c, pose } in done {
                    let out_key = KeyExpr::new(key.robot.clone(), Topic::Pose3d { track: *track });
                    let header = stamp.header(&out_key, c.t_ns);
                    w.write_key(&out_key, c.t_ns, &lifted_msg(header, *track, &pose, &c))?;
                    lifted += 1;
                }
            }
            _ => {}
        }
    }
    if let Some(mut meta) = meta {
        meta.insert("lifter".into(), model_name.to_string());
        meta.insert("lifter.variant".into(), stage.lifter().variant().name().into());
        w.write_metadata(RECORDING_METADATA, meta)?;
    }
    w.finish()?;
    Ok((lifted, skipped))
}

// ---------------------------------------------------------------------------------------------
// The service.

/// Name of the stage in heartbeats and metrics.
pub const STAGE: &str = "lift";

/// `diverwatch lift`: `.../pose2d` (+ camera info) -> one `LiftBuffer` per (robot, track) ->
/// `Pose3d` (source `lifted`, camera frame, root-relative) on `.../pose3d`.
pub fn serve(a: ServeArgs) -> Result<()> {
    let timebase = a.timebase.config()?;
    let lifter = load(&a.model, &a.variant)?;
    // Bad node options fail before the model is announced.
    a.node.resolve(STAGE)?;
    eprintln!(
        "lift: {} ({} variant, {} frames, {} frames of latency)",
        a.model.display(),
        lifter.variant().name(),
        lifter.frames(),
        lifter.variant().latency_frames(lifter.frames())
    );
    stage_service::serve(&a.node, LiftStage::new(lifter, timebase), LiftShell::default())
}

/// What the lift service adds around its stage: each camera without a calibration is said
/// once, not for every pose of it.
#[derive(Default)]
struct LiftShell {
    warned: HashSet<(String, String)>,
}

impl Shell<LiftStage> for LiftShell {
    type Event = LiftInput;

    fn feeds(&self) -> Vec<Feed<LiftInput>> {
        vec![
            Feed::json(KeyExpr::any_diver("pose2d"), LiftInput::Pose2d),
            Feed::json(format!("{}/*/camera/*/info", diverwatch_proto::keys::ROOT), LiftInput::CameraInfo),
        ]
    }

    fn route(&mut self, _: &LiftStage, _: &KeyExpr, input: LiftInput) -> Route<LiftInput> {
        Route::Stage(input)
    }

    fn refused(&mut self, _: &LiftStage, key: &KeyExpr, e: &StageError) {
        match e {
            StageError::WrongKey(_) => {}
            StageError::Calibration { .. } => {
                if let Topic::CameraInfo { camera } = &key.topic {
                    eprintln!("{STAGE}: unusable calibration of camera {camera} dropped");
                }
            }
            StageError::Uncalibrated { robot, camera } => {
                if self.warned.insert((robot.clone(), camera.clone())) {
                    eprintln!("{STAGE}: {e}");
                }
            }
            _ => eprintln!("{STAGE}: {e}"),
        }
    }
}
