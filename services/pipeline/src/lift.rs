//! The lift stage: camera calibrations and one [`LiftBuffer`] per (robot, track) -> lifted 3D
//! poses (source `lifted`, camera frame, root-relative) on the same track's `.../pose3d`, which
//! the features stage reads unchanged. The service, `lift run`, `eval --lifter` and `analyse`
//! all run it.

use crate::held::HeldTracks;
use crate::stage::{Output, Stage, StageError, Stamper, canonical};
use diverwatch_core::camera::PinholeCamera;
use diverwatch_core::limits::TrackLimits;
use diverwatch_core::timebase::TimebaseConfig;
use diverwatch_lifter::clip::{self, BufferEvent, Clip, LiftBuffer};
use diverwatch_lifter::swap::{SwapGuardConfig, SwapStats};
use diverwatch_lifter::{JOINTS, OnnxLifter};
use diverwatch_proto::{CameraInfo, Header, KeyExpr, LifterIdentity, Pose3d, PoseFrame, PoseSource, Topic, TrackedPose2d};
use std::collections::HashMap;

/// The time base the lift stage puts live 2D tracks through (`lift`, `lift run`, `analyse`,
/// `eval --lifter`). Training keeps the stricter default (cleaner clips). A real detector on small
/// or distant people scores wrists and ankles low and misses whole frames: on MoveNet over
/// vtest.avi the default kept 451 of 3807 tracked poses, this keeps 3099 (the rest are the first
/// 26 frames of each track). A living track's holes are at most 0.6 s (the tracker ends one after
/// 5 missed frames); the 1 s bridge also carries a joint scored low for up to 1 s, which on the
/// simulated report range alerted the 3 stops (of 160) that 0.6 s missed (README, issue 13) and
/// left vtest.avi's lifted poses and predictions unchanged.
pub const SERVING_TIMEBASE: TimebaseConfig = TimebaseConfig { dt_ns: 100_000_000, max_gap_ns: 1_000_000_000, min_confidence: 0.1 };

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
    /// One lift buffer per diver, bounded and forgotten when idle as the features stage's
    /// window builders are (a tracker's new identities over a long dive grew it without end).
    buffers: HeldTracks<LiftBuffer>,
    /// What the swap guards of every diver relabelled, forgotten divers' included (so the
    /// counts never go back), kept as each pose goes through.
    swaps: SwapStats,
    swap_guard: Option<SwapGuardConfig>,
    edge_padding: bool,
    stamp: Stamper,
}

impl LiftStage {
    pub fn new(lifter: OnnxLifter, timebase: TimebaseConfig) -> Self {
        LiftStage {
            lifter,
            timebase,
            cameras: HashMap::new(),
            buffers: HeldTracks::new(TrackLimits::default()),
            swaps: SwapStats::default(),
            swap_guard: None,
            edge_padding: false,
            stamp: Stamper::default(),
        }
    }

    /// The stage with other bounds on robots and divers than [`TrackLimits::default`].
    pub fn with_limits(mut self, limits: TrackLimits) -> Self {
        self.buffers = HeldTracks::new(limits);
        self
    }

    /// Divers the stage holds a lift buffer for, over every robot.
    pub fn tracks_held(&self) -> usize {
        self.buffers.len()
    }

    /// Poses refused because their robot or diver was beyond the limits.
    pub fn refused(&self) -> u64 {
        self.buffers.refused()
    }

    /// The stage with (or without) a [`SwapGuard`](diverwatch_lifter::swap::SwapGuard) in front
    /// of every track's time base: the detector's left/right swaps undone before lifting.
    pub fn with_swap_guard(mut self, guard: Option<SwapGuardConfig>) -> Self {
        self.swap_guard = guard;
        self
    }

    /// The stage with (or without) edge padding in every track's buffer: a lifted pose from a
    /// track's first frame after a (re)start, not 2.7 s later (see
    /// [`LiftBuffer::with_edge_padding`]).
    pub fn with_edge_padding(mut self, on: bool) -> Self {
        self.edge_padding = on;
        self
    }

