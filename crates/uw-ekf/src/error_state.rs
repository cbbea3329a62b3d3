//! The models of [`crate::UwEkf`], as pure functions of the nominal state: the propagation step
//! with its error-state transition Φ and process noise Q, and each measurement's prediction
//! with its Jacobian H. The error state is `[δp, δv, δθ, δb_g, δb_a, δλ]` with the orientation
//! error in the body frame (`q_true = q · exp(δθ)`) and `λ` the log of the map scale. The tests
//! check every Jacobian against central finite differences of these same functions, through
//! [`Nominal::inject`].

use nalgebra::{Isometry3, Matrix3, SMatrix, SVector, UnitQuaternion, Vector3};
use uw_core::{ImuSample, Timestamp, skew};

use crate::UwEkfConfig;

/// Error-state size: δp, δv, δθ, δb_g, δb_a, δλ (log map scale).
pub(crate) const N: usize = 16;
pub(crate) type Cov = SMatrix<f64, N, N>;
pub(crate) const GRAVITY: Vector3<f64> = Vector3::new(0.0, 0.0, -9.81);

#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Nominal {
    pub(crate) stamp: Timestamp,
    pub(crate) p: Vector3<f64>,
    pub(crate) v: Vector3<f64>,
    pub(crate) q: UnitQuaternion<f64>,
    pub(crate) bg: Vector3<f64>,
    pub(crate) ba: Vector3<f64>,
    pub(crate) log_scale: f64,
    pub(crate) cov: Cov,
    /// The IMU sample in force (zero-order hold) and when the last one arrived.
    pub(crate) imu: Option<ImuSample>,
    pub(crate) thrust_body_n: Vector3<f64>,
}

impl Nominal {
    /// Adds an error-state correction to the nominal state.
    pub(crate) fn inject(&mut self, dx: &SVector<f64, N>) {
        self.p += dx.fixed_rows::<3>(0);
        self.v += dx.fixed_rows::<3>(3);
        self.q *= UnitQuaternion::from_scaled_axis(dx.fixed_rows::<3>(6).into_owned());
        self.bg += dx.fixed_rows::<3>(9);
        self.ba += dx.fixed_rows::<3>(12);
        self.log_scale += dx[15];
    }
}

/// How a propagation step moved the state.
pub(crate) struct Step {
    /// Error-state transition.
    pub(crate) phi: Cov,
    /// Process noise added over the step.
    pub(crate) q: Cov,
    /// Whether the thrust/drag model stood in for a silent IMU.
    pub(crate) by_model: bool,
}

