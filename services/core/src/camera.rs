//! Pinhole camera with lens distortion: the intrinsic model the simulator projects with and the
//! lifter undistorts with.
//!
//! Conventions: camera optical frame x right, y down, z forward (metres); pixels with the origin
//! at the top-left corner of the top-left pixel, u right, v down. "Normalised" coordinates are
//! `(x / z, y / z)`, before (undistorted) or after (distorted) the lens model.
//!
//! Distortion models, as Kalibr names them:
//! - `radtan`: OpenCV plumb-bob without k3:
//!   `r² = x² + y²`, `x_d = x(1 + k1 r² + k2 r⁴) + 2 p1 x y + p2 (r² + 2x²)`,
//!   `y_d = y(1 + k1 r² + k2 r⁴) + p1 (r² + 2y²) + 2 p2 x y`.
//! - `equidistant`: OpenCV fisheye: `θ = atan(r)`, `θ_d = θ(1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`,
//!   `(x_d, y_d) = (θ_d / r) (x, y)`.

use diverwatch_proto::{CameraInfo, Distortion, Header};
use serde::{Deserialize, Serialize};

/// Points closer to the image plane than this (metres, along the optical axis) do not project.
/// A point at or behind the camera centre has no image; a tiny positive z would give huge,
/// numerically meaningless pixels.
pub const MIN_DEPTH_M: f64 = 1e-6;

/// Convergence threshold of [`PinholeCamera::undistort_normalized`], in normalised units
/// (1e-9 normalised is about 5e-7 px at fx = 500, far below any detector's precision).
pub const UNDISTORT_TOLERANCE: f64 = 1e-9;

/// Iteration cap of the undistortion solver. Newton converges in under 10 iterations over the
/// whole image for any sane calibration; hitting the cap means the model is not invertible there.
pub const UNDISTORT_MAX_ITERATIONS: usize = 50;

/// Why a camera operation failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// The inverse of the distortion model did not converge (the lens model folds over there, or
    /// the pixel is far outside the calibrated field of view).
    #[error(
        "undistortion of pixel ({u}, {v}) did not converge after {iterations} iterations \
         (residual {residual:e} normalised, tolerance {UNDISTORT_TOLERANCE:e})"
    )]
    NotConverged {
        /// Pixel column that was being undistorted.
        u: f64,
        /// Pixel row that was being undistorted.
        v: f64,
        /// Iterations spent.
        iterations: usize,
        /// Remaining residual `|distort(x) - x_d|`, normalised units.
        residual: f64,
    },
    /// The iteration converged on the far side of a fold of the distortion model, where the
    /// model is not one-to-one: the pixel lies outside the region the calibration describes.
    #[error("pixel ({u}, {v}) lies outside the region where the lens model is invertible")]
    OutsideValidRegion {
        /// Pixel column that was being undistorted.
        u: f64,
        /// Pixel row that was being undistorted.
        v: f64,
    },
    /// An input or a calibration value is NaN or infinite.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// The calibration is unusable (zero size, non-positive focal length).
    #[error("invalid camera intrinsics: {0}")]
    InvalidIntrinsics(String),
}

/// An intrinsically calibrated pinhole camera with optional lens distortion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PinholeCamera {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point column, pixels.
    pub cx: f64,
    /// Principal point row, pixels.
    pub cy: f64,
    /// Lens distortion model and coefficients.
    pub distortion: Distortion,
}

/// The camera of the paper's robot (reference calibration, SPEC section 4): 640x360, radtan.
pub fn paper_camera() -> PinholeCamera {
    PinholeCamera {
        width: 640,
        height: 360,
        fx: 502.41,
        fy: 503.41,
        cx: 317.21,
        cy: 190.37,
        distortion: Distortion::Radtan { k1: -0.2695, k2: 0.1992, p1: 0.00743, p2: 0.00217 },
    }
}

