//! Puts a monocular SLAM map into the world frame.
//!
//! A monocular map is known up to a similarity: its origin is the camera of its first
//! keyframe and its unit is the initial baseline. The pipeline fixes the rigid part with the
//! fused pose at the origin frame (which, before any SLAM update, is the start fix carried
//! forward by IMU, DVL and depth) and the scale by least squares over the warm-up.

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, Vector3};
use uw_core::PoseWithCovariance;

/// `pose` with its translation multiplied by `scale` (a change of length unit).
pub fn scaled(pose: &Isometry3<f64>, scale: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector * scale),
        pose.rotation,
    )
}

/// world = world_from_map · (scale · map).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MapAnchor {
    /// The map's frame in the world, metres (after scaling).
    pub world_from_map: Isometry3<f64>,
    /// World metres per map unit.
    pub scale: f64,
}

impl MapAnchor {
    /// A map point in the world, metric.
    pub fn point_in_world(&self, point_in_map: &nalgebra::Point3<f64>) -> nalgebra::Point3<f64> {
        self.world_from_map * nalgebra::Point3::from(point_in_map.coords * self.scale)
    }

    /// A SLAM camera pose in the world, metric.
    pub fn world_from_camera(&self, map_from_camera: &Isometry3<f64>) -> Isometry3<f64> {
        self.world_from_map * scaled(map_from_camera, self.scale)
    }

    /// The body pose and covariance the estimator receives for a SLAM camera pose: the
    /// tracker's covariance (map units, world-aligned 6-vector) rotated into the world and
    /// scaled, with the scale's own uncertainty growing with distance from the map origin.
    pub fn body_measurement(
        &self,
        stamp: uw_core::Timestamp,
        map_from_camera: &Isometry3<f64>,
        covariance_in_map: &Matrix6<f64>,
        body_from_camera: &Isometry3<f64>,
        scale_sigma: f64,
        min_sigma_m: f64,
    ) -> Result<PoseWithCovariance, uw_core::CoreError> {
        let world_from_camera = self.world_from_camera(map_from_camera);
        let world_from_body = world_from_camera * body_from_camera.inverse();
        let r = self
            .world_from_map
            .rotation
            .to_rotation_matrix()
            .into_inner();
        let mut cov = Matrix6::zeros();
        let pos: Matrix3<f64> = r
            * covariance_in_map.fixed_view::<3, 3>(0, 0)
            * r.transpose()
            * (self.scale * self.scale);
        let distance_m = map_from_camera.translation.vector.norm() * self.scale;
        let extra = (scale_sigma * distance_m).powi(2) + min_sigma_m * min_sigma_m;
        cov.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(pos + Matrix3::identity() * extra));
        let rot: Matrix3<f64> = r * covariance_in_map.fixed_view::<3, 3>(3, 3) * r.transpose();
        cov.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(rot + Matrix3::identity() * 1e-6));
        let cov = 0.5 * (cov + cov.transpose());
        PoseWithCovariance::new(stamp, world_from_body, cov)
    }
}

/// A SLAM camera pose as the body pose in the map (map units) for an estimator that holds
/// the anchor itself ([`uw_core::StateEstimator::anchor_map`]): the camera-to-body lever arm
/// is divided by `scale`, the position sigma floored at `min_sigma_m` (metres) and the
/// orientation sigma at `min_sigma_rad`.
pub fn map_measurement(
    stamp: uw_core::Timestamp,
    map_from_camera: &Isometry3<f64>,
    covariance_in_map: &Matrix6<f64>,
    body_from_camera: &Isometry3<f64>,
    scale: f64,
    min_sigma_m: f64,
    min_sigma_rad: f64,
) -> Result<PoseWithCovariance, uw_core::CoreError> {
    let lever = scaled(&body_from_camera.inverse(), 1.0 / scale);
    let mut cov = *covariance_in_map;
    let floor = (min_sigma_m / scale).powi(2);
    for i in 0..3 {
        cov[(i, i)] += floor;
        cov[(i + 3, i + 3)] += min_sigma_rad * min_sigma_rad;
    }
    let cov = 0.5 * (cov + cov.transpose());
    PoseWithCovariance::new(stamp, map_from_camera * lever, cov)
}

