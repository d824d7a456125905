//! The diver's body: anthropometry, joint angles and forward kinematics of the 12 canonical
//! joints, and the four postures of the paper.
//!
//! Body frame B (origin at the mid-hip point): x anterior (the belly's direction), y to the
//! diver's left, z toward the head. A diver standing upright facing world +x has R_WB = I.

use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::rng::{normal, uniform};

/// Number of canonical joints.
pub const JOINTS: usize = 12;

/// Canonical joint indices (COCO body order, SPEC section 2).
pub mod joint {
    /// Left shoulder.
    pub const L_SHOULDER: usize = 0;
    /// Right shoulder.
    pub const R_SHOULDER: usize = 1;
    /// Left elbow.
    pub const L_ELBOW: usize = 2;
    /// Right elbow.
    pub const R_ELBOW: usize = 3;
    /// Left wrist.
    pub const L_WRIST: usize = 4;
    /// Right wrist.
    pub const R_WRIST: usize = 5;
    /// Left hip (the root of the lifter's output).
    pub const L_HIP: usize = 6;
    /// Right hip.
    pub const R_HIP: usize = 7;
    /// Left knee.
    pub const L_KNEE: usize = 8;
    /// Right knee.
    pub const R_KNEE: usize = 9;
    /// Left ankle.
    pub const L_ANKLE: usize = 10;
    /// Right ankle.
    pub const R_ANKLE: usize = 11;
}

/// Left/right partner of each joint (what a left/right swap exchanges).
pub const MIRROR: [usize; JOINTS] = [1, 0, 3, 2, 5, 4, 7, 6, 9, 8, 11, 10];

/// Whether joint `j` is on the diver's left side.
pub fn is_left(j: usize) -> bool {
    j.is_multiple_of(2)
}

/// Rigid bones (joint a, joint b) whose length never changes: shoulder width, hip width and
/// the eight limb segments. Shoulder-to-hip distances are not rigid (the spine bends).
pub const RIGID_BONES: [(usize, usize); 10] = [
    (joint::L_SHOULDER, joint::R_SHOULDER),
    (joint::L_HIP, joint::R_HIP),
    (joint::L_SHOULDER, joint::L_ELBOW),
    (joint::R_SHOULDER, joint::R_ELBOW),
    (joint::L_ELBOW, joint::L_WRIST),
    (joint::R_ELBOW, joint::R_WRIST),
    (joint::L_HIP, joint::L_KNEE),
    (joint::R_HIP, joint::R_KNEE),
    (joint::L_KNEE, joint::L_ANKLE),
    (joint::R_KNEE, joint::R_ANKLE),
];

/// Segment lengths of one diver, metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Anthropometry {
    /// Standing height.
    pub height_m: f64,
    /// Distance between the shoulder joints.
    pub shoulder_width_m: f64,
    /// Distance between the hip keypoints.
    pub hip_width_m: f64,
    /// Mid-hip to mid-shoulder, spine straight.
    pub trunk_m: f64,
    /// Shoulder to elbow.
    pub upper_arm_m: f64,
    /// Elbow to wrist.
    pub forearm_m: f64,
    /// Hip to knee.
    pub thigh_m: f64,
    /// Knee to ankle.
    pub shank_m: f64,
}

/// Mean segment lengths as fractions of height (Winter, Biomechanics and Motor Control of
/// Human Movement, segment-length diagram; hip width is the keypoint spacing detectors mark,
/// which lies between the joint centres and the trochanters).
const FRACTIONS: Fractions = Fractions { shoulder_width: 0.245, hip_width: 0.125, trunk: 0.288, upper_arm: 0.186, forearm: 0.146, thigh: 0.245, shank: 0.246 };

struct Fractions {
    shoulder_width: f64,
    hip_width: f64,
    trunk: f64,
    upper_arm: f64,
    forearm: f64,
    thigh: f64,
    shank: f64,
}

