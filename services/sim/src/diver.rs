//! One simulated diver over time: follows its plan, integrates its motion through the water
//! and produces the 12 joint positions in the pool frame.

use std::f64::consts::{PI, TAU};

use nalgebra::{UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::body::{ANGLES, Angles, Anthropometry, JOINTS, Posture, body_frame_joints, slerp_toward};
use crate::config::{MotionConfig, SimConfig};
use crate::rng::{Ou, SmoothOu, normal, stream_rng, streams, uniform, unit};
use crate::scenario::{Segment, SegmentKind, plan};
use crate::styles::{Preferences, Style, StyleInput, StyleParams, evaluate, mean_angles, rest_pose};

/// Who a simulated diver is: fixed for the whole dive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiverProfile {
    /// Track id (0..divers).
    pub track_id: u32,
    /// Standing height, metres (same as `anthropometry.height_m`).
    pub height_m: f64,
    /// Segment lengths.
    pub anthropometry: Anthropometry,
    /// Vertical drift speed when limp, m/s (negative sinks, positive rises).
    pub buoyancy_mps: f64,
    /// Preferred flutter kick frequency, Hz.
    pub kick_hz: f64,
    /// Preferred cruising speed, m/s.
    pub speed_mps: f64,
    /// The point in the pool this diver keeps near, metres (z up, negative below the surface).
    pub home: [f64; 3],
    /// Every stop onset in this dive, ns (the time motion starts to cease).
    pub stop_ns: Vec<i64>,
}

/// Longest integration step, seconds: two per 10 Hz frame keeps the kinematics smooth.
const MAX_STEP_S: f64 = 0.05;
/// Cross-fade between two swimming styles, seconds.
const STYLE_BLEND_S: f64 = 0.6;
/// Time to get going again after a stop, seconds.
const RESUME_S: f64 = 0.8;
/// Time constant of a conscious diver settling into a new posture, seconds.
const POSTURE_TAU_S: f64 = 1.0;
/// Fastest a diver turns, rad/s (20 deg/s: heading changes slowly).
const MAX_TURN_RAD_S: f64 = 0.35;
/// A limp diver's root comes to rest this far above the bottom, metres.
const REST_ABOVE_FLOOR_M: f64 = 0.3;
/// A rising limp diver floats this far below the surface, metres.
const FLOAT_BELOW_SURFACE_M: f64 = 0.3;

/// Passive sway of one joint angle of a limp diver: two slow sinusoids.
#[derive(Debug, Clone, Copy)]
struct Sway {
    amp: [f64; 2],
    hz: [f64; 2],
    phase: [f64; 2],
}

impl Sway {
    fn sample(rng: &mut ChaCha8Rng, amp_rad: f64) -> Self {
        let mut s = Sway { amp: [0.0; 2], hz: [0.0; 2], phase: [0.0; 2] };
        for k in 0..2 {
            s.amp[k] = amp_rad * uniform(rng, (0.4, 1.0)) / 2f64.sqrt();
            s.hz[k] = uniform(rng, (0.05, 0.25));
            s.phase[k] = TAU * unit(rng);
        }
        s
    }

    fn at(&self, t_s: f64) -> f64 {
        (0..2).map(|k| self.amp[k] * (TAU * self.hz[k] * t_s + self.phase[k]).sin()).sum()
    }
}

/// A fin correction of a hovering diver: a short smooth flick.
#[derive(Debug, Clone, Copy)]
struct Correction {
    start_s: f64,
    dur_s: f64,
    side: f64,
}

/// The state of one diver.
pub(crate) struct DiverSim {
    profile: DiverProfile,
    motion: MotionConfig,
    segments: Vec<Segment>,
    seg: usize,
    entered: Option<usize>,
    rng: ChaCha8Rng,
    t_s: f64,
    // Translation.
    pos: Vector3<f64>,
    home: Vector3<f64>,
    heading: f64,
    turn: SmoothOu,
    speed: f64,
    vz: f64,
    current: [SmoothOu; 2],
    floor_z: f64,
    surface_z: f64,
    // Orientation.
    posture_q: UnitQuaternion<f64>,
    trim: [SmoothOu; 3],
    drift_yaw: f64,
    drift_yaw_rate: Ou,
    drift_tilt: [SmoothOu; 2],
    // Stroke.
    cycles: f64,
    freq_mod: SmoothOu,
    amp_mod: SmoothOu,
    breath_cycles: f64,
    breath_period_s: f64,
    correction: Option<Correction>,
    next_correction_s: f64,
    tremor: Vec<SmoothOu>,
    sway: [Sway; ANGLES],
    // Life and blends.
    life: f64,
    angles: Angles,
    blend_from: Angles,
    blend_start_s: f64,
    blend_dur_s: f64,
    last_swim: (Style, StyleParams),
    limp_target: Angles,
    rest: Angles,
    relax_tau_s: f64,
    cease_start_s: f64,
    cease_dur_s: f64,
    drift_start_s: f64,
    stop_buoyancy_mps: f64,
    // Output of the last step.
    body_q: UnitQuaternion<f64>,
    root: Vector3<f64>,
}

