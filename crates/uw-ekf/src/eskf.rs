use std::collections::VecDeque;

use nalgebra::{Isometry3, Matrix3, Matrix6, SMatrix, SVector, Translation3, Vector3};
use serde::{Deserialize, Serialize};
use uw_core::{
    EstimatorStep, Measurement, PoseWithCovariance, StageError, StateEstimator, Timestamp,
};

use crate::error_state::{
    Cov, N, Nominal, depth_model, dvl_model, pose_position_model, pose_rotation_model, propagate,
};
use crate::{EkfError, chi2_999};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
/// Settings of [`UwEkf`]: noise densities, initial uncertainty, the SLAM map's tie to the world,
/// gating and adaptation, and the thrust/drag fallback model.
pub struct UwEkfConfig {
    /// Gyroscope white-noise density, rad/s per √Hz.
    pub gyro_noise_radps: f64,
    /// Accelerometer white-noise density, m/s² per √Hz.
    pub accel_noise_mps2: f64,
    /// Random walk of the gyroscope bias, rad/s per √s.
    pub gyro_bias_walk: f64,
    /// Random walk of the accelerometer bias, m/s² per √s.
    pub accel_bias_walk: f64,
    /// 1-σ of the initial velocity, m/s.
    pub initial_velocity_sigma_mps: f64,
    /// 1-σ of the initial gyroscope bias, rad/s.
    pub initial_gyro_bias_sigma: f64,
    /// 1-σ of the initial accelerometer bias, m/s².
    pub initial_accel_bias_sigma: f64,
    /// Use the orientation of SLAM poses (false: position only).
    pub pose_orientation: bool,
    /// Maps SLAM map coordinates into the world (after scaling by the map scale).
    pub world_from_map: Isometry3<f64>,
    /// Initial map scale (world metres per map unit) and whether to estimate it.
    pub map_scale: f64,
    /// Estimate the map scale as a state (false: keep `map_scale`).
    pub estimate_map_scale: bool,
    /// 1-σ of the initial log map scale.
    pub initial_log_scale_sigma: f64,
    /// Random walk of the log map scale per sqrt(second): a monocular map's scale drifts.
    #[serde(default)]
    pub log_scale_walk: f64,
    /// Chi-square gating at 0.999 (false: accept everything).
    pub gating: bool,
    /// Updates of each kind accepted ungated (and not used for noise adaptation) while the
    /// filter converges from its initial uncertainty.
    pub warmup_updates: u32,
    /// After this many consecutive rejections of one kind, the next one is accepted: a filter
    /// that drifted must not lock its own corrections out.
    pub max_consecutive_rejections: u32,
    /// Sage-Husa forgetting factor in (0, 1); 1 disables adaptation.
    pub adaptive_forgetting: f64,
    /// Replay window for late measurements, seconds.
    pub replay_window_s: f64,
    /// Without IMU for this long, propagate with the thrust/drag model.
    pub imu_timeout_s: f64,
    /// Vehicle mass of the thrust/drag model, kg.
    pub mass_kg: f64,
    /// Quadratic drag coefficient of that model, N per (m/s)².
    pub drag_quadratic: f64,
    /// Process noise of the thrust/drag model, m/s² (unmodelled current).
    pub model_accel_noise_mps2: f64,
}

impl Default for UwEkfConfig {
    fn default() -> Self {
        Self {
            gyro_noise_radps: 2e-3,
            accel_noise_mps2: 2e-2,
            gyro_bias_walk: 2e-5,
            accel_bias_walk: 2e-4,
            initial_velocity_sigma_mps: 0.5,
            initial_gyro_bias_sigma: 0.1,
            initial_accel_bias_sigma: 0.2,
            pose_orientation: true,
            world_from_map: Isometry3::identity(),
            map_scale: 1.0,
            estimate_map_scale: false,
            initial_log_scale_sigma: 0.3,
            log_scale_walk: 0.0,
            gating: true,
            warmup_updates: 10,
            max_consecutive_rejections: 5,
            adaptive_forgetting: 0.995,
            replay_window_s: 0.5,
            imu_timeout_s: 0.5,
            mass_kg: 50.0,
            drag_quadratic: 0.8,
            model_accel_noise_mps2: 0.05,
        }
    }
}

