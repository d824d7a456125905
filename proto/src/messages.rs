//! The messages. Units: metres, pixels, seconds; timestamps are nanoseconds since the Unix
//! epoch (or since the start of a simulated dive, which is then marked synthetic).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Number of canonical joints (COCO body order, COCO indices 5..16).
pub const CANONICAL_JOINTS: usize = 12;

/// Carried by every message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Header {
    /// Robot that captured the source frame.
    pub robot: String,
    /// Per-publisher sequence number, starting at 0.
    pub seq: u64,
    /// Capture time of the camera frame this message descends from, ns.
    pub capture_ns: i64,
}

/// A camera frame as seen by the pipeline (the image itself travels separately, if at all).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FrameMeta {
    pub header: Header,
    pub camera: String,
    pub width: u32,
    pub height: u32,
    /// Frame index since the start of the stream.
    pub frame_index: u64,
}

/// Lens distortion of a pinhole camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum Distortion {
    None,
    /// Kalibr "radtan" (OpenCV plumb-bob without k3).
    Radtan {
        k1: f64,
        k2: f64,
        p1: f64,
        p2: f64,
    },
    /// Kalibr "equidistant" (OpenCV fisheye).
    Equidistant {
        k1: f64,
        k2: f64,
        k3: f64,
        k4: f64,
    },
}

/// Intrinsic calibration of one camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CameraInfo {
    pub header: Header,
    pub camera: String,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Distortion,
}

/// One keypoint in image pixels. Missing keypoints have confidence 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Keypoint2d {
    pub x: f32,
    pub y: f32,
    pub confidence: f32,
}

/// One person found by the 2D pose detector, in the detector's own keypoint layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Detection2d {
    /// x_min, y_min, x_max, y_max in pixels.
    pub bbox: [f32; 4],
    pub score: f32,
    pub keypoints: Vec<Keypoint2d>,
}

/// Everything the detector found in one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Detections2d {
    pub header: Header,
    pub camera: String,
    /// Name of the keypoint layout (`coco17`, `blazepose33`, `diver20`, `canonical12`).
    pub layout: String,
    pub detections: Vec<Detection2d>,
}

/// One diver's 2D keypoints in one frame, after tracking.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TrackedPose2d {
    pub header: Header,
    pub camera: String,
    pub track_id: u32,
    pub layout: String,
    pub bbox: [f32; 4],
    pub score: f32,
    pub keypoints: Vec<Keypoint2d>,
}

/// Where a 3D pose came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// Ground truth of a simulated dive (synthetic).
    Truth,
    /// The output of the 2D-to-3D lifter.
    Lifted,
    /// Simulated observation: ground truth with a lifter-like error model (synthetic).
    SimulatedObservation,
}

/// Coordinate frame of a 3D pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PoseFrame {
    /// Camera optical frame: x right, y down, z forward, metres.
    Camera,
    /// Pool / world frame: x, y horizontal, z up, metres.
    World,
}

/// One diver's 3D pose of the 12 canonical joints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Pose3d {
    pub header: Header,
    pub track_id: u32,
    pub source: PoseSource,
    pub frame: PoseFrame,
    /// Canonical joint order (see `diverwatch_core::layout::CANONICAL_NAMES`).
    pub joints: Vec<[f64; 3]>,
    /// Per-joint confidence in [0, 1]; 1 for ground truth.
    pub confidence: Vec<f32>,
    /// How much later than `capture_ns` the newest camera frame this pose was made from was
    /// captured: 1.3 s for the centred 27-frame lifter (it predicts the clip's centre frame),
    /// 0 for ground truth, simulated observations and causal lifters. The monitor counts the
    /// diver as seen up to `capture_ns + delay_ns`, so a delayed pose stream is not taken for
    /// a diver who left the view.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub delay_ns: i64,
}

fn is_zero(v: &i64) -> bool {
    *v == 0
}

