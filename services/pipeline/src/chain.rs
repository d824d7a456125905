//! The stages joined in one process, fed in recorded order: optional pose -> optional lift ->
//! features -> classify -> monitor. What `replay`, `eval`, `analyse` and `bench-chain` run,
//! through [`crate::Driver`].

use crate::classify::ClassifyStage;
use crate::features::FeaturesStage;
use crate::lift::LiftStage;
use crate::monitor::{Decision, MonitorStage};
use crate::pose::{CameraFrame, PoseStage};
use crate::stage::{Clock, NoClock, Output, Stage, StageError};
use diverwatch_core::monitor::MonitorConfig;
use diverwatch_models::LoadedModel;
use diverwatch_proto::{CameraInfo, FrameMeta, KeyExpr, Pose3d, TrackedPose2d};
use std::time::Duration;

/// One input of the chain with the key it came on.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// A camera's image, for the pose stage (a chain [`Chain::with_pose`]), on `camera/<cam>/frame`.
    Camera(KeyExpr, CameraFrame),
    CameraInfo(KeyExpr, CameraInfo),
    Pose2d(KeyExpr, TrackedPose2d),
    Pose3d(KeyExpr, Pose3d),
    /// A camera frame: time passes on its robot even when nobody is seen.
    Frame(KeyExpr, FrameMeta),
}

impl Input {
    pub fn key(&self) -> &KeyExpr {
        match self {
            Input::Camera(k, _) | Input::CameraInfo(k, _) | Input::Pose2d(k, _) | Input::Pose3d(k, _) | Input::Frame(k, _) => k,
        }
    }

    /// Capture time of the frame the input descends from.
    pub fn capture_ns(&self) -> i64 {
        match self {
            Input::Camera(_, f) => f.capture_ns,
            Input::CameraInfo(_, m) => m.header.capture_ns,
            Input::Pose2d(_, m) => m.header.capture_ns,
            Input::Pose3d(_, m) => m.header.capture_ns,
            Input::Frame(_, m) => m.header.capture_ns,
        }
    }
}

/// Time each stage spent, summed since the last [`Chain::take_spent`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    pub pose: Duration,
    pub lift: Duration,
    pub features: Duration,
    pub classify: Duration,
    pub monitor: Duration,
}

pub struct Chain {
    /// Turns camera images into tracked 2D poses; without it, images are refused (the input
    /// carries poses already).
    pub pose: Option<PoseStage>,
    /// Lifts 2D poses to 3D; without it, 2D poses and calibrations are ignored (the input
    /// carries 3D poses already).
    pub lift: Option<LiftStage>,
    pub features: FeaturesStage,
    pub classify: ClassifyStage,
    pub monitor: MonitorStage,
    /// Inputs refused by a stage (malformed poses, windows the model refuses).
    pub refused: u64,
    spent: StageTimes,
    clock: Box<dyn Clock>,
}

impl Chain {
    /// The downstream stages for `model` (the features stage takes the model card's layout and
    /// window length), without a lifter and without a clock.
    pub fn new(model: LoadedModel, monitor: MonitorConfig) -> Result<Self, StageError> {
        let features = FeaturesStage::new(model.card.layout, model.card.n)?;
        Ok(Chain {
            pose: None,
            lift: None,
            features,
            classify: ClassifyStage::new(model),
            monitor: MonitorStage::new(monitor)?,
            refused: 0,
            spent: StageTimes::default(),
            clock: Box::new(NoClock),
        })
    }

    /// The chain with the pose stage in front (of the lifter, which it needs to go further).
    pub fn with_pose(mut self, pose: PoseStage) -> Self {
        self.pose = Some(pose);
        self
    }

    /// The chain with a lifter in front.
    pub fn with_lift(mut self, lift: LiftStage) -> Self {
        self.lift = Some(lift);
        self
    }

    /// The chain timing its stages with `clock` (see [`Chain::take_spent`]).
    pub fn with_clock(mut self, clock: Box<dyn Clock>) -> Self {
        self.clock = clock;
        self
    }

