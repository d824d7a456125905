//! Message types of every diverwatch stream, the key-expression scheme they travel on, and the
//! schema and encoding each uses inside MCAP recordings.
//!
//! Nothing else lives here: no I/O, no logic beyond naming. Every message starts with a
//! [`Header`] holding the capture timestamp of the camera frame it descends from and a sequence
//! number, so latency can be measured at every hop and replays are deterministic.

pub mod keys;
pub mod messages;
pub mod schema;

pub use keys::{KeyExpr, Topic};
pub use messages::*;
pub use schema::{ChannelSpec, DATASET_METADATA, DATASET_TOPIC, MESSAGE_ENCODING, RECORDING_METADATA, SCHEMA_ENCODING, dataset_window_spec};
