//! Simulator configuration: every realism knob, with defaults from SPEC section 9, and its
//! validation. Nothing in the simulator panics on a bad configuration; `validate` names the
//! offending field instead.

use diverwatch_core::camera::{CameraError, PinholeCamera, paper_camera};
use serde::{Deserialize, Serialize};

use crate::body::JOINTS;

/// Most divers one simulated dive supports (one robot cannot keep more in view).
pub const MAX_DIVERS: usize = 8;

/// Longest dive the simulator accepts, seconds (ten days: far beyond any dive, and keeps every
/// timestamp comfortably inside i64 nanoseconds).
pub const MAX_DURATION_S: f64 = 864_000.0;

/// Why a configuration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// `divers` outside `1..=MAX_DIVERS`.
    #[error("divers must be between 1 and {MAX_DIVERS}, got {0}")]
    Divers(usize),
    /// `duration_s` not a positive finite number of seconds (or beyond `MAX_DURATION_S`).
    #[error("duration_s must be a finite number of seconds in (0, {MAX_DURATION_S}], got {0}")]
    Duration(f64),
    /// `fps` not positive and finite (or above 1000).
    #[error("fps must be a finite frame rate in (0, 1000], got {0}")]
    Fps(f64),
    /// `stop_at_s` unusable for this configuration.
    #[error("stop_at_s = {stop_at_s}: {reason}")]
    StopAt {
        /// The requested stop time.
        stop_at_s: f64,
        /// What is wrong with it.
        reason: String,
    },
    /// A scenario name that is not one of the known ones.
    #[error("unknown scenario `{0}`: expected one of trials, dive")]
    UnknownScenario(String),
    /// Some other parameter is out of its range.
    #[error("invalid parameter {name}: {reason}")]
    Parameter {
        /// Dotted path of the field, e.g. `noise.miss_prob`.
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The camera intrinsics are unusable.
    #[error("invalid camera: {0}")]
    Camera(#[from] CameraError),
}

/// What the divers do over the dive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scenario {
    /// Training data: every diver repeats episodes of swimming (8-25 s, styles and hard
    /// negatives mixed) then being still (5-15 s), like the paper's state-transition trials.
    Trials,
    /// Demo / evaluation: diver 0 swims, stops once in the middle third of the dive (or at
    /// `stop_at_s`) and stays still to the end; the other divers swim throughout.
    Dive,
}

impl Scenario {
    /// The name `FromStr` accepts.
    pub fn name(self) -> &'static str {
        match self {
            Scenario::Trials => "trials",
            Scenario::Dive => "dive",
        }
    }
}

impl std::str::FromStr for Scenario {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "trials" => Ok(Scenario::Trials),
            "dive" => Ok(Scenario::Dive),
            other => Err(SimError::UnknownScenario(other.to_string())),
        }
    }
}

impl std::fmt::Display for Scenario {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Everything a simulated dive depends on. The same value always gives the same frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// Scenario files (`scenarios/*.toml`): an omitted key keeps today's default, a misspelt one
// is an error rather than silently ignored.
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Seed of every random stream.
    pub seed: u64,
    /// Number of divers, 1..=8; track ids are 0..divers.
    pub divers: usize,
    /// Length of the recording, seconds.
    pub duration_s: f64,
    /// Nominal camera frame rate, Hz (the paper: 10).
    pub fps: f64,
    /// What the divers do.
    pub scenario: Scenario,
    /// The robot's camera (default: the paper's, with radtan distortion). In a scenario file
    /// `[camera]` (width, height, fx, fy, cx, cy) and `[camera.distortion]` (`model` = `none`,
    /// `radtan` or `equidistant`, and its coefficients).
    #[serde(with = "crate::camera_file")]
    pub camera: PinholeCamera,
    /// Dive scenario only: force diver 0's stop onset to this time (seconds from the start)
    /// instead of a random time in the middle third.
    pub stop_at_s: Option<f64>,
    /// Body shapes.
    pub body: BodyConfig,
    /// Swimming, stopping and drifting.
    pub motion: MotionConfig,
    /// The robot that carries the camera.
    pub rig: RigConfig,
    /// Detector, lifter and clock errors.
    pub noise: NoiseConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 0,
            divers: 1,
            duration_s: 300.0,
            fps: 10.0,
            scenario: Scenario::Dive,
            camera: paper_camera(),
            stop_at_s: None,
            body: BodyConfig::default(),
            motion: MotionConfig::default(),
            rig: RigConfig::default(),
            noise: NoiseConfig::default(),
        }
    }
}

