//! The robot (AUV) carrying the camera: it follows the divers at a few metres, orbits them
//! slowly, and its pose is never perfect (station-keeping error, yaw wobble, the occasional
//! look-away when its tracking lapses).

use std::f64::consts::{PI, TAU};

use nalgebra::{Matrix3, Vector3};
use rand_chacha::ChaCha8Rng;

use diverwatch_core::camera::PinholeCamera;

use crate::config::RigConfig;
use crate::rng::{SmoothOu, smoothstep, uniform, unit};

/// Where the camera is and how it is turned.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct CameraPose {
    /// Optical centre in the pool frame, metres.
    pub position: Vector3<f64>,
    /// Camera-to-world rotation: columns are the optical x (right), y (down), z (forward) axes.
    pub r_wc: Matrix3<f64>,
}

impl CameraPose {
    /// A pool-frame point in the camera optical frame.
    pub fn to_camera(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r_wc.transpose() * (p - self.position)
    }

    /// A pool-frame direction in the camera optical frame.
    pub fn dir_to_camera(&self, d: &Vector3<f64>) -> Vector3<f64> {
        self.r_wc.transpose() * d
    }
}

/// One sinusoidal wobble component.
#[derive(Debug, Clone, Copy)]
struct Wobble {
    amp: f64,
    hz: f64,
    phase: f64,
}

impl Wobble {
    fn at(&self, t: f64) -> f64 {
        self.amp * (TAU * self.hz * t + self.phase).sin()
    }
}

/// A lapse of the robot's tracking: it turns away and back.
#[derive(Debug, Clone, Copy)]
struct LookAway {
    start_s: f64,
    hold_s: f64,
    angle: f64,
}

/// Ramp time of a look-away, seconds.
const LOOK_AWAY_RAMP_S: f64 = 1.0;
/// Longest integration step of the robot, seconds.
const MAX_STEP_S: f64 = 0.05;

/// The robot's state.
pub(crate) struct Rig {
    cfg: RigConfig,
    rng: ChaCha8Rng,
    tan_half_h: f64,
    tan_half_v: f64,
    t_s: f64,
    started: bool,
    target: Vector3<f64>,
    pos: Vector3<f64>,
    azimuth: f64,
    azimuth_rate: SmoothOu,
    distance: SmoothOu,
    height: SmoothOu,
    station: [SmoothOu; 3],
    heading_err: SmoothOu,
    wobble: [[Wobble; 2]; 3],
    vibration: [SmoothOu; 3],
    look_away: Option<LookAway>,
    pose: CameraPose,
}

