//! How each stream is stored in MCAP: JSON messages with a JSON Schema (which Foxglove and
//! Lichtblick read without plugins), named after the Rust type.

use crate::keys::Topic;
use crate::messages::*;
use schemars::JsonSchema;

/// Message encoding of every diverwatch channel.
pub const MESSAGE_ENCODING: &str = "json";
/// Schema encoding of every diverwatch channel.
pub const SCHEMA_ENCODING: &str = "jsonschema";

/// Schema name and JSON Schema text of one channel.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelSpec {
    pub schema_name: &'static str,
    pub schema_json: String,
}

fn spec<T: JsonSchema>(name: &'static str) -> ChannelSpec {
    let schema = schemars::schema_for!(T);
    ChannelSpec {
        schema_name: name,
        // A derived schema always serialises.
        schema_json: serde_json::to_string(&schema).unwrap_or_else(|_| "{}".to_string()),
    }
}

impl Topic {
    /// The MCAP schema of the messages on this topic.
    pub fn channel_spec(&self) -> ChannelSpec {
        match self {
            Topic::CameraInfo { .. } => spec::<CameraInfo>("diverwatch.CameraInfo"),
            Topic::Frame { .. } => spec::<FrameMeta>("diverwatch.FrameMeta"),
            Topic::Detections { .. } => spec::<Detections2d>("diverwatch.Detections2d"),
            Topic::Pose2d { .. } => spec::<TrackedPose2d>("diverwatch.TrackedPose2d"),
            Topic::Pose3d { .. } | Topic::TruthPose3d { .. } => spec::<Pose3d>("diverwatch.Pose3d"),
            Topic::Imu { .. } => spec::<ImuWindow>("diverwatch.ImuWindow"),
            Topic::Prediction { .. } => spec::<Prediction>("diverwatch.Prediction"),
            Topic::State { .. } => spec::<DiverState>("diverwatch.DiverState"),
            Topic::Label { .. } => spec::<GroundTruthLabel>("diverwatch.GroundTruthLabel"),
            Topic::Alert => spec::<Alert>("diverwatch.Alert"),
            Topic::Ack => spec::<AlertAck>("diverwatch.AlertAck"),
            Topic::Led => spec::<LedCommand>("diverwatch.LedCommand"),
            Topic::Health { .. } => spec::<Heartbeat>("diverwatch.Heartbeat"),
        }
    }
}

/// Topic of the windows inside a dataset file.
pub const DATASET_TOPIC: &str = "dataset/windows";
/// Name of the metadata record describing a dataset file.
pub const DATASET_METADATA: &str = "diverwatch.dataset";
/// Name of the metadata record describing a recording (robot, synthetic flag, generator).
pub const RECORDING_METADATA: &str = "diverwatch.recording";

/// The MCAP schema of dataset windows.
pub fn dataset_window_spec() -> ChannelSpec {
    spec::<DatasetWindow>("diverwatch.DatasetWindow")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A state as recorded before the evidence block existed: it must still decode.
    const OLD_STATE: &str = r#"{"header":{"robot":"auv1","seq":3,"capture_ns":5000000000},"track_id":0,
        "state":"SWIMMING","since_ns":1000000000,"reason":"r","recent_predictions":[1,1,0],"alert_latched":false}"#;
    const OLD_ALERT: &str = r#"{"header":{"robot":"auv1","seq":4,"capture_ns":5000000000},"alert_id":"auv1/0/stopped/5",
        "track_id":0,"kind":"stopped","status":"raised","raised_ns":5,"reason":"r","by":null}"#;

    #[test]
    fn messages_without_evidence_still_decode_and_none_is_not_written() {
        let s: DiverState = serde_json::from_str(OLD_STATE).unwrap();
        assert_eq!(s.evidence, None);
        let a: Alert = serde_json::from_str(OLD_ALERT).unwrap();
        assert_eq!(a.evidence, None);
        // Written back without the block, so old readers see the message they knew.
        let v = serde_json::to_value(&s).unwrap();
        assert!(v.get("evidence").is_none(), "{v}");
    }

    #[test]
    fn the_evidence_block_round_trips_and_is_in_the_schemas() {
        let mut s: DiverState = serde_json::from_str(OLD_STATE).unwrap();
        s.evidence = Some(EvidenceReport { rule: EvidenceRule::Evidence, statistic: 4.5, threshold: 11.2, seconds_since_moving: Some(2.5) });
        let json = serde_json::to_string(&s).unwrap();
        assert!(json.contains(r#""rule":"evidence""#), "{json}");
        assert_eq!(serde_json::from_str::<DiverState>(&json).unwrap(), s);
        // Never moving yet: null, and a missing key reads as None too.
        let r: EvidenceReport = serde_json::from_str(r#"{"rule":"paper","statistic":0,"threshold":4}"#).unwrap();
        assert_eq!((r.rule, r.seconds_since_moving), (EvidenceRule::Paper, None));
        for spec in [Topic::State { track: 0 }.channel_spec(), Topic::Alert.channel_spec()] {
            for word in ["EvidenceReport", "seconds_since_moving", "\"paper\"", "\"evidence\""] {
                assert!(spec.schema_json.contains(word), "{} lacks {word}", spec.schema_name);
            }
        }
    }
}
