use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::{CoreError, Timestamp};

/// The pose of the vehicle body in the world at one instant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StampedPose {
    /// When the body was there.
    pub stamp: Timestamp,
    /// Maps points from the body frame to the world frame.
    pub world_from_body: Isometry3<f64>,
}

/// A pose with its uncertainty.
///
/// The covariance is over the 6-vector `[δx, δy, δz, δθx, δθy, δθz]`: translation error in the
/// world frame (metres) then rotation error as a world-frame rotation vector (radians), i.e. the
/// true pose is `exp(δθ) * R` with position `t + δt`. Symmetric positive semi-definite; checked by
/// [`PoseWithCovariance::new`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// When the body was there.
    pub stamp: Timestamp,
    /// Maps points from the body frame to the world frame.
    pub world_from_body: Isometry3<f64>,
    /// Covariance of `[position in world, rotation vector in world]`, m² and rad².
    pub covariance: Matrix6<f64>,
}

impl PoseWithCovariance {
    /// Checks that the covariance is finite, symmetric (to 1e-9 relative) and has a
    /// non-negative diagonal. Full PSD is a property each estimator proves in its own tests.
    pub fn new(
        stamp: Timestamp,
        world_from_body: Isometry3<f64>,
        covariance: Matrix6<f64>,
    ) -> Result<Self, CoreError> {
        if let Some(bad) = covariance.iter().find(|v| !v.is_finite()) {
            return Err(CoreError::NonFinite {
                what: "pose covariance",
                value: *bad,
            });
        }
        let scale = covariance.abs().max().max(1e-300);
        let asym = (covariance - covariance.transpose()).abs().max() / scale;
        if asym > 1e-9 {
            return Err(CoreError::OutOfRange {
                what: "pose covariance asymmetry",
                value: asym,
                expected: "<= 1e-9 relative",
            });
        }
        if let Some(neg) = covariance.diagonal().iter().find(|v| **v < 0.0) {
            return Err(CoreError::OutOfRange {
                what: "pose covariance diagonal",
                value: *neg,
                expected: ">= 0",
            });
        }
        Ok(Self {
            stamp,
            world_from_body,
            covariance,
        })
    }

    /// The 1-sigma horizontal position error in metres: sqrt of the largest eigenvalue of the
    /// xy block, the figure the grid uses as `err_loc`.
    pub fn horizontal_sigma_m(&self) -> f64 {
        let (a, b, c) = (
            self.covariance[(0, 0)],
            self.covariance[(0, 1)],
            self.covariance[(1, 1)],
        );
        let mean = 0.5 * (a + c);
        let radius = (0.25 * (a - c) * (a - c) + b * b).sqrt();
        (mean + radius).max(0.0).sqrt()
    }
}

/// The cross-product matrix: `skew(v) * w == v.cross(w)`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Iterations of nalgebra's nearest-rotation fit in [`rotation_from_matrix`]. From a start this
/// close it converges in a few; the bound is what matters: unbounded (`from_matrix`), the fit
/// never ends on some inputs, a half-turn from its identity start among them (nalgebra issues
/// 1177, 1529).
const NEAREST_ROTATION_ITERATIONS: usize = 100;

/// The rotation nearest to `m`, a matrix that is a rotation up to rounding (a pose read from a
/// file, Umeyama's `U S Vᵀ`): Shepperd's closed form as the start, then nalgebra's iterative
/// fit, bounded. Always returns; the caller checks that `m` is near a rotation at all.
pub fn rotation_from_matrix(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    let start = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*m));
    let nearest = Rotation3::from_matrix_eps(
        m,
        f64::EPSILON,
        NEAREST_ROTATION_ITERATIONS,
        start.to_rotation_matrix(),
    );
    UnitQuaternion::from_rotation_matrix(&nearest)
}