/// Wraps an angle to (-pi, pi].
fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

/// Moves `x` toward `target` with time constant `tau_s` over `dt_s`.
fn approach(x: f64, target: f64, tau_s: f64, dt_s: f64) -> f64 {
    if tau_s <= 0.0 {
        return target;
    }
    target + (x - target) * (-dt_s / tau_s).exp()
}

impl DiverSim {
    /// A diver of the given config, with its own random streams.
    pub fn new(cfg: &SimConfig, track_id: u32) -> Self {
        let m = &cfg.motion;
        let mut prof_rng = stream_rng(cfg.seed, streams::diver(track_id, streams::PROFILE));
        let anthropometry = Anthropometry::sample(&mut prof_rng, cfg.body.height_range_m, cfg.body.proportion_sd);
        let pref = Preferences::sample(&mut prof_rng, m);
        let buoyancy_mps =
            if unit(&mut prof_rng) < m.neutral_buoyancy_fraction { uniform(&mut prof_rng, (-0.02, 0.02)) } else { uniform(&mut prof_rng, m.buoyancy_mps) };
        let r = m.home_radius_m * unit(&mut prof_rng).sqrt();
        let a = TAU * unit(&mut prof_rng);
        let home_depth = m.depth_m + uniform(&mut prof_rng, (-0.4, 0.4));
        let home = Vector3::new(r * a.cos(), r * a.sin(), -home_depth);
        let start_offset = Vector3::new(normal(&mut prof_rng) * 0.5, normal(&mut prof_rng) * 0.5, normal(&mut prof_rng) * 0.2);
        let heading = TAU * unit(&mut prof_rng);
        let breath_period_s = uniform(&mut prof_rng, m.breathing_period_s);

        let mut plan_rng = stream_rng(cfg.seed, streams::diver(track_id, streams::PLAN));
        let (segments, stop_ns) = plan(&mut plan_rng, cfg, track_id, &pref);

        let mut rng = stream_rng(cfg.seed, streams::diver(track_id, streams::MOTION));
        let deg = f64::to_radians;
        let turn = SmoothOu::stationary(&mut rng, deg(8.0), 6.0, 1.0);
        let current = [SmoothOu::stationary(&mut rng, m.water_current_mps, 30.0, 5.0), SmoothOu::stationary(&mut rng, m.water_current_mps, 30.0, 5.0)];
        let trim = [
            SmoothOu::stationary(&mut rng, deg(2.0), 12.0, 2.0),
            SmoothOu::stationary(&mut rng, deg(4.0), 12.0, 2.0),
            SmoothOu::stationary(&mut rng, deg(3.0), 12.0, 2.0),
        ];
        let freq_mod = SmoothOu::stationary(&mut rng, 0.06, 8.0, 1.0);
        let amp_mod = SmoothOu::stationary(&mut rng, 0.1, 6.0, 1.0);
        let tremor = (0..ANGLES).map(|_| SmoothOu::stationary(&mut rng, deg(m.tremor_deg), 0.6, 0.2)).collect();
        let first = segments.first();
        let posture = first.map_or(Posture::ProneDown, |s| s.posture);
        let last_swim = match first.map(|s| &s.kind) {
            Some(SegmentKind::Swim { style, params }) => (*style, params.clone()),
            _ => (Style::Hover, StyleParams::sample(&mut rng, Style::Hover, &pref, m)),
        };
        let angles = mean_angles(last_swim.0, &last_swim.1);
        let pos = home + start_offset;
        let drift_tilt = [SmoothOu::at_rest(0.0, 1.0, 1.0), SmoothOu::at_rest(0.0, 1.0, 1.0)];
        let floor_z = -(m.depth_m + m.floor_below_m) + REST_ABOVE_FLOOR_M;
        let surface_z = -FLOAT_BELOW_SURFACE_M;
        let mut diver = DiverSim {
            profile: DiverProfile {
                track_id,
                height_m: anthropometry.height_m,
                anthropometry,
                buoyancy_mps,
                kick_hz: pref.kick_hz,
                speed_mps: pref.speed_mps,
                home: [home.x, home.y, home.z],
                stop_ns,
            },
            motion: m.clone(),
            speed: last_swim.1.speed_mps,
            segments,
            seg: 0,
            entered: None,
            rng,
            t_s: 0.0,
            pos,
            home,
            heading,
            turn,
            vz: 0.0,
            current,
            floor_z,
            surface_z,
            posture_q: posture.base_rotation(),
            trim,
            drift_yaw: 0.0,
            drift_yaw_rate: Ou::starting_at(0.0, 0.0, 0.0, 1.0),
            drift_tilt,
            cycles: 0.0,
            freq_mod,
            amp_mod,
            breath_cycles: 0.0,
            breath_period_s,
            correction: None,
            next_correction_s: 0.0,
            tremor,
            sway: [Sway { amp: [0.0; 2], hz: [0.0; 2], phase: [0.0; 2] }; ANGLES],
            life: 1.0,
            angles,
            blend_from: angles,
            blend_start_s: 0.0,
            blend_dur_s: 0.0,
            last_swim,
            limp_target: angles,
            rest: angles,
            relax_tau_s: 3.0,
            cease_start_s: 0.0,
            cease_dur_s: 0.5,
            drift_start_s: 0.0,
            stop_buoyancy_mps: buoyancy_mps,
            body_q: UnitQuaternion::identity(),
            root: pos,
        };
        // Evaluate the initial pose so that the state is complete before the first frame.
        diver.substep(0.0, 0.0);
        diver
    }

