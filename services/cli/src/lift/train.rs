//! `diverwatch lift train`: trains the network on recordings (2D observations, 3D truth,
//! calibration), exports `model.onnx` and `card.json`.

use super::recordings::{Clips, clips_of};
use crate::arg_groups::{BackendArgs, SwapGuardArg};
use anyhow::{Result, anyhow};
use clap::Args;
use diverwatch_core::timebase::TimebaseConfig;
use diverwatch_lifter::clip::ClipSet;
use diverwatch_lifter::train::{LiftTrainOptions, parameters};
use diverwatch_lifter::{LifterCard, TrainedLifter, Variant, net};
use std::path::PathBuf;
use std::time::Instant;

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
    /// Receptive field in frames at 10 Hz: 27 (2.7 s, the shipped lifters), 81 or 243
    /// (VideoPose3D's longer fields; a centred network's latency is half of it), or 9.
    #[arg(long, default_value_t = net::FRAMES)]
    pub frames: usize,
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
    /// Weight of the error of each joint's acceleration magnitude alone (phase and direction
    /// left out), added with the acceleration loss (needs --motion-weight above 0): a kick whose
    /// phase the network cannot tell is then lifted at its size instead of smoothed away. 0: off.
    #[arg(long, default_value_t = 0.0)]
    pub magnitude_weight: f64,
    /// Weight of the skeleton's priors, added to the MPJPE (metres): the error of each bone's
    /// predicted length against the truth's, plus the difference between the left and the right
    /// bone of each pair in the prediction. 0: off.
    #[arg(long, default_value_t = 0.0)]
    pub bone_weight: f64,
    /// Weight of the velocity error: the first differences of three consecutive predictions
    /// against the truth's (metres per frame), added with the acceleration loss (needs
    /// --motion-weight above 0). 0: off.
    #[arg(long, default_value_t = 0.0)]
    pub velocity_weight: f64,
    /// The network also reads each clip's log scale: the log of the diver's size in the image,
    /// which the clip normalisation removes and which tells how large the detector's jitter (a
    /// few pixels) is against his pose, i.e. roughly his range.
    #[arg(long)]
    pub scale_input: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output model directory.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub backend: BackendArgs,
    #[command(flatten)]
    pub swap_guard: SwapGuardArg,
}

pub(super) fn train(a: TrainArgs) -> Result<()> {
    let variant: Variant = a.variant.parse().map_err(|e| anyhow!("--variant: {e}"))?;
    let backend = a.backend.backend()?;
    let frames = a.frames;
    net::blocks_for(frames).map_err(|e| anyhow!("--frames: {e}"))?;
    let guard = a.swap_guard.config();
    let opts = LiftTrainOptions {
        seed: a.seed,
        epochs: a.epochs,
        batch_size: a.batch_size,
        learning_rate: a.learning_rate,
        channels: a.channels,
        motion_weight: a.motion_weight,
        magnitude_weight: a.magnitude_weight,
        bone_weight: a.bone_weight,
        velocity_weight: a.velocity_weight,
        backend,
        frames,
        swap_guard: guard.is_some(),
        scale_input: a.scale_input,
        ..LiftTrainOptions::default()
    };
    // Checked before any recording is read, named as the flags.
    opts.check_weights().map_err(|e| anyhow!(e.message(|field| format!("--{}", field.replace('_', "-")))))?;
    let motion = a.motion_weight > 0.0;
    let (train_which, val_which) = if motion {
        // Validation triples at stride 3 tile each run: every clip counted once.
        (Clips::Triples { stride: a.stride }, Clips::Triples { stride: 3 })
    } else {
        (Clips::Single { stride: a.stride }, Clips::Single { stride: 1 })
    };
    let (train_set, train_names, synthetic) = clips_of(&a.data, variant, frames, train_which, guard)?;
    // Flipped clips are appended in the same order: triples stay triples.
    let train_set = if a.no_flip { train_set } else { train_set.with_flips() };
    let (val_set, val_names, _) =
        if a.validation.is_empty() { (ClipSet::new(frames), Vec::new(), false) } else { clips_of(&a.validation, variant, frames, val_which, guard)? };
    let dt_s = TimebaseConfig::default().dt_ns as f64 * 1e-9;
    eprintln!(
        "training a {} lifter ({} channels, {} frames{}) on {} clips{}, validating on {} clips, {} epochs",
        variant.name(),
        a.channels,
        frames,
        if a.scale_input { ", scale input" } else { "" },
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
        model: format!(
            "tcn{}{}-{}{}",
            a.channels,
            if frames == net::FRAMES { String::new() } else { format!("x{frames}") },
            variant.name(),
            if a.scale_input { "-scale" } else { "" }
        ),
        variant,
        frames,
        channels: a.channels,
        parameters: parameters(&lifter.net),
        input: lifter.input_contract(),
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
