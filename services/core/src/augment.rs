//! Training-time augmentation (SPEC section 5; the reference had none): horizontal flip with
//! left/right swap, random rotation of a 3D pose sequence, keypoint jitter.

use crate::imu::Pose;
use crate::layout::{JOINTS, MIRROR};
use nalgebra::{Rotation3, Unit, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal, StandardNormal};

/// Mirrors 2D keypoints about the vertical centre line of an image `width` pixels wide and
/// swaps left and right joints, so a left wrist stays a left wrist of the mirrored person.
pub fn flip_2d(points: &[[f64; 2]; JOINTS], confidence: &[f32; JOINTS], width: f64) -> ([[f64; 2]; JOINTS], [f32; JOINTS]) {
    (std::array::from_fn(|j| [width - points[MIRROR[j]][0], points[MIRROR[j]][1]]), std::array::from_fn(|j| confidence[MIRROR[j]]))
}

/// Mirrors a 3D pose in the camera frame (x -> -x) and swaps left and right joints.
pub fn flip_3d(pose: &Pose) -> Pose {
    std::array::from_fn(|j| {
        let p = pose[MIRROR[j]];
        [-p[0], p[1], p[2]]
    })
}

/// A random rotation: uniform axis, angle uniform in [-max_angle, max_angle] radians.
pub fn random_rotation<R: Rng + ?Sized>(rng: &mut R, max_angle: f64) -> Rotation3<f64> {
    let axis = Vector3::new(StandardNormal.sample(rng), StandardNormal.sample(rng), StandardNormal.sample(rng));
    let axis = Unit::try_new(axis, 1e-9).unwrap_or(Vector3::z_axis());
    Rotation3::from_axis_angle(&axis, rng.random_range(-max_angle..=max_angle))
}

/// Rotates every pose of a sequence by the same rotation (about the origin: the features are
/// root-relative, so the centre does not matter).
pub fn rotate_sequence(poses: &[Pose], rotation: &Rotation3<f64>) -> Vec<Pose> {
    poses.iter().map(|p| std::array::from_fn(|j| (rotation * Vector3::from(p[j])).into())).collect()
}

/// Adds independent Gaussian noise of standard deviation `sigma` to every coordinate.
pub fn jitter<R: Rng + ?Sized, const D: usize>(points: &mut [[f64; D]], sigma: f64, rng: &mut R) {
    let Ok(normal) = Normal::new(0.0, sigma.abs()) else { return };
    for p in points.iter_mut() {
        for c in p.iter_mut() {
            *c += normal.sample(rng);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imu::{self, FeatureLayout};
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn arb_pose() -> impl Strategy<Value = Pose> {
        prop::array::uniform12(prop::array::uniform3(-3.0f64..3.0))
    }

    proptest! {
        #[test]
        fn flipping_twice_is_the_identity(pose in arb_pose(), pts in prop::array::uniform12(prop::array::uniform2(0.0f64..640.0))) {
            prop_assert_eq!(flip_3d(&flip_3d(&pose)), pose);
            let conf: [f32; JOINTS] = std::array::from_fn(|j| j as f32 / 12.0);
            let (p1, c1) = flip_2d(&pts, &conf, 640.0);
            let (p2, c2) = flip_2d(&p1, &c1, 640.0);
            for j in 0..JOINTS {
                prop_assert!((p2[j][0] - pts[j][0]).abs() < 1e-9 && p2[j][1] == pts[j][1]);
            }
            prop_assert_eq!(c2, conf);
        }

        #[test]
        fn random_rotations_are_proper_and_bounded(seed in any::<u64>(), max in 0.0f64..3.1) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let r = random_rotation(&mut rng, max);
            prop_assert!((r.matrix().determinant() - 1.0).abs() < 1e-9);
            prop_assert!(r.angle() <= max + 1e-9);
        }
    }

    #[test]
    fn flip_swaps_sides_and_mirrors_x() {
        let mut pose = [[0.0; 3]; JOINTS];
        pose[4] = [0.3, 0.1, 4.0]; // left wrist
        let f = flip_3d(&pose);
        assert_eq!(f[5], [-0.3, 0.1, 4.0]);
        assert_eq!(f[4], [0.0, 0.0, 0.0]);
    }

    #[test]
    fn rotating_a_sequence_leaves_the_rotational_channels_unchanged() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let base: Pose = [
            [0.2, -0.5, 4.0],
            [-0.2, -0.5, 4.0],
            [0.25, -0.2, 4.0],
            [-0.25, -0.2, 4.0],
            [0.28, 0.05, 3.9],
            [-0.28, 0.05, 4.0],
            [0.12, 0.0, 4.0],
            [-0.12, 0.0, 4.0],
            [0.13, 0.45, 4.0],
            [-0.13, 0.45, 4.0],
            [0.14, 0.9, 4.0],
            [-0.14, 0.9, 4.0],
        ];
        let seq: Vec<Pose> = (0..12)
            .map(|i| {
                let mut p = base;
                jitter(&mut p, 0.02, &mut rng);
                let _ = i;
                p
            })
            .collect();
        let r = random_rotation(&mut rng, 1.0);
        let a = imu::window(&seq, 0.1, FeatureLayout::Rot).unwrap();
        let b = imu::window(&rotate_sequence(&seq, &r), 0.1, FeatureLayout::Rot).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-3 * (1.0 + x.abs()), "{x} {y}");
        }
    }
}
