use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};
use uw_core::{
    EstimatorStep, Measurement, PoseWithCovariance, StageError, StateEstimator, Timestamp,
};

use crate::EkfError;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
/// The paper's filter constants (their defaults are the paper's).
pub struct PaperEkfConfig {
    /// Vehicle mass `m`, kg.
    pub mass_kg: f64,
    /// Quadratic drag coefficient `Dv` of `v' = (F − Dv v|v| − Dc |v| v) / m`.
    pub dv: f64,
    /// Second drag coefficient `Dc` of the same model.
    pub dc: f64,
    /// Diagonal of the process noise `Q` per second, `[x, y, z, roll, pitch, yaw]`.
    pub q_diag: [f64; 6],
    /// Diagonal of the pose measurement noise `R`.
    pub r_diag: [f64; 6],
    /// Diagonal of the initial covariance.
    pub initial_covariance_diag: [f64; 6],
    /// The paper's adaptive Q (scale raised while innovations exceed their prediction).
    pub adaptive_q: bool,
    /// Adaptation rate β of the Q scale.
    pub adaptive_rate: f64,
    /// Upper bound of the Q scale.
    pub q_scale_max: f64,
}

impl Default for PaperEkfConfig {
    /// The paper's constants.
    fn default() -> Self {
        Self {
            mass_kg: 50.0,
            dv: 0.5,
            dc: 0.3,
            q_diag: [1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6],
            r_diag: [1e-3, 1e-3, 1e-3, 1e-5, 1e-5, 1e-5],
            initial_covariance_diag: [1e-2, 1e-2, 1e-2, 1e-3, 1e-3, 1e-3],
            adaptive_q: true,
            adaptive_rate: 0.1,
            q_scale_max: 1e4,
        }
    }
}

/// The paper's EKF (see the crate docs).
#[derive(Debug, Clone)]
pub struct PaperEkf {
    /// The constants it runs with.
    pub config: PaperEkfConfig,
    /// `[x, y, z, roll, pitch, yaw]`, world frame, ZYX Euler angles.
    pub x: Vector6<f64>,
    /// State covariance.
    pub p: Matrix6<f64>,
    /// Body velocity from the drag model (an input-driven quantity, not estimated).
    pub velocity_body_mps: Vector3<f64>,
    thrust_body_n: Vector3<f64>,
    /// Current scale of `Q` (1 without adaptation).
    pub q_scale: f64,
    stamp: Option<Timestamp>,
    initialised: bool,
    /// Normalised innovation squared of the last update.
    pub last_nis: Option<f64>,
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

fn rx(a: f64) -> (Matrix3<f64>, Matrix3<f64>) {
    let (s, c) = a.sin_cos();
    (
        Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c),
        Matrix3::new(0.0, 0.0, 0.0, 0.0, -s, -c, 0.0, c, -s),
    )
}
fn ry(a: f64) -> (Matrix3<f64>, Matrix3<f64>) {
    let (s, c) = a.sin_cos();
    (
        Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c),
        Matrix3::new(-s, 0.0, c, 0.0, 0.0, 0.0, -c, 0.0, -s),
    )
}
fn rz(a: f64) -> (Matrix3<f64>, Matrix3<f64>) {
    let (s, c) = a.sin_cos();
    (
        Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
        Matrix3::new(-s, -c, 0.0, c, -s, 0.0, 0.0, 0.0, 0.0),
    )
}

impl PaperEkf {
    /// A filter with `config`; a mass or a Q, R or initial covariance entry that is not finite
    /// and positive is refused.
    pub fn new(config: PaperEkfConfig) -> Result<Self, EkfError> {
        let all = config
            .q_diag
            .iter()
            .chain(&config.r_diag)
            .chain(&config.initial_covariance_diag);
        if all
            .chain(std::iter::once(&config.mass_kg))
            .any(|v| !(v.is_finite() && *v > 0.0))
        {
            return Err(EkfError::Config(
                "mass and every Q, R and P0 entry must be finite and > 0".into(),
            ));
        }
        Ok(Self {
            p: Matrix6::from_diagonal(&Vector6::from(config.initial_covariance_diag)),
            config,
            x: Vector6::zeros(),
            velocity_body_mps: Vector3::zeros(),
            thrust_body_n: Vector3::zeros(),
            q_scale: 1.0,
            stamp: None,
            initialised: false,
            last_nis: None,
        })
    }