/// Accepted and rejected updates per measurement kind.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct UwEkfCounts {
    /// IMU samples propagated.
    pub imu: u64,
    /// Propagations by the thrust/drag model (no IMU for `imu_timeout_s`).
    pub model_predictions: u64,
    /// SLAM pose updates accepted.
    pub pose_accepted: u64,
    /// SLAM pose updates rejected by the gate.
    pub pose_rejected: u64,
    /// Depth updates accepted.
    pub depth_accepted: u64,
    /// Depth updates rejected by the gate.
    pub depth_rejected: u64,
    /// DVL updates accepted.
    pub dvl_accepted: u64,
    /// DVL updates rejected by the gate.
    pub dvl_rejected: u64,
    /// Late measurements inserted into the history and replayed.
    pub late_replayed: u64,
    /// Measurements older than the replay window, refused.
    pub too_late: u64,
    /// NIS of the most recent rejections (at most 32), for logs.
    pub recent_rejections: Vec<(String, f64)>,
}

/// Adaptive measurement noise (Sage-Husa), per kind.
#[derive(Debug, Clone, PartialEq)]
struct Adaptive<const M: usize> {
    scale: SMatrix<f64, M, M>,
    /// Updates that adapted the noise.
    k: u32,
    /// Updates seen (accepted or not) and the current run of rejections.
    seen: u32,
    rejected_in_a_row: u32,
}

