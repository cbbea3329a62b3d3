//! Sensor sampling from the ground truth: IMU (with bias random walk), depth, DVL (with bottom
//! lock loss), thrust and a noisy pose (the stand-in for visual SLAM until `uw-slam` feeds it).

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use uw_core::{
    DepthSample, DvlSample, ImuSample, Measurement, PoseWithCovariance, ThrustSample, Timestamp,
};

use crate::SimConfig;

/// The true state at one IMU step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthState {
    /// The step's time.
    pub stamp: Timestamp,
    /// The true pose.
    pub world_from_body: Isometry3<f64>,
    /// The true velocity in the world frame, m/s.
    pub velocity_world_mps: Vector3<f64>,
    /// Constant over the step that starts here.
    pub accel_world_mps2: Vector3<f64>,
    /// The true angular velocity in the body frame, rad/s.
    pub angular_velocity_body_radps: Vector3<f64>,
    /// The true specific force in the body frame, m/s² (what a perfect accelerometer reads).
    pub specific_force_body_mps2: Vector3<f64>,
    /// The thrust applied, body frame, newtons.
    pub thrust_body_n: Vector3<f64>,
    /// The current at the vehicle, world frame, m/s.
    pub current_world_mps: Vector3<f64>,
    /// The gyroscope bias, rad/s.
    pub gyro_bias_radps: Vector3<f64>,
    /// The accelerometer bias, m/s².
    pub accel_bias_mps2: Vector3<f64>,
}

fn gaussian3(rng: &mut StdRng, sigma: f64) -> Vector3<f64> {
    let mut n = || -> f64 { StandardNormal.sample(rng) };
    Vector3::new(n(), n(), n()) * sigma
}

/// Every `rate`-Hz instant as an IMU step index.
fn every(config: &SimConfig, rate_hz: f64, steps: usize) -> impl Iterator<Item = usize> {
    let stride = (config.imu_rate_hz / rate_hz).round().max(1.0) as usize;
    (0..steps).step_by(stride)
}

/// Fills the biases into the ground truth and returns the measurements (time-ordered) and the
/// IMU steps at which camera frames are taken.
pub fn sample(
    config: &SimConfig,
    truth: &mut [GroundTruthState],
) -> (Vec<Measurement>, Vec<usize>) {
    let mut rng = StdRng::seed_from_u64(config.seed ^ 0x5E_4503);
    let noise = config.noise;
    let dt = 1.0 / config.imu_rate_hz;
    let mut gyro_bias = gaussian3(&mut rng, noise.gyro_bias_initial);
    let mut accel_bias = gaussian3(&mut rng, noise.accel_bias_initial);
    // Losses and thrust noise draw from their own stream, so switching them on leaves every
    // other sensor's noise as it was.
    let mut loss = StdRng::seed_from_u64(config.seed ^ 0x000D_2090_u64);
    let lost = |rng: &mut StdRng, p: f64| rng.random_bool(p.clamp(0.0, 1.0));
    let mut out: Vec<(usize, u8, Measurement)> = Vec::new();
    let mut imu_lost = Vec::with_capacity(truth.len());
    for (k, s) in truth.iter_mut().enumerate() {
        s.gyro_bias_radps = gyro_bias;
        s.accel_bias_mps2 = accel_bias;
        imu_lost.push(lost(&mut loss, noise.imu_dropout_probability));
        let imu = ImuSample {
            stamp: s.stamp,
            angular_velocity_radps: s.angular_velocity_body_radps
                + gyro_bias
                + gaussian3(&mut rng, noise.gyro_sigma_radps),
            linear_acceleration_mps2: s.specific_force_body_mps2
                + accel_bias
                + gaussian3(&mut rng, noise.accel_sigma_mps2),
        };
        out.push((k, 0, Measurement::Imu(imu)));
        gyro_bias += gaussian3(&mut rng, noise.gyro_bias_walk * dt.sqrt());
        accel_bias += gaussian3(&mut rng, noise.accel_bias_walk * dt.sqrt());
    }
    let depth_sigma = noise.depth_sigma_m;
    for k in every(config, config.depth_rate_hz, truth.len()) {
        let s = &truth[k];
        let n: f64 = StandardNormal.sample(&mut rng);
        if rng.random_bool(noise.dropout_probability.clamp(0.0, 1.0)) {
            continue;
        }
        let depth = -s.world_from_body.translation.vector.z + n * depth_sigma;
        out.push((
            k,
            1,
            Measurement::Depth(DepthSample {
                stamp: s.stamp,
                depth_m: depth,
                sigma_m: depth_sigma.max(1e-3),
            }),
        ));
    }
    let mut locked = true;
    for k in every(config, config.dvl_rate_hz, truth.len()) {
        let s = &truth[k];
        locked = if locked {
            !rng.random_bool(noise.dvl_loss_probability.clamp(0.0, 1.0))
        } else {
            rng.random_bool(noise.dvl_regain_probability.clamp(0.0, 1.0))
        };
        let v_body = s.world_from_body.rotation.inverse() * s.velocity_world_mps;
        let velocity = if locked {
            v_body + gaussian3(&mut rng, noise.dvl_sigma_mps)
        } else {
            Vector3::zeros()
        };
        out.push((
            k,
            2,
            Measurement::Dvl(DvlSample {
                stamp: s.stamp,
                velocity_in_body_mps: velocity,
                sigma_mps: noise.dvl_sigma_mps.max(1e-3),
                bottom_lock: locked,
            }),
        ));
        if !lost(&mut loss, noise.dropout_probability) {
            let force = s.thrust_body_n + gaussian3(&mut loss, noise.thrust_sigma_n);
            out.push((
                k,
                3,
                Measurement::Thrust(ThrustSample {
                    stamp: s.stamp,
                    force_in_body_n: force,
                }),
            ));
        }
    }
    let mut drift = Vector3::zeros();
    let pose_dt = 1.0 / config.pose_rate_hz;
    let mut cov = Matrix6::zeros();
    for i in 0..3 {
        cov[(i, i)] = noise.pose_sigma_m.max(1e-3).powi(2);
        cov[(i + 3, i + 3)] = noise.pose_sigma_rad.max(1e-4).powi(2);
    }
    for k in every(config, config.pose_rate_hz, truth.len()) {
        let s = &truth[k];
        drift += gaussian3(&mut rng, noise.pose_drift * pose_dt.sqrt());
        let position =
            s.world_from_body.translation.vector + drift + gaussian3(&mut rng, noise.pose_sigma_m);
        let rotation = UnitQuaternion::from_scaled_axis(gaussian3(&mut rng, noise.pose_sigma_rad))
            * s.world_from_body.rotation;
        let pose = PoseWithCovariance {
            stamp: s.stamp,
            world_from_body: Isometry3::from_parts(Translation3::from(position), rotation),
            covariance: cov,
        };
        out.push((k, 4, Measurement::VisualPose(pose)));
    }
    out.sort_by_key(|(k, kind, _)| (*k, *kind));
    let frames = every(config, config.camera_rate_hz, truth.len())
        .filter(|_| !lost(&mut loss, noise.camera_dropout_probability))
        .collect();
    let out = out
        .into_iter()
        .filter(|(k, kind, _)| !(*kind == 0 && imu_lost[*k]));
    (out.map(|(_, _, m)| m).collect(), frames)
}
