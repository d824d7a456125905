//! The pose stage: one camera frame -> the 2D pose network (ONNX Runtime) -> the tracker ->
//! the frame's messages. Once, before the first frame's: `camera/<cam>/info`, the calibration
//! the lifter undistorts with. Per frame: `camera/<cam>/frame` (FrameMeta),
//! `camera/<cam>/detections` (every person) and `diver/<track>/pose2d` (one per confirmed track).
//!
//! The shell around it (`diverwatch pose`, `analyse`) reads the camera, draws, shows progress and
//! publishes or records; the stage only turns pixels into messages.

use crate::stage::{Clock, NoClock, Output, Stage, StageError, Stamper};
use diverwatch_core::camera::PinholeCamera;
use diverwatch_proto::{Detections2d, Distortion, FrameMeta, KeyExpr, Topic, TrackedPose2d};
use diverwatch_vision::{Assignment, PoseDetector, Timings, Tracker};
use image::RgbImage;
use std::time::Duration;

/// One camera frame, keyed `diverwatch/<robot>/camera/<cam>/frame`.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    /// Index of the frame in its source.
    pub index: u64,
    /// When the frame was captured, ns.
    pub capture_ns: i64,
    pub image: RgbImage,
}

/// The calibration the stage announces for its camera.
#[derive(Debug, Clone)]
pub enum Calibration {
    /// A calibrated camera: frames of another size are refused.
    Given(PinholeCamera),
    /// None known: a distortion-free pinhole with fx = fy = the image width, centred, sized by
    /// the first frame.
    FromFirstFrame,
}

/// What the last frame cost, by the stage's clock and the detector's own.
#[derive(Debug, Clone, Copy, Default)]
pub struct PoseCosts {
    pub detector: Timings,
    pub tracking: Duration,
}

/// Camera frames -> detector -> tracker -> messages.
pub struct PoseStage {
    detector: PoseDetector,
    tracker: Tracker,
    calibration: Calibration,
    layout: String,
    stamp: Stamper,
    info_sent: bool,
    clock: Box<dyn Clock>,
    last_costs: PoseCosts,
    last_assignments: Vec<Assignment>,
}

impl PoseStage {
    /// A stage over `detector` and `tracker`. It numbers its headers from 0, one sequence over
    /// every message it writes, as recordings number.
    pub fn new(detector: PoseDetector, tracker: Tracker, calibration: Calibration) -> PoseStage {
        let layout = detector.layout().to_string();
        PoseStage {
            detector,
            tracker,
            calibration,
            layout,
            stamp: Stamper::starting_at(0),
            info_sent: false,
            clock: Box::new(NoClock),
            last_costs: PoseCosts::default(),
            last_assignments: Vec::new(),
        }
    }

    /// The stage timing its tracker with `clock` (the detector times itself).
    pub fn with_clock(mut self, clock: Box<dyn Clock>) -> Self {
        self.clock = clock;
        self
    }

    /// The keypoint layout of the detector's poses (`coco17`, `diver20`, ...).
    pub fn layout(&self) -> &str {
        &self.layout
    }

    /// What the last frame cost.
    pub fn last_costs(&self) -> PoseCosts {
        self.last_costs
    }

    /// The last frame's detections that a track took, with the track (for drawing them).
    pub fn last_assignments(&self) -> &[Assignment] {
        &self.last_assignments
    }

    /// Divers tracked now.
    pub fn live_tracks(&self) -> usize {
        self.tracker.live()
    }

    /// Track identities given out so far.
    pub fn identities(&self) -> u32 {
        self.tracker.identities()
    }

    fn camera(&self, w: u32, h: u32) -> Result<PinholeCamera, StageError> {
        match &self.calibration {
            Calibration::Given(cam) if (cam.width, cam.height) != (w, h) => {
                Err(StageError::Calibration { info: format!("is for {} x {} frames, the source's are {w} x {h}", cam.width, cam.height) })
            }
            Calibration::Given(cam) => Ok(cam.clone()),
            Calibration::FromFirstFrame => Ok(PinholeCamera {
                width: w,
                height: h,
                fx: f64::from(w),
                fy: f64::from(w),
                cx: f64::from(w) / 2.0,
                cy: f64::from(h) / 2.0,
                distortion: Distortion::None,
            }),
        }
    }
}

impl Stage for PoseStage {
    type Input = CameraFrame;