    /// What each stage cost since the last call.
    pub fn take_spent(&mut self) -> StageTimes {
        std::mem::take(&mut self.spent)
    }

    /// Every monitor decision since the last [`Chain::clear_decisions`].
    pub fn decisions(&self) -> &[Decision] {
        self.monitor.decisions()
    }

    pub fn clear_decisions(&mut self) {
        self.monitor.clear_decisions();
    }

    /// One input through the stages; every message they publish, in order, appended to `out`.
    /// A refused input is counted in [`Chain::refused`]; an error means the chain cannot go
    /// on (the lifter failed, or a camera's calibration is not usable).
    pub fn on_input(&mut self, input: &Input, out: &mut Vec<Output>) -> Result<(), StageError> {
        match input {
            Input::Camera(key, frame) => self.on_camera(key, frame, out)?,
            Input::CameraInfo(key, info) => {
                if let Some(lift) = &mut self.lift {
                    lift.on_calibration(key, info)?;
                }
            }
            Input::Pose2d(key, pose) => self.on_pose2d(key, pose, out)?,
            Input::Pose3d(key, pose) => self.on_pose(key, pose, out),
            Input::Frame(key, frame) => self.on_frame(&key.robot, frame.header.capture_ns, out),
        }
        Ok(())
    }

    /// An image through the pose stage: its messages first, in its publishing order; then what
    /// the rest makes of them, as if they had come one by one: the calibration, each tracked
    /// person, and last the frame (time passing on the robot, whoever was seen).
    fn on_camera(&mut self, key: &KeyExpr, frame: &CameraFrame, out: &mut Vec<Output>) -> Result<(), StageError> {
        let Some(pose) = &mut self.pose else {
            return Err(StageError::Config(format!("an image on {key}, but the chain has no pose stage to read it")));
        };
        let first = out.len();
        let t = self.clock.now();
        let r = pose.on_input(key, frame, out);
        self.spent.pose += self.clock.now().saturating_sub(t);
        match r {
            Ok(()) => {}
            // Not a frame key: this input is refused. A frame the calibration does not fit, or
            // a detector that fails, would be the same on every frame: the chain cannot go on.
            Err(StageError::WrongKey(_)) => {
                self.refused += 1;
                return Ok(());
            }
            Err(e) => return Err(e),
        }
        let produced: Vec<Output> = out[first..].to_vec();
        let mut passed = None;
        for o in &produced {
            match o {
                Output::CameraInfo(k, info) => {
                    if let Some(lift) = &mut self.lift {
                        lift.on_calibration(k, info)?;
                    }
                }
                Output::Pose2d(k, p) => self.on_pose2d(k, p, out)?,
                Output::Frame(k, m) => passed = Some((k, m.header.capture_ns)),
                _ => {}
            }
        }
        if let Some((k, capture_ns)) = passed {
            self.on_frame(&k.robot, capture_ns, out);
        }
        Ok(())
    }

    /// A 2D pose: a sighting for the monitor, then through the lifter (when the chain has one),
    /// each pose it lifts (published first) through the rest.
    fn on_pose2d(&mut self, key: &KeyExpr, pose: &TrackedPose2d, out: &mut Vec<Output>) -> Result<(), StageError> {
        let t = self.clock.now();
        let seen = self.monitor.on_tracked(key, pose, out);
        self.spent.monitor += self.clock.now().saturating_sub(t);
        // With a lift stage, a pose the monitor cannot read is refused (and counted) there.
        let Some(lift) = &mut self.lift else {
            self.refused += u64::from(seen.is_err());
            return Ok(());
        };
        let t = self.clock.now();
        let mut lifted = Vec::new();
        let r = lift.on_tracked_pose(key, pose, &mut lifted);
        self.spent.lift += self.clock.now().saturating_sub(t);
        match r {
            Ok(()) => {}
            Err(e) if e.is_input_fault() => self.refused += 1,
            Err(e) => return Err(e),
        }
        for o in lifted {
            let Output::Pose3d(k, p) = &o else { continue };
            let (k, p) = (k.clone(), p.clone());
            out.push(o);
            self.on_pose(&k, &p, out);
        }
        Ok(())
    }

