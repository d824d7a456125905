//! The contract every stage keeps, what a stage may publish, and why it may refuse an input.

use diverwatch_proto::{Alert, DiverState, Header, ImuWindow, KeyExpr, LedCommand, Pose3d, Prediction};
use serde::Serialize;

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
    #[error(
        "no calibration of camera {camera} of robot {robot} yet (diverwatch/{robot}/camera/{camera}/info): its 2D poses are dropped until one arrives"
    )]
    Uncalibrated { robot: String, camera: String },
    #[error("2D pose of diver {track} dropped: {reason}")]
    MalformedPose2d { track: u32, reason: String },
    /// The lifter failed on a clip: not the input's fault (it stays in the track's buffer).
    #[error("clip of diver {track} not lifted: {reason}")]
    Lift { track: u32, reason: String },
    /// A stage's settings are not usable (found when it is built, never while it runs).
    #[error("{0}")]
    Config(String),
}

impl StageError {
    /// Whether the input itself was at fault (dropped and counted) rather than the stage.
    pub fn is_input_fault(&self) -> bool {
        !matches!(self, StageError::Lift { .. } | StageError::Config(_))
    }
}

/// Numbers the headers a stage writes: one sequence per stage, so replays number alike.
#[derive(Debug, Default, Clone)]
pub struct Stamper {
    seq: u64,
}

impl Stamper {
    pub fn header(&mut self, robot: &str, capture_ns: i64) -> Header {
        self.seq += 1;
        Header { robot: robot.to_string(), seq: self.seq, capture_ns }
    }
}

/// One message a stage wants published.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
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
            Output::Pose3d(k, _)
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
            Output::Pose3d(_, m) => m.header.capture_ns,
            Output::Imu(_, m) => m.header.capture_ns,
            Output::Prediction(_, m) => m.header.capture_ns,
            Output::State(_, m) => m.header.capture_ns,
            Output::Alert(_, m) => m.header.capture_ns,
            Output::Led(_, m) => m.header.capture_ns,
        }
    }

    /// The message as the JSON the services publish.
    pub fn to_json(&self) -> serde_json::Result<serde_json::Value> {
        fn v<T: Serialize>(m: &T) -> serde_json::Result<serde_json::Value> {
            serde_json::to_value(m)
        }
        match self {
            Output::Pose3d(_, m) => v(m),
            Output::Imu(_, m) => v(m),
            Output::Prediction(_, m) => v(m),
            Output::State(_, m) => v(m),
            Output::Alert(_, m) => v(m),
            Output::Led(_, m) => v(m),
        }
    }
}
