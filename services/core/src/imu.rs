//! The pseudo-IMU (SPEC section 5): joint accelerations from a sequence of 3D poses.
//!
//! A window of N steps is computed from N + 2 uniformly spaced poses, so the second
//! derivative needs no padding at the window's ends (the reference padded, putting spikes
//! there). Translational channels are left-hip-relative central second differences;
//! rotational ones are the second derivative of the body frame's orientation, taken through
//! the SO(3) log map of frame-to-frame increments so that nothing wraps.

use crate::layout::{CANONICAL_NAMES, JOINTS, ROOT, joint};
pub use diverwatch_proto::FeatureLayout;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use thiserror::Error;

/// One 3D pose: the 12 canonical joints, metres.
pub type Pose = [[f64; 3]; JOINTS];

/// Translational channels: every joint but the root, x/y/z each.
pub const TRANS_CHANNELS: usize = (JOINTS - 1) * 3;
/// Rotational channels: angular acceleration about the body x, y and z axes.
pub const ROT_CHANNELS: usize = 3;
/// Posture channels (layout `cues`): every joint but the root, relative to it, in the body frame.
pub const POSTURE_CHANNELS: usize = (JOINTS - 1) * 3;
/// The joints whose posture the lean layout `limbs` keeps: the four limb ends.
pub const LIMB_ENDS: [usize; 4] = [joint::LEFT_WRIST, joint::RIGHT_WRIST, joint::LEFT_ANKLE, joint::RIGHT_ANKLE];

/// The spans, in grid steps, of layout `limbs_span`'s limb-end channels (0.5 and 1 s at 10 Hz).
/// Chosen by what the lifted poses keep of a kick (README, "The lifted motion by the diver's
/// range"): moving / still 1.18, 1.43, 1.66, 1.89, 2.32 over 1, 3, 5, 7, 10 steps at 3-5 m.
pub const LIMB_SPANS: [usize; 2] = [5, 10];
/// Limb-end span channels of layout `limbs_span`: one per span and limb end.
pub const SPAN_CHANNELS: usize = LIMB_SPANS.len() * LIMB_ENDS.len();

/// Poses before a window's first step that only its long-span channels read: a second
/// difference over S steps ending at a step's newest pose reaches 2 S poses back, S - 1 more
/// than the one-step difference does.
pub fn history_poses(layout: FeatureLayout) -> usize {
    match layout {
        FeatureLayout::LimbsSpan => 2 * (LIMB_SPANS[LIMB_SPANS.len() - 1] - 1),
        _ => 0,
    }
}

/// Poses a window of `n` steps in `layout` is computed from: `n + 2`, and the long-span
/// history where the layout has one.
pub fn poses_for_window(layout: FeatureLayout, n: usize) -> usize {
    n + 2 + history_poses(layout)
}

/// Where joint `j`'s x, y, z sit in a posture row (every joint but the root, in order).
fn posture_columns(j: usize) -> std::ops::Range<usize> {
    let c = if j < ROOT { j } else { j - 1 };
    3 * c..3 * c + 3
}

