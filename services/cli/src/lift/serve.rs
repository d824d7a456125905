//! `diverwatch lift [--model DIR|FILE] [node options]`: the lift service stage. Subscribes to
//! every diver's `.../pose2d` and every camera's `.../info`, keeps one 27-frame buffer per
//! (robot, track), and publishes `Pose3d` with source `lifted` on the same track's
//! `.../pose3d`, which the `imu` stage reads unchanged.

use crate::arg_groups::{TimebaseArgs, VariantArg};
use crate::service_node::NodeArgs;
use crate::shared::DEFAULT_LIFTER;
use crate::stage_service::{self, Feed, Route, Shell};
use anyhow::Result;
use clap::Args;
use diverwatch_pipeline::StageError;
use diverwatch_pipeline::lift::{LiftInput, LiftStage};
use diverwatch_proto::{KeyExpr, Topic};
use std::collections::HashSet;
use std::path::PathBuf;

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

/// Name of the stage in heartbeats and metrics.
pub const STAGE: &str = "lift";

/// `diverwatch lift`: `.../pose2d` (+ camera info) -> one `LiftBuffer` per (robot, track) ->
/// `Pose3d` (source `lifted`, camera frame, root-relative) on `.../pose3d`.
pub(super) fn serve(a: ServeArgs) -> Result<()> {
    let timebase = a.timebase.config()?;
    let lifter = super::load(&a.model, &a.variant)?;
    // Bad node options fail before the model is announced.
    a.node.resolve(STAGE)?;
    eprintln!(
        "lift: {} ({} variant, {} frames, {} frames of latency)",
        a.model.display(),
        lifter.variant().name(),
        lifter.frames(),
        lifter.variant().latency_frames(lifter.frames())
    );
    stage_service::serve(
        &a.node,
        LiftStage::new(lifter, timebase).with_swap_guard(a.timebase.swap.config()).with_edge_padding(a.timebase.edge_padding()),
        LiftShell::default(),
    )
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

    fn counts(&self, stage: &LiftStage) -> Vec<(&'static str, u64)> {
        let s = stage.swap_stats();
        vec![("swap_guard_poses", s.poses), ("swap_guard_arms_relabelled", s.arms), ("swap_guard_legs_relabelled", s.legs)]
    }

    fn refused(&mut self, _: &LiftStage, key: &KeyExpr, e: &StageError) -> anyhow::Result<()> {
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
        Ok(())
    }
}