/// Moves the nominal state `dt` seconds on (not its covariance or stamp): with the held IMU
/// sample while it is younger than `imu_timeout_s` at `stamp`, else with the thrust/drag model.
pub(crate) fn propagate(x: &mut Nominal, stamp: Timestamp, dt: f64, c: &UwEkfConfig) -> Step {
    let imu = x.imu.filter(|s| stamp - s.stamp <= c.imu_timeout_s);
    let mut phi = Cov::identity();
    let mut q = Cov::zeros();
    let r = x.q.to_rotation_matrix().into_inner();
    let by_model = imu.is_none();
    match imu {
        Some(s) => {
            let w = s.angular_velocity_radps - x.bg;
            let a_body = s.linear_acceleration_mps2 - x.ba;
            let a = r * a_body + GRAVITY;
            x.p += x.v * dt + a * (0.5 * dt * dt);
            x.v += a * dt;
            let dq = UnitQuaternion::from_scaled_axis(w * dt);
            x.q *= dq;
            // The exact derivatives of this discrete step: the acceleration error
            // δa = -R [a_body]× δθ - R δb_a moves v by δa dt and p by δa dt² / 2, and a gyro
            // bias error turns the step's rotation through the right Jacobian of SO(3).
            let da_dtheta = -r * skew(&a_body);
            phi.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&(Matrix3::identity() * dt));
            phi.fixed_view_mut::<3, 3>(0, 6)
                .copy_from(&(da_dtheta * (0.5 * dt * dt)));
            phi.fixed_view_mut::<3, 3>(0, 12)
                .copy_from(&(-r * (0.5 * dt * dt)));
            phi.fixed_view_mut::<3, 3>(3, 6)
                .copy_from(&(da_dtheta * dt));
            phi.fixed_view_mut::<3, 3>(3, 12).copy_from(&(-r * dt));
            phi.fixed_view_mut::<3, 3>(6, 6)
                .copy_from(&dq.inverse().to_rotation_matrix().into_inner());
            phi.fixed_view_mut::<3, 3>(6, 9)
                .copy_from(&(-right_jacobian(&(w * dt)) * dt));
            let diag = |q: &mut Cov, at: usize, v: f64| {
                for i in 0..3 {
                    q[(at + i, at + i)] = v;
                }
            };
            diag(&mut q, 3, (c.accel_noise_mps2 * dt).powi(2));
            diag(&mut q, 6, (c.gyro_noise_radps * dt).powi(2));
            diag(&mut q, 9, c.gyro_bias_walk.powi(2) * dt);
            diag(&mut q, 12, c.accel_bias_walk.powi(2) * dt);
        }
        None => {
            // m v' = R F - k |v| v, attitude held.
            let drag = x.v * (c.drag_quadratic * x.v.norm());
            let a = (r * x.thrust_body_n - drag) / c.mass_kg;
            // Derivatives at the state the step starts from: ∂a/∂v of the drag, and
            // ∂a/∂δθ = -R [F]× / m of the thrust turned by an attitude error.
            let speed = x.v.norm();
            let dadv = -(Matrix3::identity() * speed
                + if speed > 1e-9 {
                    x.v * x.v.transpose() / speed
                } else {
                    Matrix3::zeros()
                })
                * (c.drag_quadratic / c.mass_kg);
            let da_dtheta = -r * skew(&x.thrust_body_n) / c.mass_kg;
            x.p += x.v * dt + a * (0.5 * dt * dt);
            x.v += a * dt;
            phi.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&(Matrix3::identity() * dt + dadv * (0.5 * dt * dt)));
            phi.fixed_view_mut::<3, 3>(0, 6)
                .copy_from(&(da_dtheta * (0.5 * dt * dt)));
            phi.fixed_view_mut::<3, 3>(3, 3)
                .copy_from(&(Matrix3::identity() + dadv * dt));
            phi.fixed_view_mut::<3, 3>(3, 6)
                .copy_from(&(da_dtheta * dt));
            for i in 0..3 {
                q[(3 + i, 3 + i)] =
                    (c.model_accel_noise_mps2 * dt).powi(2) + c.model_accel_noise_mps2.powi(2) * dt;
                q[(6 + i, 6 + i)] = (0.01 * dt).powi(2);
            }
        }
    }
    if c.estimate_map_scale {
        q[(15, 15)] = c.log_scale_walk * c.log_scale_walk * dt;
    }
    Step { phi, q, by_model }
}

/// The right Jacobian of SO(3) at `phi`: `exp(phi + δ) ≈ exp(phi) exp(J_r(phi) δ)`.
fn right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let angle = phi.norm();
    let k = skew(phi);
    // Below this angle the closed form loses digits; its Taylor series is exact to 1e-16.
    const SMALL_ANGLE_RAD: f64 = 1e-4;
    let (a, b) = if angle < SMALL_ANGLE_RAD {
        (
            0.5 - angle * angle / 24.0,
            1.0 / 6.0 - angle * angle / 120.0,
        )
    } else {
        let a2 = angle * angle;
        (
            (1.0 - angle.cos()) / a2,
            (angle - angle.sin()) / (a2 * angle),
        )
    };
    Matrix3::identity() - k * a + k * k * b
}

/// Depth below the surface, `-p_z`, and its Jacobian.
pub(crate) fn depth_model(x: &Nominal) -> (f64, SMatrix<f64, 1, N>) {
    let mut h = SMatrix::<f64, 1, N>::zeros();
    h[(0, 2)] = -1.0;
    (-x.p.z, h)
}