/// Ranges of body shapes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// As in `SimConfig`: omitted keys default, unknown ones are errors.
#[serde(default, deny_unknown_fields)]
pub struct BodyConfig {
    /// Diver height, uniform, metres.
    pub height_range_m: (f64, f64),
    /// Relative standard deviation of each segment proportion around the average body.
    pub proportion_sd: f64,
}

impl Default for BodyConfig {
    fn default() -> Self {
        BodyConfig { height_range_m: (1.55, 1.95), proportion_sd: 0.03 }
    }
}

/// How divers swim, stop and drift. Ranges are `(min, max)`, drawn uniformly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// As in `SimConfig`: omitted keys default, unknown ones are errors.
#[serde(default, deny_unknown_fields)]
pub struct MotionConfig {
    /// Forward speed while kicking, m/s.
    pub speed_range_mps: (f64, f64),
    /// Flutter kick cycle frequency, Hz.
    pub flutter_hz: (f64, f64),
    /// Flutter hip swing, peak to peak, degrees.
    pub hip_swing_deg: (f64, f64),
    /// Flutter knee bend range, degrees.
    pub knee_bend_deg: (f64, f64),
    /// Time from one frog kick to the next (the glide fills the rest), seconds.
    pub frog_period_s: (f64, f64),
    /// Sculling hand frequency, Hz.
    pub scull_hz: (f64, f64),
    /// Interval between the small fin corrections of a hovering diver, seconds.
    pub hover_correction_s: (f64, f64),
    /// Fraction of swimming segments that are hard negatives (glide, hover, fin pivot,
    /// pause): conscious divers with little limb motion, labelled swimming.
    pub hard_negative_fraction: f64,
    /// Trials: length of a swimming phase, seconds.
    pub trials_swim_s: (f64, f64),
    /// Trials: length of a still phase (cease + drift), seconds.
    pub trials_still_s: (f64, f64),
    /// Time over which motion ceases at a stop, seconds.
    pub cease_s: (f64, f64),
    /// Terminal vertical drift speed of a limp diver, m/s (negative sinks).
    pub buoyancy_mps: (f64, f64),
    /// Fraction of divers who are (near) neutrally buoyant when limp (|v| <= 0.02 m/s).
    pub neutral_buoyancy_fraction: f64,
    /// Amplitude of the passive limb sway of a limp diver, degrees.
    pub drift_sway_deg: f64,
    /// Typical yaw rate of a limp diver's slow rotation, degrees per second.
    pub drift_turn_deg_s: f64,
    /// Typical pitch / roll excursion of a limp diver settling in the water, degrees.
    pub drift_tilt_deg: f64,
    /// Time constant of the limbs relaxing toward the rest pose after a stop, seconds.
    pub relax_tau_s: (f64, f64),
    /// Small involuntary joint motion of a conscious diver, degrees.
    pub tremor_deg: f64,
    /// Breathing period, seconds.
    pub breathing_period_s: (f64, f64),
    /// Vertical bob of a conscious diver from breathing (lung volume), metres.
    pub breathing_bob_m: f64,
    /// Typical water current felt by the divers, m/s.
    pub water_current_mps: f64,
    /// Depth of the dive site (divers' home depth), metres.
    pub depth_m: f64,
    /// How far below the dive depth the bottom is, metres (a sinking diver comes to rest there).
    pub floor_below_m: f64,
    /// Divers' home points are spread over a disk of this radius, metres.
    pub home_radius_m: f64,
    /// How often each swimming style is drawn and how long its segments last.
    pub styles: StylesConfig,
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig {
            speed_range_mps: (0.2, 0.6),
            flutter_hz: (0.5, 1.0),
            hip_swing_deg: (15.0, 30.0),
            knee_bend_deg: (20.0, 60.0),
            frog_period_s: (2.0, 4.0),
            scull_hz: (0.5, 1.0),
            hover_correction_s: (2.0, 5.0),
            hard_negative_fraction: 0.35,
            trials_swim_s: (8.0, 25.0),
            trials_still_s: (5.0, 15.0),
            cease_s: (0.3, 1.0),
            buoyancy_mps: (-0.3, 0.2),
            neutral_buoyancy_fraction: 0.25,
            drift_sway_deg: 2.0,
            drift_turn_deg_s: 1.5,
            drift_tilt_deg: 8.0,
            relax_tau_s: (2.0, 5.0),
            tremor_deg: 0.8,
            breathing_period_s: (3.5, 6.0),
            breathing_bob_m: 0.03,
            water_current_mps: 0.02,
            depth_m: 3.5,
            floor_below_m: 2.5,
            home_radius_m: 1.5,
            styles: StylesConfig::default(),
        }
    }
}

