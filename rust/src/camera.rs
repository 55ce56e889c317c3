//! Pinhole camera with OpenCV distortion, in the project's one convention:
//! `x_cam = R (X_world - C)`, `R` world->camera, `C` the camera centre in world millimetres,
//! pixel `u = fx x' + cx`, `v = fy y' + cy` with `(x', y')` the distorted normalised coordinates.

use nalgebra::{Matrix3, Vector3};

use crate::error::{ensure_finite, CoreError, Result};

/// Points closer to the image plane than this (camera z, mm) are treated as behind the camera.
pub const MIN_DEPTH_MM: f64 = 1e-6;

/// Number of f64 values in a packed camera: R (9, row-major), C (3), fx fy cx cy (4),
/// k1 k2 p1 p2 k3 (5).
pub const PACKED_CAMERA_LEN: usize = 21;

#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Rotation world -> camera.
    pub r: Matrix3<f64>,
    /// Camera centre in world coordinates (mm).
    pub centre: Vector3<f64>,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// OpenCV order: k1, k2, p1, p2, k3.
    pub dist: [f64; 5],
    /// Largest squared normalised radius at which the radial distortion is still monotonic.
    /// Beyond it the OpenCV polynomial folds back and far-away points would land inside the
    /// image, so such points are reported invalid instead.
    pub max_r2: f64,
}

/// A projected point's pixel coordinates (only points in front of the camera and inside the
/// monotonic part of the distortion model are projected at all).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    pub u: f64,
    pub v: f64,
}

impl Camera {
    /// Builds a camera from R (world->camera), its centre in world mm, intrinsics and distortion.
    pub fn new(
        r: Matrix3<f64>,
        centre: Vector3<f64>,
        intrinsics: [f64; 4],
        dist: [f64; 5],
    ) -> Result<Self> {
        ensure_finite("camera.R", r.as_slice())?;
        ensure_finite("camera.centre", centre.as_slice())?;
        ensure_finite("camera.intrinsics", &intrinsics)?;
        ensure_finite("camera.distortion", &dist)?;
        let [fx, fy, cx, cy] = intrinsics;
        if fx <= 0.0 || fy <= 0.0 {
            return Err(CoreError::new(
                "camera.intrinsics",
                format!("expected fx > 0 and fy > 0, got fx={fx}, fy={fy}"),
            ));
        }
        let should_be_identity = r * r.transpose();
        let orthonormality_error = (should_be_identity - Matrix3::identity()).abs().max();
        if orthonormality_error > 1e-4 || r.determinant() < 0.0 {
            return Err(CoreError::new(
                "camera.R",
                format!(
                    "expected a rotation matrix (R R^T = I, det R = +1), got |R R^T - I| = \
                     {orthonormality_error:.2e}, det R = {:.4}",
                    r.determinant()
                ),
            ));
        }
        Ok(Self {
            r,
            centre,
            fx,
            fy,
            cx,
            cy,
            dist,
            max_r2: monotonic_radius_squared(dist[0], dist[1], dist[4]),
        })
    }

    /// Unpacks the 21-value layout described at [`PACKED_CAMERA_LEN`].
    pub fn from_packed(p: &[f64]) -> Result<Self> {
        if p.len() != PACKED_CAMERA_LEN {
            return Err(CoreError::new(
                "cameras",
                format!(
                    "expected {PACKED_CAMERA_LEN} values per camera, got {}",
                    p.len()
                ),
            ));
        }
        Self::new(
            Matrix3::from_row_slice(&p[0..9]),
            Vector3::new(p[9], p[10], p[11]),
            [p[12], p[13], p[14], p[15]],
            [p[16], p[17], p[18], p[19], p[20]],
        )
    }

    /// World point -> camera coordinates.
    #[inline]
    pub fn to_camera(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.r * (x - self.centre)
    }

    /// Camera coordinates -> pixel, or `None` behind the camera or past the distortion fold.
    #[inline]
    pub fn project_camera_point(&self, xc: &Vector3<f64>) -> Option<Projection> {
        if xc.z <= MIN_DEPTH_MM {
            return None;
        }
        let x = xc.x / xc.z;
        let y = xc.y / xc.z;
        let r2 = x * x + y * y;
        if r2 > self.max_r2 {
            return None;
        }
        let [k1, k2, p1, p2, k3] = self.dist;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y);
        Some(Projection {
            u: self.fx * xd + self.cx,
            v: self.fy * yd + self.cy,
        })
    }

    /// World point -> pixel, or `None` behind the camera or past the distortion fold.
    #[inline]
    pub fn project(&self, x: &Vector3<f64>) -> Option<Projection> {
        self.project_camera_point(&self.to_camera(x))
    }
}