/// Which pseudo-IMU channels a window holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FeatureLayout {
    /// 33 translational accelerations: 11 joints x (x, y, z), left hip dropped.
    Trans,
    /// 3 rotational accelerations about the body axes.
    Rot,
    /// Translational then rotational: 36 channels.
    Both,
    /// Beyond the paper: translational, rotational, then the posture (every joint but the left
    /// hip, relative to it, in the body frame: 33 channels): 69. A limp diver relaxes toward a
    /// rest pose while a gliding one holds a streamlined one; accelerations alone barely differ.
    Cues,
    /// Beyond the paper, the lean form of `cues`: translational, rotational, then the posture of
    /// the four limb ends only (wrists and ankles relative to the left hip in the body frame: 12
    /// channels): 48. Where the limbs hang carries most of the posture cue, with 70 % of
    /// `cues`' channels (the channel-wise CNN's cost grows with them).
    Limbs,
    /// Beyond the paper: `limbs`, then how fast each limb end moves over longer spans (8
    /// channels): 56. For each wrist and ankle, the norm of its left-hip-relative second
    /// difference over 5 and over 10 grid steps (0.5 and 1 s), per span squared (m/s^2). A kick
    /// lasts about a second: over such spans it stands out of a lifter's frame-to-frame jitter
    /// (moving / still 2.3 over 1 s at 3-5 m against 1.2 over one step). Causal: the spans end at
    /// each step's newest pose, so a window needs `2 * (10 - 1)` = 18 poses more than the others.
    LimbsSpan,
}

impl FeatureLayout {
    pub fn channels(self) -> usize {
        match self {
            FeatureLayout::Trans => 33,
            FeatureLayout::Rot => 3,
            FeatureLayout::Both => 36,
            FeatureLayout::Cues => 69,
            FeatureLayout::Limbs => 48,
            FeatureLayout::LimbsSpan => 56,
        }
    }

    /// Every layout, in the order of their introduction.
    pub const ALL: [FeatureLayout; 6] =
        [FeatureLayout::Trans, FeatureLayout::Rot, FeatureLayout::Both, FeatureLayout::Cues, FeatureLayout::Limbs, FeatureLayout::LimbsSpan];

    /// Where this layout's channels sit inside a window of layout `of`, when `of` holds them:
    /// each layout is a contiguous block of the next (trans, rot < both < cues, limbs < limbs_span).
    pub fn range_in(self, of: FeatureLayout) -> Option<std::ops::Range<usize>> {
        use FeatureLayout::*;
        match (self, of) {
            (a, b) if a == b => Some(0..a.channels()),
            (Trans, Both | Cues | Limbs | LimbsSpan) => Some(0..33),
            (Rot, Both | Cues | Limbs | LimbsSpan) => Some(33..36),
            (Both, Cues | Limbs | LimbsSpan) => Some(0..36),
            (Limbs, LimbsSpan) => Some(0..48),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            FeatureLayout::Trans => "trans",
            FeatureLayout::Rot => "rot",
            FeatureLayout::Both => "both",
            FeatureLayout::Cues => "cues",
            FeatureLayout::Limbs => "limbs",
            FeatureLayout::LimbsSpan => "limbs_span",
        }
    }
}

impl std::str::FromStr for FeatureLayout {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "trans" => Ok(FeatureLayout::Trans),
            "rot" => Ok(FeatureLayout::Rot),
            "both" => Ok(FeatureLayout::Both),
            "cues" => Ok(FeatureLayout::Cues),
            "limbs" => Ok(FeatureLayout::Limbs),
            "limbs_span" => Ok(FeatureLayout::LimbsSpan),
            other => Err(format!("unknown feature layout `{other}`: expected one of trans, rot, both, cues, limbs, limbs_span")),
        }
    }
}

/// A pseudo-IMU window: N time steps x C channels, row-major (time-major), un-normalised
/// accelerations (m/s^2 for translational, rad/s^2 for rotational).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ImuWindow {
    pub header: Header,
    pub track_id: u32,
    pub layout: FeatureLayout,
    /// Time steps in the window.
    pub n: usize,
    /// Sample spacing, s.
    pub dt: f64,
    /// Capture time of the first and last time step of the window, ns.
    pub start_ns: i64,
    pub end_ns: i64,
    /// n x channels values, time-major.
    pub data: Vec<f32>,
}

/// One classifier output for one window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Prediction {
    pub header: Header,
    pub track_id: u32,
    pub model: String,
    /// 1 = swimming, 0 = not swimming.
    pub label: u8,
    /// [p(not swimming), p(swimming)].
    pub probabilities: [f32; 2],
    pub window_end_ns: i64,
}