/// One swimming style: how often it is drawn and how long a segment of it lasts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StyleConfig {
    /// Relative weight among its group (the active styles, or the hard negatives); 0 never
    /// draws it.
    pub weight: f64,
    /// Segment length, uniform, seconds.
    pub duration_s: (f64, f64),
}

/// The swimming styles, named by their activity labels. A segment is a hard negative with
/// probability `motion.hard_negative_fraction`; within its group the style is drawn by weight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// Read through a mirror so that a file can set one key of a style and keep that style's own
// default for the other (no single `StyleConfig::default` fits every style).
#[serde(from = "StylesFile")]
pub struct StylesConfig {
    /// Active: alternating leg kicks.
    pub flutter_kick: StyleConfig,
    /// Active: a frog kick every `motion.frog_period_s` with a glide between.
    pub frog_kick: StyleConfig,
    /// Active: hovering while sculling with the hands.
    pub scull: StyleConfig,
    /// Hard negative: a slow prone glide with almost no limb motion.
    pub glide: StyleConfig,
    /// Hard negative: hovering with tiny fin corrections every `motion.hover_correction_s`.
    pub hover: StyleConfig,
    /// Hard negative: a pause between kicks, limbs held (only ever drawn after a kick; a pause
    /// drawn anywhere else becomes a glide).
    pub pause: StyleConfig,
    /// Hard negative: hovering, the body pivoting gently on the fins with each breath.
    pub fin_pivot: StyleConfig,
}

impl Default for StylesConfig {
    fn default() -> Self {
        let s = |weight, duration_s| StyleConfig { weight, duration_s };
        // The weights and lengths the simulator had built in before they were configurable
        // (issue 13): changing them changes every default dive.
        StylesConfig {
            flutter_kick: s(0.55, (4.0, 12.0)),
            frog_kick: s(0.3, (6.0, 14.0)),
            scull: s(0.15, (3.0, 8.0)),
            glide: s(0.3, (2.0, 6.0)),
            hover: s(0.3, (3.0, 8.0)),
            pause: s(0.25, (1.0, 3.0)),
            fin_pivot: s(0.15, (3.0, 8.0)),
        }
    }
}

/// [`StyleConfig`] as a file gives it: either key may be left out.
#[derive(Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct StyleFile {
    weight: Option<f64>,
    duration_s: Option<(f64, f64)>,
}

/// [`StylesConfig`] as a file gives it: any style may be left out.
#[derive(Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct StylesFile {
    flutter_kick: StyleFile,
    frog_kick: StyleFile,
    scull: StyleFile,
    glide: StyleFile,
    hover: StyleFile,
    pause: StyleFile,
    fin_pivot: StyleFile,
}

impl From<StylesFile> for StylesConfig {
    fn from(f: StylesFile) -> Self {
        let merge = |given: StyleFile, default: StyleConfig| StyleConfig {
            weight: given.weight.unwrap_or(default.weight),
            duration_s: given.duration_s.unwrap_or(default.duration_s),
        };
        let d = StylesConfig::default();
        StylesConfig {
            flutter_kick: merge(f.flutter_kick, d.flutter_kick),
            frog_kick: merge(f.frog_kick, d.frog_kick),
            scull: merge(f.scull, d.scull),
            glide: merge(f.glide, d.glide),
            hover: merge(f.hover, d.hover),
            pause: merge(f.pause, d.pause),
            fin_pivot: merge(f.fin_pivot, d.fin_pivot),
        }
    }
}

