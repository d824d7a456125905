//! Camera calibration files into [`PinholeCamera`]: Kalibr camchain YAML (`cam0:` ...,
//! `camera_model: pinhole`, `intrinsics: [fu, fv, pu, pv]`, `distortion_model: radtan |
//! equidistant | none`, `distortion_coeffs`, `resolution: [w, h]`) and ROS camera_info YAML
//! (`image_width`, `image_height`, `camera_matrix.data` row-major 3 x 3, `distortion_model:
//! plumb_bob | equidistant`, `distortion_coefficients.data`). The undistortion itself is the
//! core's ([`PinholeCamera::undistort_pixel`]).

use diverwatch_core::camera::PinholeCamera;
use diverwatch_proto::{Detection2d, Distortion};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// Why a calibration could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{what}: not valid YAML for {format}: {detail}")]
    Yaml { what: String, format: &'static str, detail: String },
    #[error("{what}: {detail}")]
    Invalid { what: String, detail: String },
}

#[derive(Debug, Deserialize)]
struct KalibrCamera {
    camera_model: String,
    intrinsics: Vec<f64>,
    distortion_model: String,
    distortion_coeffs: Vec<f64>,
    resolution: Vec<u32>,
}

#[derive(Debug, Deserialize)]
struct RosMatrix {
    data: Vec<f64>,
}

#[derive(Debug, Deserialize)]
struct RosCameraInfo {
    image_width: u32,
    image_height: u32,
    camera_matrix: RosMatrix,
    distortion_model: String,
    distortion_coefficients: RosMatrix,
}

fn invalid(what: &str, detail: impl Into<String>) -> CalibError {
    CalibError::Invalid { what: what.to_string(), detail: detail.into() }
}

fn checked(what: &str, cam: PinholeCamera) -> Result<PinholeCamera, CalibError> {
    cam.validate().map_err(|e| invalid(what, e.to_string()))?;
    Ok(cam)
}

/// Reads camera `camera` (e.g. `cam0`; `None` = the first in the file) of a Kalibr camchain.
/// `what` names the input in errors (the file name).
pub fn kalibr_camchain(text: &str, camera: Option<&str>, what: &str) -> Result<PinholeCamera, CalibError> {
    let cams: BTreeMap<String, serde_norway::Value> =
        serde_norway::from_str(text).map_err(|e| CalibError::Yaml { what: what.into(), format: "a Kalibr camchain", detail: e.to_string() })?;
    let name = match camera {
        Some(c) => c.to_string(),
        None => cams.keys().find(|k| k.starts_with("cam")).cloned().ok_or_else(|| invalid(what, "no camera (cam0, cam1, ...) in the camchain"))?,
    };
    let value = cams.get(&name).ok_or_else(|| invalid(what, format!("no camera `{name}` in the camchain (it has {:?})", cams.keys().collect::<Vec<_>>())))?;
    let c: KalibrCamera = serde_norway::from_value(value.clone()).map_err(|e| CalibError::Yaml {
        what: format!("{what} ({name})"),
        format: "a Kalibr camera",
        detail: e.to_string(),
    })?;
    let what = format!("{what} ({name})");
    if c.camera_model != "pinhole" {
        return Err(invalid(&what, format!("camera_model `{}` is not supported: only pinhole", c.camera_model)));
    }
    let [fx, fy, cx, cy] = c.intrinsics[..] else {
        return Err(invalid(&what, format!("intrinsics has {} values, expected [fu, fv, pu, pv]", c.intrinsics.len())));
    };
    let [width, height] = c.resolution[..] else {
        return Err(invalid(&what, format!("resolution has {} values, expected [width, height]", c.resolution.len())));
    };
    let d = &c.distortion_coeffs;
    let distortion = match (c.distortion_model.as_str(), d.len()) {
        ("radtan", 4) => Distortion::Radtan { k1: d[0], k2: d[1], p1: d[2], p2: d[3] },
        ("equidistant", 4) => Distortion::Equidistant { k1: d[0], k2: d[1], k3: d[2], k4: d[3] },
        ("none", _) => Distortion::None,
        ("radtan" | "equidistant", n) => return Err(invalid(&what, format!("distortion_model {} needs 4 distortion_coeffs, got {n}", c.distortion_model))),
        (other, _) => return Err(invalid(&what, format!("distortion_model `{other}` is not supported: radtan, equidistant or none"))),
    };
    checked(&what, PinholeCamera { width, height, fx, fy, cx, cy, distortion })
}

