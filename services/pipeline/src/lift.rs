//! The lift stage: camera calibrations and one [`LiftBuffer`] per (robot, track) -> lifted 3D
//! poses (source `lifted`, camera frame, root-relative) on the same track's `.../pose3d`, which
//! the features stage reads unchanged. The service, `lift run`, `eval --lifter` and `analyse`
//! all run it.

use crate::stage::{Output, Stage, StageError, Stamper};
use diverwatch_core::camera::PinholeCamera;
use diverwatch_core::layout::KeypointLayout;
use diverwatch_core::timebase::TimebaseConfig;
use diverwatch_lifter::clip::{self, BufferEvent, Clip, LiftBuffer};
use diverwatch_lifter::swap::{SwapGuardConfig, SwapStats};
use diverwatch_lifter::{JOINTS, OnnxLifter};
use diverwatch_proto::{CameraInfo, Header, KeyExpr, Keypoint2d, LifterIdentity, Pose3d, PoseFrame, PoseSource, Topic, TrackedPose2d};
use std::collections::{BTreeMap, HashMap};

/// The time base the lift stage puts live 2D tracks through (`lift`, `lift run`, `analyse`,
/// `eval --lifter`). Training keeps the stricter default (cleaner clips). A real detector on small
/// or distant people scores wrists and ankles low and misses whole frames: on MoveNet over
/// vtest.avi the default kept 451 of 3807 tracked poses, this keeps 3099 (the rest are the first
/// 26 frames of each track). A living track's holes are at most 0.6 s (the tracker ends one after
/// 5 missed frames); the 1 s bridge also carries a joint scored low for up to 1 s, which on the
/// simulated report range alerted the 3 stops (of 160) that 0.6 s missed (README, issue 13) and
/// left vtest.avi's lifted poses and predictions unchanged.
pub const SERVING_TIMEBASE: TimebaseConfig = TimebaseConfig { dt_ns: 100_000_000, max_gap_ns: 1_000_000_000, min_confidence: 0.1 };

/// The canonical 12 keypoints of a tracked 2D pose, through its layout.
pub fn canonical(p: &TrackedPose2d) -> Result<[Keypoint2d; JOINTS], String> {
    let layout = KeypointLayout::by_name(&p.layout).map_err(|e| e.to_string())?;
    layout.to_canonical(&p.keypoints).map_err(|e| e.to_string())
}

/// A camera from its calibration message; `None` when the calibration is not usable.
pub fn camera_of(info: &CameraInfo) -> Option<PinholeCamera> {
    let c = PinholeCamera::from_info(info);
    c.validate().ok().map(|_| c)
}

/// A lifted pose as a message.
pub fn lifted_msg(header: Header, track: u32, pose: &[[f32; 3]; JOINTS], clip: &Clip) -> Pose3d {
    Pose3d {
        header,
        track_id: track,
        source: PoseSource::Lifted,
        frame: PoseFrame::Camera,
        joints: pose.iter().map(|p| p.map(f64::from)).collect(),
        confidence: clip.confidence.to_vec(),
        delay_ns: clip.delay_ns,
    }
}

/// One lifted pose: the clip it came from (time, confidences, delay) and the network's output.
pub struct Lifted {
    pub clip: Clip,
    pub pose: [[f32; 3]; JOINTS],
}

/// What the lift stage reads.
#[derive(Debug, Clone, PartialEq)]
pub enum LiftInput {
    /// A camera's calibration, on `camera/<cam>/info`.
    CameraInfo(CameraInfo),
    /// A tracked 2D pose, on `diver/<track>/pose2d`.
    Pose2d(TrackedPose2d),
}

pub struct LiftStage {
    lifter: OnnxLifter,
    timebase: TimebaseConfig,
    cameras: HashMap<(String, String), PinholeCamera>,
    buffers: BTreeMap<(String, u32), LiftBuffer>,
    swap_guard: Option<SwapGuardConfig>,
    stamp: Stamper,
}

impl LiftStage {
    pub fn new(lifter: OnnxLifter, timebase: TimebaseConfig) -> Self {
        LiftStage { lifter, timebase, cameras: HashMap::new(), buffers: BTreeMap::new(), swap_guard: None, stamp: Stamper::default() }
    }

    /// The stage with (or without) a [`SwapGuard`](diverwatch_lifter::swap::SwapGuard) in front
    /// of every track's time base: the detector's left/right swaps undone before lifting.
    pub fn with_swap_guard(mut self, guard: Option<SwapGuardConfig>) -> Self {
        self.swap_guard = guard;
        self
    }