#[derive(Debug, Error, PartialEq)]
pub enum FeatureError {
    #[error("a pseudo-IMU window in this layout needs at least {need} poses, got {got}")]
    TooFewPoses { got: usize, need: usize },
    #[error("the sample spacing must be positive and finite, got {0}")]
    BadDt(f64),
    #[error("pose {pose} has a non-finite coordinate at joint {joint}")]
    NonFinite { pose: usize, joint: &'static str },
    #[error("pose {0} has a degenerate torso (shoulders and hips collinear or coincident): no body frame")]
    DegenerateTorso(usize),
}

/// Names of the channels of a layout, in order: `left_shoulder.x`, ..., `rot.x`, ...
pub fn channel_names(layout: FeatureLayout) -> Vec<String> {
    let trans = || (0..JOINTS).filter(|&j| j != ROOT).flat_map(|j| ["x", "y", "z"].map(move |a| format!("{}.{a}", CANONICAL_NAMES[j])));
    let rot = || ["rot.x", "rot.y", "rot.z"].map(String::from).into_iter();
    let posture = || trans().map(|c| format!("posture.{c}"));
    let limb_ends = || LIMB_ENDS.into_iter().flat_map(|j| ["x", "y", "z"].map(move |a| format!("posture.{}.{a}", CANONICAL_NAMES[j])));
    match layout {
        FeatureLayout::Trans => trans().collect(),
        FeatureLayout::Rot => rot().collect(),
        FeatureLayout::Both => trans().chain(rot()).collect(),
        FeatureLayout::Cues => trans().chain(rot()).chain(posture()).collect(),
        FeatureLayout::Limbs => trans().chain(rot()).chain(limb_ends()).collect(),
        FeatureLayout::LimbsSpan => {
            let spans = LIMB_SPANS.into_iter().flat_map(|s| LIMB_ENDS.map(move |j| format!("span{s}.{}", CANONICAL_NAMES[j])));
            channel_names(FeatureLayout::Limbs).into_iter().chain(spans).collect()
        }
    }
}

/// Orthonormal body frame of a pose: the columns are the body x, y, z axes expressed in the
/// pose's coordinates. z is the mean torso normal, y points from the torso centre to the hip
/// midpoint, and z is re-orthogonalised against y (the two are not orthogonal as computed).
pub fn body_frame(pose: &Pose) -> Option<Rotation3<f64>> {
    let p = |j: usize| Vector3::from(pose[j]);
    let (ls, rs, lh, rh) = (p(joint::LEFT_SHOULDER), p(joint::RIGHT_SHOULDER), p(joint::LEFT_HIP), p(joint::RIGHT_HIP));
    let origin = (ls + rs + lh + rh) / 4.0;
    let n1 = (ls - rh).cross(&(rs - rh));
    let n2 = (ls - lh).cross(&(rs - lh));
    let z = ((n1 + n2) / 2.0).try_normalize(1e-12)?;
    let y = ((lh + rh) / 2.0 - origin).try_normalize(1e-12)?;
    let z = (z - y * z.dot(&y)).try_normalize(1e-9)?;
    let x = y.cross(&z);
    Some(Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z])))
}

/// SO(3) log map: the rotation vector (axis times angle) of a rotation.
fn log_map(r: &Rotation3<f64>) -> Vector3<f64> {
    // Through the quaternion: numerically sound near 0 and near pi.
    UnitQuaternion::from_rotation_matrix(r).scaled_axis()
}

fn validate(poses: &[Pose], dt: f64) -> Result<(), FeatureError> {
    if poses.len() < 3 {
        return Err(FeatureError::TooFewPoses { got: poses.len(), need: 3 });
    }
    if !(dt.is_finite() && dt > 0.0) {
        return Err(FeatureError::BadDt(dt));
    }
    for (i, pose) in poses.iter().enumerate() {
        if let Some(j) = pose.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(FeatureError::NonFinite { pose: i, joint: CANONICAL_NAMES[j] });
        }
    }
    Ok(())
}

/// Translational accelerations, `poses.len() - 2` rows of 33 channels, joint-major
/// `[j.x, j.y, j.z]` over the joints other than the left hip.
pub fn translational(poses: &[Pose], dt: f64) -> Result<Vec<[f64; TRANS_CHANNELS]>, FeatureError> {
    validate(poses, dt)?;
    let rel = |pose: &Pose, j: usize, a: usize| pose[j][a] - pose[ROOT][a];
    let inv_dt2 = 1.0 / (dt * dt);
    Ok(poses
        .windows(3)
        .map(|w| {
            let mut row = [0.0; TRANS_CHANNELS];
            let mut c = 0;
            for j in (0..JOINTS).filter(|&j| j != ROOT) {
                for a in 0..3 {
                    row[c] = (rel(&w[2], j, a) - 2.0 * rel(&w[1], j, a) + rel(&w[0], j, a)) * inv_dt2;
                    c += 1;
                }
            }
            row
        })
        .collect())
}

/// Rotational accelerations, `poses.len() - 2` rows of 3 channels: about the body x, y, z axes.
///
/// The increment R_k^T R_{k+1} is expressed in body frame k; its rotation axis is the same
/// vector in frame k + 1 (a rotation leaves its own axis fixed), so consecutive increments
/// can be differenced directly.
pub fn rotational(poses: &[Pose], dt: f64) -> Result<Vec<[f64; ROT_CHANNELS]>, FeatureError> {
    validate(poses, dt)?;
    let frames = poses.iter().enumerate().map(|(i, p)| body_frame(p).ok_or(FeatureError::DegenerateTorso(i))).collect::<Result<Vec<_>, _>>()?;
    let rates: Vec<Vector3<f64>> = frames.windows(2).map(|w| log_map(&(w[0].inverse() * w[1])) / dt).collect();
    Ok(rates
        .windows(2)
        .map(|w| {
            let a = (w[1] - w[0]) / dt;
            [a.x, a.y, a.z]
        })
        .collect())
}