impl Rig {
    /// A robot with its own random stream.
    pub fn new(cfg: &RigConfig, camera: &PinholeCamera, mut rng: ChaCha8Rng) -> Self {
        let deg = f64::to_radians;
        let (dlo, dhi) = cfg.distance_range_m;
        let wobble_axis = |rng: &mut ChaCha8Rng, amp_deg: f64| {
            let hz = uniform(rng, cfg.wobble_hz);
            let amp = deg(amp_deg) * uniform(rng, (0.7, 1.3));
            [
                Wobble { amp, hz, phase: TAU * unit(rng) },
                // A weaker, faster second component keeps the wobble from being a pure tone.
                Wobble { amp: amp * 0.4, hz: hz * uniform(rng, (1.3, 1.9)), phase: TAU * unit(rng) },
            ]
        };
        let wobble =
            [wobble_axis(&mut rng, cfg.yaw_wobble_deg), wobble_axis(&mut rng, cfg.pitch_roll_wobble_deg), wobble_axis(&mut rng, cfg.pitch_roll_wobble_deg)];
        let v = deg(cfg.vibration_deg);
        let vt = cfg.vibration_tau_s;
        let vibration =
            [SmoothOu::stationary(&mut rng, v, vt, vt / 2.0), SmoothOu::stationary(&mut rng, v, vt, vt / 2.0), SmoothOu::stationary(&mut rng, v, vt, vt / 2.0)];
        let azimuth = TAU * unit(&mut rng);
        let azimuth_rate = SmoothOu::stationary(&mut rng, deg(cfg.orbit_rate_deg_s), 20.0, 3.0);
        let mut distance = SmoothOu::stationary(&mut rng, (dhi - dlo) / 4.0, 20.0, 3.0);
        distance.y = distance.y.clamp(-(dhi - dlo) / 2.0, (dhi - dlo) / 2.0);
        let height = SmoothOu::stationary(&mut rng, 0.2, 15.0, 3.0);
        let e = cfg.station_error_m;
        let tau = cfg.station_error_tau_s;
        let station = [SmoothOu::stationary(&mut rng, e, tau, 1.0), SmoothOu::stationary(&mut rng, e, tau, 1.0), SmoothOu::stationary(&mut rng, e, tau, 1.0)];
        let heading_err = SmoothOu::stationary(&mut rng, deg(cfg.heading_error_deg), 10.0, 2.0);
        Rig {
            cfg: cfg.clone(),
            rng,
            tan_half_h: (f64::from(camera.width) / 2.0 / camera.fx).max(1e-3),
            tan_half_v: (f64::from(camera.height) / 2.0 / camera.fy).max(1e-3),
            t_s: 0.0,
            started: false,
            target: Vector3::zeros(),
            pos: Vector3::zeros(),
            azimuth,
            azimuth_rate,
            distance,
            height,
            station,
            heading_err,
            wobble,
            vibration,
            look_away: None,
            pose: CameraPose { position: Vector3::zeros(), r_wc: Matrix3::identity() },
        }
    }

    /// The camera pose after the last step.
    pub fn pose(&self) -> &CameraPose {
        &self.pose
    }

    /// Advances the robot to `t_s`, following the divers at `divers` (pelvis positions).
    pub fn advance_to(&mut self, t_s: f64, divers: &[Vector3<f64>]) {
        if divers.is_empty() {
            return;
        }
        let centroid = divers.iter().sum::<Vector3<f64>>() / divers.len() as f64;
        if !self.started {
            self.started = true;
            self.target = centroid;
            self.t_s = t_s;
            self.pos = self.desired_position(divers);
            self.update_pose(t_s);
            return;
        }
        while self.t_s < t_s {
            let dt = (t_s - self.t_s).min(MAX_STEP_S);
            let t = if t_s - self.t_s <= MAX_STEP_S { t_s } else { self.t_s + dt };
            self.azimuth = (self.azimuth + self.azimuth_rate.step(&mut self.rng, dt) * dt).rem_euclid(TAU);
            self.distance.step(&mut self.rng, dt);
            self.height.step(&mut self.rng, dt);
            for s in self.station.iter_mut() {
                s.step(&mut self.rng, dt);
            }
            self.heading_err.step(&mut self.rng, dt);
            for v in self.vibration.iter_mut() {
                v.step(&mut self.rng, dt);
            }
            // Tracking lapses arrive as a Poisson process.
            let p_start = self.cfg.look_away_per_min / 60.0 * dt;
            let u = unit(&mut self.rng);
            if self.look_away.is_none() && u < p_start {
                let sign = if unit(&mut self.rng) < 0.5 { -1.0 } else { 1.0 };
                self.look_away = Some(LookAway {
                    start_s: t,
                    hold_s: uniform(&mut self.rng, self.cfg.look_away_s),
                    angle: sign * uniform(&mut self.rng, self.cfg.look_away_deg).to_radians(),
                });
            }
            if let Some(l) = self.look_away
                && t > l.start_s + l.hold_s + 2.0 * LOOK_AWAY_RAMP_S
            {
                self.look_away = None;
            }
            // The robot's idea of where the divers are lags their true centroid a little.
            self.target += (centroid - self.target) * (1.0 - (-dt / 1.0).exp());
            let desired = self.desired_position(divers);
            let k = if self.cfg.follow_tau_s > 0.0 { 1.0 - (-dt / self.cfg.follow_tau_s).exp() } else { 1.0 };
            self.pos += (desired - self.pos) * k;
            self.t_s = t;
        }
        self.update_pose(t_s);
    }

