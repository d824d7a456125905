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
}