    /// One 3D pose through features -> classify -> monitor, then a monitor tick.
    pub fn on_pose(&mut self, key: &KeyExpr, pose: &Pose3d, out: &mut Vec<Output>) {
        let t = self.clock.now();
        if self.monitor.on_pose(key, pose, out).is_err() {
            self.refused += 1;
        }
        self.spent.monitor += self.clock.now().saturating_sub(t);
        let t = self.clock.now();
        let mut windows = Vec::new();
        if self.features.on_input(key, pose, &mut windows).is_err() {
            self.refused += 1;
        }
        self.spent.features += self.clock.now().saturating_sub(t);
        let mut prediction = Vec::with_capacity(1);
        for w in windows {
            let Output::Imu(k, msg) = &w else { continue };
            let t = self.clock.now();
            prediction.clear();
            let classified = self.classify.on_input(k, msg, &mut prediction);
            self.spent.classify += self.clock.now().saturating_sub(t);
            out.push(w);
            if classified.is_err() {
                self.refused += 1;
                continue;
            }
            for p in prediction.drain(..) {
                let Output::Prediction(k, msg) = &p else { continue };
                let t = self.clock.now();
                let mut decided = Vec::new();
                let r = self.monitor.on_prediction(k, msg, &mut decided);
                self.spent.monitor += self.clock.now().saturating_sub(t);
                out.push(p);
                match r {
                    Ok(()) => out.extend(decided),
                    Err(_) => self.refused += 1,
                }
            }
        }
        let t = self.clock.now();
        self.monitor.on_tick(out);
        self.spent.monitor += self.clock.now().saturating_sub(t);
    }

    /// Time passes on `robot` (a camera frame in which nobody may be seen).
    pub fn on_frame(&mut self, robot: &str, capture_ns: i64, out: &mut Vec<Output>) {
        let t = self.clock.now();
        self.monitor.on_frame(robot, capture_ns, out);
        self.spent.monitor += self.clock.now().saturating_sub(t);
    }
}

#[cfg(test)]
pub(crate) mod tests {
    //! The chain's tests, and the fixtures the driver's tests share (a one-model chain, a pose).
    use super::*;
    use diverwatch_models::{Classifier, ModelCard, ModelError};
    use diverwatch_proto::{Header, PoseFrame, PoseSource, Topic};

    /// Says "not swimming" to every window.
    struct Still;

    impl Classifier for Still {
        fn name(&self) -> &str {
            "still"
        }
        fn predict_proba(&mut self, _window: &[f32]) -> Result<[f32; 2], ModelError> {
            Ok([0.9, 0.1])
        }
        fn save(&self, _dir: &std::path::Path) -> Result<(), ModelError> {
            Ok(())
        }
    }

    const N: usize = 10;

    pub(crate) fn chain() -> Chain {
        let card: ModelCard = serde_json::from_value(serde_json::json!({
            "format_version": diverwatch_models::card::FORMAT_VERSION,
            "model": "still",
            "layout": "trans",
            "channels": (0..33).map(|c| format!("c{c}")).collect::<Vec<_>>(),
            "dt": 0.1,
            "n": N,
            "normalization": { "mean": vec![0.0; 33], "std": vec![1.0; 33] },
            "class_names": ["not_swimming", "swimming"],
            "training": { "synthetic": true, "datasets": [], "split": "none", "train_windows": 0, "validation_windows": 0, "seed": 0 },
            "metrics": {},
            "hyperparameters": {},
        }))
        .unwrap();
        Chain::new(LoadedModel::new(card, Box::new(Still)), MonitorConfig::default()).unwrap()
    }

