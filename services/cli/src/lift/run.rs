//! `diverwatch lift run`: lifts a recording offline into a new recording whose `.../pose3d`
//! channels hold the lifted poses.

use crate::arg_groups::{TimebaseArgs, VariantArg};
use crate::lifted_recording::lift_recording;
use crate::shared::DEFAULT_LIFTER;
use anyhow::Result;
use clap::Args;
use diverwatch_pipeline::LiftStage;
use std::path::PathBuf;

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

pub(super) fn run_offline(a: RunArgs) -> Result<()> {
    let timebase = a.timebase.config()?;
    let mut stage =
        LiftStage::new(super::load(&a.model, &a.variant)?, timebase).with_swap_guard(a.timebase.swap.config()).with_edge_padding(a.timebase.edge_padding());
    let (lifted, skipped) = lift_recording(&mut stage, &a.model.display().to_string(), &a.input, &a.out)?;
    let swaps = stage.swap_stats();
    let guard = match a.timebase.swap.config() {
        Some(_) => format!("the swap guard relabelled the arms of {} and the legs of {} of {} 2D poses", swaps.arms, swaps.legs, swaps.poses),
        None => "swap guard off".to_string(),
    };
    println!(
        "wrote {}: {lifted} lifted poses ({} variant), {skipped} 2D poses skipped (no calibration yet, or malformed); {guard}",
        a.out.display(),
        stage.lifter().variant().name()
    );
    Ok(())
}