impl StylesConfig {
    /// Every style with its dotted key, active ones first.
    fn all(&self) -> [(&'static str, &StyleConfig); 7] {
        [
            ("flutter_kick", &self.flutter_kick),
            ("frog_kick", &self.frog_kick),
            ("scull", &self.scull),
            ("glide", &self.glide),
            ("hover", &self.hover),
            ("pause", &self.pause),
            ("fin_pivot", &self.fin_pivot),
        ]
    }
}

/// The robot (AUV) carrying the camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// As in `SimConfig`: omitted keys default, unknown ones are errors.
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    /// Distance the robot tries to keep from the divers, metres (slowly varying).
    pub distance_range_m: (f64, f64),
    /// The robot backs off to fit several divers in view, but never beyond this, metres.
    pub max_distance_m: f64,
    /// Lag of the robot following the divers, seconds.
    pub follow_tau_s: f64,
    /// Standard deviation of the slow station-keeping position error, metres.
    pub station_error_m: f64,
    /// Correlation time of the station-keeping error, seconds.
    pub station_error_tau_s: f64,
    /// Yaw wobble amplitude, degrees.
    pub yaw_wobble_deg: f64,
    /// Pitch and roll wobble amplitude, degrees.
    pub pitch_roll_wobble_deg: f64,
    /// Wobble frequency range, Hz.
    pub wobble_hz: (f64, f64),
    /// Fast random shake of the camera (thrusters, surge), degrees (standard deviation per
    /// axis). It rotates the whole view, which is what swamps small body rotations in the
    /// rotational pseudo-IMU channels.
    pub vibration_deg: f64,
    /// Correlation time of that shake, seconds (~0.3 s: energy around 0.5-2 Hz).
    pub vibration_tau_s: f64,
    /// Slow heading error of the robot's controller, degrees (standard deviation).
    pub heading_error_deg: f64,
    /// Typical rate at which the robot orbits the divers (changes viewpoint), degrees / s.
    pub orbit_rate_deg_s: f64,
    /// Camera height above the divers, metres (it looks slightly down).
    pub height_above_m: f64,
    /// How often the robot's tracking lapses and it looks away, per minute.
    pub look_away_per_min: f64,
    /// How far it looks away, degrees.
    pub look_away_deg: (f64, f64),
    /// How long a look-away lasts, seconds.
    pub look_away_s: (f64, f64),
}

impl Default for RigConfig {
    fn default() -> Self {
        RigConfig {
            distance_range_m: (3.0, 5.0),
            max_distance_m: 7.0,
            follow_tau_s: 2.0,
            station_error_m: 0.15,
            station_error_tau_s: 8.0,
            yaw_wobble_deg: 3.0,
            pitch_roll_wobble_deg: 1.0,
            wobble_hz: (0.1, 0.3),
            vibration_deg: 1.0,
            vibration_tau_s: 0.3,
            heading_error_deg: 2.0,
            orbit_rate_deg_s: 2.0,
            height_above_m: 0.3,
            look_away_per_min: 0.4,
            look_away_deg: (30.0, 50.0),
            look_away_s: (1.5, 5.0),
        }
    }
}