    pub(crate) fn pose(k: i64) -> Input {
        let t = k * 100_000_000;
        // A body drifting sideways with a wobble: every joint has an acceleration.
        let x = 0.01 * (k as f64) + 0.02 * ((k as f64) * 0.7).sin();
        let joints = (0..12).map(|j| [x + 0.1 * j as f64, 0.05 * j as f64, 2.0]).collect();
        Input::Pose3d(
            KeyExpr::new("r", Topic::Pose3d { track: 1 }),
            Pose3d {
                header: Header { robot: "r".into(), seq: 0, capture_ns: t },
                track_id: 1,
                source: PoseSource::SimulatedObservation,
                frame: PoseFrame::Camera,
                joints,
                confidence: vec![0.9; 12],
                delay_ns: 0,
            },
        )
    }

    #[test]
    fn every_window_is_followed_by_its_prediction() {
        let mut c = chain();
        let mut out = Vec::new();
        for k in 0..40 {
            let before = out.len();
            c.on_input(&pose(k), &mut out).unwrap();
            let kinds: Vec<&str> = out[before..]
                .iter()
                .filter_map(|o| match o {
                    Output::Imu(..) => Some("imu"),
                    Output::Prediction(..) => Some("prediction"),
                    _ => None,
                })
                .collect();
            // N + 2 poses make the first window; from then on one per pose, then its prediction.
            let expected: &[&str] = if k + 1 >= (N + 2) as i64 { &["imu", "prediction"] } else { &[] };
            assert_eq!(kinds, expected, "pose {k}");
        }
        assert_eq!(c.refused, 0);
        // A diver never seen swimming who is not moving is alerted on.
        assert!(out.iter().any(|o| matches!(o, Output::Alert(..))), "{out:?}");
    }

    #[test]
    fn a_malformed_pose_is_refused_and_counted() {
        let mut c = chain();
        let Input::Pose3d(key, mut p) = pose(0) else { unreachable!() };
        p.joints.truncate(5);
        let mut out = Vec::new();
        c.on_input(&Input::Pose3d(key, p), &mut out).unwrap();
        assert_eq!(c.refused, 1);
    }

    #[test]
    fn an_image_goes_through_the_pose_stage_first_and_its_messages_come_first() {
        use crate::pose::Calibration;
        use crate::pose::tests::{frame, kinds, stage};
        let dir = tempfile::tempdir().unwrap();
        let mut c = chain().with_pose(stage(dir.path(), Calibration::FromFirstFrame));
        let key = KeyExpr::new("auv", Topic::Frame { camera: "front".into() });
        let mut out = Vec::new();
        c.on_input(&Input::Camera(key.clone(), frame(0)), &mut out).unwrap();
        // The pose stage's own order; without a lifter the 2D poses go no further.
        assert_eq!(
            kinds(&out),
            [
                "diverwatch/auv/camera/front/info#0",
                "diverwatch/auv/camera/front/frame#3",
                "diverwatch/auv/camera/front/detections#4",
                "diverwatch/auv/diver/0/pose2d#1",
                "diverwatch/auv/diver/1/pose2d#2"
            ]
        );
        assert_eq!(c.pose.as_ref().map(PoseStage::identities), Some(2));
        // An image on another key is refused and counted; the stage stamped nothing for it.
        out.clear();
        c.on_input(&Input::Camera(KeyExpr::new("auv", Topic::Pose2d { track: 0 }), frame(1)), &mut out).unwrap();
        assert_eq!((c.refused, out.len()), (1, 0));
        c.on_input(&Input::Camera(key.clone(), frame(1)), &mut out).unwrap();
        assert_eq!(kinds(&out)[0], "diverwatch/auv/camera/front/frame#7");
        // A chain without a pose stage cannot read images at all: a setting error, not a refusal.
        let e = chain().on_input(&Input::Camera(key, frame(0)), &mut out).unwrap_err();
        assert!(matches!(e, StageError::Config(_)) && e.to_string().contains("no pose stage"), "{e}");
    }
}
