//! `SimConfig::camera` in a file: the same keys as [`PinholeCamera`], unknown ones refused,
//! omitted ones the paper's camera. `PinholeCamera` itself (diverwatch-core) accepts unknown
//! keys, so files go through this mirror.
//!
//! [`PinholeCamera`]: diverwatch_core::camera::PinholeCamera

use diverwatch_core::camera::{PinholeCamera, paper_camera};
use diverwatch_proto::Distortion;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

#[derive(Deserialize)]
#[serde(default, deny_unknown_fields)]
struct CameraFile {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    distortion: DistortionFile,
}

#[derive(Deserialize)]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
enum DistortionFile {
    None,
    Radtan { k1: f64, k2: f64, p1: f64, p2: f64 },
    Equidistant { k1: f64, k2: f64, k3: f64, k4: f64 },
}

impl From<Distortion> for DistortionFile {
    fn from(d: Distortion) -> Self {
        match d {
            Distortion::None => DistortionFile::None,
            Distortion::Radtan { k1, k2, p1, p2 } => DistortionFile::Radtan { k1, k2, p1, p2 },
            Distortion::Equidistant { k1, k2, k3, k4 } => DistortionFile::Equidistant { k1, k2, k3, k4 },
        }
    }
}

impl From<DistortionFile> for Distortion {
    fn from(d: DistortionFile) -> Self {
        match d {
            DistortionFile::None => Distortion::None,
            DistortionFile::Radtan { k1, k2, p1, p2 } => Distortion::Radtan { k1, k2, p1, p2 },
            DistortionFile::Equidistant { k1, k2, k3, k4 } => Distortion::Equidistant { k1, k2, k3, k4 },
        }
    }
}

impl Default for CameraFile {
    fn default() -> Self {
        let c = paper_camera();
        CameraFile { width: c.width, height: c.height, fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy, distortion: c.distortion.into() }
    }
}

pub fn serialize<S: Serializer>(cam: &PinholeCamera, s: S) -> Result<S::Ok, S::Error> {
    cam.serialize(s)
}

pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<PinholeCamera, D::Error> {
    let c = CameraFile::deserialize(d)?;
    Ok(PinholeCamera { width: c.width, height: c.height, fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy, distortion: c.distortion.into() })
}
