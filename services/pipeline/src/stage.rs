//! The contract every stage keeps, what a stage may publish, and why it may refuse an input.

use diverwatch_core::layout::{JOINTS, KeypointLayout};
use diverwatch_proto::{
    Alert, CameraInfo, Detections2d, DiverState, FrameMeta, Header, ImuWindow, KeyExpr, Keypoint2d, LedCommand, Pose3d, Prediction, TrackedPose2d,
};
use serde::Serialize;
use std::collections::HashMap;
use std::time::Duration;

/// The canonical 12 keypoints of a tracked 2D pose, through its layout (the lift stage lifts
/// them, the monitor judges a sighting by them).
pub fn canonical(p: &TrackedPose2d) -> Result<[Keypoint2d; JOINTS], String> {
    let layout = KeypointLayout::by_name(&p.layout).map_err(|e| e.to_string())?;
    layout.to_canonical(&p.keypoints).map_err(|e| e.to_string())
}

/// One stage of the chain: a state machine over the dive's clock. The shells around it (a Zenoh
/// service, [`crate::Chain`], a test) subscribe, decode, call and publish; the stage itself
/// never does I/O and never reads a clock.
pub trait Stage {
    /// The message the stage reads (an enum where it reads several).
    type Input;

    /// Name in heartbeats, metrics and error messages (`features`, `classify`, ...).
    fn name(&self) -> &'static str;

    /// One input that arrived on `key`: appends what it produces to `out`, in publishing order.
    /// On an error nothing was appended; the shell drops the input and counts it.
    fn on_input(&mut self, key: &KeyExpr, input: &Self::Input, out: &mut Vec<Output>) -> Result<(), StageError>;

    /// Time passed (the dive's, as the inputs carried it): what the stage decides on its own,
    /// such as a diver turning LOST. Most stages decide nothing.
    fn on_tick(&mut self, out: &mut Vec<Output>) {
        let _ = out;
    }
}

/// A monotonic clock the chain times its stages with, handed in by the caller (this crate
/// reads none): the time since some fixed instant.
pub trait Clock {
    fn now(&self) -> Duration;
}

/// No clock: every stage costs nothing (what a caller that does not report costs gets).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoClock;

impl Clock for NoClock {
    fn now(&self) -> Duration {
        Duration::ZERO
    }
}

/// Why a stage refused an input (the service drops and counts it), or could not go on.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error("{0} is not a key this stage reads")]
    WrongKey(String),
    #[error("pose on {0} has no usable joints (short, NaN or not the 12-joint layout)")]
    MalformedPose(String),
    #[error("pose on {key} claims a delay of {delay_ns} ns behind its newest frame (0 to 10 s accepted)")]
    Delay { key: String, delay_ns: i64 },
    #[error("window on {key}: {reason}")]
    Window { key: String, reason: String },
    #[error("the camera calibration is not usable: {info}")]
    Calibration { info: String },
    #[error("no calibration of camera {camera} of robot {robot} yet (diverwatch/{robot}/camera/{camera}/info): its 2D poses are dropped until one arrives")]
    Uncalibrated { robot: String, camera: String },
    #[error("2D pose of diver {track} dropped: {reason}")]
    MalformedPose2d { track: u32, reason: String },
    /// The pose network failed on a camera frame (not the frame's fault: the shell stops).
    #[error("frame {frame}: {reason}")]
    Detector { frame: u64, reason: String },
    /// The lifter failed on a clip: not the input's fault (it stays in the track's buffer).
    #[error("clip of diver {track} not lifted: {reason}")]
    Lift { track: u32, reason: String },
    /// A stage's settings are not usable (found when it is built, never while it runs).
    #[error("{0}")]
    Config(String),
    /// A robot or diver beyond the stage's limits (`diverwatch_core::limits`), refused before
    /// any state is kept. `log` is the line for the service's log when this refusal is one to
    /// say (the first, then every power of ten), so that a flood of keys does not flood the log.
    #[error("{key}: {why}")]
    Limit { key: String, why: diverwatch_core::limits::Refused, log: Option<String> },
}

impl StageError {
    /// `why` a stage refused `key` by its `tracks`' limits, with the log line when one is due.
    pub fn limit(stage: &str, key: &KeyExpr, why: diverwatch_core::limits::Refused, tracks: &diverwatch_core::limits::TrackSet) -> StageError {
        let log = tracks.log_line(stage, &why);
        StageError::Limit { key: key.to_string(), why, log }
    }

    /// Whether the input itself was at fault (dropped and counted) rather than the stage.
    pub fn is_input_fault(&self) -> bool {
        !matches!(self, StageError::Lift { .. } | StageError::Detector { .. } | StageError::Config(_))
    }
}

/// The header stamper: numbers the headers one producer writes, in the order it writes them,
/// so replays number alike. Every message header of the chain is stamped by one of these: the
/// stages number their outputs from 1 ([`Stamper::default`]); the producers of recordings (the
/// pose stage, the simulator, `lift run`) number from 0 ([`Stamper::starting_at`]), one sequence
/// per stream where they write several ([`KeyedStamper`]). Only a node's own messages (its
/// heartbeats, the topside's acknowledgements) are numbered elsewhere, by the node's sequence
/// that its tasks share (`diverwatch_node::Node::header`).
#[derive(Debug, Clone)]
pub struct Stamper {
    next: u64,
}