/// The 2D detector, the lifter and the camera clock, as error models.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// As in `SimConfig`: omitted keys default, unknown ones are errors.
#[serde(default, deny_unknown_fields)]
pub struct NoiseConfig {
    /// Per-joint pixel jitter standard deviation (canonical order), pixels.
    pub jitter_px: [f64; JOINTS],
    /// Frame-to-frame correlation of the jitter (AR(1) coefficient, 0 = white).
    pub jitter_correlation: f64,
    /// Jitter shared by all joints of a diver in a frame (box jitter), pixels.
    pub common_jitter_px: f64,
    /// Probability that a joint is an outlier in a frame.
    pub outlier_prob: f64,
    /// Outlier displacement, pixels.
    pub outlier_px: (f64, f64),
    /// Mean confidence of a clearly visible joint (canonical order).
    pub base_confidence: [f64; JOINTS],
    /// Random spread of the confidence.
    pub confidence_sd: f64,
    /// Confidence lost by a fully self-occluded joint.
    pub occlusion_confidence_drop: f64,
    /// Extra jitter of a fully occluded joint, as a multiple of its jitter.
    pub occlusion_jitter_gain: f64,
    /// Probability that a joint is dropped (confidence below 0.3) in a frame (canonical order).
    pub drop_prob: [f64; JOINTS],
    /// Long-run fraction of in-view frames in which the detector misses the whole diver.
    pub miss_prob: f64,
    /// Probability that a miss continues into the next frame (misses come in short bursts).
    pub miss_burst_continue: f64,
    /// Probability per frame that a left/right swap starts.
    pub swap_prob: f64,
    /// Length of a swap, frames.
    pub swap_frames: (u32, u32),
    /// Standard deviation of the capture timestamp jitter, milliseconds.
    pub timestamp_jitter_ms: f64,
    /// Clip of the timestamp jitter, milliseconds (kept below a quarter frame period).
    pub timestamp_jitter_max_ms: f64,
    /// Probability that a camera frame is dropped (a 2-period gap in capture_ns).
    pub dropped_frame_prob: f64,
    /// Lifter: the temporal model's smoothing of the per-frame errors (one-pole coefficient
    /// per frame; 0 = each frame's 2D error passes straight into the 3D output).
    pub lifter_smoothing: f64,
    /// Lifter: per-joint depth error standard deviation, metres.
    pub depth_error_m: f64,
    /// Lifter: frame-to-frame correlation of the per-joint depth error.
    pub depth_correlation: f64,
    /// Lifter: whole-body depth (scale) error standard deviation, metres.
    pub depth_common_m: f64,
    /// Lifter: frame-to-frame correlation of the whole-body depth error.
    pub depth_common_correlation: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        // Torso 3 px, elbows / knees 3.5-4, wrists / ankles 5-5.5 px: what underwater
        // detectors show at 3-5 m on 640x360 (the paper's test set), large enough that torso
        // jitter swamps the small rotations of the trunk.
        NoiseConfig {
            jitter_px: [3.0, 3.0, 3.5, 3.5, 5.0, 5.0, 3.0, 3.0, 4.0, 4.0, 5.5, 5.5],
            jitter_correlation: 0.5,
            common_jitter_px: 1.5,
            outlier_prob: 0.005,
            outlier_px: (15.0, 40.0),
            base_confidence: [0.9, 0.9, 0.85, 0.85, 0.78, 0.78, 0.9, 0.9, 0.85, 0.85, 0.78, 0.78],
            confidence_sd: 0.05,
            occlusion_confidence_drop: 0.15,
            occlusion_jitter_gain: 1.0,
            drop_prob: [0.01, 0.01, 0.015, 0.015, 0.03, 0.03, 0.01, 0.01, 0.015, 0.015, 0.03, 0.03],
            miss_prob: 0.02,
            miss_burst_continue: 0.3,
            swap_prob: 0.003,
            swap_frames: (1, 4),
            timestamp_jitter_ms: 3.0,
            timestamp_jitter_max_ms: 10.0,
            dropped_frame_prob: 0.005,
            lifter_smoothing: 0.9,
            depth_error_m: 0.04,
            depth_correlation: 0.9,
            depth_common_m: 0.05,
            depth_common_correlation: 0.98,
        }
    }
}

/// Collects field checks with their dotted names.
struct Check;

impl Check {
    fn finite_in(name: &str, v: f64, lo: f64, hi: f64) -> Result<(), SimError> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(())
        } else {
            Err(SimError::Parameter { name: name.to_string(), reason: format!("{v} is not in [{lo}, {hi}]") })
        }
    }

    fn prob(name: &str, v: f64) -> Result<(), SimError> {
        // Strictly below 1: a certain miss or drop would make the dive empty.
        if v.is_finite() && (0.0..1.0).contains(&v) {
            Ok(())
        } else {
            Err(SimError::Parameter { name: name.to_string(), reason: format!("{v} is not a probability in [0, 1)") })
        }
    }

    /// A `[min, max]` pair: both ends finite and inside `[lo, hi]`, min not above max.
    fn range(name: &str, r: (f64, f64), lo: f64, hi: f64) -> Result<(), SimError> {
        for (end, v) in [("min", r.0), ("max", r.1)] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(SimError::Parameter { name: name.to_string(), reason: format!("{end} {v} is not in [{lo}, {hi}]") });
            }
        }
        if r.0 > r.1 {
            return Err(SimError::Parameter { name: name.to_string(), reason: format!("range [{}, {}] has min above max", r.0, r.1) });
        }
        Ok(())
    }
}

