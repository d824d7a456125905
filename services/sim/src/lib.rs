//! Deterministic, labelled simulator of scuba divers filmed by an AUV's camera.
//!
//! There is no public diver data, so this crate produces it: divers with their own bodies
//! swim (flutter and frog kicks, sculling, hovering, gliding, pausing), some of them stop
//! (motion ceases within a second, then the limp body drifts with its buoyancy), and a robot
//! films them from a few metres with a wobbling, distorting camera. Every frame carries the
//! ground truth (joints in the pool and camera frames, labels) and what a pose pipeline would
//! see (noisy 2D keypoints with confidences, misses, swaps; a lifter-like 3D estimate).
//!
//! The simulator is pure and streaming: [`Simulator`] is an iterator of [`SimFrame`]s that
//! holds only the current state, so multi-hour dives cost constant memory. The same
//! [`SimConfig`] always yields bit-identical frames.
//!
//! ```
//! use diverwatch_sim::{SimConfig, Simulator, Scenario};
//! let cfg = SimConfig { seed: 7, duration_s: 5.0, scenario: Scenario::Trials, ..SimConfig::default() };
//! let frames: Vec<_> = Simulator::new(cfg)?.collect();
//! assert!(frames.len() >= 45);
//! # Ok::<(), diverwatch_sim::SimError>(())
//! ```
//!
//! Every field can also come from a scenario file (`scenarios/*.toml` at the repository root):
//! [`SimConfig::from_toml_file`], or [`ScenarioFile::load`] for a file's set of dives.

mod body;
mod camera_file;
mod config;
mod diver;
mod file;
mod noise;
mod rig;
mod rng;
mod scenario;
mod styles;

pub use body::{Anthropometry, JOINTS, MIRROR, Posture, RIGID_BONES, joint};
pub use config::{BodyConfig, MAX_DIVERS, MAX_DURATION_S, MotionConfig, NoiseConfig, RigConfig, Scenario, SimConfig, SimError, StyleConfig, StylesConfig};
pub use diver::DiverProfile;
pub use file::{EvalDives, ScenarioError, ScenarioFile, dive_configs};
pub use noise::DROP_CONFIDENCE;

use diverwatch_core::camera::PinholeCamera;
use diverwatch_proto::Keypoint2d;
use nalgebra::Vector3;
use rand_chacha::ChaCha8Rng;

use crate::diver::DiverSim;
use crate::noise::{DetectorNoise, occlusion};
use crate::rig::Rig;
use crate::rng::{normal, stream_rng, streams, unit};

/// A joint closer to the camera than this (metres) does not count as visible.
const MIN_VISIBLE_DEPTH_M: f64 = 0.3;
/// A diver is in view when its mid-hip and at least this many joints project into the image.
const MIN_VISIBLE_JOINTS: usize = 8;

/// One camera frame of the simulated dive.
#[derive(Debug, Clone, PartialEq)]
pub struct SimFrame {
    /// Index of the camera's frame slot (nominal time `frame_index / fps`). A dropped frame
    /// leaves a gap in both `frame_index` and `capture_ns`.
    pub frame_index: u64,
    /// Capture time, ns since the start of the dive: the nominal grid plus timestamp jitter.
    /// Strictly increasing; ~0.2 s gaps where a frame was dropped.
    pub capture_ns: i64,
    /// Every diver, in track id order, in view or not.
    pub divers: Vec<SimDiverFrame>,
}

/// One diver in one frame: ground truth and what the pose pipeline would see.
#[derive(Debug, Clone, PartialEq)]
pub struct SimDiverFrame {
    /// Track id (0..divers).
    pub track_id: u32,
    /// The 12 canonical joints (see [`joint`]) in the pool frame (z up), metres.
    pub truth_world: [[f64; 3]; JOINTS],
    /// The same joints in the camera optical frame (x right, y down, z forward), metres.
    pub truth_camera: [[f64; 3]; JOINTS],
    /// 12 canonical keypoints in distorted pixels as a detector reports them (jitter,
    /// outliers, swaps; confidence below [`DROP_CONFIDENCE`] means dropped, 0 means behind the
    /// camera). `None`: out of view, or the detector missed the diver in this frame.
    pub observed_2d: Option<Vec<Keypoint2d>>,
    /// Simulated lifter output in the camera frame, metres, with per-joint confidence (the 2D
    /// confidence). Derived from the same noise draws as `observed_2d`; `None` exactly when it is.
    pub observed_3d: Option<([[f64; 3]; JOINTS], [f32; JOINTS])>,
    /// Ground-truth label: the diver is conscious and active (hard negatives included).
    pub swimming: bool,
    /// What the diver is doing: `flutter_kick`, `frog_kick`, `scull`, `hover`, `fin_pivot`,
    /// `glide`, `pause` (all swimming), `ceasing`, `drift` (not swimming).
    pub activity: &'static str,
    /// Body posture class: `prone_down`, `prone_up`, `inverted`, `upright`.
    pub posture: &'static str,
    /// Whether the diver is inside the camera's view (mid-hip and at least 8 joints in the image).
    pub in_view: bool,
    /// The stop onset (ns) of the episode this frame belongs to: the upcoming stop while
    /// swimming, the current one while still; `None` if that stop is not in the recording.
    pub stop_ns: Option<i64>,
}

/// The simulator: an iterator of frames.
pub struct Simulator {
    cfg: SimConfig,
    divers: Vec<DiverSim>,
    profiles: Vec<DiverProfile>,
    noise: Vec<DetectorNoise>,
    rig: Rig,
    clock: ChaCha8Rng,
    slot: u64,
    slots: u64,
    period_ns: i64,
    last_dropped: bool,
}