    /// Which lifter (and whether the swap guard) this stage lifts with; `model` as the user gave it.
    pub fn identity(&self, model: &str) -> LifterIdentity {
        LifterIdentity {
            model: model.to_string(),
            sha256: self.lifter.sha256().to_string(),
            swap_guard: self.swap_guard.is_some(),
            edge_padding: self.edge_padding,
        }
    }

    /// What the swap guards of every track have relabelled, the forgotten ones' included.
    pub fn swap_stats(&self) -> SwapStats {
        self.swaps
    }

    pub fn lifter(&self) -> &OnnxLifter {
        &self.lifter
    }

    /// Forgets every calibration and track (a new recording starts from nothing).
    pub fn clear(&mut self) {
        self.cameras.clear();
        self.buffers.clear();
        self.swaps = SwapStats::default();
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
        let (variant, frames, timebase, guard, padding) = (self.lifter.variant(), self.lifter.frames(), self.timebase, self.swap_guard, self.edge_padding);
        let make = || Ok(LiftBuffer::new(variant, frames, timebase).with_swap_guard(guard).with_edge_padding(padding));
        let key = KeyExpr::new(robot, Topic::Pose2d { track });
        let buffer = self.buffers.get_or_insert("lift", &key, track, obs.t_ns, make)?;
        let before = buffer.swap_stats();
        let events = buffer.push(&obs);
        self.swaps = self.swaps + (buffer.swap_stats() - before);
        let mut out = Vec::new();
        for ev in events {
            let BufferEvent::Clip(clip) = ev else { continue };
            let pose = self.lifter.lift(&clip.input, clip.log_scale).map_err(|e| StageError::Lift { track, reason: e.to_string() })?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::held::FORGET_AFTER_NS;
    use diverwatch_proto::Keypoint2d;
    use std::path::Path;

    const ROBOT: &str = "auv";

    /// The shipped causal lifter, through ONNX Runtime.
    fn stage(limits: TrackLimits) -> LiftStage {
        let dir = Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR")).join("../../models/default/lifter-causal");
        let lifter = OnnxLifter::load(&dir, None).expect("the shipped lifter loads");
        let mut s = LiftStage::new(lifter, SERVING_TIMEBASE).with_swap_guard(Some(diverwatch_lifter::swap::SWAP_GUARD)).with_limits(limits);
        let info = CameraInfo {
            header: Header { robot: ROBOT.into(), seq: 0, capture_ns: 0 },
            camera: "cam0".into(),
            width: 640,
            height: 480,
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
            distortion: diverwatch_proto::Distortion::None,
        };
        assert!(s.on_camera_info(ROBOT, "cam0", &info));
        s
    }

    /// A standing figure of 12 canonical joints, swaying; with `swapped` the arms' left and right
    /// labels exchanged (a detector's swap).
    fn pose(track: u32, t_ns: i64, swapped: bool) -> TrackedPose2d {
        let sway = 5.0 * (t_ns as f32 * 1e-9).sin();
        // shoulders, elbows, wrists, hips, knees, ankles; left then right (x smaller on the left).
        let rows = [100.0f32, 150.0, 200.0, 220.0, 300.0, 380.0];
        let keypoints = (0..JOINTS)
            .map(|j| {
                let (row, right) = (rows[j / 2], j % 2 == 1);
                let right = right != (swapped && j < 6);
                Keypoint2d { x: 320.0 + sway + if right { 30.0 } else { -30.0 }, y: row, confidence: 0.9 }
            })
            .collect();
        TrackedPose2d {
            header: Header { robot: ROBOT.into(), seq: 0, capture_ns: t_ns },
            camera: "cam0".into(),
            track_id: track,
            layout: "canonical12".into(),
            bbox: [250.0, 80.0, 390.0, 400.0],
            score: 0.9,
            keypoints,
        }
    }

    #[test]
    fn divers_beyond_the_limits_get_no_buffer_and_the_lifted_ones_go_on() {
        let mut s = stage(TrackLimits { robots: 1, tracks_per_robot: 4, tracks: 4 });
        for track in 0..20_000 {
            let r = s.on_pose2d(ROBOT, track, &pose(track, 0, false));
            assert_eq!(r.is_ok(), track < 4, "diver {track}: {:?}", r.err());
        }
        let e = s.on_pose2d("another-robot", 0, &pose(0, 0, false)).err().expect("refused");
        assert!(e.to_string().contains("calibration"), "an uncalibrated camera is refused before the limits: {e}");
        assert_eq!((s.tracks_held(), s.refused()), (4, 20_000 - 4));
        let lifted: usize = (1..40).map(|k| s.on_pose2d(ROBOT, 2, &pose(2, k * 100_000_000, false)).unwrap().len()).sum();
        assert!(lifted > 0, "a held diver is lifted once its clip fills");
    }

    #[test]
    fn with_edge_padding_a_track_is_lifted_from_its_first_pose_and_again_from_the_first_after_a_gap() {
        // 3 s of poses, 2 s of nothing (the buffer restarts), 3 s more: the frame each lifted
        // pose belongs to, with and without padding.
        let lifted_at = |padding: bool| {
            let mut s = stage(TrackLimits::default()).with_edge_padding(padding);
            let frames = (0..30i64).chain(50..80);
            frames
                .flat_map(|k| s.on_pose2d(ROBOT, 0, &pose(0, k * 100_000_000, false)).unwrap().into_iter().map(|l| l.clip.t_ns / 100_000_000))
                .collect::<Vec<_>>()
        };
        let (padded, plain) = (lifted_at(true), lifted_at(false));
        assert_eq!(padded, (0..30).chain(50..80).collect::<Vec<_>>());
        assert_eq!(plain, (26..30).chain(76..80).collect::<Vec<_>>());
    }

    #[test]
    fn the_identity_says_how_the_poses_were_lifted() {
        // A classifier card names the lifter, guard and padding its training poses came from.
        let guarded = stage(TrackLimits::default());
        let id = guarded.identity("lifter-causal");
        assert_eq!((id.model.as_str(), id.swap_guard, id.edge_padding), ("lifter-causal", true, false));
        assert_eq!(id.sha256.len(), 64);
        let padded = stage(TrackLimits::default()).with_swap_guard(None).with_edge_padding(true).identity("x");
        assert_eq!((padded.swap_guard, padded.edge_padding, padded.sha256), (false, true, id.sha256));
        // Cards and datasets written before padding was recorded read as unpadded.
        let old: LifterIdentity = serde_json::from_str(r#"{"model": "m", "sha256": "ab", "swap_guard": true}"#).unwrap();
        assert!(!old.edge_padding);
    }

    #[test]
    fn idle_divers_are_forgotten_and_their_swap_counts_kept() {
        let mut s = stage(TrackLimits { robots: 1, tracks_per_robot: 2, tracks: 2 });
        // Diver 0 swims on for 70 s; diver 1 is seen for 3 s, its arms swapped in one frame, then
        // never again (the tracker gave it up).
        s.on_pose2d(ROBOT, 0, &pose(0, 0, false)).unwrap();
        for k in 0..30i64 {
            s.on_pose2d(ROBOT, 1, &pose(1, k * 100_000_000, k == 20)).unwrap();
        }
        let before = s.swap_stats();
        assert_eq!(before.arms, 1, "the swapped frame relabelled: {before:?}");
        assert!(s.on_pose2d(ROBOT, 2, &pose(2, 3_000_000_000, false)).is_err(), "two places, both held");
        let step = 100_000_000;
        let mut k = 1i64;
        while k * step <= 3_000_000_000 + FORGET_AFTER_NS + 1_000_000_000 {
            s.on_pose2d(ROBOT, 0, &pose(0, k * step, false)).unwrap();
            k += 1;
        }
        assert_eq!(s.tracks_held(), 1, "diver 1 forgotten after a minute without a pose");
        let after = s.swap_stats();
        assert_eq!((after.arms, after.legs), (before.arms, before.legs), "what its guard did still counts");
        assert!(after.poses > before.poses);
        s.on_pose2d(ROBOT, 2, &pose(2, k * step, false)).expect("its place is free for a new diver");
    }
}