impl Default for Stamper {
    /// A stage's sequence: its first header has `seq` 1.
    fn default() -> Self {
        Stamper::starting_at(1)
    }
}

impl Stamper {
    /// A sequence whose first header has `seq` `first`.
    pub fn starting_at(first: u64) -> Stamper {
        Stamper { next: first }
    }

    /// The next header: `robot`, the next `seq`, and the capture time the message derives from.
    pub fn header(&mut self, robot: &str, capture_ns: i64) -> Header {
        let seq = self.next;
        self.next += 1;
        Header { robot: robot.to_string(), seq, capture_ns }
    }
}

/// One [`Stamper`] per key, each from 0, with the key's robot: a recording's per-stream
/// sequences (the simulator, `lift run`).
#[derive(Debug, Clone, Default)]
pub struct KeyedStamper {
    streams: HashMap<String, Stamper>,
}

impl KeyedStamper {
    /// The next header of the stream on `key`.
    pub fn header(&mut self, key: &KeyExpr, capture_ns: i64) -> Header {
        self.streams.entry(key.to_string()).or_insert_with(|| Stamper::starting_at(0)).header(&key.robot, capture_ns)
    }
}

/// One message a stage wants published.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    CameraInfo(KeyExpr, CameraInfo),
    Frame(KeyExpr, FrameMeta),
    Detections(KeyExpr, Detections2d),
    Pose2d(KeyExpr, TrackedPose2d),
    Pose3d(KeyExpr, Pose3d),
    Imu(KeyExpr, ImuWindow),
    Prediction(KeyExpr, Prediction),
    State(KeyExpr, DiverState),
    Alert(KeyExpr, Alert),
    Led(KeyExpr, LedCommand),
}

impl Output {
    pub fn key(&self) -> &KeyExpr {
        match self {
            Output::CameraInfo(k, _)
            | Output::Frame(k, _)
            | Output::Detections(k, _)
            | Output::Pose2d(k, _)
            | Output::Pose3d(k, _)
            | Output::Imu(k, _)
            | Output::Prediction(k, _)
            | Output::State(k, _)
            | Output::Alert(k, _)
            | Output::Led(k, _) => k,
        }
    }

    /// The message's capture time: the log time it is recorded under.
    pub fn capture_ns(&self) -> i64 {
        match self {
            Output::CameraInfo(_, m) => m.header.capture_ns,
            Output::Frame(_, m) => m.header.capture_ns,
            Output::Detections(_, m) => m.header.capture_ns,
            Output::Pose2d(_, m) => m.header.capture_ns,
            Output::Pose3d(_, m) => m.header.capture_ns,
            Output::Imu(_, m) => m.header.capture_ns,
            Output::Prediction(_, m) => m.header.capture_ns,
            Output::State(_, m) => m.header.capture_ns,
            Output::Alert(_, m) => m.header.capture_ns,
            Output::Led(_, m) => m.header.capture_ns,
        }
    }

    /// The message as a JSON value (its keys sorted: what `replay` and `analyse` record for
    /// the stages' outputs).
    pub fn to_json(&self) -> serde_json::Result<serde_json::Value> {
        self.message().value()
    }

    /// The message as JSON bytes, serialised from the message itself (fields in declaration
    /// order): what the services publish, and what `pose --out` records.
    pub fn to_json_bytes(&self) -> serde_json::Result<Vec<u8>> {
        self.message().bytes()
    }

    fn message(&self) -> &dyn Encode {
        match self {
            Output::CameraInfo(_, m) => m,
            Output::Frame(_, m) => m,
            Output::Detections(_, m) => m,
            Output::Pose2d(_, m) => m,
            Output::Pose3d(_, m) => m,
            Output::Imu(_, m) => m,
            Output::Prediction(_, m) => m,
            Output::State(_, m) => m,
            Output::Alert(_, m) => m,
            Output::Led(_, m) => m,
        }
    }
}

/// A message of any type, encoded either way.
trait Encode {
    fn value(&self) -> serde_json::Result<serde_json::Value>;
    fn bytes(&self) -> serde_json::Result<Vec<u8>>;
}

impl<T: Serialize> Encode for T {
    fn value(&self) -> serde_json::Result<serde_json::Value> {
        serde_json::to_value(self)
    }

    fn bytes(&self) -> serde_json::Result<Vec<u8>> {
        serde_json::to_vec(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_proto::Topic;

    #[test]
    fn stages_number_from_one_recordings_from_zero_per_stream() {
        let mut stage = Stamper::default();
        assert_eq!(stage.header("r", 5), Header { robot: "r".into(), seq: 1, capture_ns: 5 });
        assert_eq!(stage.header("q", 6).seq, 2, "one sequence per stage, whatever the robot");
        let mut pose = Stamper::starting_at(0);
        assert_eq!((pose.header("r", 0).seq, pose.header("r", 0).seq), (0, 1));
        let mut streams = KeyedStamper::default();
        let (a, b) = (KeyExpr::new("r", Topic::Pose3d { track: 1 }), KeyExpr::new("s", Topic::Pose3d { track: 2 }));
        let seqs: Vec<(String, u64)> = [&a, &b, &a, &a, &b].iter().map(|k| streams.header(k, 9)).map(|h| (h.robot, h.seq)).collect();
        assert_eq!(seqs, [("r".into(), 0), ("s".into(), 0), ("r".into(), 1), ("r".into(), 2), ("s".into(), 1)]);
    }
}
