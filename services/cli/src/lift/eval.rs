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

/// The lifted motion of the triples whose middle clip's root lies in one range band.
struct RangeBand {
    band: String,
    triples: usize,
    all: MotionError,
    /// Over the band's triples whose true acceleration is above the median of all triples (a
    /// kick's limbs): lifted under true is motion damped away.
    moving: MotionError,
    /// Over the rest (glides, hovering, limp divers): lifted over true is jitter.
    still: MotionError,
}

/// [`MotionError`] by the range of each triple's middle clip (the bands of `eval`'s false alarms
/// by range), and in each band split at the median true acceleration of all triples.
fn motion_by_range(pred: &[[[f32; 3]; JOINTS]], targets: &[&[f32]], ranges_m: &[f32], dt_s: f64) -> Vec<RangeBand> {
    use crate::eval::score::{RANGE_BANDS_M, band_name, band_names};
    let triples = pred.len().min(targets.len()).min(ranges_m.len()) / 3;
    let true_accel: Vec<f64> = (0..triples).map(|i| MotionError::of(&pred[3 * i..3 * i + 3], &targets[3 * i..3 * i + 3], dt_s).true_accel_ms2).collect();
    let mut sorted = true_accel.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN);
    let of = |keep: &dyn Fn(usize) -> bool| {
        let (mut p, mut t) = (Vec::new(), Vec::new());
        for i in (0..triples).filter(|&i| keep(i)) {
            p.extend_from_slice(&pred[3 * i..3 * i + 3]);
            t.extend_from_slice(&targets[3 * i..3 * i + 3]);
        }
        MotionError::of(&p, &t, dt_s)
    };
    // Each triple's band, by its middle clip's range (none where the range is not known).
    let bands: Vec<Option<String>> =
        (0..triples).map(|i| ranges_m[3 * i + 1].is_finite().then(|| band_name(&RANGE_BANDS_M, " m", f64::from(ranges_m[3 * i + 1])))).collect();
    band_names(&RANGE_BANDS_M, " m")
        .into_iter()
        .map(|band| {
            let here = |i: usize| bands[i].as_deref() == Some(band.as_str());
            let all = of(&here);
            RangeBand {
                triples: all.triples,
                moving: of(&|i| here(i) && true_accel[i] > median),
                still: of(&|i| here(i) && true_accel[i] <= median),
                all,
                band,
            }
        })
        .collect()
}

/// A served lifter's poses of every clip of `set`.
fn served_poses(lifter: &mut OnnxLifter, set: &ClipSet) -> Result<Vec<[[f32; 3]; JOINTS]>> {
    (0..set.len()).map(|i| Ok(lifter.lift(set.input(i), set.log_scales[i])?)).collect()
}

pub(super) fn eval(a: EvalArgs) -> Result<()> {
    let mut rows = Vec::new();
    let mut ranges = Vec::new();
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
        let lifted_triples = served_poses(&mut lifter, &triples)?;
        let motion = MotionError::of(&lifted_triples, &targets, dt_s);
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
        let by_range = motion_by_range(&lifted_triples, &targets, &triples.ranges_m, dt_s);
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
            "motion_by_range": by_range.iter().map(|b| serde_json::json!({
                "band": b.band,
                "triples": b.triples,
                "accel_error_ms2": b.all.accel_error_ms2,
                "lifted_accel_ms2": b.all.predicted_accel_ms2,
                "true_accel_ms2": b.all.true_accel_ms2,
                "moving_lifted_accel_ms2": b.moving.predicted_accel_ms2,
                "moving_true_accel_ms2": b.moving.true_accel_ms2,
                "still_lifted_accel_ms2": b.still.predicted_accel_ms2,
                "still_true_accel_ms2": b.still.true_accel_ms2,
            })).collect::<Vec<_>>(),
        }));
        ranges.push((model.display().to_string(), by_range));
    }
    // By the diver's range from the camera (ground truth): the triples' true acceleration split
    // at its median over all triples, so that damped kicks and jitter on still limbs show apart.
    println!("\n| model | range | triples | acceleration error m/s^2 | lifted / true | moving half: lifted / true | still half: lifted / true |");
    println!("|---|---|---|---|---|---|---|");
    for (model, bands) in &ranges {
        for b in bands.iter().filter(|b| b.triples > 0) {
            println!(
                "| {model} | {} | {} | {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} |",
                b.band,
                b.triples,
                b.all.accel_error_ms2,
                b.all.predicted_accel_ms2,
                b.all.true_accel_ms2,
                b.moving.predicted_accel_ms2,
                b.moving.true_accel_ms2,
                b.still.predicted_accel_ms2,
                b.still.true_accel_ms2
            );
        }
    }
    if let Some(path) = &a.json {
        let data: Vec<String> = a.data.iter().map(|p| p.display().to_string()).collect();
        let v = serde_json::json!({ "data": data, "swap_guard": guard.is_some(), "models": rows });
        std::fs::write(path, serde_json::to_string_pretty(&v)? + "\n").with_context(|| format!("--json {}", path.display()))?;
    }
    Ok(())
}