impl Anthropometry {
    /// The average body of the given height.
    pub fn from_height(height_m: f64) -> Self {
        let f = &FRACTIONS;
        Anthropometry {
            height_m,
            shoulder_width_m: f.shoulder_width * height_m,
            hip_width_m: f.hip_width * height_m,
            trunk_m: f.trunk * height_m,
            upper_arm_m: f.upper_arm * height_m,
            forearm_m: f.forearm * height_m,
            thigh_m: f.thigh * height_m,
            shank_m: f.shank * height_m,
        }
    }

    /// A random body: height uniform in `height_range_m`, each proportion scaled by
    /// `1 + N(0, proportion_sd)` clipped to +-2.5 sd, so that no two divers share a shape.
    pub(crate) fn sample(rng: &mut ChaCha8Rng, height_range_m: (f64, f64), proportion_sd: f64) -> Self {
        let h = uniform(rng, height_range_m);
        let mut a = Anthropometry::from_height(h);
        let mut jitter = |v: &mut f64| {
            let z = normal(rng).clamp(-2.5, 2.5);
            *v *= 1.0 + proportion_sd * z;
        };
        jitter(&mut a.shoulder_width_m);
        jitter(&mut a.hip_width_m);
        jitter(&mut a.trunk_m);
        jitter(&mut a.upper_arm_m);
        jitter(&mut a.forearm_m);
        jitter(&mut a.thigh_m);
        jitter(&mut a.shank_m);
        a
    }

    /// Length of each of [`RIGID_BONES`], in the same order.
    pub fn rigid_bone_lengths(&self) -> [f64; 10] {
        [
            self.shoulder_width_m,
            self.hip_width_m,
            self.upper_arm_m,
            self.upper_arm_m,
            self.forearm_m,
            self.forearm_m,
            self.thigh_m,
            self.thigh_m,
            self.shank_m,
            self.shank_m,
        ]
    }
}

/// Number of joint angles.
pub(crate) const ANGLES: usize = 15;

/// Joint-angle indices. Per side (left at `+0`, right at `+SIDE`): shoulder flexion (arm
/// raised forward, 0 = hanging along the trunk), shoulder abduction (outward), elbow flexion,
/// hip flexion (thigh forward toward the belly), hip abduction, knee flexion. Then the spine:
/// flexion (forward bend), lateral bend and axial twist. Radians.
pub(crate) mod ang {
    pub const SH_FLEX: usize = 0;
    pub const SH_ABD: usize = 1;
    pub const ELBOW: usize = 2;
    pub const HIP_FLEX: usize = 3;
    pub const HIP_ABD: usize = 4;
    pub const KNEE: usize = 5;
    /// Offset of the right side.
    pub const SIDE: usize = 6;
    pub const SPINE_FLEX: usize = 12;
    pub const SPINE_LAT: usize = 13;
    pub const SPINE_TWIST: usize = 14;
}

/// A full set of joint angles, radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Angles(pub [f64; ANGLES]);

impl Angles {
    /// All zero: standing, arms hanging, legs straight.
    pub fn zero() -> Self {
        Angles([0.0; ANGLES])
    }

    /// Sets a per-side angle for both sides (degrees in, radians stored).
    pub fn set_both_deg(&mut self, which: usize, deg: f64) {
        self.0[which] = deg.to_radians();
        self.0[which + ang::SIDE] = deg.to_radians();
    }

    /// Sets a per-side angle separately for left and right (degrees).
    pub fn set_lr_deg(&mut self, which: usize, left_deg: f64, right_deg: f64) {
        self.0[which] = left_deg.to_radians();
        self.0[which + ang::SIDE] = right_deg.to_radians();
    }

    /// `a + (b - a) s`, angle by angle.
    pub fn lerp(&self, other: &Angles, s: f64) -> Angles {
        let mut out = *self;
        for (o, b) in out.0.iter_mut().zip(other.0.iter()) {
            *o += (b - *o) * s;
        }
        out
    }
}

