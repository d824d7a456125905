//! The vision front end of diverwatch (SPEC sections 1-4): camera frames -> 2D pose -> diver
//! tracks.
//!
//! ```text
//! source::open(path) -> Frame -> PoseDetector::detect -> Detection2d[] -> Tracker::update -> (track, detection)
//!                                 (letterbox, ONNX Runtime, decode)          (Hungarian, birth/death)
//! ```
//! - [`detector`]: a pose network served by ONNX Runtime (the library loaded by
//!   `diverwatch_nn::runtime`): MoveNet multipose or a YOLOv8/YOLO11-pose export.
//! - [`letterbox`] and [`decode`]: the pure pre- and post-processing (letterbox, YOLO and
//!   MoveNet decoding, NMS).
//! - [`track`]: diver identities across frames (pure).
//! - [`calib`]: Kalibr camchain and ROS camera_info files into the core's camera model.
//! - [`source`] and [`foxglove`]: image directories, video files (ffmpeg), MCAP image channels.
//! - [`draw`]: skeletons over frames; [`synthetic`]: weightless YOLO-shaped ONNX graphs for tests.

pub mod calib;
pub mod decode;
pub mod detector;
pub mod draw;
pub mod foxglove;
pub mod letterbox;
pub mod source;
pub mod synthetic;
pub mod track;

pub use detector::{Architecture, DetectorConfig, PoseDetector, Timings, default_movenet_path};
pub use track::{Assignment, Tracker, TrackerConfig};