/// Least-squares scale from pairs (world displacement, map displacement rotated into the
/// world): s = Σ w·m / Σ m·m.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ScaleFit {
    dot: f64,
    norm2: f64,
    world2: f64,
    pairs: usize,
}

impl ScaleFit {
    /// Adds one pair: a displacement of the vehicle in the world, metres, and the same
    /// displacement of the camera in the map, rotated into the world.
    pub fn add(&mut self, world_displacement_m: &Vector3<f64>, map_in_world: &Vector3<f64>) {
        self.dot += world_displacement_m.dot(map_in_world);
        self.norm2 += map_in_world.norm_squared();
        self.world2 += world_displacement_m.norm_squared();
        self.pairs += 1;
    }

    /// Pairs added so far.
    pub fn pairs(&self) -> usize {
        self.pairs
    }

    /// Share of the world displacements the fitted map ones leave unexplained, in [0, 1]:
    /// 0 when SLAM's path has the dead-reckoned shape, large when the two disagree.
    pub fn residual_fraction(&self) -> f64 {
        if self.norm2 <= 0.0 || self.world2 <= 0.0 {
            return 1.0;
        }
        (1.0 - self.dot * self.dot / (self.norm2 * self.world2)).clamp(0.0, 1.0)
    }

    /// `None` until there is a positive, finite fit.
    pub fn scale(&self) -> Option<f64> {
        let s = self.dot / self.norm2;
        (self.norm2 > 0.0 && s.is_finite() && s > 0.0).then_some(s)
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Point3, UnitQuaternion};
    use proptest::prelude::*;

    use super::*;

    proptest! {
        #[test]
        fn anchored_poses_and_points_agree(
            s in 0.1f64..10.0, yaw in -3.0f64..3.0, tx in -5.0f64..5.0,
            px in -3.0f64..3.0, py in -3.0f64..3.0, pz in 0.5f64..4.0,
        ) {
            let anchor = MapAnchor {
                world_from_map: Isometry3::from_parts(
                    Translation3::new(tx, 1.0, -10.0),
                    UnitQuaternion::from_euler_angles(0.2, -0.1, yaw),
                ),
                scale: s,
            };
            let map_from_camera = Isometry3::from_parts(
                Translation3::new(0.5, -0.2, 0.1),
                UnitQuaternion::from_euler_angles(0.05, 0.1, 0.3),
            );
            // A point seen in the camera lands in the same world place both ways.
            let point_in_camera = Point3::new(px, py, pz);
            let point_in_map = map_from_camera * Point3::from(point_in_camera.coords / s);
            let a = anchor.point_in_world(&point_in_map);
            let b = anchor.world_from_camera(&map_from_camera) * point_in_camera;
            prop_assert!((a - b).norm() < 1e-9);
            let m = anchor.body_measurement(
                uw_core::Timestamp::from_nanos(0), &map_from_camera, &(Matrix6::identity() * 1e-4),
                &Isometry3::identity(), 0.02, 0.01,
            ).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let eig = m.covariance.symmetric_eigenvalues();
            prop_assert!(eig.iter().all(|&e| e > 0.0));
        }
    }

    #[test]
    fn scale_fit_recovers_the_ratio() {
        let mut fit = ScaleFit::default();
        assert_eq!(fit.scale(), None);
        for k in 1..20 {
            let m = Vector3::new(f64::from(k) * 0.1, 0.02 * f64::from(k % 3), 0.0);
            fit.add(&(m * 2.5), &m);
        }
        assert!((fit.scale().unwrap_or(0.0) - 2.5).abs() < 1e-12);
        assert!(fit.residual_fraction() < 1e-12);
        // A path at right angles to the other explains none of it.
        let mut crossed = ScaleFit::default();
        crossed.add(&Vector3::new(1.0, 0.0, 0.0), &Vector3::new(0.0, 1.0, 0.0));
        assert!((crossed.residual_fraction() - 1.0).abs() < 1e-12);
    }
}