/// Direction of a limb segment in the body frame for flexion `flex` (toward +x) and abduction
/// `abd` (outward: +y on the left, -y on the right) starting from hanging down (-z).
fn limb_dir(flex: f64, abd: f64, left: bool) -> Vector3<f64> {
    let a = if left { abd } else { -abd };
    // Rx(a) * (sin flex, 0, -cos flex)
    Vector3::new(flex.sin(), a.sin() * flex.cos(), -a.cos() * flex.cos())
}

/// Joint positions in the body frame for a body and its joint angles.
pub(crate) fn body_frame_joints(body: &Anthropometry, q: &Angles) -> [Vector3<f64>; JOINTS] {
    let a = &q.0;
    let spine = Rotation3::from_euler_angles(a[ang::SPINE_LAT], a[ang::SPINE_FLEX], a[ang::SPINE_TWIST]);
    let mut out = [Vector3::zeros(); JOINTS];
    for left in [true, false] {
        let (s, o) = if left { (1.0, 0) } else { (-1.0, ang::SIDE) };
        let (sh, elb, wri, hip, knee, ank) = if left {
            (joint::L_SHOULDER, joint::L_ELBOW, joint::L_WRIST, joint::L_HIP, joint::L_KNEE, joint::L_ANKLE)
        } else {
            (joint::R_SHOULDER, joint::R_ELBOW, joint::R_WRIST, joint::R_HIP, joint::R_KNEE, joint::R_ANKLE)
        };
        // Arms hang from the shoulders, which ride on the bending spine.
        let p_sh = spine * Vector3::new(0.0, s * body.shoulder_width_m / 2.0, body.trunk_m);
        let upper = spine * limb_dir(a[o + ang::SH_FLEX], a[o + ang::SH_ABD], left);
        // Elbow flexion swings the forearm forward in the arm's plane.
        let fore = spine * limb_dir(a[o + ang::SH_FLEX] + a[o + ang::ELBOW], a[o + ang::SH_ABD], left);
        out[sh] = p_sh;
        out[elb] = p_sh + upper * body.upper_arm_m;
        out[wri] = out[elb] + fore * body.forearm_m;
        // Legs hang from the pelvis; knee flexion swings the shank backward.
        let p_hip = Vector3::new(0.0, s * body.hip_width_m / 2.0, 0.0);
        let thigh = limb_dir(a[o + ang::HIP_FLEX], a[o + ang::HIP_ABD], left);
        let shank = limb_dir(a[o + ang::HIP_FLEX] - a[o + ang::KNEE], a[o + ang::HIP_ABD], left);
        out[hip] = p_hip;
        out[knee] = p_hip + thigh * body.thigh_m;
        out[ank] = out[knee] + shank * body.shank_m;
    }
    out
}

/// The paper's four body postures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Posture {
    /// Horizontal, belly down: ordinary swimming.
    ProneDown,
    /// Horizontal, on the back.
    ProneUp,
    /// Vertical, head down.
    Inverted,
    /// Vertical, head up.
    Upright,
}

impl Posture {
    /// All four, in label order.
    pub const ALL: [Posture; 4] = [Posture::ProneDown, Posture::ProneUp, Posture::Inverted, Posture::Upright];

    /// Label string (`GroundTruthLabel::posture`).
    pub fn name(self) -> &'static str {
        match self {
            Posture::ProneDown => "prone_down",
            Posture::ProneUp => "prone_up",
            Posture::Inverted => "inverted",
            Posture::Upright => "upright",
        }
    }

    /// Body-to-world rotation for a diver heading along world +x (heading 0). Horizontal
    /// postures point the head along the heading; vertical ones face (belly) the heading.
    pub(crate) fn base_rotation(self) -> UnitQuaternion<f64> {
        // Columns: where body x (anterior), y (left), z (head) point in the world.
        let cols = match self {
            Posture::Upright => [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            Posture::ProneDown => [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]],
            Posture::ProneUp => [[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]],
            Posture::Inverted => [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
        };
        let m = nalgebra::Matrix3::from_columns(&[Vector3::from(cols[0]), Vector3::from(cols[1]), Vector3::from(cols[2])]);
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
    }
}