    /// The diver's profile.
    pub fn profile(&self) -> &DiverProfile {
        &self.profile
    }

    /// The segment in force at `t_ns` (the plan is contiguous and its last segment open-ended).
    pub fn segment_at(&self, t_ns: i64) -> &Segment {
        let mut i = self.seg;
        while i + 1 < self.segments.len() && t_ns >= self.segments[i].end_ns {
            i += 1;
        }
        &self.segments[i]
    }

    /// Body-to-world rotation after the last step.
    pub fn body_rotation(&self) -> &UnitQuaternion<f64> {
        &self.body_q
    }

    /// Advances the diver to `t_s` (seconds since the start) in steps of at most
    /// [`MAX_STEP_S`].
    pub fn advance_to(&mut self, t_s: f64) {
        while self.t_s < t_s {
            let dt = (t_s - self.t_s).min(MAX_STEP_S);
            // Land exactly on the requested time, whatever the rounding of the sum.
            let t = if t_s - self.t_s <= MAX_STEP_S { t_s } else { self.t_s + dt };
            self.substep(t, dt);
        }
    }

    /// Joint positions in the pool frame after the last step.
    pub fn joints_world(&self) -> [[f64; 3]; JOINTS] {
        let local = body_frame_joints(&self.profile.anthropometry, &self.angles);
        let mut out = [[0.0; 3]; JOINTS];
        for (o, p) in out.iter_mut().zip(local.iter()) {
            let w = self.root + self.body_q * p;
            *o = [w.x, w.y, w.z];
        }
        out
    }

