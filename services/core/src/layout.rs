//! Keypoint layouts as data: a named map from a detector's keypoint index to the canonical
//! 12 joints (SPEC section 2). Stages never hard-code a detector's indices.

use thiserror::Error;

/// Number of canonical joints.
pub const JOINTS: usize = 12;

/// Canonical joint names, COCO body order (COCO indices 5..16).
pub const CANONICAL_NAMES: [&str; JOINTS] = [
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
];

/// Canonical indices used by the features.
pub mod joint {
    pub const LEFT_SHOULDER: usize = 0;
    pub const RIGHT_SHOULDER: usize = 1;
    pub const LEFT_HIP: usize = 6;
    pub const RIGHT_HIP: usize = 7;
    pub const LEFT_WRIST: usize = 4;
    pub const RIGHT_WRIST: usize = 5;
    pub const LEFT_ANKLE: usize = 10;
    pub const RIGHT_ANKLE: usize = 11;
}

/// The root joint every position is made relative to.
pub const ROOT: usize = joint::LEFT_HIP;

/// Mirror image of each canonical joint (left <-> right).
pub const MIRROR: [usize; JOINTS] = [1, 0, 3, 2, 5, 4, 7, 6, 9, 8, 11, 10];

/// A detector's keypoint layout.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeypointLayout {
    /// Name used in messages and configuration.
    pub name: &'static str,
    /// Keypoints the detector emits.
    pub points: usize,
    /// `to_canonical[c]` is the detector index of canonical joint `c`.
    pub to_canonical: [usize; JOINTS],
}

/// COCO-17 (YOLOv8/YOLO11-pose, MoveNet): nose, eyes, ears, then the 12 body joints.
pub const COCO17: KeypointLayout = KeypointLayout { name: "coco17", points: 17, to_canonical: [5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16] };

/// The paper's augmented COCO with 20 points: COCO-17 followed by diver equipment
/// (mouthpiece, tank top, tank bottom); the body joints keep their COCO indices.
pub const DIVER20: KeypointLayout = KeypointLayout { name: "diver20", points: 20, to_canonical: [5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16] };

/// MediaPipe BlazePose, 33 landmarks.
pub const BLAZEPOSE33: KeypointLayout = KeypointLayout { name: "blazepose33", points: 33, to_canonical: [11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28] };

/// Already canonical (the simulator, the lifter's output).
pub const CANONICAL12: KeypointLayout = KeypointLayout { name: "canonical12", points: 12, to_canonical: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11] };

/// Every layout known by name.
pub const LAYOUTS: [&KeypointLayout; 4] = [&COCO17, &DIVER20, &BLAZEPOSE33, &CANONICAL12];

#[derive(Debug, Error, PartialEq)]
pub enum LayoutError {
    #[error("unknown keypoint layout `{0}`: expected one of coco17, diver20, blazepose33, canonical12")]
    Unknown(String),
    #[error("layout `{layout}` has {expected} keypoints but the detection has {got}")]
    WrongCount { layout: &'static str, expected: usize, got: usize },
}

impl KeypointLayout {
    /// Looks a layout up by name.
    pub fn by_name(name: &str) -> Result<&'static KeypointLayout, LayoutError> {
        LAYOUTS.iter().copied().find(|l| l.name == name).ok_or_else(|| LayoutError::Unknown(name.to_string()))
    }

    /// Picks the canonical joints out of one detection's keypoints.
    pub fn to_canonical<T: Copy>(&self, keypoints: &[T]) -> Result<[T; JOINTS], LayoutError> {
        if keypoints.len() != self.points {
            return Err(LayoutError::WrongCount { layout: self.name, expected: self.points, got: keypoints.len() });
        }
        Ok(std::array::from_fn(|c| keypoints[self.to_canonical[c]]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coco_body_joints_map_in_order() {
        let kp: Vec<usize> = (0..17).collect();
        assert_eq!(COCO17.to_canonical(&kp), Ok([5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16]));
    }

    #[test]
    fn blazepose_hips_are_23_and_24() {
        let kp: Vec<usize> = (0..33).collect();
        let c = BLAZEPOSE33.to_canonical(&kp).unwrap();
        assert_eq!((c[joint::LEFT_HIP], c[joint::RIGHT_HIP]), (23, 24));
        assert_eq!(c[10], 27);
    }

    #[test]
    fn wrong_count_and_unknown_names_are_errors() {
        assert_eq!(COCO17.to_canonical(&[0u8; 12]), Err(LayoutError::WrongCount { layout: "coco17", expected: 17, got: 12 }));
        assert!(matches!(KeypointLayout::by_name("yolo"), Err(LayoutError::Unknown(_))));
        assert_eq!(KeypointLayout::by_name("diver20").map(|l| l.points), Ok(20));
    }

    #[test]
    fn mirror_is_an_involution_swapping_sides() {
        for c in 0..JOINTS {
            assert_eq!(MIRROR[MIRROR[c]], c);
            assert_ne!(MIRROR[c], c);
            assert_eq!(CANONICAL_NAMES[c].replace("left", "X").replace("right", "left").replace('X', "right"), CANONICAL_NAMES[MIRROR[c]]);
        }
    }
}