    /// Which lifter (and whether the swap guard) this stage lifts with; `model` as the user gave it.
    pub fn identity(&self, model: &str) -> LifterIdentity {
        LifterIdentity { model: model.to_string(), sha256: self.lifter.sha256().to_string(), swap_guard: self.swap_guard.is_some() }
    }

    /// What the swap guards of every track have relabelled.
    pub fn swap_stats(&self) -> SwapStats {
        self.buffers.values().fold(SwapStats::default(), |acc, b| acc + b.swap_stats())
    }

    pub fn lifter(&self) -> &OnnxLifter {
        &self.lifter
    }

    /// Forgets every calibration and track (a new recording starts from nothing).
    pub fn clear(&mut self) {
        self.cameras.clear();
        self.buffers.clear();
    }

    /// A camera's calibration; false (and ignored) when it is not usable.
    pub fn on_camera_info(&mut self, robot: &str, camera: &str, info: &CameraInfo) -> bool {
        let Some(c) = camera_of(info) else { return false };
        self.cameras.insert((robot.to_string(), camera.to_string()), c);
        true
    }

    /// A 2D pose of `track`: the poses it completes (none while the track's buffer fills).
    /// Callers that number the lifted poses' headers themselves use this; [`Stage::on_input`]
    /// numbers them with the stage's own sequence.
    pub fn on_pose2d(&mut self, robot: &str, track: u32, pose: &TrackedPose2d) -> Result<Vec<Lifted>, StageError> {
        let cam = self
            .cameras
            .get(&(robot.to_string(), pose.camera.clone()))
            .ok_or_else(|| StageError::Uncalibrated { robot: robot.to_string(), camera: pose.camera.clone() })?;
        let kp = canonical(pose).map_err(|reason| StageError::MalformedPose2d { track, reason })?;
        let obs = clip::undistorted(cam, pose.header.capture_ns, &kp);
        let (variant, frames, timebase, guard) = (self.lifter.variant(), self.lifter.frames(), self.timebase, self.swap_guard);
        let buffer = self.buffers.entry((robot.to_string(), track)).or_insert_with(|| LiftBuffer::new(variant, frames, timebase).with_swap_guard(guard));
        let mut out = Vec::new();
        for ev in buffer.push(&obs) {
            let BufferEvent::Clip(clip) = ev else { continue };
            let pose = self.lifter.lift(&clip.input).map_err(|e| StageError::Lift { track, reason: e.to_string() })?;
            out.push(Lifted { clip, pose });
        }
        Ok(out)
    }

    /// A calibration on `key` (`camera/<cam>/info`); refused when it is not usable.
    pub fn on_calibration(&mut self, key: &KeyExpr, info: &CameraInfo) -> Result<(), StageError> {
        let Topic::CameraInfo { camera } = &key.topic else { return Err(StageError::WrongKey(key.to_string())) };
        if !self.on_camera_info(&key.robot, camera, info) {
            return Err(StageError::Calibration { info: format!("{info:?}") });
        }
        Ok(())
    }

    /// A 2D pose on `key` (`diver/<track>/pose2d`): each pose it completes as a `Pose3d` on the
    /// track's `.../pose3d`, numbered with the stage's own sequence.
    pub fn on_tracked_pose(&mut self, key: &KeyExpr, pose: &TrackedPose2d, out: &mut Vec<Output>) -> Result<(), StageError> {
        let Topic::Pose2d { track } = key.topic else { return Err(StageError::WrongKey(key.to_string())) };
        for Lifted { clip: c, pose } in self.on_pose2d(&key.robot, track, pose)? {
            let header = self.stamp.header(&key.robot, c.t_ns);
            out.push(Output::Pose3d(KeyExpr::new(key.robot.clone(), Topic::Pose3d { track }), lifted_msg(header, track, &pose, &c)));
        }
        Ok(())
    }
}

impl Stage for LiftStage {
    type Input = LiftInput;

    fn name(&self) -> &'static str {
        "lift"
    }

    fn on_input(&mut self, key: &KeyExpr, input: &LiftInput, out: &mut Vec<Output>) -> Result<(), StageError> {
        match input {
            LiftInput::CameraInfo(info) => self.on_calibration(key, info),
            LiftInput::Pose2d(pose) => self.on_tracked_pose(key, pose, out),
        }
    }
}
