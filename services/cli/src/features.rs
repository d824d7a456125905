//! `diverwatch features`: recordings -> labelled pseudo-IMU windows (a dataset file).
//!
//! The windows come from [`diverwatch_core::window::WindowBuilder`], the same code the
//! features service runs, so training and serving share one feature implementation.

use crate::recorded_windows::{PoseChoice, extract, recording_name, save_dataset};
use anyhow::{Context, Result};
use clap::Args;
use diverwatch_core::imu::FeatureLayout;
use diverwatch_core::window::WindowConfig;
use diverwatch_proto::{DatasetInfo, DatasetWindow, PoseSource, RECORDING_METADATA};
use diverwatch_recording::RecordingReader;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Args)]
pub struct FeaturesArgs {
    /// Input MCAP recordings (one or more).
    #[arg(long = "in", required = true, num_args = 1..)]
    pub inputs: Vec<PathBuf>,
    /// Channels: `trans` (33), `rot` (3), `both` (36) `cues` (69: both plus the body-frame posture) or `limbs` (48: both plus the wrists' and ankles' posture).
    #[arg(long, default_value = "trans")]
    pub layout: String,
    /// Steps per window.
    #[arg(long, default_value_t = 50)]
    pub n: usize,
    /// Steps between windows.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Which 3D poses to use.
    #[arg(long, value_enum, default_value_t = PoseChoice::Observed)]
    pub source: PoseChoice,
    /// Output dataset file (MCAP).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write a CSV with one row per window: its last step's channels and its label.
    #[arg(long)]
    pub csv: Option<PathBuf>,
}

pub fn run(args: FeaturesArgs) -> Result<()> {
    let layout: FeatureLayout = args.layout.parse().map_err(|e: String| anyhow::anyhow!("--layout: {e}"))?;
    let cfg = WindowConfig { layout, n: args.n, stride: args.stride, ..WindowConfig::default() };
    cfg.validate().context("invalid window settings")?;
    let mut all = Vec::new();
    let mut recordings = Vec::new();
    let mut synthetic = false;
    for input in &args.inputs {
        let reader = RecordingReader::open(input)?;
        let (windows, stats) = extract(&reader, cfg, args.source)?;
        synthetic |= is_synthetic(&reader)?;
        eprintln!(
            "{}: {} windows from {} poses ({} resets, {} of them for a missing joint, {} malformed messages, {} dropped joint values, {} unlabelled windows)",
            input.display(),
            stats.windows,
            stats.poses,
            stats.resets,
            stats.joint_resets,
            stats.malformed,
            stats.dropped_joints,
            stats.unlabelled
        );
        recordings.push(recording_name(input));
        all.extend(windows);
    }
    let source = match (args.source, synthetic) {
        (PoseChoice::Truth, _) => PoseSource::Truth,
        (PoseChoice::Observed, true) => PoseSource::SimulatedObservation,
        (PoseChoice::Observed, false) => PoseSource::Lifted,
    };
    // A recording's lifted poses do not say which lifter made them: none is recorded.
    let info = save_dataset(&args.out, cfg, source, synthetic, recordings, &all, None)?;
    if let Some(csv) = &args.csv {
        write_csv(csv, &info, &all)?;
        println!("wrote {}", csv.display());
    }
    Ok(())
}

fn is_synthetic(reader: &RecordingReader) -> Result<bool> {
    Ok(reader.metadata(RECORDING_METADATA)?.is_some_and(|m| m.get("synthetic").is_some_and(|v| v == "true")))
}

fn write_csv(path: &Path, info: &DatasetInfo, windows: &[DatasetWindow]) -> Result<()> {
    let file = std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut f = std::io::BufWriter::new(file);
    let c = info.channels.len();
    write!(f, "recording,diver,track,t_end_s,label,swimming_fraction,activity")?;
    for name in &info.channels {
        write!(f, ",{name}")?;
    }
    writeln!(f)?;
    for w in windows {
        write!(f, "{},{},{},{:.3},{},{:.2},{}", w.recording, w.diver, w.track_id, w.end_ns as f64 * 1e-9, w.label, w.swimming_fraction, w.activity)?;
        for v in &w.data[w.data.len() - c..] {
            write!(f, ",{v}")?;
        }
        writeln!(f)?;
    }
    f.flush()?;
    Ok(())
}