/// Smallest positive s = r^2 where d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)] = 0, i.e. the root of
/// 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3; infinity when the radial model never folds (r^2 <= 1e4).
fn monotonic_radius_squared(k1: f64, k2: f64, k3: f64) -> f64 {
    let slope = |s: f64| 1.0 + s * (3.0 * k1 + s * (5.0 * k2 + s * 7.0 * k3));
    const S_MAX: f64 = 1e4;
    const STEPS: usize = 20_000;
    let mut lo = 0.0;
    for step in 1..=STEPS {
        // Geometric steps: fine near the optical axis, coarse far out.
        let hi = S_MAX * ((step as f64 / STEPS as f64).powi(4));
        if slope(hi) <= 0.0 {
            let (mut a, mut b) = (lo, hi);
            for _ in 0..60 {
                let m = 0.5 * (a + b);
                if slope(m) > 0.0 {
                    a = m
                } else {
                    b = m
                }
            }
            return a;
        }
        lo = hi;
    }
    f64::INFINITY
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn camera_looking_down_y(dist: [f64; 5]) -> Camera {
        // Camera at (0, -3000, 1000) looking along +y (world z-up): camera x = world x,
        // camera y = -world z, camera z = world y.
        let r = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        Camera::new(
            r,
            Vector3::new(0.0, -3000.0, 1000.0),
            [1000.0, 1000.0, 500.0, 400.0],
            dist,
        )
        .unwrap()
    }

    #[test]
    fn projects_a_point_on_the_axis_to_the_principal_point() {
        let cam = camera_looking_down_y([0.0; 5]);
        let p = cam.project(&Vector3::new(0.0, 0.0, 1000.0)).unwrap();
        assert!((p.u - 500.0).abs() < 1e-9 && (p.v - 400.0).abs() < 1e-9);
        // 300 mm to the right at 3000 mm depth: 100 px right; 300 mm up: 100 px up (v smaller).
        let p = cam.project(&Vector3::new(300.0, 0.0, 1300.0)).unwrap();
        assert!((p.u - 600.0).abs() < 1e-9 && (p.v - 300.0).abs() < 1e-9);
    }

    #[test]
    fn points_behind_the_camera_are_invalid_not_mirrored() {
        let cam = camera_looking_down_y([0.0; 5]);
        assert!(cam.project(&Vector3::new(0.0, -6000.0, 1000.0)).is_none());
        assert!(cam.project(&Vector3::new(0.0, -3000.0, 1000.0)).is_none());
    }

    #[test]
    fn distortion_matches_the_opencv_formula() {
        let dist = [-0.28, 0.17, -2e-4, 1.8e-5, -0.037];
        let cam = camera_looking_down_y(dist);
        let x = Vector3::new(700.0, 1000.0, 400.0);
        let xc = cam.to_camera(&x);
        let (xn, yn) = (xc.x / xc.z, xc.y / xc.z);
        let r2 = xn * xn + yn * yn;
        let radial = 1.0 + dist[0] * r2 + dist[1] * r2 * r2 + dist[4] * r2 * r2 * r2;
        let xd = xn * radial + 2.0 * dist[2] * xn * yn + dist[3] * (r2 + 2.0 * xn * xn);
        let yd = yn * radial + dist[2] * (r2 + 2.0 * yn * yn) + 2.0 * dist[3] * xn * yn;
        let p = cam.project(&x).unwrap();
        assert!((p.u - (1000.0 * xd + 500.0)).abs() < 1e-9);
        assert!((p.v - (1000.0 * yd + 400.0)).abs() < 1e-9);
    }

    #[test]
    fn points_past_the_distortion_fold_are_invalid() {
        let cam = camera_looking_down_y([-0.3, 0.0, 0.0, 0.0, 0.0]);
        // slope 1 - 0.9 s = 0 at s = 1.111
        assert!((cam.max_r2 - 1.0 / 0.9).abs() < 1e-9);
        assert!(cam.project(&Vector3::new(2000.0, 0.0, 1000.0)).is_some()); // r = 0.67
        assert!(cam.project(&Vector3::new(4000.0, 0.0, 1000.0)).is_none()); // r = 1.33
        assert_eq!(camera_looking_down_y([0.0; 5]).max_r2, f64::INFINITY);
    }

    #[test]
    fn rejects_non_rotations_and_bad_intrinsics() {
        let bad_r = Matrix3::new(2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        let err = Camera::new(bad_r, Vector3::zeros(), [1.0, 1.0, 0.0, 0.0], [0.0; 5]);
        assert_eq!(err.unwrap_err().argument, "camera.R");
        let mirror = Matrix3::new(-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        assert!(Camera::new(mirror, Vector3::zeros(), [1.0, 1.0, 0.0, 0.0], [0.0; 5]).is_err());
        let r = *Rotation3::from_euler_angles(0.1, 0.2, 0.3).matrix();
        let err = Camera::new(r, Vector3::zeros(), [0.0, 1.0, 0.0, 0.0], [0.0; 5]);
        assert_eq!(err.unwrap_err().argument, "camera.intrinsics");
        let err = Camera::new(r, Vector3::new(f64::NAN, 0.0, 0.0), [1.0; 4], [0.0; 5]);
        assert_eq!(err.unwrap_err().argument, "camera.centre");
    }
}