impl PinholeCamera {
    /// The camera described by a `CameraInfo` message.
    pub fn from_info(info: &CameraInfo) -> Self {
        PinholeCamera { width: info.width, height: info.height, fx: info.fx, fy: info.fy, cx: info.cx, cy: info.cy, distortion: info.distortion.clone() }
    }

    /// This camera as a `CameraInfo` message for the camera named `name`.
    pub fn to_info(&self, header: Header, name: &str) -> CameraInfo {
        CameraInfo {
            header,
            camera: name.to_string(),
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            distortion: self.distortion.clone(),
        }
    }

    /// Checks that the intrinsics are usable: non-zero size, finite positive focal lengths,
    /// finite principal point and coefficients.
    pub fn validate(&self) -> Result<(), CameraError> {
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::InvalidIntrinsics(format!("image size {}x{} must be non-zero", self.width, self.height)));
        }
        let coefficients: &[f64] = match &self.distortion {
            Distortion::None => &[],
            Distortion::Radtan { k1, k2, p1, p2 } => &[*k1, *k2, *p1, *p2],
            Distortion::Equidistant { k1, k2, k3, k4 } => &[*k1, *k2, *k3, *k4],
        };
        if [self.fx, self.fy, self.cx, self.cy].iter().chain(coefficients).any(|v| !v.is_finite()) {
            return Err(CameraError::NonFinite("camera intrinsics"));
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CameraError::InvalidIntrinsics(format!("focal lengths fx {} and fy {} must be positive", self.fx, self.fy)));
        }
        Ok(())
    }

    /// Projects a point in the camera optical frame to distorted pixels. `None` when the point
    /// is not in front of the camera (z <= [`MIN_DEPTH_M`]) or a coordinate is not finite. The
    /// result may lie outside the image; see [`PinholeCamera::in_view`].
    pub fn project(&self, p_cam: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = p_cam;
        // Written so that NaN fails too: NaN > MIN_DEPTH_M is false.
        if z.partial_cmp(&MIN_DEPTH_M) != Some(std::cmp::Ordering::Greater) || !x.is_finite() || !y.is_finite() || !z.is_finite() {
            return None;
        }
        let [xd, yd] = self.distort_normalized([x / z, y / z]);
        let px = self.pixel_from_normalized([xd, yd]);
        (px[0].is_finite() && px[1].is_finite()).then_some(px)
    }

    /// Projects without distortion (ideal pinhole), as the lifter sees undistorted keypoints.
    pub fn project_undistorted(&self, p_cam: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = p_cam;
        // Written so that NaN fails too: NaN > MIN_DEPTH_M is false.
        if z.partial_cmp(&MIN_DEPTH_M) != Some(std::cmp::Ordering::Greater) || !x.is_finite() || !y.is_finite() || !z.is_finite() {
            return None;
        }
        Some(self.pixel_from_normalized([x / z, y / z]))
    }

    /// Normalised image coordinates to pixels: `u = fx x + cx`, `v = fy y + cy`.
    pub fn pixel_from_normalized(&self, n: [f64; 2]) -> [f64; 2] {
        [self.fx * n[0] + self.cx, self.fy * n[1] + self.cy]
    }

    /// Pixels to normalised image coordinates (inverse of
    /// [`PinholeCamera::pixel_from_normalized`]).
    pub fn normalized_from_pixel(&self, px: [f64; 2]) -> [f64; 2] {
        [(px[0] - self.cx) / self.fx, (px[1] - self.cy) / self.fy]
    }

    /// Applies the lens distortion to undistorted normalised coordinates.
    pub fn distort_normalized(&self, n: [f64; 2]) -> [f64; 2] {
        let [x, y] = n;
        match self.distortion {
            Distortion::None => n,
            Distortion::Radtan { k1, k2, p1, p2 } => {
                let r2 = x * x + y * y;
                let radial = 1.0 + k1 * r2 + k2 * r2 * r2;
                [x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x), y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y]
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let r = (x * x + y * y).sqrt();
                // At the optical axis theta_d / r -> 1: no scaling (avoids 0/0).
                if r < 1e-15 {
                    return n;
                }
                let theta = r.atan();
                let scale = equidistant_theta_d(theta, k1, k2, k3, k4) / r;
                [x * scale, y * scale]
            }
        }
    }

    /// Removes the lens distortion from distorted normalised coordinates by Newton iteration
    /// until `|distort(x) - x_d| <` [`UNDISTORT_TOLERANCE`].
    pub fn undistort_normalized(&self, nd: [f64; 2]) -> Result<[f64; 2], CameraError> {
        if !nd[0].is_finite() || !nd[1].is_finite() {
            return Err(CameraError::NonFinite("distorted normalised point"));
        }
        let not_converged = |iterations, residual| {
            let [u, v] = self.pixel_from_normalized(nd);
            CameraError::NotConverged { u, v, iterations, residual }
        };
        match self.distortion {
            Distortion::None => Ok(nd),
            Distortion::Radtan { k1, k2, p1, p2 } => {
                // The distorted point is the natural starting guess: distortion is a
                // perturbation of the identity near the image centre.
                let mut x = nd;
                let mut residual = f64::INFINITY;
                for iteration in 0..UNDISTORT_MAX_ITERATIONS {
                    let d = self.distort_normalized(x);
                    let f = [d[0] - nd[0], d[1] - nd[1]];
                    residual = f[0].hypot(f[1]);
                    let j = radtan_jacobian(x, k1, k2, p1, p2);
                    let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
                    if residual < UNDISTORT_TOLERANCE {
                        // A root where the model is orientation-reversing (or points the other
                        // way) is on a folded branch: mathematically a pre-image, physically not.
                        if det <= 0.0 || x[0] * nd[0] + x[1] * nd[1] < 0.0 {
                            let [u, v] = self.pixel_from_normalized(nd);
                            return Err(CameraError::OutsideValidRegion { u, v });
                        }
                        return Ok(x);
                    }
                    if !det.is_finite() || det.abs() < 1e-12 {
                        // The model folds over here: no unique inverse.
                        return Err(not_converged(iteration, residual));
                    }
                    let step = [(j[1][1] * f[0] - j[0][1] * f[1]) / det, (-j[1][0] * f[0] + j[0][0] * f[1]) / det];
                    // Halve the step while it makes things worse, so that a guess far out in the
                    // steep r^4 region cannot throw the iteration off to infinity.
                    let mut scale = 1.0;
                    let mut next = [x[0] - step[0], x[1] - step[1]];
                    for _ in 0..20 {
                        let dn = self.distort_normalized(next);
                        let rn = (dn[0] - nd[0]).hypot(dn[1] - nd[1]);
                        if rn.is_finite() && rn < residual {
                            break;
                        }
                        scale *= 0.5;
                        next = [x[0] - scale * step[0], x[1] - scale * step[1]];
                    }
                    x = next;
                }
                Err(not_converged(UNDISTORT_MAX_ITERATIONS, residual))
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let theta_d = nd[0].hypot(nd[1]);
                if theta_d < 1e-15 {
                    return Ok(nd);
                }
                // 1D Newton on theta(1 + k1 θ² + ...) = θ_d; the radial direction is unchanged.
                let mut theta = theta_d;
                let mut residual = f64::INFINITY;
                for iteration in 0..UNDISTORT_MAX_ITERATIONS {
                    let g = equidistant_theta_d(theta, k1, k2, k3, k4) - theta_d;
                    residual = g.abs();
                    if residual < UNDISTORT_TOLERANCE {
                        let t2 = theta * theta;
                        let slope = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
                        // Angles of 90 degrees or more have no pinhole image; a negative slope
                        // means a folded branch of the polynomial.
                        if !(0.0..std::f64::consts::FRAC_PI_2).contains(&theta) || slope <= 0.0 {
                            let [u, v] = self.pixel_from_normalized(nd);
                            return Err(CameraError::OutsideValidRegion { u, v });
                        }
                        let scale = theta.tan() / theta_d;
                        return Ok([nd[0] * scale, nd[1] * scale]);
                    }
                    let t2 = theta * theta;
                    let dg = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
                    if !dg.is_finite() || dg.abs() < 1e-12 {
                        return Err(not_converged(iteration, residual));
                    }
                    theta -= g / dg;
                    if !theta.is_finite() {
                        return Err(not_converged(iteration, residual));
                    }
                }
                Err(not_converged(UNDISTORT_MAX_ITERATIONS, residual))
            }
        }
    }

    /// Removes the lens distortion from a pixel, giving the pixel an ideal pinhole camera with
    /// the same fx, fy, cx, cy would have seen.
    pub fn undistort_pixel(&self, px: [f64; 2]) -> Result<[f64; 2], CameraError> {
        if !px[0].is_finite() || !px[1].is_finite() {
            return Err(CameraError::NonFinite("pixel"));
        }
        let n = self.undistort_normalized(self.normalized_from_pixel(px))?;
        Ok(self.pixel_from_normalized(n))
    }

    /// Whether a (distorted) pixel lies inside the image: `0 <= u < width`, `0 <= v < height`.
    pub fn in_view(&self, px: [f64; 2]) -> bool {
        px[0] >= 0.0 && px[0] < f64::from(self.width) && px[1] >= 0.0 && px[1] < f64::from(self.height)
    }
}