/// Reads a ROS camera_info YAML (camera_calibration_parsers' format). Plumb-bob with a non-zero
/// k3 is refused: the radtan model has no k3.
pub fn ros_camera_info(text: &str, what: &str) -> Result<PinholeCamera, CalibError> {
    let c: RosCameraInfo =
        serde_norway::from_str(text).map_err(|e| CalibError::Yaml { what: what.into(), format: "a ROS camera_info", detail: e.to_string() })?;
    let k = &c.camera_matrix.data;
    if k.len() != 9 {
        return Err(invalid(what, format!("camera_matrix has {} values, expected 9 (3 x 3, row-major)", k.len())));
    }
    if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(invalid(what, format!("camera_matrix {k:?} is not [fx 0 cx; 0 fy cy; 0 0 1] (skew is not supported)")));
    }
    let d = &c.distortion_coefficients.data;
    let distortion = match (c.distortion_model.as_str(), d.len()) {
        (_, 0) => Distortion::None,
        ("plumb_bob", 4 | 5) => {
            if d.len() == 5 && d[4] != 0.0 {
                return Err(invalid(what, format!("plumb_bob k3 = {} is not supported (radtan has k1, k2, p1, p2 only)", d[4])));
            }
            Distortion::Radtan { k1: d[0], k2: d[1], p1: d[2], p2: d[3] }
        }
        ("equidistant", 4) => Distortion::Equidistant { k1: d[0], k2: d[1], k3: d[2], k4: d[3] },
        (m @ ("plumb_bob" | "equidistant"), n) => {
            return Err(invalid(what, format!("distortion_model {m} with {n} coefficients: plumb_bob takes 5 (k3 = 0), equidistant 4")));
        }
        (other, _) => return Err(invalid(what, format!("distortion_model `{other}` is not supported: plumb_bob or equidistant"))),
    };
    checked(what, PinholeCamera { width: c.image_width, height: c.image_height, fx: k[0], fy: k[4], cx: k[2], cy: k[5], distortion })
}

/// Reads a calibration file of either format (a ROS camera_info has `camera_matrix`, a Kalibr
/// camchain has `cam0`); `camera` picks a Kalibr camera.
pub fn read_calibration(path: &Path, camera: Option<&str>) -> Result<PinholeCamera, CalibError> {
    let what = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| CalibError::Io { path: what.clone(), source })?;
    let top: serde_norway::Value =
        serde_norway::from_str(&text).map_err(|e| CalibError::Yaml { what: what.clone(), format: "a calibration", detail: e.to_string() })?;
    if top.get("camera_matrix").is_some() {
        ros_camera_info(&text, &what)
    } else if top.as_mapping().is_some_and(|m| m.keys().any(|k| k.as_str().is_some_and(|s| s.starts_with("cam")))) {
        kalibr_camchain(&text, camera, &what)
    } else {
        Err(invalid(&what, "neither a Kalibr camchain (cam0: ...) nor a ROS camera_info (camera_matrix: ...)"))
    }
}

