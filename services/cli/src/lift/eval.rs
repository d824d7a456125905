//! `diverwatch lift eval`: MPJPE (raw and scale-aligned) and the error of the lifted
//! acceleration (what the pseudo-IMU reads) of one or more models on recordings, through the
//! serving path (ONNX Runtime).

use super::recordings::{Clips, clips_of};
use crate::arg_groups::{SwapGuardArg, VariantArg};
use anyhow::{Context, Result, bail};
use clap::Args;
use diverwatch_core::timebase::TimebaseConfig;
use diverwatch_lifter::clip::ClipSet;
use diverwatch_lifter::{JOINTS, MotionError, Mpjpe, OnnxLifter, Variant};
use std::collections::HashMap;
use std::path::PathBuf;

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
    #[command(flatten)]
    pub swap_guard: SwapGuardArg,
    /// Also write the figures as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// A served lifter's poses of every clip of `set`.
fn served_poses(lifter: &mut OnnxLifter, set: &ClipSet) -> Result<Vec<[[f32; 3]; JOINTS]>> {
    (0..set.len()).map(|i| Ok(lifter.lift(set.input(i))?)).collect()
}

pub(super) fn eval(a: EvalArgs) -> Result<()> {
    let mut rows = Vec::new();
    let lifters = a.model.iter().map(|m| super::load(m, &a.variant)).collect::<Result<Vec<_>>>()?;
    // Per variant, the clips of the longest receptive field among the models, and the same clips
    // in triples for the acceleration figures: every model of a variant is scored on the same
    // grid times (a longer field has fewer, since a run must be longer before its first clip).
    let mut longest: HashMap<Variant, usize> = HashMap::new();
    for l in &lifters {
        let f = longest.entry(l.variant()).or_insert(0);
        *f = (*f).max(l.frames());
    }
    let guard = a.swap_guard.config();
    let mut cache: HashMap<Variant, (ClipSet, ClipSet)> = HashMap::new();
    for (&variant, &frames) in &longest {
        let (set, _, _) = clips_of(&a.data, variant, frames, Clips::Single { stride: 1 }, guard)?;
        let (triples, _, _) = clips_of(&a.data, variant, frames, Clips::Triples { stride: 1 }, guard)?;
        if set.is_empty() || triples.is_empty() {
            bail!("no clips in the evaluation recordings (too short, or divers never in view for {} frames)", frames + 2);
        }
        if lifters.iter().any(|l| l.variant() == variant && l.frames() != frames) {
            eprintln!("{} lifters scored on the {} grid times a {frames}-frame clip exists for", variant.name(), set.len());
        }
        cache.insert(variant, (set, triples));
    }
    let dt_s = TimebaseConfig::default().dt_ns as f64 * 1e-9;
    println!(
        "| model | variant | frames | channels | clips | MPJPE mm | scale-aligned MPJPE mm | acceleration error m/s^2 | lifted / true acceleration m/s^2 |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (model, mut lifter) in a.model.iter().zip(lifters) {
        let key = (lifter.variant(), lifter.frames());
        let (all, all_triples) = &cache[&key.0];
        let (set, triples) = (all.cropped(key.0, key.1), all_triples.cropped(key.0, key.1));
        let m = Mpjpe::of(&served_poses(&mut lifter, &set)?, (0..set.len()).map(|i| set.target(i)));
        let targets: Vec<&[f32]> = (0..triples.len()).map(|i| triples.target(i)).collect();
        let motion = MotionError::of(&served_poses(&mut lifter, &triples)?, &targets, dt_s);
        let channels = lifter.metadata(diverwatch_lifter::meta::CHANNELS).unwrap_or("?").to_string();
        println!(
            "| {} | {} | {} | {channels} | {} | {:.1} | {:.1} | {:.2} | {:.2} / {:.2} |",
            model.display(),
            key.0.name(),
            key.1,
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
            "frames": key.1,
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
        let v = serde_json::json!({ "data": data, "swap_guard": guard.is_some(), "models": rows });
        std::fs::write(path, serde_json::to_string_pretty(&v)? + "\n").with_context(|| format!("--json {}", path.display()))?;
    }
    Ok(())
}