/// Posture, `poses.len() - 2` rows of 33 channels aligned with the accelerations (the middle
/// pose of each step's three): every joint but the left hip, relative to it, in the body frame
/// of that pose. Metres; unlike the accelerations it does not amplify position noise by 1/dt^2.
pub fn posture(poses: &[Pose], dt: f64) -> Result<Vec<[f64; POSTURE_CHANNELS]>, FeatureError> {
    validate(poses, dt)?;
    poses[1..poses.len() - 1]
        .iter()
        .enumerate()
        .map(|(i, pose)| {
            let frame = body_frame(pose).ok_or(FeatureError::DegenerateTorso(i + 1))?;
            let root = Vector3::from(pose[ROOT]);
            let mut row = [0.0; POSTURE_CHANNELS];
            for (c, j) in (0..JOINTS).filter(|&j| j != ROOT).enumerate() {
                let local = frame.inverse() * (Vector3::from(pose[j]) - root);
                row[3 * c..3 * c + 3].copy_from_slice(local.as_slice());
            }
            Ok(row)
        })
        .collect()
}

/// How far each limb end moves over the spans of [`LIMB_SPANS`], `poses.len() - 2 -
/// history_poses(LimbsSpan)` rows of [`SPAN_CHANNELS`], span-major: the norm of the
/// left-hip-relative second difference over S steps, divided by (S dt)^2. Row r's differences
/// end at the newest pose of its step (pose `history + r + 2`), so no row reads a pose after
/// its step's: the long spans lag (their centre is S - 1 steps back) instead of waiting.
pub fn limb_spans(poses: &[Pose], dt: f64) -> Result<Vec<[f64; SPAN_CHANNELS]>, FeatureError> {
    let history = history_poses(FeatureLayout::LimbsSpan);
    if poses.len() < history + 3 {
        return Err(FeatureError::TooFewPoses { got: poses.len(), need: history + 3 });
    }
    validate(poses, dt)?;
    let rel = |pose: &Pose, j: usize| Vector3::from(pose[j]) - Vector3::from(pose[ROOT]);
    Ok((history + 2..poses.len())
        .map(|newest| {
            let mut row = [0.0; SPAN_CHANNELS];
            for (k, &span) in LIMB_SPANS.iter().enumerate() {
                let scale = 1.0 / (span as f64 * dt).powi(2);
                for (e, &j) in LIMB_ENDS.iter().enumerate() {
                    let d = rel(&poses[newest], j) - 2.0 * rel(&poses[newest - span], j) + rel(&poses[newest - 2 * span], j);
                    row[k * LIMB_ENDS.len() + e] = d.norm() * scale;
                }
            }
            row
        })
        .collect())
}