/// State of one diver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum DiverStateKind {
    /// Not enough predictions yet.
    Unknown,
    Swimming,
    /// Motion stopped: the event this system exists for.
    NotSwimming,
    /// Not seen for longer than the configured time.
    Lost,
    /// Seen, but no predictions arrive: a stage upstream (features or classify) is down or
    /// cut off. The diver is not being watched: as urgent as lost.
    Stale,
}

/// The monitor's view of one diver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DiverState {
    pub header: Header,
    pub track_id: u32,
    pub state: DiverStateKind,
    /// When the diver entered this state, ns (capture time base).
    pub since_ns: i64,
    /// Why the last transition happened.
    pub reason: String,
    /// Recent window predictions, oldest first (the consistency check's G-window).
    pub recent_predictions: Vec<u8>,
    /// An alert for this diver is raised and not yet acknowledged.
    pub alert_latched: bool,
    /// How close the decision rule is to calling a stop, and how long the diver has been still:
    /// the dashboard's meter. Absent in recordings made before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evidence: Option<EvidenceReport>,
}

/// Which decision rule turns window predictions into a stop decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum EvidenceRule {
    /// The paper's consistency check (G = 15, delta = 7 by default).
    Paper,
    /// The evidence rule: a CUSUM of calibrated log-likelihood ratios.
    Evidence,
}

/// The evidence behind a diver's state, at the message's time (`header.capture_ns`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EvidenceReport {
    pub rule: EvidenceRule,
    /// How much the rule has seen of a stop. `evidence`: the CUSUM stop statistic, nats (not
    /// restarted by the rule's own decisions, so it stays full while a stopped diver stays
    /// still; capped at `threshold`). `paper`: the not-swimming votes among the delta most
    /// recent ones (the "after" side of the consistency check).
    pub statistic: f64,
    /// Where `statistic` calls a stop, same unit. `evidence`: the stop threshold h, nats.
    /// `paper`: delta / 2 + 1 votes, where the delta votes round to not swimming (the check
    /// alarms there when the delta votes before them were mostly swimming).
    pub threshold: f64,
    /// Seconds since the newest window prediction that called the diver moving (up to the
    /// message's time); `None` if none did yet.
    #[serde(default)]
    pub seconds_since_moving: Option<f64>,
}

/// What an alert is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum AlertKind {
    /// A diver who was swimming stopped moving.
    Stopped,
    /// A diver was never seen swimming and is not moving.
    NeverSwimming,
    /// A diver has been out of view for longer than the configured time.
    Lost,
    /// The pipeline stopped producing predictions for a diver who is still in view.
    PipelineStale,
}

/// A person acknowledges a diver's latched alerts (all of them, or one kind): sent by the
/// topside on `diverwatch/<robot>/ack`; the monitor answers with `Alert`s of status
/// `acknowledged`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AlertAck {
    pub header: Header,
    pub track_id: u32,
    /// `None` acknowledges every latched alert of the diver.
    #[serde(default)]
    pub kind: Option<AlertKind>,
    /// Who acknowledged (the supervisor's name from the token).
    pub by: String,
    /// The topside's signature, where it holds the robot's acknowledgement key (issue 14: any
    /// client that reached the router could silence a latched alarm). It covers the robot,
    /// track, kind, `by`, `header.capture_ns` (the issue time, on the robot's clock) and the
    /// nonce; `diverwatch_node::ack_auth` makes and checks it. Absent in recordings made
    /// before signing existed, and from a topside without keys.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signature: Option<AckSignature>,
}

/// HMAC-SHA256 over an acknowledgement's canonical bytes, with the robot's shared key.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct AckSignature {
    /// 16 random bytes, hex: a robot accepts each (issue time, nonce) once.
    pub nonce: String,
    /// The 32-byte MAC, hex.
    pub mac: String,
}

/// Life cycle of an alert.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum AlertStatus {
    Raised,
    Acknowledged,
    /// The condition ended (the diver swims again, or is back in view).
    Resolved,
}

/// An alert event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Alert {
    pub header: Header,
    /// Unique per robot: `<robot>/<track>/<kind>/<raised_ns>`.
    pub alert_id: String,
    pub track_id: u32,
    pub kind: AlertKind,
    pub status: AlertStatus,
    pub raised_ns: i64,
    pub reason: String,
    /// Who acknowledged, for `Acknowledged`.
    pub by: Option<String>,
    /// The diver's evidence when this alert event happened (for `Raised`: what crossed the
    /// threshold). Absent in recordings made before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evidence: Option<EvidenceReport>,
}

