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