/// θ_d of the equidistant model, in Horner form.
fn equidistant_theta_d(theta: f64, k1: f64, k2: f64, k3: f64, k4: f64) -> f64 {
    let t2 = theta * theta;
    theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
}

/// Jacobian d(x_d, y_d) / d(x, y) of the radtan model, row-major.
fn radtan_jacobian(n: [f64; 2], k1: f64, k2: f64, p1: f64, p2: f64) -> [[f64; 2]; 2] {
    let [x, y] = n;
    let r2 = x * x + y * y;
    let radial = 1.0 + k1 * r2 + k2 * r2 * r2;
    // d(radial)/d(r²)
    let dr = k1 + 2.0 * k2 * r2;
    [
        [radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x, 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y],
        [2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y, radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        (a[0] - b[0]).abs() < tol && (a[1] - b[1]).abs() < tol
    }

    #[test]
    fn radtan_hand_computed_point() {
        // fx = fy = 100, cx = 50, cy = 40; k1 = 0.1, k2 = 0.01, p1 = 0.001, p2 = 0.002.
        // Point (1.0, 0.5, 2.0) -> x = 0.5, y = 0.25.
        // r² = 0.25 + 0.0625 = 0.3125, r⁴ = 0.09765625
        // radial = 1 + 0.1 * 0.3125 + 0.01 * 0.09765625 = 1.0322265625
        // x_d = 0.5 * 1.0322265625 + 2 * 0.001 * 0.5 * 0.25 + 0.002 * (0.3125 + 2 * 0.25)
        //     = 0.51611328125 + 0.00025 + 0.001625 = 0.51798828125
        // y_d = 0.25 * 1.0322265625 + 0.001 * (0.3125 + 2 * 0.0625) + 2 * 0.002 * 0.5 * 0.25
        //     = 0.258056640625 + 0.0004375 + 0.0005 = 0.258994140625
        // u = 100 * 0.51798828125 + 50 = 101.798828125, v = 100 * 0.258994140625 + 40 = 65.8994140625
        let cam = PinholeCamera {
            width: 200,
            height: 100,
            fx: 100.0,
            fy: 100.0,
            cx: 50.0,
            cy: 40.0,
            distortion: Distortion::Radtan { k1: 0.1, k2: 0.01, p1: 0.001, p2: 0.002 },
        };
        let px = cam.project([1.0, 0.5, 2.0]).expect("in front of the camera");
        assert!(close(px, [101.798828125, 65.8994140625], 1e-9), "{px:?}");
        let back = cam.undistort_pixel(px).expect("converges");
        assert!(close(back, [100.0, 65.0], 1e-6), "{back:?}");
    }

    #[test]
    fn equidistant_hand_computed_point() {
        // fx = fy = 200, cx = 320, cy = 240; k1 = 0.05, k2 = 0.01, k3 = 0.002, k4 = 0.0005.
        // Point (0.3, 0.4, 1.0): r = 0.5, θ = atan(0.5) = 0.4636476090008061, θ² = 0.21496910533
        // θ_d = θ (1 + 0.05 θ² + 0.01 θ⁴ + 0.002 θ⁶ + 0.0005 θ⁸)
        //     = 0.4636476090 * (1 + 0.0107484553 + 0.0004621171 + 0.0000198677 + 0.0000010679)
        //     = 0.4636476090 * 1.0112315080 = 0.4688550710
        // scale = θ_d / r = 0.9377101420
        // u = 200 * 0.9377101420 * 0.3 + 320 = 376.2626085, v = 200 * 0.9377101420 * 0.4 + 240 = 315.0168114
        let cam = PinholeCamera {
            width: 640,
            height: 480,
            fx: 200.0,
            fy: 200.0,
            cx: 320.0,
            cy: 240.0,
            distortion: Distortion::Equidistant { k1: 0.05, k2: 0.01, k3: 0.002, k4: 0.0005 },
        };
        let px = cam.project([0.3, 0.4, 1.0]).expect("in front of the camera");
        assert!(close(px, [376.2626085204124, 315.01681136054987], 1e-6), "{px:?}");
        let back = cam.undistort_pixel(px).expect("converges");
        assert!(close(back, [380.0, 320.0], 1e-6), "{back:?}");
    }

    #[test]
    fn paper_camera_values() {
        let cam = paper_camera();
        assert_eq!((cam.width, cam.height), (640, 360));
        assert_eq!(cam.distortion, Distortion::Radtan { k1: -0.2695, k2: 0.1992, p1: 0.00743, p2: 0.00217 });
        assert!(cam.validate().is_ok());
        // The optical axis hits the principal point whatever the distortion.
        let c = cam.project([0.0, 0.0, 4.0]).expect("in front");
        assert!(close(c, [cam.cx, cam.cy], 1e-12));
    }

    #[test]
    fn round_trip_across_paper_image() {
        let cam = paper_camera();
        // Every pixel of a 33 x 19 grid covering the image, corners included.
        for i in 0..=32 {
            for j in 0..=18 {
                let px = [f64::from(i) * 639.0 / 32.0, f64::from(j) * 359.0 / 18.0];
                let und = cam.undistort_pixel(px).expect("converges inside the image");
                // Re-project the undistorted ray and compare with the start.
                let n = cam.normalized_from_pixel(und);
                let again = cam.project([n[0] * 3.0, n[1] * 3.0, 3.0]).expect("in front");
                assert!(close(again, px, 1e-6), "{px:?} -> {und:?} -> {again:?}");
            }
        }
        // Barrel distortion (k1 < 0) moves corner pixels outward when undistorted.
        let corner = cam.undistort_pixel([0.0, 0.0]).expect("converges");
        assert!(corner[0] < 0.0 && corner[1] < 0.0, "{corner:?}");
    }

    #[test]
    fn zero_distortion_is_identity() {
        let mut cam = paper_camera();
        for distortion in
            [Distortion::None, Distortion::Radtan { k1: 0.0, k2: 0.0, p1: 0.0, p2: 0.0 }, Distortion::Equidistant { k1: 0.0, k2: 0.0, k3: 0.0, k4: 0.0 }]
        {
            cam.distortion = distortion.clone();
            for px in [[0.0, 0.0], [100.5, 300.25], [639.0, 359.0], [317.21, 190.37]] {
                let und = cam.undistort_pixel(px).expect("identity converges");
                // Equidistant with k = 0 is still atan / tan, not the identity, on normalised
                // coordinates; it is the identity on the pinhole image only through project().
                if matches!(distortion, Distortion::Equidistant { .. }) {
                    let n = cam.normalized_from_pixel(und);
                    let p = cam.project([n[0], n[1], 1.0]).expect("in front");
                    assert!(close(p, px, 1e-9), "{distortion:?} {px:?} {p:?}");
                } else {
                    assert!(close(und, px, 1e-12), "{distortion:?} {px:?} {und:?}");
                }
            }
            let p = [0.7, -0.4, 2.5];
            let a = cam.project(p).expect("in front");
            let b = cam.project_undistorted(p).expect("in front");
            if !matches!(distortion, Distortion::Equidistant { .. }) {
                assert!(close(a, b, 1e-12), "{distortion:?}");
            }
        }
    }

    #[test]
    fn behind_camera_does_not_project() {
        let cam = paper_camera();
        assert_eq!(cam.project([0.0, 0.0, 0.0]), None);
        assert_eq!(cam.project([0.1, 0.2, -1.0]), None);
        assert_eq!(cam.project([f64::NAN, 0.0, 1.0]), None);
    }

    #[test]
    fn in_view_bounds() {
        let cam = paper_camera();
        assert!(cam.in_view([0.0, 0.0]));
        assert!(cam.in_view([639.9, 359.9]));
        assert!(!cam.in_view([640.0, 10.0]));
        assert!(!cam.in_view([10.0, -0.1]));
        assert!(!cam.in_view([f64::NAN, 10.0]));
    }

    #[test]
    fn non_invertible_model_reports_error() {
        // k1 = -1 folds the image over at r² = 1/3: far out the inverse does not exist.
        let cam = PinholeCamera { distortion: Distortion::Radtan { k1: -1.0, k2: 0.0, p1: 0.0, p2: 0.0 }, ..paper_camera() };
        let err = cam.undistort_pixel([317.21 + 502.41 * 2.0, 190.37]).expect_err("no inverse");
        assert!(matches!(err, CameraError::NotConverged { .. } | CameraError::OutsideValidRegion { .. }), "{err}");
        // Equidistant: θ_d beyond the polynomial's maximum has no inverse below 90 degrees.
        let fish = PinholeCamera { distortion: Distortion::Equidistant { k1: -0.3, k2: 0.0, k3: 0.0, k4: 0.0 }, ..paper_camera() };
        assert!(fish.undistort_normalized([5.0, 0.0]).is_err());
        assert!(matches!(cam.undistort_pixel([f64::NAN, 0.0]), Err(CameraError::NonFinite(_))));
    }

    #[test]
    fn info_round_trip_and_validation() {
        let cam = paper_camera();
        let header = Header { robot: "r".into(), seq: 0, capture_ns: 0 };
        let info = cam.to_info(header, "front");
        assert_eq!(info.camera, "front");
        assert_eq!(PinholeCamera::from_info(&info), cam);
        let bad = PinholeCamera { fx: 0.0, ..cam.clone() };
        assert!(bad.validate().is_err());
        let bad = PinholeCamera { width: 0, ..cam.clone() };
        assert!(bad.validate().is_err());
        let bad = PinholeCamera { cy: f64::INFINITY, ..cam };
        assert!(bad.validate().is_err());
    }

    proptest! {
        #[test]
        fn undistort_inverts_distort(x in -0.7f64..0.7, y in -0.4f64..0.4) {
            for cam in [
                paper_camera(),
                PinholeCamera {
                    distortion: Distortion::Equidistant { k1: -0.02, k2: 0.01, k3: -0.003, k4: 0.0005 },
                    ..paper_camera()
                },
            ] {
                let d = cam.distort_normalized([x, y]);
                let u = cam.undistort_normalized(d).expect("converges");
                prop_assert!(close(u, [x, y], 1e-8), "{:?} -> {:?} -> {:?}", [x, y], d, u);
            }
        }
    }
}
