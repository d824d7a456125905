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

mod bench;
mod eval;
mod recordings;
mod run;
mod serve;
mod train;

use crate::arg_groups::{VariantArg, load_lifter};
use anyhow::Result;
use clap::{Args, Subcommand};
use diverwatch_lifter::OnnxLifter;
use std::path::Path;

#[derive(Debug, Clone, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct LiftArgs {
    #[command(subcommand)]
    pub command: Option<LiftCommand>,
    #[command(flatten)]
    pub serve: serve::ServeArgs,
}

#[derive(Debug, Clone, Subcommand)]
pub enum LiftCommand {
    /// Train a lifter on recordings with 2D observations, 3D ground truth and calibration
    /// (e.g. from `diverwatch simulate`), export it to ONNX with its model card.
    Train(train::TrainArgs),
    /// MPJPE of lifters on recordings through ONNX Runtime: raw and after scale alignment.
    Eval(eval::EvalArgs),
    /// Lift a recording offline: copy it with its `.../pose3d` channels replaced by lifted poses.
    Run(run::RunArgs),
    /// Cost per frame of lifters (clip normalisation plus ONNX Runtime, batch 1, one thread).
    Bench(bench::BenchArgs),
}

pub fn run(a: LiftArgs) -> Result<()> {
    match a.command {
        None => serve::serve(a.serve),
        Some(LiftCommand::Train(t)) => train::train(t),
        Some(LiftCommand::Eval(e)) => eval::eval(e),
        Some(LiftCommand::Run(r)) => run::run_offline(r),
        Some(LiftCommand::Bench(b)) => bench::bench(b),
    }
}

/// The lifter of a `lift` subcommand's `--model`.
fn load(model: &Path, variant: &VariantArg) -> Result<OnnxLifter> {
    load_lifter("--model", model, variant)
}