    fn name(&self) -> &'static str {
        "pose"
    }

    fn on_input(&mut self, key: &KeyExpr, frame: &CameraFrame, out: &mut Vec<Output>) -> Result<(), StageError> {
        let Topic::Frame { camera } = &key.topic else { return Err(StageError::WrongKey(key.to_string())) };
        let robot = key.robot.as_str();
        let at = |topic: Topic| KeyExpr::new(robot, topic);
        let (w, h) = frame.image.dimensions();
        let t = frame.capture_ns;
        // Checked before anything is stamped: a refused frame leaves the sequence as it was.
        let info = if self.info_sent { None } else { Some(self.camera(w, h)?) };
        let (detections, timings) = self.detector.detect(&frame.image).map_err(|e| StageError::Detector { frame: frame.index, reason: e.to_string() })?;
        if let Some(cam) = info {
            out.push(Output::CameraInfo(at(Topic::CameraInfo { camera: camera.clone() }), cam.to_info(self.stamp.header(robot, t), camera)));
            self.info_sent = true;
        }
        let started = self.clock.now();
        let assigned = self.tracker.update(&detections);
        let tracking = self.clock.now().saturating_sub(started);
        self.last_costs = PoseCosts { detector: timings, tracking };
        // Stamped in this order (poses, frame, detections) and published frame first: the
        // numbering the recordings of earlier versions carry.
        let poses: Vec<Output> = assigned
            .iter()
            .map(|x| {
                let d = &detections[x.detection];
                let pose = TrackedPose2d {
                    header: self.stamp.header(robot, t),
                    camera: camera.clone(),
                    track_id: x.track_id,
                    layout: self.layout.clone(),
                    bbox: d.bbox,
                    score: d.score,
                    keypoints: d.keypoints.clone(),
                };
                Output::Pose2d(at(Topic::Pose2d { track: x.track_id }), pose)
            })
            .collect();
        let meta = FrameMeta { header: self.stamp.header(robot, t), camera: camera.clone(), width: w, height: h, frame_index: frame.index };
        out.push(Output::Frame(at(Topic::Frame { camera: camera.clone() }), meta));
        let all = Detections2d { header: self.stamp.header(robot, t), camera: camera.clone(), layout: self.layout.clone(), detections };
        out.push(Output::Detections(at(Topic::Detections { camera: camera.clone() }), all));
        out.extend(poses);
        self.last_assignments = assigned;
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    //! The pose stage's tests, and the fixtures the chain's tests share (a stage, a frame).
    use super::*;
    use diverwatch_vision::decode::YoloConfig;
    use diverwatch_vision::synthetic::{constant_yolo_onnx, yolo_table};
    use diverwatch_vision::{DetectorConfig, TrackerConfig};

    /// A weightless YOLO-pose graph (synthetic) that sees two people in every frame.
    pub(crate) fn stage(dir: &std::path::Path, calibration: Calibration) -> PoseStage {
        let people = [[320.0, 320.0, 100.0, 200.0, 0.9], [500.0, 300.0, 60.0, 120.0, 0.7]];
        let (dims, table) = yolo_table(17, &people, 8400 - people.len());
        let path = dir.join("two.onnx");
        std::fs::write(&path, constant_yolo_onnx(640, &dims, &table)).unwrap();
        let cfg = DetectorConfig::yolo(YoloConfig { keypoints: 17, layout: "coco17".into(), ..YoloConfig::default() });
        let tracker = Tracker::new(TrackerConfig { birth_hits: 1, ..TrackerConfig::default() });
        PoseStage::new(PoseDetector::load(&path, cfg).unwrap(), tracker, calibration)
    }

    pub(crate) fn frame(index: u64) -> CameraFrame {
        CameraFrame { index, capture_ns: index as i64 * 100_000_000, image: RgbImage::from_pixel(640, 640, image::Rgb([20, 60, 90])) }
    }

    pub(crate) fn kinds(out: &[Output]) -> Vec<String> {
        out.iter().map(|o| format!("{}#{}", o.key(), o.to_json().unwrap()["header"]["seq"])).collect()
    }

    #[test]
    fn the_camera_info_comes_once_then_each_frame_its_frame_detections_and_poses() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = stage(dir.path(), Calibration::FromFirstFrame);
        let key = KeyExpr::new("auv", Topic::Frame { camera: "front".into() });
        let mut out = Vec::new();
        s.on_input(&key, &frame(0), &mut out).unwrap();
        // Info 0, then the poses 1 and 2, the frame 3 and the detections 4 (stamping order),
        // published frame first.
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
        let Output::CameraInfo(_, info) = &out[0] else { panic!("{out:?}") };
        assert_eq!((info.width, info.height, info.fx, info.cx), (640, 640, 640.0, 320.0));
        assert_eq!(s.last_assignments().len(), 2);
        out.clear();
        s.on_input(&key, &frame(1), &mut out).unwrap();
        assert_eq!(kinds(&out)[..2], ["diverwatch/auv/camera/front/frame#7", "diverwatch/auv/camera/front/detections#8"]);
        assert!(out.iter().all(|o| o.capture_ns() == 100_000_000));
        assert_eq!((s.identities(), s.live_tracks()), (2, 2));
    }

    #[test]
    fn a_frame_of_another_size_than_the_calibration_is_refused_and_stamps_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let cam = PinholeCamera { width: 1280, height: 720, fx: 900.0, fy: 900.0, cx: 640.0, cy: 360.0, distortion: Distortion::None };
        let mut s = stage(dir.path(), Calibration::Given(cam));
        let key = KeyExpr::new("auv", Topic::Frame { camera: "front".into() });
        let mut out = Vec::new();
        let e = s.on_input(&key, &frame(0), &mut out).unwrap_err();
        assert!(e.to_string().contains("1280 x 720") && e.to_string().contains("640 x 640"), "{e}");
        assert!(out.is_empty());
        // Not a frame key: refused as such.
        let e = s.on_input(&KeyExpr::new("auv", Topic::Pose2d { track: 0 }), &frame(0), &mut out).unwrap_err();
        assert!(matches!(e, StageError::WrongKey(_)), "{e}");
    }
}
