//! Lifting errors: MPJPE (mean per-joint position error) of root-relative poses, raw and after
//! scale alignment (the "N-MPJPE" of Rhodin et al. 2018: each predicted pose scaled by the
//! least-squares factor onto its target). Averaged over the 11 joints other than the root (the
//! root is 0 in both by construction and would only dilute the mean).

use crate::{JOINTS, ROOT};
use serde::{Deserialize, Serialize};

/// Errors over a set of poses, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Mpjpe {
    /// Poses compared.
    pub poses: usize,
    /// Mean per-joint error, metres.
    pub raw_m: f64,
    /// Mean per-joint error after the per-pose least-squares scale, metres.
    pub aligned_m: f64,
}

impl Mpjpe {
    /// Errors of root-relative predictions against root-relative targets (`12 x 3` flat each).
    pub fn of<'a>(pred: &[[[f32; 3]; JOINTS]], targets: impl IntoIterator<Item = &'a [f32]>) -> Mpjpe {
        let (mut raw, mut aligned, mut n) = (0.0f64, 0.0f64, 0usize);
        for (p, t) in pred.iter().zip(targets) {
            let (r, a) = pose_errors(p, t);
            raw += r;
            aligned += a;
            n += 1;
        }
        let mean = |s: f64| if n == 0 { f64::NAN } else { s / n as f64 };
        Mpjpe { poses: n, raw_m: mean(raw), aligned_m: mean(aligned) }
    }
}

/// (raw, scale-aligned) mean error over the non-root joints of one pose.
pub fn pose_errors(pred: &[[f32; 3]; JOINTS], target: &[f32]) -> (f64, f64) {
    let g = |j: usize, d: usize| f64::from(target[3 * j + d]);
    let p = |j: usize, d: usize| f64::from(pred[j][d]);
    let (mut pg, mut pp) = (0.0, 0.0);
    for j in 0..JOINTS {
        for d in 0..3 {
            pg += p(j, d) * g(j, d);
            pp += p(j, d) * p(j, d);
        }
    }
    let s = if pp > 0.0 { pg / pp } else { 1.0 };
    let (mut raw, mut aligned) = (0.0, 0.0);
    for j in (0..JOINTS).filter(|&j| j != ROOT) {
        let dist = |k: f64| (0..3).map(|d| (k * p(j, d) - g(j, d)).powi(2)).sum::<f64>().sqrt();
        raw += dist(1.0);
        aligned += dist(s);
    }
    let joints = (JOINTS - 1) as f64;
    (raw / joints, aligned / joints)
}

/// Errors of the lifted motion, the quantity the pseudo-IMU reads (SPEC section 5: second
/// differences of root-relative positions), over triples of consecutive poses: per non-root joint
/// `|p[k-1] - 2 p[k] + p[k+1]| / dt^2`, of predictions, of targets and of their difference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotionError {
    /// Triples compared.
    pub triples: usize,
    /// Mean per-joint acceleration error, m/s^2.
    pub accel_error_ms2: f64,
    /// Mean per-joint acceleration of the predictions, m/s^2.
    pub predicted_accel_ms2: f64,
    /// Mean per-joint acceleration of the targets, m/s^2.
    pub true_accel_ms2: f64,
}

impl MotionError {
    /// Over predictions and targets in consecutive triples (`3i`, `3i + 1`, `3i + 2`), `dt_s`
    /// apart; a trailing incomplete triple is ignored.
    pub fn of(pred: &[[[f32; 3]; JOINTS]], targets: &[&[f32]], dt_s: f64) -> MotionError {
        let (mut err, mut pa, mut ta, mut n) = (0.0f64, 0.0f64, 0.0f64, 0usize);
        for (p, t) in pred.chunks_exact(3).zip(targets.chunks_exact(3)) {
            for j in (0..JOINTS).filter(|&j| j != ROOT) {
                let second = |v: &dyn Fn(usize, usize) -> f64| -> [f64; 3] { std::array::from_fn(|d| v(0, d) - 2.0 * v(1, d) + v(2, d)) };
                let ap = second(&|k, d| f64::from(p[k][j][d]));
                let at = second(&|k, d| f64::from(t[k][3 * j + d]));
                let norm = |a: [f64; 3]| a.iter().map(|v| v * v).sum::<f64>().sqrt();
                err += norm(std::array::from_fn(|d| ap[d] - at[d]));
                pa += norm(ap);
                ta += norm(at);
            }
            n += 1;
        }
        let mean = |s: f64| if n == 0 { f64::NAN } else { s / (n * (JOINTS - 1)) as f64 / (dt_s * dt_s) };
        MotionError { triples: n, accel_error_ms2: mean(err), predicted_accel_ms2: mean(pa), true_accel_ms2: mean(ta) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scaled_pose_has_raw_error_but_no_aligned_error() {
        let target: Vec<f32> = (0..JOINTS * 3).map(|k| if k / 3 == ROOT { 0.0 } else { (k % 5) as f32 * 0.1 + 0.05 }).collect();
        let pred: [[f32; 3]; JOINTS] = std::array::from_fn(|j| std::array::from_fn(|d| 0.5 * target[3 * j + d]));
        let (raw, aligned) = pose_errors(&pred, &target);
        assert!(raw > 0.01, "{raw}");
        assert!(aligned < 1e-6, "{aligned}");
        // A pose 1 cm off along x at every joint: 1 cm raw error.
        let off: [[f32; 3]; JOINTS] = std::array::from_fn(|j| [target[3 * j] + 0.01, target[3 * j + 1], target[3 * j + 2]]);
        assert!((pose_errors(&off, &target).0 - 0.01).abs() < 1e-6);
        let m = Mpjpe::of(&[pred, off], [target.as_slice(), target.as_slice()]);
        assert_eq!(m.poses, 2);
        assert!((m.raw_m - (raw + 0.01) / 2.0).abs() < 1e-6);
    }

    #[test]
    fn motion_error_is_the_second_difference_per_joint_over_dt_squared() {
        // Joint 3 (not the root) moves 0, 1 cm, 4 cm along z: second difference 2 cm, at
        // dt = 0.1 s an acceleration of 2 m/s^2 for one joint of 11.
        let still = [[0.0f32; 3]; JOINTS];
        let at = |z: f32| {
            let mut p = still;
            p[3][2] = z;
            p
        };
        let truth: Vec<Vec<f32>> = [0.0, 0.01, 0.04].iter().map(|&z| at(z).iter().flatten().copied().collect()).collect();
        let targets: Vec<&[f32]> = truth.iter().map(|t| t.as_slice()).collect();
        let m = MotionError::of(&[still, still, still], &targets, 0.1);
        assert_eq!(m.triples, 1);
        assert!((m.true_accel_ms2 - 2.0 / 11.0).abs() < 1e-6, "{m:?}");
        assert_eq!(m.predicted_accel_ms2, 0.0);
        assert!((m.accel_error_ms2 - 2.0 / 11.0).abs() < 1e-6);
        // The truth itself has no error; a constant velocity has no acceleration.
        let same = [at(0.0), at(0.01), at(0.04)];
        assert!(MotionError::of(&same, &targets, 0.1).accel_error_ms2 < 1e-6);
        let steady = [at(0.0), at(0.01), at(0.02)];
        assert!(MotionError::of(&steady, &targets, 0.1).predicted_accel_ms2 < 1e-6);
    }
}