impl SimConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        if self.divers == 0 || self.divers > MAX_DIVERS {
            return Err(SimError::Divers(self.divers));
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0 && self.duration_s <= MAX_DURATION_S) {
            return Err(SimError::Duration(self.duration_s));
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 1000.0) {
            return Err(SimError::Fps(self.fps));
        }
        if let Some(s) = self.stop_at_s {
            if self.scenario != Scenario::Dive {
                return Err(SimError::StopAt { stop_at_s: s, reason: format!("only the dive scenario has a forced stop (scenario is {})", self.scenario) });
            }
            if !(s.is_finite() && s >= 0.0 && s < self.duration_s) {
                return Err(SimError::StopAt { stop_at_s: s, reason: format!("must lie in [0, duration_s = {})", self.duration_s) });
            }
        }
        self.camera.validate()?;

        let b = &self.body;
        Check::range("body.height_range_m", b.height_range_m, 0.5, 2.5)?;
        Check::finite_in("body.proportion_sd", b.proportion_sd, 0.0, 0.2)?;

        let m = &self.motion;
        Check::range("motion.speed_range_mps", m.speed_range_mps, 0.0, 3.0)?;
        Check::range("motion.flutter_hz", m.flutter_hz, 0.05, 5.0)?;
        Check::range("motion.hip_swing_deg", m.hip_swing_deg, 0.0, 90.0)?;
        Check::range("motion.knee_bend_deg", m.knee_bend_deg, 0.0, 120.0)?;
        Check::range("motion.frog_period_s", m.frog_period_s, 1.0, 20.0)?;
        Check::range("motion.scull_hz", m.scull_hz, 0.05, 5.0)?;
        Check::range("motion.hover_correction_s", m.hover_correction_s, 0.5, 60.0)?;
        Check::finite_in("motion.hard_negative_fraction", m.hard_negative_fraction, 0.0, 1.0)?;
        Check::range("motion.trials_swim_s", m.trials_swim_s, 1.0, 3600.0)?;
        Check::range("motion.trials_still_s", m.trials_still_s, 1.0, 3600.0)?;
        Check::range("motion.cease_s", m.cease_s, 0.05, 5.0)?;
        if m.cease_s.1 >= m.trials_still_s.0 {
            return Err(SimError::Parameter {
                name: "motion.cease_s".into(),
                reason: format!("the cease ({} s max) must be shorter than the shortest still phase ({} s)", m.cease_s.1, m.trials_still_s.0),
            });
        }
        Check::range("motion.buoyancy_mps", m.buoyancy_mps, -2.0, 2.0)?;
        Check::finite_in("motion.neutral_buoyancy_fraction", m.neutral_buoyancy_fraction, 0.0, 1.0)?;
        Check::finite_in("motion.drift_sway_deg", m.drift_sway_deg, 0.0, 45.0)?;
        Check::finite_in("motion.drift_turn_deg_s", m.drift_turn_deg_s, 0.0, 90.0)?;
        Check::finite_in("motion.drift_tilt_deg", m.drift_tilt_deg, 0.0, 90.0)?;
        Check::range("motion.relax_tau_s", m.relax_tau_s, 0.1, 120.0)?;
        Check::finite_in("motion.tremor_deg", m.tremor_deg, 0.0, 20.0)?;
        Check::range("motion.breathing_period_s", m.breathing_period_s, 1.0, 30.0)?;
        Check::finite_in("motion.breathing_bob_m", m.breathing_bob_m, 0.0, 0.5)?;
        Check::finite_in("motion.water_current_mps", m.water_current_mps, 0.0, 1.0)?;
        Check::finite_in("motion.depth_m", m.depth_m, 1.0, 200.0)?;
        Check::finite_in("motion.floor_below_m", m.floor_below_m, 0.5, 200.0)?;
        Check::finite_in("motion.home_radius_m", m.home_radius_m, 0.0, 20.0)?;
        for (style, c) in m.styles.all() {
            Check::finite_in(&format!("motion.styles.{style}.weight"), c.weight, 0.0, 1e6)?;
            // At least 0.5 s: the plan never leaves slivers shorter than a second anyway, and
            // a zero-length segment would stall it.
            Check::range(&format!("motion.styles.{style}.duration_s"), c.duration_s, 0.5, 3600.0)?;
        }
        let all = m.styles.all();
        let active: f64 = all[..3].iter().map(|(_, c)| c.weight).sum();
        let hard: f64 = all[3..].iter().map(|(_, c)| c.weight).sum();
        if active <= 0.0 {
            return Err(SimError::Parameter {
                name: "motion.styles".into(),
                reason: "the active styles (flutter_kick, frog_kick, scull) all have weight 0".into(),
            });
        }
        if hard <= 0.0 && m.hard_negative_fraction > 0.0 {
            return Err(SimError::Parameter {
                name: "motion.styles".into(),
                reason: "the hard negatives (glide, hover, pause, fin_pivot) all have weight 0 \
                         but motion.hard_negative_fraction is above 0"
                    .into(),
            });
        }

        let r = &self.rig;
        Check::range("rig.distance_range_m", r.distance_range_m, 0.5, 50.0)?;
        Check::finite_in("rig.max_distance_m", r.max_distance_m, r.distance_range_m.1, 100.0)?;
        Check::finite_in("rig.follow_tau_s", r.follow_tau_s, 0.0, 60.0)?;
        Check::finite_in("rig.station_error_m", r.station_error_m, 0.0, 5.0)?;
        Check::finite_in("rig.station_error_tau_s", r.station_error_tau_s, 0.1, 600.0)?;
        Check::finite_in("rig.yaw_wobble_deg", r.yaw_wobble_deg, 0.0, 30.0)?;
        Check::finite_in("rig.pitch_roll_wobble_deg", r.pitch_roll_wobble_deg, 0.0, 30.0)?;
        Check::range("rig.wobble_hz", r.wobble_hz, 0.0, 5.0)?;
        Check::finite_in("rig.vibration_deg", r.vibration_deg, 0.0, 10.0)?;
        Check::finite_in("rig.vibration_tau_s", r.vibration_tau_s, 0.01, 10.0)?;
        Check::finite_in("rig.heading_error_deg", r.heading_error_deg, 0.0, 30.0)?;
        Check::finite_in("rig.orbit_rate_deg_s", r.orbit_rate_deg_s, 0.0, 90.0)?;
        Check::finite_in("rig.height_above_m", r.height_above_m, -5.0, 5.0)?;
        Check::finite_in("rig.look_away_per_min", r.look_away_per_min, 0.0, 30.0)?;
        Check::range("rig.look_away_deg", r.look_away_deg, 0.0, 180.0)?;
        Check::range("rig.look_away_s", r.look_away_s, 0.0, 60.0)?;

        let n = &self.noise;
        for j in 0..JOINTS {
            Check::finite_in(&format!("noise.jitter_px[{j}]"), n.jitter_px[j], 0.0, 100.0)?;
            Check::finite_in(&format!("noise.base_confidence[{j}]"), n.base_confidence[j], 0.0, 1.0)?;
            Check::prob(&format!("noise.drop_prob[{j}]"), n.drop_prob[j])?;
        }
        Check::prob("noise.jitter_correlation", n.jitter_correlation)?;
        Check::finite_in("noise.common_jitter_px", n.common_jitter_px, 0.0, 100.0)?;
        Check::prob("noise.outlier_prob", n.outlier_prob)?;
        Check::range("noise.outlier_px", n.outlier_px, 0.0, 1000.0)?;
        Check::finite_in("noise.confidence_sd", n.confidence_sd, 0.0, 1.0)?;
        Check::finite_in("noise.occlusion_confidence_drop", n.occlusion_confidence_drop, 0.0, 1.0)?;
        Check::finite_in("noise.occlusion_jitter_gain", n.occlusion_jitter_gain, 0.0, 10.0)?;
        Check::prob("noise.miss_prob", n.miss_prob)?;
        Check::prob("noise.miss_burst_continue", n.miss_burst_continue)?;
        Check::prob("noise.swap_prob", n.swap_prob)?;
        if n.swap_frames.0 == 0 || n.swap_frames.0 > n.swap_frames.1 || n.swap_frames.1 > 1000 {
            return Err(SimError::Parameter {
                name: "noise.swap_frames".into(),
                reason: format!("{:?} must be a range within 1..=1000 frames", n.swap_frames),
            });
        }
        // A quarter period of clipped jitter keeps capture times strictly increasing.
        let quarter_period_ms = 250.0 / self.fps;
        Check::finite_in("noise.timestamp_jitter_ms", n.timestamp_jitter_ms, 0.0, 1000.0)?;
        Check::finite_in("noise.timestamp_jitter_max_ms", n.timestamp_jitter_max_ms, 0.0, quarter_period_ms)?;
        Check::prob("noise.dropped_frame_prob", n.dropped_frame_prob)?;
        Check::prob("noise.lifter_smoothing", n.lifter_smoothing)?;
        Check::finite_in("noise.depth_error_m", n.depth_error_m, 0.0, 10.0)?;
        Check::prob("noise.depth_correlation", n.depth_correlation)?;
        Check::finite_in("noise.depth_common_m", n.depth_common_m, 0.0, 10.0)?;
        Check::prob("noise.depth_common_correlation", n.depth_common_correlation)?;
        Ok(())
    }

    /// Number of nominal frame slots (some may be dropped): every `1 / fps` from 0 while
    /// before `duration_s`.
    pub fn frame_slots(&self) -> u64 {
        // validate() bounds duration and fps, so this is at most 8.64e8 and exact in f64.
        let n = (self.duration_s * self.fps - 1e-9).ceil();
        if n.is_finite() && n > 0.0 { n as u64 } else { 0 }
    }

    /// Nominal frame period, nanoseconds.
    pub(crate) fn period_ns(&self) -> i64 {
        (1e9 / self.fps).round() as i64
    }

    /// End of the recording, nanoseconds.
    pub(crate) fn end_ns(&self) -> i64 {
        (self.duration_s * 1e9).round() as i64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid() {
        assert_eq!(SimConfig::default().validate(), Ok(()));
    }

    #[test]
    fn bad_configs_are_refused_with_clear_errors() {
        let ok = SimConfig::default();
        let cases: Vec<(SimConfig, &str)> = vec![
            (SimConfig { divers: 0, ..ok.clone() }, "divers must be between 1 and 8, got 0"),
            (SimConfig { divers: 9, ..ok.clone() }, "got 9"),
            (SimConfig { duration_s: 0.0, ..ok.clone() }, "duration_s"),
            (SimConfig { duration_s: -3.0, ..ok.clone() }, "duration_s"),
            (SimConfig { duration_s: f64::NAN, ..ok.clone() }, "duration_s"),
            (SimConfig { duration_s: f64::INFINITY, ..ok.clone() }, "duration_s"),
            (SimConfig { fps: 0.0, ..ok.clone() }, "fps"),
            (SimConfig { fps: -10.0, ..ok.clone() }, "fps"),
            (SimConfig { fps: f64::NAN, ..ok.clone() }, "fps"),
            (SimConfig { stop_at_s: Some(400.0), ..ok.clone() }, "stop_at_s = 400"),
            (SimConfig { stop_at_s: Some(f64::NAN), ..ok.clone() }, "stop_at_s"),
            (SimConfig { stop_at_s: Some(10.0), scenario: Scenario::Trials, ..ok.clone() }, "only the dive"),
            (SimConfig { camera: PinholeCamera { fx: -1.0, ..paper_camera() }, ..ok.clone() }, "invalid camera"),
            (SimConfig { noise: NoiseConfig { miss_prob: 1.5, ..NoiseConfig::default() }, ..ok.clone() }, "noise.miss_prob"),
            (SimConfig { noise: NoiseConfig { timestamp_jitter_max_ms: 40.0, ..NoiseConfig::default() }, ..ok.clone() }, "noise.timestamp_jitter_max_ms"),
            (SimConfig { motion: MotionConfig { speed_range_mps: (0.6, 0.2), ..MotionConfig::default() }, ..ok.clone() }, "min above max"),
            (SimConfig { noise: NoiseConfig { swap_frames: (0, 3), ..NoiseConfig::default() }, ..ok }, "noise.swap_frames"),
        ];
        for (cfg, needle) in cases {
            let err = cfg.validate().expect_err(needle);
            assert!(err.to_string().contains(needle), "`{err}` should mention `{needle}`");
        }
    }

    #[test]
    fn scenario_parses_and_names_the_options() {
        assert_eq!("trials".parse::<Scenario>(), Ok(Scenario::Trials));
        assert_eq!("dive".parse::<Scenario>(), Ok(Scenario::Dive));
        let err = "swim".parse::<Scenario>().expect_err("unknown");
        let msg = err.to_string();
        assert!(msg.contains("swim") && msg.contains("trials") && msg.contains("dive"), "{msg}");
        assert_eq!(Scenario::Trials.to_string(), "trials");
    }

    #[test]
    fn frame_slots_cover_the_duration() {
        let cfg = SimConfig { duration_s: 10.0, ..SimConfig::default() };
        assert_eq!(cfg.frame_slots(), 100);
        let cfg = SimConfig { duration_s: 10.05, ..SimConfig::default() };
        assert_eq!(cfg.frame_slots(), 101);
        let cfg = SimConfig { duration_s: 0.01, ..SimConfig::default() };
        assert_eq!(cfg.frame_slots(), 1);
    }
}