/// The DVL's body-frame velocity `Rᵀ v` and its Jacobian.
pub(crate) fn dvl_model(x: &Nominal) -> (Vector3<f64>, SMatrix<f64, 3, N>) {
    let rt = x.q.inverse().to_rotation_matrix().into_inner();
    let predicted = rt * x.v;
    let mut h = SMatrix::<f64, 3, N>::zeros();
    h.fixed_view_mut::<3, 3>(0, 3).copy_from(&rt);
    h.fixed_view_mut::<3, 3>(0, 6).copy_from(&skew(&predicted));
    (predicted, h)
}

/// The SLAM position in map units, `e^{-λ} map_from_world · p`, and its Jacobian.
pub(crate) fn pose_position_model(
    x: &Nominal,
    map_from_world: &Isometry3<f64>,
) -> (Vector3<f64>, SMatrix<f64, 3, N>) {
    let s_inv = (-x.log_scale).exp();
    let predicted = (map_from_world * nalgebra::Point3::from(x.p)).coords * s_inv;
    let mut h = SMatrix::<f64, 3, N>::zeros();
    let r_mw = map_from_world.rotation.to_rotation_matrix().into_inner();
    h.fixed_view_mut::<3, 3>(0, 0).copy_from(&(r_mw * s_inv));
    h.fixed_view_mut::<3, 1>(0, 15).copy_from(&(-predicted));
    (predicted, h)
}