/// LED colours of the robot (paper: green swimming, red not swimming).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum LedColor {
    Off,
    Green,
    Red,
    Amber,
}

/// Command to the robot's LED.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LedCommand {
    pub header: Header,
    pub color: LedColor,
    pub blink: bool,
}

/// Liveness, rates and per-hop latency of one stage, every second. Counts are totals since the
/// stage started; rates and latencies describe the last period (since the previous heartbeat).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Heartbeat {
    pub header: Header,
    pub stage: String,
    pub uptime_s: f64,
    pub messages_in: u64,
    pub messages_out: u64,
    pub dropped: u64,
    /// Median per-hop latency of the messages received in the last period, ms: receive time
    /// minus the publisher's Zenoh (HLC) timestamp. 0 when `latency_samples` is 0.
    pub latency_ms_p50: f64,
    /// 99th percentile of the same, ms. 0 when `latency_samples` is 0.
    #[serde(default)]
    pub latency_ms_p99: f64,
    /// Timestamped messages the latencies describe.
    #[serde(default)]
    pub latency_samples: u64,
    /// Messages received per second over the last period.
    #[serde(default)]
    pub rate_in_hz: f64,
    /// Messages published per second over the last period (heartbeats not counted).
    #[serde(default)]
    pub rate_out_hz: f64,
}

/// Ground-truth label of one diver in one frame (simulated dives, or hand labels of real ones).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GroundTruthLabel {
    pub header: Header,
    pub track_id: u32,
    /// 1 = swimming, 0 = not swimming.
    pub swimming: u8,
    /// What the diver is doing (`flutter_kick`, `glide`, `drift`, ...).
    pub activity: String,
    /// Body pose class (`prone_down`, `prone_up`, `inverted`, `upright`).
    pub posture: String,
    /// Whether the diver is inside the camera's view.
    pub in_view: bool,
    /// Exact time the diver's motion started to cease, if this diver stops in the recording.
    pub stop_ns: Option<i64>,
}

/// One labelled pseudo-IMU window of a training set. Datasets are MCAP files too.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DatasetWindow {
    /// Source recording (the split by recording uses it).
    pub recording: String,
    /// Diver identity, stable across recordings (the split by diver uses it).
    pub diver: String,
    pub track_id: u32,
    pub start_ns: i64,
    pub end_ns: i64,
    /// 1 = swimming, 0 = not swimming: the majority label of the window's steps.
    pub label: u8,
    /// Fraction of the window's steps labelled swimming.
    pub swimming_fraction: f32,
    /// Activity at the window's last step.
    pub activity: String,
    /// n x channels, time-major, un-normalised.
    pub data: Vec<f32>,
}

/// Describes a dataset file: stored as the `diverwatch.dataset` metadata record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DatasetInfo {
    pub layout: FeatureLayout,
    pub n: usize,
    pub dt: f64,
    pub stride: usize,
    pub channels: Vec<String>,
    /// Which 3D poses the windows were computed from.
    pub source: PoseSource,
    /// True when any source recording is synthetic.
    pub synthetic: bool,
    pub recordings: Vec<String>,
    pub windows: u64,
    /// The lifter that made the windows' poses, when they are lifted by `dataset --lifter`
    /// (absent: observed poses, or lifted by a lifter not recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lifter: Option<LifterIdentity>,
}

/// Which lifter made a set of lifted poses: a classifier trained on them expects that lifter's
/// motion (a smoother or noisier lifter moves a diver's limbs differently: README, lifter section).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct LifterIdentity {
    /// The model as it was given (a directory or an ONNX file), for people.
    pub model: String,
    /// SHA-256 of its ONNX file, hex: what the chain compares.
    pub sha256: String,
    /// Whether its 2D poses went through the swap guard.
    pub swap_guard: bool,
    /// Whether a track's first poses were lifted from an edge-padded clip (the lift stage's
    /// `edge_padding`) rather than waiting for a whole clip. Absent in cards and datasets made
    /// before it was recorded: those were lifted without padding.
    #[serde(default)]
    pub edge_padding: bool,
}
