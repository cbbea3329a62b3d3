use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

use crate::CoreError;

/// Pinhole intrinsics of an undistorted (rectified) image, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point, x, pixels.
    pub cx: f64,
    /// Principal point, y, pixels.
    pub cy: f64,
    /// Image width the intrinsics belong to, pixels.
    pub width_px: u32,
    /// Image height the intrinsics belong to, pixels.
    pub height_px: u32,
}

impl CameraIntrinsics {
    /// A pinhole camera; non-finite or non-positive focal lengths, a non-finite principal point
    /// and an empty image are refused.
    pub fn new(
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        width_px: u32,
        height_px: u32,
    ) -> Result<Self, CoreError> {
        for (what, v) in [("fx", fx), ("fy", fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(CoreError::OutOfRange {
                    what,
                    value: v,
                    expected: "finite and > 0",
                });
            }
        }
        for (what, v) in [("cx", cx), ("cy", cy)] {
            if !v.is_finite() {
                return Err(CoreError::NonFinite { what, value: v });
            }
        }
        // A camera with no pixels sees nothing: every frame would be refused later, one by one.
        for (what, v) in [("image width", width_px), ("image height", height_px)] {
            if v == 0 {
                return Err(CoreError::OutOfRange {
                    what,
                    value: 0.0,
                    expected: ">= 1 pixel",
                });
            }
        }
        Ok(Self {
            fx,
            fy,
            cx,
            cy,
            width_px,
            height_px,
        })
    }

    /// Projects a point in the camera optical frame to pixels; `None` behind the camera.
    pub fn project(&self, point_in_camera: &Point3<f64>) -> Option<Point2<f64>> {
        (point_in_camera.z > 0.0).then(|| {
            Point2::new(
                self.fx * point_in_camera.x / point_in_camera.z + self.cx,
                self.fy * point_in_camera.y / point_in_camera.z + self.cy,
            )
        })
    }

    /// The point at `depth_m` along the ray through `pixel`.
    pub fn unproject(&self, pixel: &Point2<f64>, depth_m: f64) -> Point3<f64> {
        Point3::new(
            (pixel.x - self.cx) / self.fx * depth_m,
            (pixel.y - self.cy) / self.fy * depth_m,
            depth_m,
        )
    }

    /// Whether a pixel lies inside the image.
    pub fn contains(&self, pixel: &Point2<f64>) -> bool {
        pixel.x >= 0.0
            && pixel.y >= 0.0
            && pixel.x < f64::from(self.width_px)
            && pixel.y < f64::from(self.height_px)
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    #[test]
    fn a_camera_without_pixels_is_refused() {
        assert!(CameraIntrinsics::new(500.0, 500.0, 0.0, 0.0, 0, 0).is_err());
        assert!(CameraIntrinsics::new(500.0, 500.0, 0.0, 0.0, 640, 0).is_err());
    }

    proptest! {
        #[test]
        fn unproject_inverts_project(u in 0.0f64..640.0, v in 0.0f64..480.0, d in 0.1f64..50.0) {
            let k = CameraIntrinsics::new(500.0, 510.0, 320.0, 240.0, 640, 480)
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            let p = k.unproject(&Point2::new(u, v), d);
            let px = k.project(&p).ok_or_else(|| TestCaseError::fail("behind camera"))?;
            prop_assert!((px.x - u).abs() < 1e-9 && (px.y - v).abs() < 1e-9);
        }
    }

    #[test]
    fn rejects_bad_focal_length() {
        assert!(CameraIntrinsics::new(0.0, 1.0, 0.0, 0.0, 1, 1).is_err());
        assert!(CameraIntrinsics::new(1.0, f64::NAN, 0.0, 0.0, 1, 1).is_err());
        assert!(CameraIntrinsics::new(1.0, 1.0, f64::INFINITY, 0.0, 1, 1).is_err());
    }
}