impl Simulator {
    /// Validates the configuration and sets up the divers, the robot and the noise.
    pub fn new(cfg: SimConfig) -> Result<Self, SimError> {
        cfg.validate()?;
        let mut divers = Vec::with_capacity(cfg.divers);
        let mut noise = Vec::with_capacity(cfg.divers);
        for k in 0..cfg.divers {
            let track = u32::try_from(k).map_err(|_| SimError::Divers(cfg.divers))?;
            divers.push(DiverSim::new(&cfg, track));
            noise.push(DetectorNoise::new(&cfg.noise, stream_rng(cfg.seed, streams::diver(track, streams::NOISE))));
        }
        let profiles = divers.iter().map(|d| d.profile().clone()).collect();
        let rig = Rig::new(&cfg.rig, &cfg.camera, stream_rng(cfg.seed, streams::RIG));
        Ok(Simulator {
            clock: stream_rng(cfg.seed, streams::CLOCK),
            slots: cfg.frame_slots(),
            period_ns: cfg.period_ns(),
            cfg,
            divers,
            profiles,
            noise,
            rig,
            slot: 0,
            last_dropped: false,
        })
    }

    /// The camera the frames are projected with.
    pub fn camera(&self) -> &PinholeCamera {
        &self.cfg.camera
    }

    /// The configuration in use.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The divers, in track id order (their stop times included).
    pub fn divers(&self) -> &[DiverProfile] {
        &self.profiles
    }

    /// Number of nominal frame slots (frames emitted plus frames dropped).
    pub fn frame_slots(&self) -> u64 {
        self.slots
    }

    /// Builds the frame at `capture_ns` after every diver and the robot have moved there.
    fn frame(&mut self, frame_index: u64, capture_ns: i64) -> SimFrame {
        let t_s = capture_ns as f64 * 1e-9;
        let mut pelvis = Vec::with_capacity(self.divers.len());
        for d in self.divers.iter_mut() {
            d.advance_to(t_s);
            let j = d.joints_world();
            let (l, r) = (Vector3::from(j[joint::L_HIP]), Vector3::from(j[joint::R_HIP]));
            pelvis.push((l + r) / 2.0);
        }
        self.rig.advance_to(t_s, &pelvis);
        let pose = self.rig.pose().clone();
        let cam = &self.cfg.camera;
        let mut out = Vec::with_capacity(self.divers.len());
        for (k, d) in self.divers.iter().enumerate() {
            let truth_world = d.joints_world();
            let mut truth_camera = [[0.0; 3]; JOINTS];
            let mut visible = 0;
            for (c, w) in truth_camera.iter_mut().zip(truth_world.iter()) {
                let p = pose.to_camera(&Vector3::from(*w));
                *c = [p.x, p.y, p.z];
                if p.z > MIN_VISIBLE_DEPTH_M && cam.project(*c).is_some_and(|px| cam.in_view(px)) {
                    visible += 1;
                }
            }
            let hip = pose.to_camera(&pelvis[k]);
            let hip_in = hip.z > MIN_VISIBLE_DEPTH_M && cam.project([hip.x, hip.y, hip.z]).is_some_and(|px| cam.in_view(px));
            let in_view = hip_in && visible >= MIN_VISIBLE_JOINTS;

            let q = d.body_rotation();
            let left = pose.dir_to_camera(&(q * Vector3::y()));
            let anterior = pose.dir_to_camera(&(q * Vector3::x()));
            let view = if hip.norm() > 1e-9 { hip.normalize() } else { Vector3::z() };
            let occ = occlusion(&left, &anterior, &view);
            let obs = self.noise[k].observe(cam, &truth_camera, &occ, in_view);

            let seg = d.segment_at(capture_ns);
            let (observed_2d, observed_3d) = match obs {
                Some(o) => (Some(o.keypoints), Some((o.lifted, o.confidence))),
                None => (None, None),
            };
            out.push(SimDiverFrame {
                track_id: d.profile().track_id,
                truth_world,
                truth_camera,
                observed_2d,
                observed_3d,
                swimming: seg.swimming(),
                activity: seg.activity(),
                posture: seg.posture.name(),
                in_view,
                stop_ns: seg.stop_ns,
            });
        }
        SimFrame { frame_index, capture_ns, divers: out }
    }
}

impl Iterator for Simulator {
    type Item = SimFrame;

    fn next(&mut self) -> Option<SimFrame> {
        loop {
            if self.slot >= self.slots {
                return None;
            }
            let k = self.slot;
            self.slot += 1;
            // Two clock draws per slot, dropped or not, so the clock stream stays aligned.
            let n = &self.cfg.noise;
            let max_ns = n.timestamp_jitter_max_ms * 1e6;
            let jitter = (normal(&mut self.clock) * n.timestamp_jitter_ms * 1e6).clamp(-max_ns, max_ns);
            let u_drop = unit(&mut self.clock);
            // Never the first frame, never two in a row: a drop is one missing frame (0.2 s gap).
            let dropped = k > 0 && !self.last_dropped && u_drop < n.dropped_frame_prob;
            self.last_dropped = dropped;
            if dropped {
                continue;
            }
            // The first frame is not earlier than the start of the dive.
            let jitter = if k == 0 { jitter.abs() } else { jitter };
            let nominal = i64::try_from(k).unwrap_or(i64::MAX).saturating_mul(self.period_ns);
            let capture_ns = nominal.saturating_add(jitter.round() as i64);
            return Some(self.frame(k, capture_ns));
        }
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = usize::try_from(self.slots.saturating_sub(self.slot)).unwrap_or(usize::MAX);
        // At most every other slot is dropped.
        (left / 2, Some(left))
    }
}

#[cfg(test)]
mod tests;