/// Least-squares `(R, t, c)` with `y ≈ c R x + t` over paired points (Umeyama 1991); `c = 1`
/// without scale. `None` when `x` does not spread (or the SVD fails); `x` and `y` pair up.
pub fn umeyama(
    x: &[Point3<f64>],
    y: &[Point3<f64>],
    with_scale: bool,
) -> Option<(Matrix3<f64>, Vector3<f64>, f64)> {
    if x.is_empty() || x.len() != y.len() {
        return None;
    }
    let n = x.len() as f64;
    let mean = |p: &[Point3<f64>]| p.iter().fold(Vector3::zeros(), |a, q| a + q.coords) / n;
    let (mean_x, mean_y) = (mean(x), mean(y));
    let mut sigma = Matrix3::zeros();
    let mut var_x = 0.0;
    for (px, py) in x.iter().zip(y) {
        let dx = px.coords - mean_x;
        sigma += (py.coords - mean_y) * dx.transpose();
        var_x += dx.norm_squared();
    }
    sigma /= n;
    var_x /= n;
    let svd = sigma.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return None;
    };
    let mut s = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let rotation = u * s * v_t;
    let scale = if with_scale {
        if var_x <= f64::EPSILON {
            return None;
        }
        (Matrix3::from_diagonal(&svd.singular_values) * s).trace() / var_x
    } else {
        1.0
    };
    let translation = mean_y - scale * rotation * mean_x;
    Some((rotation, translation, scale))
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion, Vector3};
    use proptest::prelude::*;

    use super::*;

    fn isometry() -> impl Strategy<Value = Isometry3<f64>> {
        (
            prop::array::uniform3(-100.0f64..100.0),
            prop::array::uniform3(-std::f64::consts::PI..std::f64::consts::PI),
        )
            .prop_map(|(t, r)| {
                Isometry3::from_parts(
                    Translation3::new(t[0], t[1], t[2]),
                    UnitQuaternion::from_euler_angles(r[0], r[1], r[2]),
                )
            })
    }

    fn max_diff(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
        (a.to_homogeneous() - b.to_homogeneous()).abs().max()
    }

    proptest! {
        #[test]
        fn skew_is_the_cross_product(
            v in prop::array::uniform3(-50.0f64..50.0),
            w in prop::array::uniform3(-50.0f64..50.0),
        ) {
            let (v, w) = (Vector3::from(v), Vector3::from(w));
            prop_assert!((skew(&v) * w - v.cross(&w)).norm() <= 1e-9 * (1.0 + v.norm() * w.norm()));
            prop_assert!((skew(&v) + skew(&v).transpose()).norm() == 0.0);
        }

        #[test]
        fn point_transform_round_trips(x in isometry(), p in prop::array::uniform3(-50.0f64..50.0)) {
            let point_in_body = nalgebra::Point3::new(p[0], p[1], p[2]);
            let point_in_world = x * point_in_body;
            let back = x.inverse() * point_in_world;
            prop_assert!((back - point_in_body).norm() < 1e-9);
        }
    }

    #[test]
    fn a_half_turn_is_recovered_where_the_unbounded_fit_never_ends() {
        // Half-turns about these axes: nalgebra 0.33's `from_matrix` iterates for ever on them
        // (found by a sweep of 2,000 axes, after the alignment of a 10-minute simulated mission
        // never returned on a NaN pose).
        for axis in [
            Vector3::new(
                -0.296_421_041_146_382_5,
                -0.868_661_469_614_346,
                0.396_940_571_840_595_9,
            ),
            Vector3::new(
                0.407_768_883_037_365_8,
                -0.380_056_338_790_424_4,
                -0.830_229_918_379_045_8,
            ),
            Vector3::z(),
        ] {
            let axis = nalgebra::Unit::new_normalize(axis);
            let m = *Rotation3::from_axis_angle(&axis, std::f64::consts::PI).matrix();
            let q = rotation_from_matrix(&m);
            let error = (q.to_rotation_matrix().matrix() - m).abs().max();
            assert!(error < 1e-12, "{axis:?}: error {error}");
        }
    }

    proptest! {
        #[test]
        fn the_nearest_rotation_of_a_rotation_is_itself(x in isometry(), noise in -1e-9f64..1e-9) {
            let m = x.rotation.to_rotation_matrix().into_inner().add_scalar(noise);
            let q = rotation_from_matrix(&m);
            prop_assert!(q.angle_to(&x.rotation) < 1e-8);
        }
    }

    #[test]
    fn covariance_checks() -> Result<(), Box<dyn std::error::Error>> {
        let t = Timestamp::new(1.0)?;
        let pose = Isometry3::translation(1.0, 2.0, 3.0);
        let mut cov = Matrix6::identity() * 0.01;
        cov[(0, 1)] = 0.002;
        cov[(1, 0)] = 0.002;
        let p = PoseWithCovariance::new(t, pose, cov)?;
        // Eigenvalues of [[0.01, 0.002], [0.002, 0.01]] are 0.012 and 0.008.
        assert!((p.horizontal_sigma_m() - 0.012f64.sqrt()).abs() < 1e-12);
        cov[(0, 1)] = 0.5;
        assert!(PoseWithCovariance::new(t, pose, cov).is_err());
        let mut nan = Matrix6::identity();
        nan[(3, 3)] = f64::NAN;
        assert!(matches!(
            PoseWithCovariance::new(t, pose, nan),
            Err(CoreError::NonFinite { .. })
        ));
        Ok(())
    }

    #[test]
    fn serde_round_trip() -> Result<(), Box<dyn std::error::Error>> {
        let p = PoseWithCovariance::new(
            Timestamp::new(2.5)?,
            Isometry3::from_parts(
                Translation3::new(1.0, -2.0, 0.5),
                UnitQuaternion::from_scaled_axis(Vector3::new(0.1, 0.2, -0.3)),
            ),
            Matrix6::identity() * 1e-3,
        )?;
        let json = serde_json::to_string(&p)?;
        let back: PoseWithCovariance = serde_json::from_str(&json)?;
        // nalgebra renormalises a unit quaternion on deserialisation, so the last bit may move.
        assert!(max_diff(&back.world_from_body, &p.world_from_body) < 1e-15);
        assert_eq!((back.stamp, back.covariance), (p.stamp, p.covariance));
        Ok(())
    }
}