impl<const M: usize> Adaptive<M> {
    fn new() -> Self {
        Self {
            scale: SMatrix::identity(),
            k: 0,
            seen: 0,
            rejected_in_a_row: 0,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
struct Filter {
    x: Nominal,
    pose_pos: Adaptive<3>,
    pose_rot: Adaptive<3>,
    depth: Adaptive<1>,
    dvl: Adaptive<3>,
}

/// The error-state EKF (see the crate docs).
#[derive(Debug, Clone)]
pub struct UwEkf {
    /// The settings it runs with.
    pub config: UwEkfConfig,
    filter: Option<Filter>,
    /// Measurements inside the replay window with the filter state before each.
    history: VecDeque<(Measurement, Filter)>,
    /// What it did so far.
    pub counts: UwEkfCounts,
    /// Innovation of the last update.
    pub last_innovation: Option<Vec<f64>>,
    /// Normalised innovation squared of the last update.
    pub last_nis: Option<f64>,
}

impl UwEkf {
    /// A filter with `config`, refused when a setting is out of range; it initialises on its
    /// first pose.
    pub fn new(config: UwEkfConfig) -> Result<Self, EkfError> {
        let positive = [
            config.gyro_noise_radps,
            config.accel_noise_mps2,
            config.mass_kg,
            config.map_scale,
            config.replay_window_s + 1e-12,
            config.imu_timeout_s,
        ];
        if positive.iter().any(|v| !(v.is_finite() && *v > 0.0))
            || !(0.0..=1.0).contains(&config.adaptive_forgetting)
        {
            return Err(EkfError::Config(
                "noise, mass, scale and timeouts must be > 0; forgetting in (0, 1]".into(),
            ));
        }
        Ok(Self {
            config,
            filter: None,
            history: VecDeque::new(),
            counts: UwEkfCounts::default(),
            last_innovation: None,
            last_nis: None,
        })
    }

    /// Current estimated map scale (world metres per SLAM unit).
    pub fn map_scale(&self) -> f64 {
        self.filter
            .as_ref()
            .map_or(self.config.map_scale, |f| f.x.log_scale.exp())
    }

    /// Ties a SLAM map to the world from now on: later pose measurements are `map_from_body`
    /// in map units, mapped by `world_from_map · (scale · map)`, and the scale is estimated
    /// from `scale` with `log_scale_sigma` (the replay window is cleared: older states knew no
    /// map).
    pub fn anchor_map(
        &mut self,
        world_from_map: Isometry3<f64>,
        scale: f64,
        log_scale_sigma: f64,
    ) -> Result<(), EkfError> {
        if !(scale.is_finite()
            && scale > 0.0
            && log_scale_sigma.is_finite()
            && log_scale_sigma >= 0.0)
        {
            return Err(EkfError::Config(format!(
                "map anchor: scale {scale} and sigma {log_scale_sigma} must be finite, scale > 0"
            )));
        }
        self.config.world_from_map = world_from_map;
        self.config.map_scale = scale;
        self.config.estimate_map_scale = true;
        self.history.clear();
        if let Some(f) = self.filter.as_mut() {
            f.x.log_scale = scale.ln();
            for i in 0..N {
                f.x.cov[(15, i)] = 0.0;
                f.x.cov[(i, 15)] = 0.0;
            }
            f.x.cov[(15, 15)] = log_scale_sigma * log_scale_sigma;
            f.pose_pos = Adaptive::new();
            f.pose_rot = Adaptive::new();
        }
        Ok(())
    }

    /// Estimated gyro and accelerometer biases.
    pub fn biases(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        self.filter.as_ref().map(|f| (f.x.bg, f.x.ba))
    }

    /// The velocity in the world frame, m/s, once initialised.
    pub fn velocity_world_mps(&self) -> Option<Vector3<f64>> {
        self.filter.as_ref().map(|f| f.x.v)
    }

    /// Processes one measurement: in order, or late within the window (replayed).
    pub fn process_measurement(&mut self, m: &Measurement) -> Result<EstimatorStep, EkfError> {
        m.validate().map_err(|e| match e {
            uw_core::CoreError::NonFinite { what, value } => EkfError::NonFinite { what, value },
            other => EkfError::Config(other.to_string()),
        })?;
        let stamp = m.stamp();
        let latest = match &self.filter {
            Some(f) if stamp < f.x.stamp => f.x.stamp,
            _ => return self.apply(m),
        };
        let window = self.config.replay_window_s;
        if latest - stamp > window || self.history.is_empty() {
            self.counts.too_late += 1;
            return Err(EkfError::TooLate {
                stamp,
                latest,
                window_s: window,
            });
        }
        // Rewind to the state before the first later measurement, apply this one, replay.
        let at = self
            .history
            .iter()
            .position(|(h, _)| h.stamp() > stamp)
            .unwrap_or(self.history.len());
        let later: Vec<(Measurement, Filter)> = self.history.drain(at..).collect();
        if let Some((_, before)) = later.first() {
            self.filter = Some(before.clone());
        }
        let step = self.apply(m)?;
        for (h, _) in &later {
            // Each was valid when it arrived; the gate decides again on the new state.
            let _ = self.apply(h);
        }
        self.counts.late_replayed += 1;
        Ok(step)
    }

    /// Applies an in-order measurement, recording it for replay.
    fn apply(&mut self, m: &Measurement) -> Result<EstimatorStep, EkfError> {
        let Some(filter) = self.filter.as_ref() else {
            return self.initialise(m);
        };
        self.history.push_back((m.clone(), filter.clone()));
        let horizon = m.stamp().as_secs() - self.config.replay_window_s;
        while self
            .history
            .front()
            .is_some_and(|(h, _)| h.stamp().as_secs() < horizon)
        {
            self.history.pop_front();
        }
        self.propagate_to(m.stamp());
        let Some(f) = self.filter.as_mut() else {
            return Err(EkfError::Config("filter lost".into()));
        };
        match m {
            Measurement::Imu(s) => {
                f.x.imu = Some(*s);
                self.counts.imu += 1;
                Ok(EstimatorStep {
                    accepted: true,
                    nis: None,
                })
            }
            Measurement::Thrust(t) => {
                f.x.thrust_body_n = t.force_in_body_n;
                Ok(EstimatorStep {
                    accepted: true,
                    nis: None,
                })
            }
            Measurement::Depth(d) => {
                let (predicted, h) = depth_model(&f.x);
                let r = SVector::<f64, 1>::new(d.depth_m - predicted);
                let noise = SMatrix::<f64, 1, 1>::new(d.sigma_m * d.sigma_m);
                self.update(Kind::Depth, |f| &mut f.depth, &h, &r, &noise)
            }
            Measurement::Dvl(d) => {
                if !d.bottom_lock {
                    return Ok(EstimatorStep {
                        accepted: false,
                        nis: None,
                    });
                }
                let (predicted, h) = dvl_model(&f.x);
                let r = d.velocity_in_body_mps - predicted;
                let noise = Matrix3::identity() * (d.sigma_mps * d.sigma_mps);
                self.update(Kind::Dvl, |f| &mut f.dvl, &h, &r, &noise)
            }
            Measurement::VisualPose(pose) => self.update_pose(pose),
        }
    }

    fn initialise(&mut self, m: &Measurement) -> Result<EstimatorStep, EkfError> {
        let Measurement::VisualPose(pose) = m else {
            // Nothing to anchor the state yet.
            return Ok(EstimatorStep {
                accepted: false,
                nis: None,
            });
        };
        let c = &self.config;
        let world_from_body = c.world_from_map * scaled(&pose.world_from_body, c.map_scale);
        let mut cov = Cov::zeros();
        let set = |cov: &mut Cov, at: usize, sigma2: f64| {
            for i in 0..3 {
                cov[(at + i, at + i)] = sigma2;
            }
        };
        set(
            &mut cov,
            0,
            pose.covariance[(0, 0)].max(1e-6) * c.map_scale * c.map_scale,
        );
        set(&mut cov, 3, c.initial_velocity_sigma_mps.powi(2));
        set(&mut cov, 6, pose.covariance[(3, 3)].max(1e-6));
        set(&mut cov, 9, c.initial_gyro_bias_sigma.powi(2));
        set(&mut cov, 12, c.initial_accel_bias_sigma.powi(2));
        cov[(15, 15)] = if c.estimate_map_scale {
            c.initial_log_scale_sigma.powi(2)
        } else {
            0.0
        };
        self.filter = Some(Filter {
            x: Nominal {
                stamp: pose.stamp,
                p: world_from_body.translation.vector,
                v: Vector3::zeros(),
                q: world_from_body.rotation,
                bg: Vector3::zeros(),
                ba: Vector3::zeros(),
                log_scale: c.map_scale.ln(),
                cov,
                imu: None,
                thrust_body_n: Vector3::zeros(),
            },
            pose_pos: Adaptive::new(),
            pose_rot: Adaptive::new(),
            depth: Adaptive::new(),
            dvl: Adaptive::new(),
        });
        Ok(EstimatorStep {
            accepted: true,
            nis: None,
        })
    }

    /// Propagates with the held IMU sample, or with the thrust/drag model when the IMU is
    /// silent.
    fn propagate_to(&mut self, stamp: Timestamp) {
        let c = self.config.clone();
        let Some(f) = self.filter.as_mut() else {
            return;
        };
        let dt = stamp - f.x.stamp;
        if dt <= 0.0 {
            return;
        }
        let x = &mut f.x;
        let step = propagate(x, stamp, dt, &c);
        if step.by_model {
            self.counts.model_predictions += 1;
        }
        let (phi, q) = (step.phi, step.q);
        x.cov = phi * x.cov * phi.transpose() + q;
        x.cov = 0.5 * (x.cov + x.cov.transpose());
        x.stamp = stamp;
    }

    fn update_pose(&mut self, pose: &PoseWithCovariance) -> Result<EstimatorStep, EkfError> {
        let c = self.config.clone();
        let Some(f) = self.filter.as_ref() else {
            return Err(EkfError::Config("not initialised".into()));
        };
        // Predicted SLAM position: e^{-λ} map_from_world · p.
        let map_from_world = c.world_from_map.inverse();
        let (predicted, h) = pose_position_model(&f.x, &map_from_world);
        let residual = pose.world_from_body.translation.vector - predicted;
        let noise: Matrix3<f64> = pose.covariance.fixed_view::<3, 3>(0, 0).into_owned();
        let step = self.update(
            Kind::PosePosition,
            |f| &mut f.pose_pos,
            &h,
            &residual,
            &noise,
        )?;
        if !c.pose_orientation || !step.accepted {
            return Ok(step);
        }
        let Some(f) = self.filter.as_ref() else {
            return Ok(step);
        };
        // Orientation: q_map = q_mw q; residual in the body frame, R_true = R exp(δθ).
        let (q_pred, h) = pose_rotation_model(&f.x, &map_from_world);
        let residual = (q_pred.inverse() * pose.world_from_body.rotation).scaled_axis();
        // World-frame rotation covariance to the body frame of the prediction.
        let rt = q_pred.inverse().to_rotation_matrix().into_inner();
        let noise = rt * pose.covariance.fixed_view::<3, 3>(3, 3) * rt.transpose();
        self.update(
            Kind::PoseRotation,
            |f| &mut f.pose_rot,
            &h,
            &residual,
            &noise,
        )
    }

    /// Gated, adaptive, Joseph-form update; then the error is injected into the nominal state.
    fn update<const M: usize>(
        &mut self,
        kind: Kind,
        select: fn(&mut Filter) -> &mut Adaptive<M>,
        h: &SMatrix<f64, M, N>,
        residual: &SVector<f64, M>,
        nominal_noise: &SMatrix<f64, M, M>,
    ) -> Result<EstimatorStep, EkfError> {
        let c = self.config.clone();
        let Some(f) = self.filter.as_mut() else {
            return Err(EkfError::Config("not initialised".into()));
        };
        let noise = adaptive_noise(select(f), nominal_noise);
        let s = h * f.x.cov * h.transpose() + noise;
        let s_inv = s.try_inverse().ok_or(EkfError::Singular)?;
        let nis = (residual.transpose() * s_inv * residual)[0];
        self.last_nis = Some(nis);
        self.last_innovation = Some(residual.iter().copied().collect());
        let state = select(f);
        state.seen += 1;
        let warming_up = state.seen <= c.warmup_updates;
        let forced = state.rejected_in_a_row >= c.max_consecutive_rejections;
        if c.gating && !warming_up && !forced && nis > chi2_999(M) {
            state.rejected_in_a_row += 1;
            kind.count(&mut self.counts, false);
            if self.counts.recent_rejections.len() >= 32 {
                self.counts.recent_rejections.remove(0);
            }
            self.counts
                .recent_rejections
                .push((format!("{kind:?} at {}", f.x.stamp), nis));
            return Ok(EstimatorStep {
                accepted: false,
                nis: Some(nis),
            });
        }
        select(f).rejected_in_a_row = 0;
        // Sage-Husa: R_k = (1 - d) R_{k-1} + d (r rᵀ - H P Hᵀ), as a scale on the nominal R.
        if c.adaptive_forgetting < 1.0 && !warming_up && !forced {
            let hph = h * f.x.cov * h.transpose();
            let adaptive = select(f);
            adaptive.k += 1;
            let b = c.adaptive_forgetting;
            let d = (1.0 - b) / (1.0 - b.powi(adaptive.k as i32 + 1));
            let estimate = residual * residual.transpose() - hph;
            let chol = nominal_noise.cholesky().ok_or(EkfError::Singular)?;
            let l_inv = chol.l().try_inverse().ok_or(EkfError::Singular)?;
            let observed = l_inv * estimate * l_inv.transpose();
            adaptive.scale = floor_eigen((1.0 - d) * adaptive.scale + d * observed, 0.5, 10.0);
        }
        let k = f.x.cov * h.transpose() * s_inv;
        let dx = k * residual;
        let i_kh = Cov::identity() - k * h;
        f.x.cov = i_kh * f.x.cov * i_kh.transpose() + k * noise * k.transpose();
        f.x.cov = 0.5 * (f.x.cov + f.x.cov.transpose());
        f.x.inject(&dx);
        kind.count(&mut self.counts, true);
        Ok(EstimatorStep {
            accepted: true,
            nis: Some(nis),
        })
    }
}

/// The adaptive noise: nominal R scaled (in its own whitened frame) by the learnt factor.
fn adaptive_noise<const M: usize>(
    adaptive: &Adaptive<M>,
    nominal: &SMatrix<f64, M, M>,
) -> SMatrix<f64, M, M> {
    match nominal.cholesky() {
        Some(chol) => {
            let l = chol.l();
            l * adaptive.scale * l.transpose()
        }
        None => *nominal,
    }
}

/// Symmetrises and clamps eigenvalues to `[lo, hi]`, keeping the matrix positive definite.
fn floor_eigen<const M: usize>(m: SMatrix<f64, M, M>, lo: f64, hi: f64) -> SMatrix<f64, M, M> {
    let sym = 0.5 * (m + m.transpose());
    // Const-generic sizes have no static eigen solver; M <= 3 here, so the copy is cheap.
    let eig = nalgebra::DMatrix::from_column_slice(M, M, sym.as_slice()).symmetric_eigen();
    let clamped = eig
        .eigenvalues
        .map(|v| if v.is_finite() { v.clamp(lo, hi) } else { 1.0 });
    let back = &eig.eigenvectors
        * nalgebra::DMatrix::from_diagonal(&clamped)
        * eig.eigenvectors.transpose();
    SMatrix::from_column_slice(back.as_slice())
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    PosePosition,
    PoseRotation,
    Depth,
    Dvl,
}

impl Kind {
    fn count(self, c: &mut UwEkfCounts, accepted: bool) {
        let (yes, no) = match self {
            Kind::PosePosition | Kind::PoseRotation => (&mut c.pose_accepted, &mut c.pose_rejected),
            Kind::Depth => (&mut c.depth_accepted, &mut c.depth_rejected),
            Kind::Dvl => (&mut c.dvl_accepted, &mut c.dvl_rejected),
        };
        *if accepted { yes } else { no } += 1;
    }
}

fn scaled(pose: &Isometry3<f64>, scale: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector * scale),
        pose.rotation,
    )
}

impl StateEstimator for UwEkf {
    fn process(&mut self, measurement: &Measurement) -> Result<EstimatorStep, StageError> {
        Ok(self.process_measurement(measurement)?)
    }

    fn anchor_map(
        &mut self,
        world_from_map: &Isometry3<f64>,
        scale: f64,
        log_scale_sigma: f64,
    ) -> Result<(), StageError> {
        Ok(UwEkf::anchor_map(
            self,
            *world_from_map,
            scale,
            log_scale_sigma,
        )?)
    }

    fn map_scale(&self) -> Option<f64> {
        self.config
            .estimate_map_scale
            .then(|| UwEkf::map_scale(self))
    }

    fn estimate(&self) -> Option<PoseWithCovariance> {
        let f = self.filter.as_ref()?;
        let pose = Isometry3::from_parts(Translation3::from(f.x.p), f.x.q);
        // δθ_world = R δθ_body.
        let r = f.x.q.to_rotation_matrix().into_inner();
        let mut j = SMatrix::<f64, 6, N>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(3, 6).copy_from(&r);
        let cov: Matrix6<f64> = j * f.x.cov * j.transpose();
        Some(PoseWithCovariance {
            stamp: f.x.stamp,
            world_from_body: pose,
            covariance: 0.5 * (cov + cov.transpose()),
        })
    }
}
