//! `diverwatch dataset`: many simulated dives (synthetic) -> one labelled dataset file, the
//! training and benchmark data of the classifiers.

use crate::arg_groups::TimebaseArgs;
use crate::lifted_recording::RecordingLifter;
use crate::recorded_windows::{PoseChoice, extract, recording_name, save_dataset};
use crate::simulate::{dive_config, write_dive};
use anyhow::{Context, Result};
use clap::Args;
use diverwatch_core::imu::FeatureLayout;
use diverwatch_core::window::WindowConfig;
use diverwatch_proto::PoseSource;
use diverwatch_recording::RecordingReader;
use indicatif::ProgressBar;
use std::path::PathBuf;

#[derive(Debug, Clone, Args)]
pub struct DatasetArgs {
    /// Simulated recordings (each with its own seed and divers).
    #[arg(long, default_value_t = 30)]
    pub recordings: u64,
    /// Divers per recording.
    #[arg(long, default_value_t = 2)]
    pub divers: usize,
    /// Seconds per recording.
    #[arg(long, default_value_t = 90.0)]
    pub duration: f64,
    /// Seed of the first recording; recording k uses seed + k. Keep training and evaluation
    /// seeds apart: each seed is a different set of divers.
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// `trials` (swim, stop, swim again) or `dive` (one stop).
    #[arg(long, default_value = "trials")]
    pub scenario: String,
    /// Channels: trans, rot, both, cues, limbs or limbs_span (train picks any layout out of one that contains it: trans and rot out of both, all of them out of cues, limbs out of limbs_span).
    #[arg(long, default_value = "both")]
    pub layout: String,
    #[arg(long, default_value_t = 50)]
    pub n: usize,
    /// Steps between windows.
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    /// Train on what the camera path serves: lift the 3D poses from the simulated detector's 2D
    /// tracks with this lifter (a model directory or ONNX file), as `eval --lifter` does, instead
    /// of the simulator's observation model.
    #[arg(long)]
    pub lifter: Option<PathBuf>,
    #[command(flatten)]
    pub lift_timebase: TimebaseArgs,
    /// Keep the simulated recordings in this directory (otherwise they are deleted).
    #[arg(long)]
    pub keep_recordings: Option<PathBuf>,
    /// Output dataset file.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: DatasetArgs) -> Result<()> {
    let layout: FeatureLayout = args.layout.parse().map_err(|e: String| anyhow::anyhow!("--layout: {e}"))?;
    let cfg = WindowConfig { layout, n: args.n, stride: args.stride, ..WindowConfig::default() };
    cfg.validate()?;
    let scratch = tempfile::tempdir().context("cannot create a scratch directory")?;
    let dir = args.keep_recordings.clone().unwrap_or_else(|| scratch.path().to_path_buf());
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut lift = args.lifter.as_deref().map(|p| RecordingLifter::open(p, &args.lift_timebase)).transpose()?;
    let bar = ProgressBar::new(args.recordings);
    let mut windows = Vec::new();
    let mut names = Vec::new();
    for k in 0..args.recordings {
        let seed = args.seed + k;
        let path = dir.join(format!("sim-{}-seed{seed}.mcap", args.scenario));
        write_dive(dive_config(seed, args.divers, args.duration, &args.scenario)?, "sim-auv", &path)?;
        let path = match &mut lift {
            Some(l) => l.lift(&path, dir.join(format!("lifted-{}-seed{seed}.mcap", args.scenario)))?,
            None => path,
        };
        let (w, _) = extract(&RecordingReader::open(&path)?, cfg, PoseChoice::Observed)?;
        windows.extend(w);
        names.push(recording_name(&path));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let source = if args.lifter.is_some() { PoseSource::Lifted } else { PoseSource::SimulatedObservation };
    save_dataset(&args.out, cfg, source, true, names, &windows, lift.as_ref().map(RecordingLifter::identity))?;
    Ok(())
}
