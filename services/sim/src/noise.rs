//! Error models: what a 2D pose detector reports for a diver, and what a 2D-to-3D lifter
//! makes of it. The lifter's error is derived from the same draws as the detector's, because
//! a real lifter inherits the detector's mistakes.

use diverwatch_core::camera::PinholeCamera;
use diverwatch_proto::Keypoint2d;
use nalgebra::Vector3;
use rand_chacha::ChaCha8Rng;

use crate::body::{JOINTS, MIRROR, is_left, joint};
use crate::config::NoiseConfig;
use crate::rng::{normal, unit};

/// Confidence below which a joint counts as dropped (SPEC: the pipeline ignores it).
pub const DROP_CONFIDENCE: f32 = 0.3;

/// Which joints a left/right swap exchanges.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SwapKind {
    /// The whole body (front / back confusion).
    All,
    /// Legs only (crossed legs in a flutter kick).
    Legs,
    /// Arms only.
    Arms,
}

impl SwapKind {
    fn swaps(self, j: usize) -> bool {
        match self {
            SwapKind::All => true,
            SwapKind::Legs => j >= joint::L_HIP,
            SwapKind::Arms => j < joint::L_HIP,
        }
    }
}

/// The detector's view of one diver in one frame.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Observation {
    /// 12 canonical keypoints, distorted pixels.
    pub keypoints: Vec<Keypoint2d>,
    /// Lifter output, camera frame, metres.
    pub lifted: [[f64; 3]; JOINTS],
    /// Per-joint confidence (same as the keypoints').
    pub confidence: [f32; JOINTS],
}

/// Self-occlusion of each joint (0 visible .. 1 hidden behind the body), from the body's
/// left and anterior axes and the viewing direction, all in the camera frame.
pub(crate) fn occlusion(left_axis: &Vector3<f64>, anterior: &Vector3<f64>, view_dir: &Vector3<f64>) -> [f64; JOINTS] {
    // left . view > 0: the left side faces away from the camera, the body hides it.
    let side = left_axis.dot(view_dir);
    let left = ((side - 0.35) / 0.5).clamp(0.0, 1.0);
    let right = ((-side - 0.35) / 0.5).clamp(0.0, 1.0);
    // Seen from behind, the hands (in front of the chest) are hidden by the trunk and tank.
    let back = ((anterior.dot(view_dir) - 0.4) / 0.5).clamp(0.0, 1.0) * 0.7;
    let mut occ = [0.0; JOINTS];
    for (j, o) in occ.iter_mut().enumerate() {
        *o = if is_left(j) { left } else { right };
        if j == joint::L_WRIST || j == joint::R_WRIST {
            *o = o.max(back);
        }
    }
    occ
}

/// Detector + lifter noise of one diver, with its temporal state.
pub(crate) struct DetectorNoise {
    cfg: NoiseConfig,
    rng: ChaCha8Rng,
    /// Unit-variance AR(1) jitter state per joint and axis.
    jitter: [[f64; 2]; JOINTS],
    /// Unit-variance AR(1) depth error per joint, and the whole-body one.
    depth: [f64; JOINTS],
    depth_common: f64,
    /// The lifter's error state: its temporal receptive field smooths the per-frame errors.
    lifter: [[f64; 3]; JOINTS],
    missing: bool,
    swap_left: u32,
    swap_kind: SwapKind,
}

impl DetectorNoise {
    /// Noise with its own random stream, started in its stationary state.
    pub fn new(cfg: &NoiseConfig, mut rng: ChaCha8Rng) -> Self {
        let mut jitter = [[0.0; 2]; JOINTS];
        let mut depth = [0.0; JOINTS];
        for j in 0..JOINTS {
            jitter[j] = [normal(&mut rng), normal(&mut rng)];
            depth[j] = normal(&mut rng);
        }
        let depth_common = normal(&mut rng);
        DetectorNoise { cfg: cfg.clone(), rng, jitter, depth, depth_common, lifter: [[0.0; 3]; JOINTS], missing: false, swap_left: 0, swap_kind: SwapKind::All }
    }

