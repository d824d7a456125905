//! Pinhole camera with lens distortion (owned by the simulator work; see sim crate).