/// The SLAM orientation `q_mw q` and the Jacobian of the body-frame rotation error
/// `log(q_predictedᵀ q_measured)` with respect to δθ (identity at the prediction).
pub(crate) fn pose_rotation_model(
    x: &Nominal,
    map_from_world: &Isometry3<f64>,
) -> (UnitQuaternion<f64>, SMatrix<f64, 3, N>) {
    let mut h = SMatrix::<f64, 3, N>::zeros();
    h.fixed_view_mut::<3, 3>(0, 6)
        .copy_from(&Matrix3::identity());
    (map_from_world.rotation * x.q, h)
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    /// The error-state difference `b ⊖ a`: what [`Nominal::inject`] adds to `a` to give `b`.
    fn difference(a: &Nominal, b: &Nominal) -> SVector<f64, N> {
        let mut d = SVector::<f64, N>::zeros();
        d.fixed_rows_mut::<3>(0).copy_from(&(b.p - a.p));
        d.fixed_rows_mut::<3>(3).copy_from(&(b.v - a.v));
        d.fixed_rows_mut::<3>(6)
            .copy_from(&(a.q.inverse() * b.q).scaled_axis());
        d.fixed_rows_mut::<3>(9).copy_from(&(b.bg - a.bg));
        d.fixed_rows_mut::<3>(12).copy_from(&(b.ba - a.ba));
        d[15] = b.log_scale - a.log_scale;
        d
    }

    /// Step of the central differences: small against the state, large against rounding.
    const STEP: f64 = 1e-6;
    /// Largest difference allowed between an analytic and a numeric Jacobian entry. Central
    /// differences are exact to about 1e-9 here; a term the analytic Jacobian leaves out (one
    /// of order dt² at the smallest dt tried, 1 ms) is larger than this.
    const TOLERANCE: f64 = 2e-7;

    /// `∂ g(δ) / ∂ δ` at δ = 0 by central differences, `g` taking the injected state.
    fn numeric<const M: usize>(
        x: &Nominal,
        g: impl Fn(&Nominal) -> SVector<f64, M>,
    ) -> SMatrix<f64, M, N> {
        let mut jacobian = SMatrix::<f64, M, N>::zeros();
        for j in 0..N {
            let at = |sign: f64| {
                let mut y = x.clone();
                y.inject(&(SVector::<f64, N>::ith(j, sign * STEP)));
                g(&y)
            };
            jacobian.set_column(j, &((at(1.0) - at(-1.0)) / (2.0 * STEP)));
        }
        jacobian
    }

    fn assert_close<const M: usize>(
        what: &str,
        analytic: &SMatrix<f64, M, N>,
        numeric: &SMatrix<f64, M, N>,
    ) -> Result<(), TestCaseError> {
        let worst = (analytic - numeric).abs().max();
        prop_assert!(
            worst <= TOLERANCE,
            "{what}: analytic and numeric Jacobians differ by {worst:e}\nanalytic {analytic}\nnumeric {numeric}"
        );
        Ok(())
    }

    fn vector(bound: f64) -> impl Strategy<Value = Vector3<f64>> {
        [-bound..bound, -bound..bound, -bound..bound].prop_map(|[x, y, z]| Vector3::new(x, y, z))
    }

    prop_compose! {
        fn nominal()(
            p in vector(20.0),
            v in vector(2.0),
            attitude in vector(3.0),
            bg in vector(0.05),
            ba in vector(0.3),
            log_scale in -1.0..1.0f64,
            thrust in vector(60.0),
        ) -> Nominal {
            Nominal {
                stamp: Timestamp::from_nanos(1_000_000_000),
                p,
                v,
                q: UnitQuaternion::from_scaled_axis(attitude),
                bg,
                ba,
                log_scale,
                cov: Cov::identity(),
                imu: None,
                thrust_body_n: thrust,
            }
        }
    }

    fn config() -> UwEkfConfig {
        UwEkfConfig {
            estimate_map_scale: true,
            ..UwEkfConfig::default()
        }
    }

    /// Φ against the numeric derivative of the propagated error with respect to the error
    /// before the step.
    fn check_transition(x: &Nominal, dt: f64, what: &str) -> Result<(), TestCaseError> {
        let c = config();
        let stamp = Timestamp::new(x.stamp.as_secs() + dt)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        let dt = stamp - x.stamp;
        let mut reference = x.clone();
        let step = propagate(&mut reference, stamp, dt, &c);
        let numeric = numeric(x, |y| {
            let mut y = y.clone();
            propagate(&mut y, stamp, dt, &c);
            difference(&reference, &y)
        });
        assert_close(what, &step.phi, &numeric)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn imu_transition_matches_finite_differences(
            x in nominal(),
            gyro in vector(1.5),
            accel in vector(15.0),
            dt in 0.001..0.05f64,
        ) {
            let mut x = x;
            x.imu = Some(ImuSample {
                stamp: x.stamp,
                angular_velocity_radps: gyro,
                linear_acceleration_mps2: accel,
            });
            check_transition(&x, dt, "IMU propagation")?;
        }

        #[test]
        fn thrust_drag_transition_matches_finite_differences(
            x in nominal(),
            dt in 0.001..0.05f64,
        ) {
            check_transition(&x, dt, "thrust/drag propagation")?;
        }

        #[test]
        fn measurement_jacobians_match_finite_differences(
            x in nominal(),
            map_translation in vector(5.0),
            map_rotation in vector(3.0),
        ) {
            let map_from_world = Isometry3::from_parts(
                map_translation.into(),
                UnitQuaternion::from_scaled_axis(map_rotation),
            );
            let (_, h) = depth_model(&x);
            assert_close("depth", &h, &numeric(&x, |y| SVector::<f64, 1>::new(depth_model(y).0)))?;
            let (_, h) = dvl_model(&x);
            assert_close("DVL", &h, &numeric(&x, |y| dvl_model(y).0))?;
            let (_, h) = pose_position_model(&x, &map_from_world);
            assert_close("SLAM position", &h, &numeric(&x, |y| pose_position_model(y, &map_from_world).0))?;
            let (predicted, h) = pose_rotation_model(&x, &map_from_world);
            let error = |y: &Nominal| {
                (predicted.inverse() * pose_rotation_model(y, &map_from_world).0).scaled_axis()
            };
            assert_close("SLAM orientation", &h, &numeric(&x, error))?;
        }
    }
}