    /// Draws this frame's errors and returns the observation, or `None` when the diver is out
    /// of view or the detector missed it. The random draws per frame are the same whatever the
    /// outcome, so the noise of later frames does not depend on visibility.
    pub fn observe(&mut self, camera: &PinholeCamera, truth_cam: &[[f64; 3]; JOINTS], occ: &[f64; JOINTS], in_view: bool) -> Option<Observation> {
        let c = &self.cfg;
        let rng = &mut self.rng;

        // Misses come in short bursts: a two-state Markov chain whose stationary miss rate is
        // `miss_prob` and whose burst continues with `miss_burst_continue`.
        let cont = c.miss_burst_continue;
        let start = c.miss_prob * (1.0 - cont) / (1.0 - c.miss_prob);
        let u_miss = unit(rng);
        self.missing = if self.missing { u_miss < cont } else { u_miss < start };

        let (u_swap, u_len, u_kind) = (unit(rng), unit(rng), unit(rng));
        if self.swap_left == 0 && u_swap < c.swap_prob {
            let (lo, hi) = c.swap_frames;
            self.swap_left = lo + ((f64::from(hi - lo + 1)) * u_len).floor().min(f64::from(hi - lo)) as u32;
            self.swap_kind = if u_kind < 0.5 {
                SwapKind::All
            } else if u_kind < 0.8 {
                SwapKind::Legs
            } else {
                SwapKind::Arms
            };
        }
        let swap = (self.swap_left > 0).then_some(self.swap_kind);
        self.swap_left = self.swap_left.saturating_sub(1);

        let common = [c.common_jitter_px * normal(rng), c.common_jitter_px * normal(rng)];
        let rho_c = c.depth_common_correlation;
        self.depth_common = rho_c * self.depth_common + (1.0 - rho_c * rho_c).sqrt() * normal(rng);
        let depth_common = self.depth_common * c.depth_common_m;

        let rho = c.jitter_correlation;
        let rho_d = c.depth_correlation;
        let w = (1.0 - rho * rho).sqrt();
        let w_d = (1.0 - rho_d * rho_d).sqrt();
        let mut px = [[0.0f64; 2]; JOINTS];
        let mut conf = [0.0f64; JOINTS];
        let mut lifted = [[0.0f64; 3]; JOINTS];
        for j in 0..JOINTS {
            let s = &mut self.jitter[j];
            s[0] = rho * s[0] + w * normal(rng);
            s[1] = rho * s[1] + w * normal(rng);
            self.depth[j] = rho_d * self.depth[j] + w_d * normal(rng);
            let (u_out, out_angle, out_mag, u_out_conf) = (unit(rng), unit(rng), unit(rng), unit(rng));
            let (u_drop, u_drop_conf, conf_noise) = (unit(rng), unit(rng), normal(rng));

            // Occluded joints are localised worse as well as less confidently.
            let sigma = c.jitter_px[j] * (1.0 + c.occlusion_jitter_gain * occ[j]);
            let mut e = [sigma * s[0] + common[0], sigma * s[1] + common[1]];
            let mut cf = c.base_confidence[j] - c.occlusion_confidence_drop * occ[j] - 0.06 * s[0].hypot(s[1]) + c.confidence_sd * conf_noise;
            if u_out < c.outlier_prob {
                // Outliers jump to a wrong spot; detectors are often still fairly sure of them.
                let mag = c.outlier_px.0 + (c.outlier_px.1 - c.outlier_px.0) * out_mag;
                let a = std::f64::consts::TAU * out_angle;
                e[0] += mag * a.cos();
                e[1] += mag * a.sin();
                cf -= 0.25 * u_out_conf;
            }
            cf = cf.clamp(0.02, 0.99);
            if u_drop < c.drop_prob[j] * (1.0 + occ[j]) {
                cf = 0.02 + 0.26 * u_drop_conf;
            }

            let p = truth_cam[j];
            match camera.project(p) {
                Some(q) => {
                    let mut pix = [q[0] + e[0], q[1] + e[1]];
                    if !camera.in_view(pix) {
                        // Off-image joints: clipped to the border, barely trusted.
                        cf = cf.min(0.02 + 0.13 * u_drop_conf);
                        pix[0] = pix[0].clamp(0.0, f64::from(camera.width) - 1.0);
                        pix[1] = pix[1].clamp(0.0, f64::from(camera.height) - 1.0);
                    }
                    px[j] = pix;
                }
                None => {
                    px[j] = [0.0, 0.0];
                    cf = 0.0;
                }
            }
            conf[j] = cf;
            // The lifter turns this frame's pixel errors into lateral errors at the joint's
            // depth and adds its own slowly varying depth error. A temporal lifter (27-frame
            // receptive field) averages over frames, so what reaches its output is a smoothed
            // version of those errors: the paper's translational accelerations of a motionless
            // diver approach zero, which raw per-frame jitter would never allow.
            let z = p[2];
            let raw = [e[0] * z / camera.fx, e[1] * z / camera.fy, self.depth[j] * c.depth_error_m];
            let a = c.lifter_smoothing;
            let l = &mut self.lifter[j];
            for d in 0..3 {
                l[d] = a * l[d] + (1.0 - a) * raw[d];
            }
            lifted[j] = [p[0] + l[0], p[1] + l[1], z + l[2] + depth_common];
        }

        if !in_view || self.missing {
            return None;
        }
        let src = |i: usize| match swap {
            Some(kind) if kind.swaps(i) => MIRROR[i],
            _ => i,
        };
        let keypoints = (0..JOINTS)
            .map(|i| {
                let k = src(i);
                Keypoint2d { x: px[k][0] as f32, y: px[k][1] as f32, confidence: conf[k] as f32 }
            })
            .collect();
        let mut out_lifted = [[0.0; 3]; JOINTS];
        let mut out_conf = [0.0f32; JOINTS];
        for i in 0..JOINTS {
            out_lifted[i] = lifted[src(i)];
            out_conf[i] = conf[src(i)] as f32;
        }
        Some(Observation { keypoints, lifted: out_lifted, confidence: out_conf })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream_rng;
    use diverwatch_core::camera::paper_camera;

    fn body_at(z: f64) -> [[f64; 3]; JOINTS] {
        let mut p = [[0.0; 3]; JOINTS];
        for (j, q) in p.iter_mut().enumerate() {
            *q = [0.1 * (j as f64 - 6.0), 0.05 * j as f64 - 0.3, z];
        }
        p
    }

    #[test]
    fn jitter_is_larger_at_extremities_and_lifter_shares_it() {
        let cam = paper_camera();
        let cfg = NoiseConfig { outlier_prob: 0.0, swap_prob: 0.0, miss_prob: 0.0, lifter_smoothing: 0.0, ..NoiseConfig::default() };
        let mut noise = DetectorNoise::new(&cfg, stream_rng(11, 3));
        let truth = body_at(4.0);
        let occ = [0.0; JOINTS];
        let mut sq = [0.0; JOINTS];
        let n = 3000;
        for _ in 0..n {
            let o = noise.observe(&cam, &truth, &occ, true).expect("no misses configured");
            for j in 0..JOINTS {
                let q = cam.project(truth[j]).expect("in front");
                let (du, dv) = (f64::from(o.keypoints[j].x) - q[0], f64::from(o.keypoints[j].y) - q[1]);
                sq[j] += du * du + dv * dv;
                // Without smoothing the lifter's lateral error is the same pixel error, scaled
                // to metres at the joint's depth.
                let lx = (o.lifted[j][0] - truth[j][0]) * cam.fx / truth[j][2];
                let ly = (o.lifted[j][1] - truth[j][1]) * cam.fy / truth[j][2];
                assert!((lx - du).abs() < 1e-3 && (ly - dv).abs() < 1e-3, "{lx} vs {du}");
            }
        }
        let rms = |j: usize| (sq[j] / f64::from(n) / 2.0).sqrt();
        assert!(rms(joint::L_WRIST) > 1.5 * rms(joint::L_SHOULDER), "{} {}", rms(4), rms(0));
        // Per-axis rms ~ sqrt(sigma^2 + common^2).
        let expect = (cfg.jitter_px[0].powi(2) + cfg.common_jitter_px.powi(2)).sqrt();
        assert!((rms(joint::L_SHOULDER) - expect).abs() < 0.3, "{}", rms(0));
    }

    #[test]
    fn lifter_smooths_the_same_errors() {
        let cam = paper_camera();
        let truth = body_at(4.0);
        let occ = [0.0; JOINTS];
        // Same stream, with and without smoothing: the smoothed error is the filtered raw one.
        let base = NoiseConfig { miss_prob: 0.0, swap_prob: 0.0, depth_error_m: 0.0, depth_common_m: 0.0, ..NoiseConfig::default() };
        let raw_cfg = NoiseConfig { lifter_smoothing: 0.0, ..base.clone() };
        let mut raw = DetectorNoise::new(&raw_cfg, stream_rng(4, 3));
        let mut smooth = DetectorNoise::new(&base, stream_rng(4, 3));
        let a = base.lifter_smoothing;
        let mut filtered = 0.0;
        let (mut d2_raw, mut d2_smooth, mut prev) = (0.0, 0.0, [[0.0; 2]; 2]);
        for i in 0..2000 {
            let r = raw.observe(&cam, &truth, &occ, true).expect("no misses");
            let s = smooth.observe(&cam, &truth, &occ, true).expect("no misses");
            // Same 2D keypoints: the lifter's smoothing does not touch the detector output.
            assert_eq!(r.keypoints, s.keypoints);
            let (er, es) = (r.lifted[0][0] - truth[0][0], s.lifted[0][0] - truth[0][0]);
            filtered = a * filtered + (1.0 - a) * er;
            assert!((filtered - es).abs() < 1e-12);
            if i >= 2 {
                d2_raw += (er - 2.0 * prev[1][0] + prev[0][0]).powi(2);
                d2_smooth += (es - 2.0 * prev[1][1] + prev[0][1]).powi(2);
            }
            prev = [prev[1], [er, es]];
        }
        // Second differences (the pseudo-IMU) shrink by a large factor.
        assert!(d2_smooth < d2_raw / 10.0, "{d2_smooth} vs {d2_raw}");
    }

    #[test]
    fn occluded_side_gets_low_confidence() {
        let left = Vector3::new(0.0, 0.0, 1.0); // left side pointing away from the camera
        let occ = occlusion(&left, &Vector3::new(1.0, 0.0, 0.0), &Vector3::new(0.0, 0.0, 1.0));
        assert_eq!(occ[joint::L_KNEE], 1.0);
        assert_eq!(occ[joint::R_KNEE], 0.0);
        let cam = paper_camera();
        let mut noise = DetectorNoise::new(&NoiseConfig { miss_prob: 0.0, ..NoiseConfig::default() }, stream_rng(1, 1));
        let truth = body_at(4.0);
        let (mut l, mut r) = (0.0, 0.0);
        for _ in 0..500 {
            let o = noise.observe(&cam, &truth, &occ, true).expect("no misses");
            l += f64::from(o.confidence[joint::L_KNEE]);
            r += f64::from(o.confidence[joint::R_KNEE]);
        }
        // Occluded joints are reported, less confidently (and with more jitter).
        assert!(l / 500.0 < r / 500.0 - 0.1 && r / 500.0 > 0.7, "{l} {r}");
    }
}