    /// Handles entry into segment `i` at time `t_s`.
    fn enter(&mut self, i: usize, t_s: f64) {
        let seg_len_s = |s: &Segment| {
            if s.end_ns == i64::MAX { 0.5 } else { (s.end_ns - s.start_ns) as f64 * 1e-9 }
        };
        let kind = self.segments[i].kind.clone();
        match kind {
            SegmentKind::Swim { style, params } => {
                let resuming = self.life < 1.0;
                self.blend_from = self.angles;
                self.blend_start_s = t_s;
                self.blend_dur_s = if resuming { RESUME_S } else { STYLE_BLEND_S };
                if resuming {
                    // The slow spin of the drift becomes the new heading.
                    self.heading = wrap(self.heading + self.drift_yaw);
                    self.drift_yaw = 0.0;
                }
                if matches!(style, Style::Hover | Style::FinPivot) {
                    self.next_correction_s = t_s + uniform(&mut self.rng, (0.3, 1.0)) * params.correction_s.1;
                }
                self.last_swim = (style, params);
            }
            SegmentKind::Cease => {
                let m = &self.motion;
                self.cease_start_s = t_s;
                self.cease_dur_s = seg_len_s(&self.segments[i]).max(0.05);
                self.rest = rest_pose(&mut self.rng);
                let mean = mean_angles(self.last_swim.0, &self.last_swim.1);
                self.limp_target = mean.lerp(&self.rest, 0.5);
                self.relax_tau_s = uniform(&mut self.rng, m.relax_tau_s);
                // Each stop sinks or rises a little differently (air in the BCD, posture).
                self.stop_buoyancy_mps = self.profile.buoyancy_mps * uniform(&mut self.rng, (0.8, 1.2));
                let sway_amp = m.drift_sway_deg.to_radians();
                for s in self.sway.iter_mut() {
                    *s = Sway::sample(&mut self.rng, sway_amp);
                }
                // The slow rotation of a limp body starts from rest and wanders.
                let turn = m.drift_turn_deg_s.to_radians();
                let tilt = m.drift_tilt_deg.to_radians();
                self.drift_yaw_rate = Ou::starting_at(0.0, 0.0, turn, 8.0);
                // Smoothed, so the body turns slowly rather than jittering.
                self.drift_tilt = [SmoothOu::at_rest(tilt, 15.0, 4.0), SmoothOu::at_rest(tilt, 15.0, 4.0)];
                self.correction = None;
            }
            SegmentKind::Drift => {
                self.drift_start_s = t_s;
            }
        }
    }