    /// Where the robot wants to be: at its stand-off distance from the divers' centroid, on its
    /// current viewing azimuth, a little above, plus its station-keeping error.
    fn desired_position(&self, divers: &[Vector3<f64>]) -> Vector3<f64> {
        let (dlo, dhi) = self.cfg.distance_range_m;
        let away = Vector3::new(self.azimuth.cos(), self.azimuth.sin(), 0.0);
        // The camera looks along -away; its right axis is forward x up.
        let right = (-away).cross(&Vector3::z());
        let (mut lateral, mut vertical) = (0.0f64, 0.0f64);
        for d in divers {
            let o = d - self.target;
            lateral = lateral.max(o.dot(&right).abs());
            vertical = vertical.max(o.z.abs());
        }
        // Back off so that every diver (with ~0.7 m of body around the pelvis) fits in view.
        let margin = 0.85;
        let need = ((lateral + 0.7) / (self.tan_half_h.atan() * margin).tan()).max((vertical + 0.7) / (self.tan_half_v.atan() * margin).tan());
        let nominal = ((dlo + dhi) / 2.0 + self.distance.y).clamp(dlo, dhi);
        let d = nominal.max(need.min(self.cfg.max_distance_m));
        let s = &self.station;
        self.target + away * d + Vector3::new(s[0].y, s[1].y, s[2].y + self.cfg.height_above_m + self.height.y)
    }

    /// Points the camera at the target, then adds the controller's errors.
    fn update_pose(&mut self, t_s: f64) {
        let to = self.target - self.pos;
        let horiz = to.x.hypot(to.y).max(1e-6);
        let look_away = self.look_away.map_or(0.0, |l| {
            let u = t_s - l.start_s;
            let up = smoothstep(u / LOOK_AWAY_RAMP_S);
            let down = 1.0 - smoothstep((u - LOOK_AWAY_RAMP_S - l.hold_s) / LOOK_AWAY_RAMP_S);
            l.angle * up.min(down)
        });
        let w = |axis: usize| self.wobble[axis][0].at(t_s) + self.wobble[axis][1].at(t_s) + self.vibration[axis].y;
        let yaw = to.y.atan2(to.x) + self.heading_err.y + w(0) + look_away;
        let pitch_down = ((-to.z).atan2(horiz) + w(1)).clamp(-PI / 2.0 + 0.01, PI / 2.0 - 0.01);
        let roll = w(2);
        let fwd = Vector3::new(yaw.cos() * pitch_down.cos(), yaw.sin() * pitch_down.cos(), -pitch_down.sin());
        let right0 = Vector3::new(yaw.sin(), -yaw.cos(), 0.0);
        let down0 = fwd.cross(&right0);
        let right = right0 * roll.cos() + down0 * roll.sin();
        let down = down0 * roll.cos() - right0 * roll.sin();
        self.pose = CameraPose { position: self.pos, r_wc: Matrix3::from_columns(&[right, down, fwd]) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream_rng;
    use diverwatch_core::camera::paper_camera;

    #[test]
    fn camera_frame_is_right_handed_and_looks_at_the_diver() {
        let cfg = RigConfig { look_away_per_min: 0.0, ..RigConfig::default() };
        let mut rig = Rig::new(&cfg, &paper_camera(), stream_rng(5, 2));
        let diver = Vector3::new(1.0, -2.0, -3.5);
        for i in 0..600 {
            rig.advance_to(f64::from(i) * 0.1, &[diver]);
            let pose = rig.pose();
            let r = pose.r_wc;
            assert!((r.determinant() - 1.0).abs() < 1e-9);
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-9);
            let c = pose.to_camera(&diver);
            // In front, roughly centred (wobble and heading error are a few degrees), 2.5-5.5 m away.
            assert!(c.z > 2.5 && c.z < 5.5, "{c:?}");
            assert!((c.x / c.z).abs() < 0.2 && (c.y / c.z).abs() < 0.2, "{c:?}");
        }
    }
}