    /// Starts from a known state.
    pub fn initialise(&mut self, stamp: Timestamp, x: Vector6<f64>) {
        self.x = x;
        self.stamp = Some(stamp);
        self.initialised = true;
    }

    /// Sets the thrust held until the next thrust input.
    pub fn set_thrust(&mut self, force_in_body_n: Vector3<f64>) {
        self.thrust_body_n = force_in_body_n;
    }

    /// Motion model over `dt` with the held thrust; returns the Jacobian it used.
    pub fn predict(&mut self, dt: f64) -> Matrix6<f64> {
        let c = &self.config;
        let v = self.velocity_body_mps;
        let drag = v.map(|vi| c.dv * vi * vi.abs() + c.dc * vi.abs() * vi);
        let v = v + (self.thrust_body_n - drag) * (dt / c.mass_kg);
        self.velocity_body_mps = v;
        let (roll, pitch, yaw) = (self.x[3], self.x[4], self.x[5]);
        let ((rx, drx), (ry, dry), (rz, drz)) = (rx(roll), ry(pitch), rz(yaw));
        let r = rz * ry * rx;
        let step = r * v * dt;
        self.x[0] += step.x;
        self.x[1] += step.y;
        self.x[2] += step.z;
        let mut f = Matrix6::identity();
        let columns = [
            rz * ry * drx * v * dt,
            rz * dry * rx * v * dt,
            drz * ry * rx * v * dt,
        ];
        for (k, col) in columns.iter().enumerate() {
            f.fixed_view_mut::<3, 1>(0, 3 + k).copy_from(col);
        }
        let q = Matrix6::from_diagonal(&Vector6::from(c.q_diag)) * self.q_scale;
        self.p = f * self.p * f.transpose() + q;
        f
    }

    /// The 6-DoF pose observation `z = [x, y, z, roll, pitch, yaw]`, angles wrapped in the
    /// residual; Joseph-form covariance update. Returns the NIS.
    pub fn update_pose(&mut self, z: &Vector6<f64>) -> Result<f64, EkfError> {
        let r = Matrix6::from_diagonal(&Vector6::from(self.config.r_diag));
        let mut y = z - self.x;
        for k in 3..6 {
            y[k] = wrap(y[k]);
        }
        let s = self.p + r;
        let s_inv = s.try_inverse().ok_or(EkfError::Singular)?;
        let k = self.p * s_inv;
        self.x += k * y;
        for a in 3..6 {
            self.x[a] = wrap(self.x[a]);
        }
        let i_kh = Matrix6::identity() - k;
        self.p = i_kh * self.p * i_kh.transpose() + k * r * k.transpose();
        let nis = (y.transpose() * s_inv * y)[0];
        if self.config.adaptive_q {
            let b = self.config.adaptive_rate;
            self.q_scale =
                ((1.0 - b) * self.q_scale + b * nis / 6.0).clamp(1.0, self.config.q_scale_max);
        }
        self.last_nis = Some(nis);
        Ok(nis)
    }

    fn advance(&mut self, stamp: Timestamp) -> Result<(), EkfError> {
        if let Some(last) = self.stamp {
            if stamp < last {
                return Err(EkfError::TooLate {
                    stamp,
                    latest: last,
                    window_s: 0.0,
                });
            }
            let dt = stamp - last;
            if dt > 0.0 {
                self.predict(dt);
            }
        }
        self.stamp = Some(stamp);
        Ok(())
    }
}

