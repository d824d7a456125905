//! The key-expression scheme. One place builds every key, so stages cannot disagree.
//!
//! ```text
//! diverwatch/<robot>/camera/<cam>/info | frame | detections
//! diverwatch/<robot>/diver/<track>/pose2d | pose3d | truth/pose3d | imu | prediction | state | label
//! diverwatch/<robot>/alert
//! diverwatch/<robot>/led
//! diverwatch/<robot>/health/<stage>
//! ```

use std::fmt;

/// Root of every key.
pub const ROOT: &str = "diverwatch";

/// The stream a key carries.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Topic {
    CameraInfo {
        camera: String,
    },
    Frame {
        camera: String,
    },
    Detections {
        camera: String,
    },
    Pose2d {
        track: u32,
    },
    Pose3d {
        track: u32,
    },
    TruthPose3d {
        track: u32,
    },
    Imu {
        track: u32,
    },
    Prediction {
        track: u32,
    },
    State {
        track: u32,
    },
    Label {
        track: u32,
    },
    Alert,
    /// A person acknowledging alerts (from the topside), for the robot's monitor.
    Ack,
    Led,
    Health {
        stage: String,
    },
}

/// A full key expression: robot plus topic.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct KeyExpr {
    pub robot: String,
    pub topic: Topic,
}

impl KeyExpr {
    pub fn new(robot: impl Into<String>, topic: Topic) -> Self {
        KeyExpr { robot: robot.into(), topic }
    }

    /// Parses a key produced by [`KeyExpr`]'s `Display`. Returns `None` for anything else.
    pub fn parse(key: &str) -> Option<KeyExpr> {
        let parts: Vec<&str> = key.split('/').collect();
        if parts.len() < 3 || parts[0] != ROOT || parts[1].is_empty() {
            return None;
        }
        let robot = parts[1].to_string();
        let topic = match &parts[2..] {
            ["camera", cam, "info"] => Topic::CameraInfo { camera: cam.to_string() },
            ["camera", cam, "frame"] => Topic::Frame { camera: cam.to_string() },
            ["camera", cam, "detections"] => Topic::Detections { camera: cam.to_string() },
            ["diver", t, rest @ ..] => {
                let track: u32 = t.parse().ok()?;
                match rest {
                    ["pose2d"] => Topic::Pose2d { track },
                    ["pose3d"] => Topic::Pose3d { track },
                    ["truth", "pose3d"] => Topic::TruthPose3d { track },
                    ["imu"] => Topic::Imu { track },
                    ["prediction"] => Topic::Prediction { track },
                    ["state"] => Topic::State { track },
                    ["label"] => Topic::Label { track },
                    _ => return None,
                }
            }
            ["alert"] => Topic::Alert,
            ["ack"] => Topic::Ack,
            ["led"] => Topic::Led,
            ["health", stage] => Topic::Health { stage: stage.to_string() },
            _ => return None,
        };
        Some(KeyExpr { robot, topic })
    }

    /// Wildcard for every stream of every robot.
    pub fn all() -> String {
        format!("{ROOT}/**")
    }

    /// Wildcard for one kind of per-diver stream on every robot, e.g. `diverwatch/*/diver/*/state`.
    pub fn any_diver(leaf: &str) -> String {
        format!("{ROOT}/*/diver/*/{leaf}")
    }
}

impl fmt::Display for KeyExpr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = &self.robot;
        match &self.topic {
            Topic::CameraInfo { camera } => write!(f, "{ROOT}/{r}/camera/{camera}/info"),
            Topic::Frame { camera } => write!(f, "{ROOT}/{r}/camera/{camera}/frame"),
            Topic::Detections { camera } => write!(f, "{ROOT}/{r}/camera/{camera}/detections"),
            Topic::Pose2d { track } => write!(f, "{ROOT}/{r}/diver/{track}/pose2d"),
            Topic::Pose3d { track } => write!(f, "{ROOT}/{r}/diver/{track}/pose3d"),
            Topic::TruthPose3d { track } => write!(f, "{ROOT}/{r}/diver/{track}/truth/pose3d"),
            Topic::Imu { track } => write!(f, "{ROOT}/{r}/diver/{track}/imu"),
            Topic::Prediction { track } => write!(f, "{ROOT}/{r}/diver/{track}/prediction"),
            Topic::State { track } => write!(f, "{ROOT}/{r}/diver/{track}/state"),
            Topic::Label { track } => write!(f, "{ROOT}/{r}/diver/{track}/label"),
            Topic::Alert => write!(f, "{ROOT}/{r}/alert"),
            Topic::Ack => write!(f, "{ROOT}/{r}/ack"),
            Topic::Led => write!(f, "{ROOT}/{r}/led"),
            Topic::Health { stage } => write!(f, "{ROOT}/{r}/health/{stage}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_round_trips_through_its_key() {
        let topics = [
            Topic::CameraInfo { camera: "front".into() },
            Topic::Frame { camera: "front".into() },
            Topic::Detections { camera: "front".into() },
            Topic::Pose2d { track: 3 },
            Topic::Pose3d { track: 3 },
            Topic::TruthPose3d { track: 3 },
            Topic::Imu { track: 3 },
            Topic::Prediction { track: 3 },
            Topic::State { track: 3 },
            Topic::Label { track: 3 },
            Topic::Alert,
            Topic::Ack,
            Topic::Led,
            Topic::Health { stage: "features".into() },
        ];
        for topic in topics {
            let key = KeyExpr::new("auv1", topic);
            assert_eq!(KeyExpr::parse(&key.to_string()), Some(key.clone()), "{key}");
        }
    }

    #[test]
    fn foreign_keys_are_rejected() {
        for bad in ["", "diverwatch", "other/auv1/alert", "diverwatch/auv1/diver/x/state", "diverwatch/auv1/diver/1/nope", "diverwatch//alert"] {
            assert_eq!(KeyExpr::parse(bad), None, "{bad}");
        }
    }
}