/// Moves `q` toward `target` by fraction `s` along the shortest arc. Falls back to a
/// normalised linear blend where slerp is undefined (exactly opposite orientations, as in a
/// roll from prone_down to prone_up), so that nothing can panic.
pub(crate) fn slerp_toward(q: &UnitQuaternion<f64>, target: &UnitQuaternion<f64>, s: f64) -> UnitQuaternion<f64> {
    let s = s.clamp(0.0, 1.0);
    match q.try_slerp(target, s, 1e-9) {
        Some(r) => r,
        None => {
            let blended = q.into_inner() * (1.0 - s) + target.into_inner() * s;
            if blended.norm() > 1e-9 { UnitQuaternion::new_normalize(blended) } else { *target }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream_rng;

    #[test]
    fn neutral_pose_is_a_standing_person() {
        let body = Anthropometry::from_height(1.8);
        let j = body_frame_joints(&body, &Angles::zero());
        // Head up: shoulders above hips; ankles below; left joints at +y.
        assert!(j[joint::L_SHOULDER].z > 0.5 && j[joint::L_ANKLE].z < -0.8);
        assert!(j[joint::L_HIP].y > 0.0 && j[joint::R_HIP].y < 0.0);
        // Legs straight: hip to ankle = thigh + shank.
        let leg = (j[joint::L_ANKLE] - j[joint::L_HIP]).norm();
        assert!((leg - body.thigh_m - body.shank_m).abs() < 1e-12);
    }

    #[test]
    fn bones_keep_their_length_for_any_angles() {
        let mut rng = stream_rng(3, 0);
        let body = Anthropometry::sample(&mut rng, (1.55, 1.95), 0.03);
        let lengths = body.rigid_bone_lengths();
        for _ in 0..200 {
            let mut q = Angles::zero();
            for a in q.0.iter_mut() {
                *a = normal(&mut rng) * 1.5;
            }
            let j = body_frame_joints(&body, &q);
            for ((a, b), l) in RIGID_BONES.iter().zip(lengths) {
                assert!(((j[*a] - j[*b]).norm() - l).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn flexion_moves_limbs_forward() {
        let body = Anthropometry::from_height(1.7);
        let mut q = Angles::zero();
        q.set_both_deg(ang::HIP_FLEX, 90.0);
        q.set_both_deg(ang::SH_FLEX, 90.0);
        let j = body_frame_joints(&body, &q);
        assert!((j[joint::L_KNEE].x - body.thigh_m).abs() < 1e-9);
        assert!((j[joint::R_ELBOW].x - body.upper_arm_m).abs() < 1e-9);
        // Knee flexion bends the shank back (toward -x relative to the thigh direction).
        q.set_both_deg(ang::KNEE, 90.0);
        let j = body_frame_joints(&body, &q);
        assert!(j[joint::L_ANKLE].z < j[joint::L_KNEE].z - 0.9 * body.shank_m);
    }

    #[test]
    fn posture_rotations_are_proper() {
        for p in Posture::ALL {
            let r = p.base_rotation().to_rotation_matrix();
            assert!((r.matrix().determinant() - 1.0).abs() < 1e-12, "{p:?}");
        }
        let head = Posture::ProneDown.base_rotation() * Vector3::z();
        let belly = Posture::ProneDown.base_rotation() * Vector3::x();
        assert!((head - Vector3::x()).norm() < 1e-12 && (belly + Vector3::z()).norm() < 1e-12);
        let up = Posture::ProneUp.base_rotation();
        let down = Posture::ProneDown.base_rotation();
        // Opposite orientations must not panic in the blend.
        let mid = slerp_toward(&down, &up, 0.5);
        assert!(mid.into_inner().norm().is_finite());
    }
}