/// Removes lens distortion from every keypoint (and box corner) of `detections`, in place:
/// the pixels an ideal pinhole camera with the same intrinsics would have seen. A keypoint
/// whose undistortion fails (outside the calibrated field) gets confidence 0.
pub fn undistort_detections(cam: &PinholeCamera, detections: &mut [Detection2d]) {
    for d in detections {
        for k in &mut d.keypoints {
            match cam.undistort_pixel([f64::from(k.x), f64::from(k.y)]) {
                Ok([x, y]) => {
                    k.x = x as f32;
                    k.y = y as f32;
                }
                Err(_) => k.confidence = 0.0,
            }
        }
        let b = d.bbox;
        if let (Ok(p0), Ok(p1)) = (cam.undistort_pixel([f64::from(b[0]), f64::from(b[1])]), cam.undistort_pixel([f64::from(b[2]), f64::from(b[3])])) {
            d.bbox = [p0[0] as f32, p0[1] as f32, p1[0] as f32, p1[1] as f32];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_proto::Keypoint2d;

    /// The paper's calibration (SPEC section 4) as Kalibr writes it, with a second camera.
    const CAMCHAIN: &str = "\
cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.2695, 0.1992, 0.00743, 0.00217]
  distortion_model: radtan
  intrinsics: [502.41, 503.41, 317.21, 190.37]
  resolution: [640, 360]
  rostopic: /camera/left/image_raw
cam1:
  T_cn_cnm1:
  - [1.0, 0.0, 0.0, -0.12]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: pinhole
  distortion_coeffs: [0.05, 0.01, 0.002, 0.0005]
  distortion_model: equidistant
  intrinsics: [200.0, 200.0, 320.0, 240.0]
  resolution: [640, 480]
  rostopic: /camera/right/image_raw
";

    const ROS: &str = "\
image_width: 640
image_height: 360
camera_name: front
camera_matrix:
  rows: 3
  cols: 3
  data: [502.41, 0, 317.21, 0, 503.41, 190.37, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.2695, 0.1992, 0.00743, 0.00217, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [502.41, 0, 317.21, 0, 0, 503.41, 190.37, 0, 0, 0, 1, 0]
";

    #[test]
    fn kalibr_and_ros_give_the_papers_camera() {
        let k = kalibr_camchain(CAMCHAIN, None, "camchain").unwrap();
        assert_eq!(k, diverwatch_core::camera::paper_camera());
        let r = ros_camera_info(ROS, "info").unwrap();
        assert_eq!(r, diverwatch_core::camera::paper_camera());
        let c1 = kalibr_camchain(CAMCHAIN, Some("cam1"), "camchain").unwrap();
        assert_eq!(c1.distortion, Distortion::Equidistant { k1: 0.05, k2: 0.01, k3: 0.002, k4: 0.0005 });
        assert_eq!((c1.width, c1.height), (640, 480));
    }

    #[test]
    fn the_read_camera_undistorts_a_hand_computed_point() {
        // The paper camera: the normalised point (0.2, -0.1) distorts, by hand, to
        // r² = 0.05, radial = 1 - 0.2695 * 0.05 + 0.1992 * 0.0025 = 0.987023
        // x_d = 0.2 * 0.987023 + 2 * 0.00743 * 0.2 * -0.1 + 0.00217 * (0.05 + 0.08)
        //     = 0.1974046 - 0.0002972 + 0.0002821 = 0.1973895
        // y_d = -0.1 * 0.987023 + 0.00743 * (0.05 + 0.02) + 2 * 0.00217 * 0.2 * -0.1
        //     = -0.0987023 + 0.0005201 - 0.0000868 = -0.0982690
        // pixel u = 502.41 * 0.1973895 + 317.21 = 416.38046, v = 503.41 * -0.0982690 + 190.37 = 140.90040
        // Undistorted, that pixel must map to u = 502.41 * 0.2 + 317.21 = 417.692,
        // v = 503.41 * -0.1 + 190.37 = 140.029.
        let cam = ros_camera_info(ROS, "info").unwrap();
        let und = cam.undistort_pixel([416.38046, 140.90040]).unwrap();
        assert!((und[0] - 417.692).abs() < 1e-3 && (und[1] - 140.029).abs() < 1e-3, "{und:?}");
        // The same through the detections helper, and for the equidistant camera of the
        // camchain: the core's hand-computed point (0.3, 0.4, 1) -> (376.2626, 315.0168) px.
        let fish = kalibr_camchain(CAMCHAIN, Some("cam1"), "camchain").unwrap();
        let mut d = vec![Detection2d {
            bbox: [376.262_6, 315.016_8, 376.262_6, 315.016_8],
            score: 1.0,
            keypoints: vec![Keypoint2d { x: 376.262_6, y: 315.016_8, confidence: 0.9 }],
        }];
        undistort_detections(&fish, &mut d);
        let k = d[0].keypoints[0];
        assert!((k.x - 380.0).abs() < 1e-3 && (k.y - 320.0).abs() < 1e-3, "{k:?}");
        assert_eq!(k.confidence, 0.9);
        assert!((d[0].bbox[2] - 380.0).abs() < 1e-3);
    }

    #[test]
    fn unsupported_and_malformed_files_are_clear_errors() {
        let omni = CAMCHAIN.replacen("camera_model: pinhole", "camera_model: omni", 1);
        assert!(kalibr_camchain(&omni, None, "c").unwrap_err().to_string().contains("omni"));
        let short = CAMCHAIN.replacen("[502.41, 503.41, 317.21, 190.37]", "[502.41, 503.41]", 1);
        assert!(kalibr_camchain(&short, None, "c").unwrap_err().to_string().contains("intrinsics has 2 values"));
        assert!(kalibr_camchain(CAMCHAIN, Some("cam7"), "c").unwrap_err().to_string().contains("no camera `cam7`"));
        let k3 = ROS.replacen("0.00217, 0]", "0.00217, 0.01]", 1);
        assert!(ros_camera_info(&k3, "i").unwrap_err().to_string().contains("k3"));
        let rational = ROS.replacen("plumb_bob", "rational_polynomial", 1);
        assert!(ros_camera_info(&rational, "i").unwrap_err().to_string().contains("rational_polynomial"));
        let zero_f = ROS.replacen("[502.41, 0, 317.21", "[0, 0, 317.21", 1);
        assert!(ros_camera_info(&zero_f, "i").unwrap_err().to_string().contains("focal"));
        assert!(matches!(ros_camera_info("image_width: [", "i"), Err(CalibError::Yaml { .. })));
    }

    #[test]
    fn read_calibration_tells_the_formats_apart() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b, c) = (dir.path().join("camchain.yaml"), dir.path().join("info.yaml"), dir.path().join("other.yaml"));
        std::fs::write(&a, CAMCHAIN).unwrap();
        std::fs::write(&b, ROS).unwrap();
        std::fs::write(&c, "foo: 1\n").unwrap();
        assert_eq!(read_calibration(&a, None).unwrap(), read_calibration(&b, None).unwrap());
        assert!(read_calibration(&c, None).unwrap_err().to_string().contains("neither"));
        assert!(matches!(read_calibration(&dir.path().join("missing.yaml"), None), Err(CalibError::Io { .. })));
    }
}
