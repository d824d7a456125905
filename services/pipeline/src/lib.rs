//! The chain's stages as plain state machines behind one contract, [`Stage`]: message in,
//! messages out, no transport, no clock of their own. The Zenoh services, `replay`, `eval`,
//! `analyse` and the per-frame benchmark all run these same objects, so what is measured
//! offline is what runs on the robot.
//!
//! Time is always the dive's: capture times carried in the messages. That is what makes a
//! replay give the same answer at any speed, run after run. Where a caller wants to know what
//! a stage cost, it hands the [`Chain`] a [`Clock`]; this crate never reads one itself.
//!
//! - [`pose`]: camera frames -> the 2D pose network and the tracker -> 2D tracks;
//! - [`lift`]: 2D tracks -> 3D poses (optional: recordings may carry 3D poses already);
//! - [`features`]: 3D poses -> pseudo-IMU windows;
//! - [`held`]: the per-diver state of the lift and features stages, bounded and forgotten when idle;
//! - [`classify`]: windows -> the classifier -> predictions;
//! - [`monitor`]: predictions and sightings -> diver state, alerts, the robot's LED;
//! - [`chain`]: the stages joined in one process, [`driver`]: the one loop that feeds it.
//!
//! A new stage is one module here implementing [`Stage`], and one line where [`Chain`] calls it.

pub mod chain;
pub mod classify;
pub mod driver;
pub mod features;
pub mod held;
pub mod lift;
pub mod monitor;
pub mod pose;
pub mod stage;

pub use chain::{Chain, Input, StageTimes};
pub use classify::ClassifyStage;
pub use driver::{Driver, Pacing, Step};
pub use features::FeaturesStage;
pub use lift::{LiftInput, LiftStage};
pub use monitor::{Decision, MonitorInput, MonitorStage};
pub use pose::{Calibration, CameraFrame, PoseCosts, PoseStage};
pub use stage::{Clock, KeyedStamper, NoClock, Output, Stage, StageError, Stamper};