    /// One integration step ending at `t_s`.
    fn substep(&mut self, t_s: f64, dt: f64) {
        let t_ns = (t_s * 1e9).round() as i64;
        while self.seg + 1 < self.segments.len() && t_ns >= self.segments[self.seg].end_ns {
            self.seg += 1;
        }
        if self.entered != Some(self.seg) {
            self.entered = Some(self.seg);
            self.enter(self.seg, t_s);
        }
        let seg_kind = self.segments[self.seg].kind.clone();
        let posture = self.segments[self.seg].posture;
        let m = self.motion.clone();

        // Slow processes, stepped every time so the stream position depends on time only.
        let freq_mod = self.freq_mod.step(&mut self.rng, dt);
        let amp_mod = self.amp_mod.step(&mut self.rng, dt);
        let turn = self.turn.step(&mut self.rng, dt);
        let current = [self.current[0].step(&mut self.rng, dt), self.current[1].step(&mut self.rng, dt)];
        let trim = [self.trim[0].step(&mut self.rng, dt), self.trim[1].step(&mut self.rng, dt), self.trim[2].step(&mut self.rng, dt)];
        let mut tremor = [0.0; ANGLES];
        for (t, p) in tremor.iter_mut().zip(self.tremor.iter_mut()) {
            *t = p.step(&mut self.rng, dt);
        }

        let (style, params) = (self.last_swim.0, self.last_swim.1.clone());
        self.cycles += params.freq_hz * (1.0 + freq_mod) * dt;

        // Life: 1 conscious, ramping down over the cease, 0 limp, back up on resuming.
        let cease_s = match seg_kind {
            SegmentKind::Cease => crate::rng::smoothstep((t_s - self.cease_start_s) / self.cease_dur_s),
            SegmentKind::Drift => 1.0,
            SegmentKind::Swim { .. } => 0.0,
        };
        self.life = match seg_kind {
            SegmentKind::Swim { .. } => (self.life + dt / RESUME_S).min(1.0),
            _ => 1.0 - cease_s,
        };
        let life = self.life;
        if life > 0.0 {
            self.breath_cycles += dt / self.breath_period_s;
        }

        // Fin corrections of hovering divers.
        let mut correction = 0.0;
        let mut correction_side = 1.0;
        if matches!(seg_kind, SegmentKind::Swim { style: Style::Hover | Style::FinPivot, .. }) {
            if t_s >= self.next_correction_s {
                let side = if unit(&mut self.rng) < 0.5 { 1.0 } else { -1.0 };
                self.correction = Some(Correction { start_s: t_s, dur_s: uniform(&mut self.rng, (0.6, 1.2)), side });
                self.next_correction_s = t_s + uniform(&mut self.rng, params.correction_s);
            }
            if let Some(c) = self.correction {
                let u = (t_s - c.start_s) / c.dur_s;
                if (0.0..=1.0).contains(&u) {
                    correction = (PI * u).sin().powi(2);
                    correction_side = c.side;
                }
            }
        }

        let input = StyleInput { cycles: self.cycles, amp: (1.0 + amp_mod) * (1.0 - cease_s), breath_cycles: self.breath_cycles, correction, correction_side };
        let out = evaluate(style, &params, &input);

        // Joint angles.
        let drift_t = t_s - self.cease_start_s;
        let mut sway = [0.0; ANGLES];
        for (s, p) in sway.iter_mut().zip(self.sway.iter()) {
            *s = p.at(drift_t) * (1.0 - life);
        }
        let mut angles = match seg_kind {
            SegmentKind::Swim { .. } => {
                let u = if self.blend_dur_s > 0.0 { (t_s - self.blend_start_s) / self.blend_dur_s } else { 1.0 };
                self.blend_from.lerp(&out.angles, crate::rng::smoothstep(u))
            }
            SegmentKind::Cease => out.angles.lerp(&self.limp_target, cease_s),
            SegmentKind::Drift => {
                let k = (-(t_s - self.drift_start_s) / self.relax_tau_s).exp();
                self.rest.lerp(&self.limp_target, k)
            }
        };
        for i in 0..ANGLES {
            angles.0[i] += tremor[i] * life + sway[i];
        }
        self.angles = angles;

        // Heading and speed.
        let conscious = matches!(seg_kind, SegmentKind::Swim { .. });
        if conscious {
            let to_home = self.home - self.pos;
            let dist = to_home.x.hypot(to_home.y);
            let leash = m.home_radius_m.max(1.5) + 1.0;
            let pull = ((dist - 0.6 * leash) / leash).clamp(0.0, 1.0);
            let err = wrap(to_home.y.atan2(to_home.x) - self.heading);
            let omega = (turn * style.turn_factor() + 0.4 * err * pull).clamp(-MAX_TURN_RAD_S, MAX_TURN_RAD_S);
            self.heading = wrap(self.heading + omega * dt);
            self.speed = approach(self.speed, out.speed_mps, style.speed_tau_s(), dt);
            let vz_target = (0.4 * (self.home.z - self.pos.z)).clamp(-0.15, 0.15);
            self.vz = approach(self.vz, vz_target, 2.0, dt);
            let q = slerp_toward(&self.posture_q, &posture.base_rotation(), 1.0 - (-dt / POSTURE_TAU_S).exp());
            // Renormalise: thousands of chained slerps would otherwise drift off unit norm and
            // stretch the bones.
            self.posture_q = UnitQuaternion::new_normalize(q.into_inner());
            // Back out of the drift's tilt.
            for tlt in self.drift_tilt.iter_mut() {
                tlt.y = approach(tlt.y, 0.0, 1.0, dt);
            }
        } else {
            let drift_rate = self.drift_yaw_rate.step(&mut self.rng, dt);
            for tlt in self.drift_tilt.iter_mut() {
                tlt.step(&mut self.rng, dt);
            }
            self.drift_yaw = wrap(self.drift_yaw + drift_rate * dt);
            // Water drag stops a limp body within a couple of seconds.
            self.speed = approach(self.speed, 0.0, 1.5, dt);
            self.vz = approach(self.vz, self.stop_buoyancy_mps, 4.0, dt);
        }
        let fwd = Vector3::new(self.heading.cos(), self.heading.sin(), 0.0);
        let v = fwd * self.speed + Vector3::new(current[0], current[1], self.vz);
        self.pos += v * dt;
        if self.pos.z < self.floor_z {
            self.pos.z = self.floor_z;
            self.vz = self.vz.max(0.0);
        }
        if self.pos.z > self.surface_z {
            self.pos.z = self.surface_z;
            self.vz = self.vz.min(0.0);
        }

        // Orientation: heading, posture, trim and stroke oscillation, then the drift tilt.
        let tilt_now = [self.drift_tilt[0].y, self.drift_tilt[1].y];
        let osc = Vector3::new(trim[0] + out.body_osc[0], trim[1] + out.body_osc[1] + tilt_now[0], trim[2] + out.body_osc[2] + tilt_now[1]);
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.heading + self.drift_yaw);
        self.body_q = yaw * self.posture_q * UnitQuaternion::from_scaled_axis(osc);

        // Breathing bob and fin-pivot heave ride on top of the integrated position.
        let bob = m.breathing_bob_m * (TAU * self.breath_cycles).sin() * life + out.heave_m * life;
        self.root = self.pos + Vector3::new(0.0, 0.0, bob);
        self.t_s = t_s;
    }
}