/// `[x, y, z, roll, pitch, yaw]` of a pose.
pub fn pose_vector(world_from_body: &Isometry3<f64>) -> Vector6<f64> {
    let t = world_from_body.translation.vector;
    let (roll, pitch, yaw) = world_from_body.rotation.euler_angles();
    Vector6::new(t.x, t.y, t.z, roll, pitch, yaw)
}

impl StateEstimator for PaperEkf {
    fn process(&mut self, measurement: &Measurement) -> Result<EstimatorStep, StageError> {
        measurement.validate().map_err(|e| EkfError::NonFinite {
            what: "measurement",
            value: match e {
                uw_core::CoreError::NonFinite { value, .. } => value,
                _ => f64::NAN,
            },
        })?;
        let stamp = measurement.stamp();
        match measurement {
            Measurement::Thrust(t) => {
                self.advance(stamp)?;
                self.set_thrust(t.force_in_body_n);
                Ok(EstimatorStep {
                    accepted: true,
                    nis: None,
                })
            }
            Measurement::VisualPose(pose) => {
                let z = pose_vector(&pose.world_from_body);
                if !self.initialised {
                    self.initialise(stamp, z);
                    return Ok(EstimatorStep {
                        accepted: true,
                        nis: None,
                    });
                }
                self.advance(stamp)?;
                let nis = self.update_pose(&z)?;
                Ok(EstimatorStep {
                    accepted: true,
                    nis: Some(nis),
                })
            }
            // The paper's filter observes the SLAM pose only.
            _ => Ok(EstimatorStep {
                accepted: false,
                nis: None,
            }),
        }
    }

    fn estimate(&self) -> Option<PoseWithCovariance> {
        let stamp = self.stamp.filter(|_| self.initialised)?;
        let rotation = UnitQuaternion::from_euler_angles(self.x[3], self.x[4], self.x[5]);
        let pose =
            Isometry3::from_parts(Translation3::new(self.x[0], self.x[1], self.x[2]), rotation);
        // Euler-angle covariance mapped to a world rotation vector: δθ_w = E(angles) δ[φ θ ψ].
        let (pitch, yaw) = (self.x[4], self.x[5]);
        let (sp, cp) = pitch.sin_cos();
        let (sy, cy) = yaw.sin_cos();
        let e = Matrix3::new(cy * cp, -sy, 0.0, sy * cp, cy, 0.0, -sp, 0.0, 1.0);
        let mut j = Matrix6::identity();
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&e);
        let cov = j * self.p * j.transpose();
        Some(PoseWithCovariance {
            stamp,
            world_from_body: pose,
            covariance: 0.5 * (cov + cov.transpose()),
        })
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// The Jacobian `predict` returns against central differences of the motion model
        /// (the FilterPy fixture uses the same analytic Jacobian, so it cannot check this).
        #[test]
        fn motion_jacobian_matches_finite_differences(
            state in prop::array::uniform6(-3.0..3.0f64),
            velocity in prop::array::uniform3(-2.0..2.0f64),
            thrust in prop::array::uniform3(-60.0..60.0f64),
            dt in 0.001..0.2f64,
        ) {
            const STEP: f64 = 1e-6;
            let mut filter = PaperEkf::new(PaperEkfConfig::default())
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            filter.velocity_body_mps = Vector3::from(velocity);
            filter.set_thrust(Vector3::from(thrust));
            let x = Vector6::from(state);
            let moved = |x: Vector6<f64>| {
                let mut f = filter.clone();
                f.x = x;
                let jacobian = f.predict(dt);
                (f.x, jacobian)
            };
            let (_, analytic) = moved(x);
            for j in 0..6 {
                let e = Vector6::ith(j, STEP);
                let numeric = (moved(x + e).0 - moved(x - e).0) / (2.0 * STEP);
                let worst = (analytic.column(j) - numeric).abs().max();
                prop_assert!(worst <= 2e-7, "column {j}: differs by {worst:e}");
            }
        }
    }
}