/// A pseudo-IMU window of `poses.len() - 2 - history_poses(layout)` steps in the given
/// layout, time-major.
pub fn window(poses: &[Pose], dt: f64, layout: FeatureLayout) -> Result<Vec<f32>, FeatureError> {
    let steps = poses.len().saturating_sub(2 + history_poses(layout));
    let mut out = Vec::with_capacity(steps * layout.channels());
    match layout {
        FeatureLayout::Trans => {
            for row in translational(poses, dt)? {
                out.extend(row.iter().map(|&v| v as f32));
            }
        }
        FeatureLayout::Rot => {
            for row in rotational(poses, dt)? {
                out.extend(row.iter().map(|&v| v as f32));
            }
        }
        FeatureLayout::Both => {
            let trans = translational(poses, dt)?;
            let rot = rotational(poses, dt)?;
            for (t, r) in trans.iter().zip(&rot) {
                out.extend(t.iter().chain(r).map(|&v| v as f32));
            }
        }
        FeatureLayout::Cues => {
            let trans = translational(poses, dt)?;
            let rot = rotational(poses, dt)?;
            let posture = posture(poses, dt)?;
            for ((t, r), p) in trans.iter().zip(&rot).zip(&posture) {
                out.extend(t.iter().chain(r).chain(p).map(|&v| v as f32));
            }
        }
        FeatureLayout::Limbs => {
            let trans = translational(poses, dt)?;
            let rot = rotational(poses, dt)?;
            let posture = posture(poses, dt)?;
            for ((t, r), p) in trans.iter().zip(&rot).zip(&posture) {
                let ends = LIMB_ENDS.iter().flat_map(|&j| &p[posture_columns(j)]);
                out.extend(t.iter().chain(r).chain(ends).map(|&v| v as f32));
            }
        }
        FeatureLayout::LimbsSpan => {
            let spans = limb_spans(poses, dt)?;
            let history = history_poses(layout);
            // The `limbs` block reads the same poses as every other layout: the newest n + 2.
            let limbs = window(&poses[history..], dt, FeatureLayout::Limbs).map_err(|e| match e {
                FeatureError::DegenerateTorso(i) => FeatureError::DegenerateTorso(i + history),
                other => other,
            })?;
            for (l, s) in limbs.chunks_exact(FeatureLayout::Limbs.channels()).zip(&spans) {
                out.extend_from_slice(l);
                out.extend(s.iter().map(|&v| v as f32));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DT: f64 = 0.1;

    /// A standing person, camera frame (x right, y down, z forward), metres.
    fn body() -> Pose {
        [
            [0.20, -0.50, 4.0],
            [-0.20, -0.50, 4.02],
            [0.25, -0.20, 4.0],
            [-0.25, -0.20, 4.01],
            [0.28, 0.05, 3.95],
            [-0.28, 0.05, 3.97],
            [0.12, 0.0, 4.0],
            [-0.12, 0.0, 4.0],
            [0.13, 0.45, 4.02],
            [-0.13, 0.45, 3.99],
            [0.14, 0.90, 4.05],
            [-0.14, 0.90, 4.0],
        ]
    }

    fn map_pose(p: &Pose, f: impl Fn(Vector3<f64>) -> Vector3<f64>) -> Pose {
        std::array::from_fn(|j| f(Vector3::from(p[j])).into())
    }

    #[test]
    fn constant_joint_acceleration_gives_exactly_that_acceleration() {
        // The right wrist accelerates at a = (0.3, -1.2, 2.5) m/s^2 relative to the body,
        // which itself moves at constant velocity.
        let a = Vector3::new(0.3, -1.2, 2.5);
        let v_body = Vector3::new(0.4, 0.1, -0.2);
        let poses: Vec<Pose> = (0..52)
            .map(|i| {
                let t = i as f64 * DT;
                let mut p = map_pose(&body(), |x| x + v_body * t);
                let w = Vector3::from(p[5]) + Vector3::new(0.05, 0.0, 0.0) * t + a * (0.5 * t * t);
                p[5] = w.into();
                p
            })
            .collect();
        let rows = translational(&poses, DT).unwrap();
        assert_eq!(rows.len(), 50);
        // Right wrist is canonical joint 5; with the root (6) dropped it is channels 15..18.
        for row in &rows {
            for (c, v) in row.iter().enumerate() {
                let expected = if (15..18).contains(&c) { a[c - 15] } else { 0.0 };
                assert!((v - expected).abs() < 1e-9, "channel {c}: {v} vs {expected}");
            }
        }
    }

    #[test]
    fn constant_angular_acceleration_about_a_body_axis_shows_on_that_channel_only() {
        let f0 = body_frame(&body()).unwrap();
        let centre = Vector3::from(body()[6]);
        for (axis_index, axis) in [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()].into_iter().enumerate() {
            let alpha = 0.8; // rad/s^2
            let omega0 = 0.2; // rad/s
            let poses: Vec<Pose> = (0..52)
                .map(|i| {
                    let t = i as f64 * DT;
                    let theta = omega0 * t + 0.5 * alpha * t * t;
                    // Rotation about the body axis, expressed in camera coordinates.
                    let q = f0 * Rotation3::from_axis_angle(&axis, theta) * f0.inverse();
                    map_pose(&body(), |x| q * (x - centre) + centre + Vector3::new(0.1, 0.0, 0.2) * t)
                })
                .collect();
            let rows = rotational(&poses, DT).unwrap();
            assert_eq!(rows.len(), 50);
            for row in &rows {
                for (c, v) in row.iter().enumerate() {
                    let expected = if c == axis_index { alpha } else { 0.0 };
                    assert!((v - expected).abs() < 1e-6, "axis {axis_index} channel {c}: {v}");
                }
            }
        }
    }

    #[test]
    fn rotation_through_pi_does_not_wrap() {
        // Constant angular velocity of 3 rad/s about body z: angles pass +-pi many times.
        let f0 = body_frame(&body()).unwrap();
        let poses: Vec<Pose> = (0..52)
            .map(|i| {
                let q = f0 * Rotation3::from_axis_angle(&Vector3::z_axis(), 3.0 * i as f64 * DT) * f0.inverse();
                map_pose(&body(), |x| q * x)
            })
            .collect();
        for row in rotational(&poses, DT).unwrap() {
            assert!(row.iter().all(|v| v.abs() < 1e-6), "{row:?}");
        }
    }

    #[test]
    fn body_frame_is_orthonormal_and_right_handed() {
        let r = body_frame(&body()).unwrap();
        let m = r.matrix();
        assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-12);
        assert!((m.determinant() - 1.0).abs() < 1e-12);
        // y points from the torso centre towards the hips: down in the camera frame.
        assert!(m[(1, 1)] > 0.9);
    }

    #[test]
    fn windows_have_n_rows_and_layout_width_and_reject_bad_input() {
        let poses = vec![body(); 52];
        assert_eq!(window(&poses, DT, FeatureLayout::Trans).unwrap().len(), 50 * 33);
        assert_eq!(window(&poses, DT, FeatureLayout::Rot).unwrap().len(), 50 * 3);
        assert_eq!(window(&poses, DT, FeatureLayout::Both).unwrap().len(), 50 * 36);
        assert_eq!(channel_names(FeatureLayout::Both).len(), 36);
        assert_eq!(channel_names(FeatureLayout::Trans)[0], "left_shoulder.x");
        assert_eq!(window(&poses[..2], DT, FeatureLayout::Trans), Err(FeatureError::TooFewPoses { got: 2, need: 3 }));
        assert_eq!(window(&poses[..20], DT, FeatureLayout::LimbsSpan), Err(FeatureError::TooFewPoses { got: 20, need: 21 }));
        assert_eq!(window(&poses, 0.0, FeatureLayout::Trans), Err(FeatureError::BadDt(0.0)));
        let mut nan = poses.clone();
        nan[7][4][1] = f64::NAN;
        assert_eq!(window(&nan, DT, FeatureLayout::Trans), Err(FeatureError::NonFinite { pose: 7, joint: "left_wrist" }));
        let mut flat = poses.clone();
        flat[3] = [[0.0; 3]; JOINTS];
        assert_eq!(window(&flat, DT, FeatureLayout::Rot), Err(FeatureError::DegenerateTorso(3)));
    }

    #[test]
    fn cues_hold_both_then_the_body_frame_posture() {
        let poses: Vec<Pose> = (0..52).map(|i| map_pose(&body(), |x| x + Vector3::new(0.01 * i as f64, 0.0, 0.0))).collect();
        let cues = window(&poses, DT, FeatureLayout::Cues).unwrap();
        let both = window(&poses, DT, FeatureLayout::Both).unwrap();
        assert_eq!(cues.len(), 50 * 69);
        assert_eq!(channel_names(FeatureLayout::Cues).len(), 69);
        assert_eq!(channel_names(FeatureLayout::Cues)[36], "posture.left_shoulder.x");
        let range = FeatureLayout::Both.range_in(FeatureLayout::Cues).unwrap();
        for (step, b) in both.chunks(36).enumerate() {
            assert_eq!(&cues[step * 69 + range.start..step * 69 + range.end], b);
        }
        // The right hip of the standing body sits 0.3 m from the left hip along the body's -x
        // or +x axis, at no height or depth in the body frame.
        let frame = body_frame(&body()).unwrap();
        let expected = frame.inverse() * (Vector3::from(body()[joint::RIGHT_HIP]) - Vector3::from(body()[ROOT]));
        let rows = posture(&poses, DT).unwrap();
        let c = 3 * (joint::RIGHT_HIP - 1);
        for row in &rows {
            assert!((Vector3::new(row[c], row[c + 1], row[c + 2]) - expected).norm() < 1e-9);
        }
        assert!((expected.norm() - (Vector3::from(body()[joint::RIGHT_HIP]) - Vector3::from(body()[ROOT])).norm()).abs() < 1e-12);
        let mut flat = poses.clone();
        flat[3] = [[0.0; 3]; JOINTS];
        assert_eq!(posture(&flat, DT), Err(FeatureError::DegenerateTorso(3)));
    }

    #[test]
    fn limbs_hold_both_then_the_posture_of_the_wrists_and_ankles_as_cues_has_it() {
        let poses: Vec<Pose> = (0..52)
            .map(|i| {
                let mut p = map_pose(&body(), |x| x + Vector3::new(0.01 * i as f64, 0.0, 0.0));
                p[joint::RIGHT_WRIST][1] += 0.02 * (i as f64 * 0.7).sin();
                p
            })
            .collect();
        let limbs = window(&poses, DT, FeatureLayout::Limbs).unwrap();
        let cues = window(&poses, DT, FeatureLayout::Cues).unwrap();
        let names = channel_names(FeatureLayout::Limbs);
        let cue_names = channel_names(FeatureLayout::Cues);
        assert_eq!(limbs.len(), 50 * 48);
        assert_eq!(names.len(), 48);
        assert_eq!(names[36], "posture.left_wrist.x");
        assert_eq!(names[47], "posture.right_ankle.z");
        // Every limbs channel is the cues channel of the same name, sample for sample.
        for (c, name) in names.iter().enumerate() {
            let k = cue_names.iter().position(|n| n == name).unwrap();
            for step in 0..50 {
                assert_eq!(limbs[step * 48 + c], cues[step * 69 + k], "{name} at step {step}");
            }
        }
        assert_eq!(FeatureLayout::Both.range_in(FeatureLayout::Limbs), Some(0..36));
        assert_eq!(FeatureLayout::Limbs.range_in(FeatureLayout::Cues), None);
    }

    #[test]
    fn limbs_span_holds_limbs_then_each_limb_end_s_acceleration_over_5_and_10_steps() {
        // The body glides at constant velocity; the right wrist accelerates at 2 m/s^2 along y.
        let a = 2.0;
        let poses: Vec<Pose> = (0..70)
            .map(|i| {
                let t = i as f64 * DT;
                let mut p = map_pose(&body(), |x| x + Vector3::new(0.3 * t, 0.0, 0.1 * t));
                p[joint::RIGHT_WRIST][1] += 0.5 * a * t * t;
                p
            })
            .collect();
        assert_eq!(poses_for_window(FeatureLayout::LimbsSpan, 50), 70);
        let span = window(&poses, DT, FeatureLayout::LimbsSpan).unwrap();
        let names = channel_names(FeatureLayout::LimbsSpan);
        assert_eq!(span.len(), 50 * 56);
        assert_eq!((names[49].as_str(), names[55].as_str()), ("span5.right_wrist", "span10.right_ankle"));
        // The limbs block is the limbs window of the newest 52 poses, sample for sample.
        let limbs = window(&poses[18..], DT, FeatureLayout::Limbs).unwrap();
        for step in 0..50 {
            assert_eq!(&span[step * 56..step * 56 + 48], &limbs[step * 48..step * 48 + 48], "step {step}");
            for c in 48..56 {
                let want = if names[c].ends_with("right_wrist") { a } else { 0.0 };
                assert!((f64::from(span[step * 56 + c]) - want).abs() < 1e-4, "{} at step {step}: {}", names[c], span[step * 56 + c]);
            }
        }
        // Causal: a kick in the newest pose moves only the newest step.
        let mut kicked = poses.clone();
        kicked[69][joint::LEFT_ANKLE][0] += 0.5;
        let after = window(&kicked, DT, FeatureLayout::LimbsSpan).unwrap();
        assert_eq!(&after[..49 * 56], &span[..49 * 56]);
        assert!(after[49 * 56 + 50] > span[49 * 56 + 50] + 1.0);
        // A degenerate torso is named by its place in the whole sequence.
        let mut flat = poses.clone();
        flat[20] = [[0.0; 3]; JOINTS];
        assert_eq!(window(&flat, DT, FeatureLayout::LimbsSpan), Err(FeatureError::DegenerateTorso(20)));
    }

    #[test]
    fn layouts_nest_in_blocks() {
        use FeatureLayout::*;
        assert_eq!(Trans.range_in(Cues), Some(0..33));
        assert_eq!(Rot.range_in(Both), Some(33..36));
        assert_eq!(Cues.range_in(Both), None);
        assert_eq!(Trans.range_in(Rot), None);
        assert_eq!(Limbs.range_in(LimbsSpan), Some(0..48));
        assert_eq!(LimbsSpan.range_in(Limbs), None);
        for l in FeatureLayout::ALL {
            assert_eq!(l.range_in(l), Some(0..l.channels()));
            assert_eq!(channel_names(l).len(), l.channels());
            assert_eq!(l.name().parse::<FeatureLayout>(), Ok(l));
        }
    }

    fn arb_sequence() -> impl Strategy<Value = Vec<Pose>> {
        // A random but smooth motion: each joint follows its own quadratic plus a sinusoid.
        (prop::collection::vec(-1.0f64..1.0, JOINTS * 3 * 3), 0.2f64..2.0).prop_map(|(c, freq)| {
            (0..20)
                .map(|i| {
                    let t = i as f64 * DT;
                    let mut p = body();
                    for (j, joint) in p.iter_mut().enumerate() {
                        for (a, v) in joint.iter_mut().enumerate() {
                            let k = (j * 3 + a) * 3;
                            *v += 0.05 * c[k] * t + 0.02 * c[k + 1] * t * t + 0.03 * (c[k + 2] * 7.0 + freq * t).sin();
                        }
                    }
                    p
                })
                .collect()
        })
    }

    fn arb_rotation() -> impl Strategy<Value = Rotation3<f64>> {
        (-3.0f64..3.0, -3.0f64..3.0, -3.0f64..3.0).prop_map(|(a, b, c)| Rotation3::from_euler_angles(a, b, c))
    }

    proptest! {
        #[test]
        fn moving_the_whole_body_or_camera_at_constant_velocity_changes_nothing(
            poses in arb_sequence(),
            offset in prop::array::uniform3(-5.0f64..5.0),
            velocity in prop::array::uniform3(-2.0f64..2.0),
        ) {
            let moved: Vec<Pose> = poses.iter().enumerate().map(|(i, p)| {
                let d = Vector3::from(offset) + Vector3::from(velocity) * (i as f64 * DT);
                map_pose(p, |x| x + d)
            }).collect();
            let a = window(&poses, DT, FeatureLayout::Both).unwrap();
            let b = window(&moved, DT, FeatureLayout::Both).unwrap();
            for (x, y) in a.iter().zip(&b) {
                prop_assert!((x - y).abs() <= 1e-3 * (1.0 + x.abs()), "{x} vs {y}");
            }
        }

        #[test]
        fn a_global_rotation_rotates_translational_channels_and_leaves_rotational_ones(
            poses in arb_sequence(),
            r in arb_rotation(),
        ) {
            let rotated: Vec<Pose> = poses.iter().map(|p| map_pose(p, |x| r * x)).collect();
            let t0 = translational(&poses, DT).unwrap();
            let t1 = translational(&rotated, DT).unwrap();
            for (a, b) in t0.iter().zip(&t1) {
                for j in 0..JOINTS - 1 {
                    let va = r * Vector3::new(a[3 * j], a[3 * j + 1], a[3 * j + 2]);
                    let vb = Vector3::new(b[3 * j], b[3 * j + 1], b[3 * j + 2]);
                    prop_assert!((va - vb).norm() < 1e-7 * (1.0 + va.norm()));
                }
            }
            let r0 = rotational(&poses, DT).unwrap();
            let r1 = rotational(&rotated, DT).unwrap();
            for (a, b) in r0.iter().zip(&r1) {
                for c in 0..3 {
                    prop_assert!((a[c] - b[c]).abs() < 1e-6 * (1.0 + a[c].abs()), "{a:?} vs {b:?}");
                }
            }
        }

        #[test]
        fn posture_ignores_where_the_body_is_and_how_it_is_turned(
            poses in arb_sequence(),
            r in arb_rotation(),
            offset in prop::array::uniform3(-5.0f64..5.0),
        ) {
            let moved: Vec<Pose> = poses.iter().map(|p| map_pose(p, |x| r * x + Vector3::from(offset))).collect();
            let a = posture(&poses, DT).unwrap();
            let b = posture(&moved, DT).unwrap();
            for (x, y) in a.iter().flatten().zip(b.iter().flatten()) {
                prop_assert!((x - y).abs() < 1e-7, "{x} vs {y}");
            }
        }

        #[test]
        fn the_root_channel_is_never_emitted_and_every_value_is_finite(poses in arb_sequence()) {
            let w = window(&poses, DT, FeatureLayout::Both).unwrap();
            prop_assert_eq!(w.len(), (poses.len() - 2) * 36);
            prop_assert!(w.iter().all(|v| v.is_finite()));
        }
    }
}
