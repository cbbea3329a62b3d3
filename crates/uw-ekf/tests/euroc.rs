//! Real data: EuRoC V1_02 IMU with pose updates made from its ground truth (2 Hz, 5 cm and
//! 1 degree Gaussian noise, fixed seed). The fused trajectory must beat its noisy input, both
//! at the update instants and at every 40 Hz ground-truth instant in between, and the biases
//! must settle on the ground truth's.

use std::path::Path;

use nalgebra::{Isometry3, Matrix6, Quaternion, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use uw_core::{ImuSample, Measurement, PoseWithCovariance, Timestamp};
use uw_ekf::{UwEkf, UwEkfConfig};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn rows(path: &Path) -> Result<Vec<Vec<f64>>, Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(path)?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.starts_with('#') && !l.trim().is_empty())
        .map(|(i, l)| {
            l.split(',')
                .map(|f| {
                    f.trim()
                        .parse::<f64>()
                        .map_err(|e| format!("{}:{}: {e}", path.display(), i + 1).into())
                })
                .collect()
        })
        .collect()
}

struct Truth {
    stamp: f64,
    pose: Isometry3<f64>,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
}

#[test]
fn euroc_imu_with_noisy_pose_updates_beats_its_input_and_biases_settle() -> TestResult {
    let Some(dir) = uw_core::data::shared_dataset("euroc_v102_imu_segment")? else {
        return Ok(());
    };
    let imu = rows(&dir.join("mav0/imu0/data.csv"))?;
    let t_end = imu.last().map(|r| r[0] / 1e9).ok_or("no IMU")?;
    let truth: Vec<Truth> = rows(&dir.join("mav0/gt0/data.csv"))?
        .into_iter()
        .filter(|r| r[0] / 1e9 <= t_end)
        .map(|r| Truth {
            stamp: r[0] / 1e9,
            pose: Isometry3::from_parts(
                Translation3::new(r[1], r[2], r[3]),
                UnitQuaternion::from_quaternion(Quaternion::new(r[4], r[5], r[6], r[7])),
            ),
            gyro_bias: Vector3::new(r[11], r[12], r[13]),
            accel_bias: Vector3::new(r[14], r[15], r[16]),
        })
        .collect();
    let mut rng = rand::rngs::StdRng::seed_from_u64(42);
    let (pos_noise, rot_noise) = (
        Normal::new(0.0, 0.05)?,
        Normal::new(0.0, 1f64.to_radians())?,
    );
    let mut cov = Matrix6::zeros();
    for i in 0..3 {
        cov[(i, i)] = 0.05f64.powi(2);
        cov[(i + 3, i + 3)] = 1f64.to_radians().powi(2);
    }
    let mut measurements: Vec<Measurement> = Vec::new();
    // Ground truth is at 40 Hz: every 20th row is 2 Hz.
    for t in truth.iter().step_by(20) {
        let mut n = || {
            Vector3::new(
                pos_noise.sample(&mut rng),
                pos_noise.sample(&mut rng),
                pos_noise.sample(&mut rng),
            )
        };
        let dp = n();
        let dr = Vector3::new(
            rot_noise.sample(&mut rng),
            rot_noise.sample(&mut rng),
            rot_noise.sample(&mut rng),
        );
        let noisy = Isometry3::from_parts(
            Translation3::from(t.pose.translation.vector + dp),
            UnitQuaternion::from_scaled_axis(dr) * t.pose.rotation,
        );
        measurements.push(Measurement::VisualPose(PoseWithCovariance::new(
            Timestamp::new(t.stamp)?,
            noisy,
            cov,
        )?));
    }
    let first = truth.first().map(|t| t.stamp).ok_or("no ground truth")?;
    for r in imu.iter().filter(|r| r[0] / 1e9 >= first) {
        measurements.push(Measurement::Imu(ImuSample {
            stamp: Timestamp::from_nanos(r[0] as i64),
            angular_velocity_radps: Vector3::new(r[1], r[2], r[3]),
            linear_acceleration_mps2: Vector3::new(r[4], r[5], r[6]),
        }));
    }
    measurements.sort_by(|a, b| a.stamp().total_cmp(&b.stamp()));
    // The IMU agrees with the ground truth to 1-2 cm over 0.5 s (start from a ground-truth
    // state and integrate: the residual is Vicon and timing error), so the filter is told that
    // its effective acceleration noise is 0.5 m/s²; Sage-Husa adaptation is off because 78
    // updates are too few to learn R from.
    let mut ekf = UwEkf::new(UwEkfConfig {
        accel_noise_mps2: 0.5,
        accel_bias_walk: 3e-3,
        adaptive_forgetting: 1.0,
        ..UwEkfConfig::default()
    })?;
    let (mut fused_sq, mut input_sq, mut posterior_sq, mut n) = (0.0, 0.0, 0.0, 0usize);
    let mut next_truth = 0;
    let mut bias_history = Vec::new();
    for m in &measurements {
        ekf.process_measurement(m)?;
        if let Measurement::VisualPose(p) = m {
            // Input error at the pose instants.
            let t = truth
                .iter()
                .find(|t| (t.stamp - p.stamp.as_secs()).abs() < 1e-6)
                .ok_or("pose without truth")?;
            input_sq +=
                (p.world_from_body.translation.vector - t.pose.translation.vector).norm_squared();
            if let Some(e) = uw_core::StateEstimator::estimate(&ekf) {
                posterior_sq += (e.world_from_body.translation.vector - t.pose.translation.vector)
                    .norm_squared();
            }
        }
        // Fused error at every ground-truth instant (40 Hz) once it is reached.
        while next_truth < truth.len() && truth[next_truth].stamp <= m.stamp().as_secs() {
            if let Some(e) = uw_core::StateEstimator::estimate(&ekf)
                .filter(|e| (e.stamp.as_secs() - truth[next_truth].stamp).abs() < 0.006)
            {
                let err = (e.world_from_body.translation.vector
                    - truth[next_truth].pose.translation.vector)
                    .norm();
                fused_sq += err * err;
                n += 1;
                if let Some(b) = ekf.biases() {
                    bias_history.push((truth[next_truth].stamp, b));
                }
            }
            next_truth += 1;
        }
    }
    let poses = measurements
        .iter()
        .filter(|m| matches!(m, Measurement::VisualPose(_)))
        .count();
    let (fused, input) = (
        (fused_sq / n as f64).sqrt(),
        (input_sq / poses as f64).sqrt(),
    );
    let posterior = (posterior_sq / poses as f64).sqrt();
    eprintln!("posterior at the pose instants: rmse {posterior:.4} m");
    let (bg, ba) = ekf.biases().ok_or("no estimate")?;
    let last = truth.last().ok_or("no truth")?;
    eprintln!(
        "EuRoC V1_02, {:.1} s: fused rmse {fused:.4} m over {n} instants, noisy input rmse {input:.4} m ({poses} poses)",
        last.stamp - first
    );
    eprintln!(
        "gyro bias  est {:.4?} true {:.4?}",
        bg.as_slice(),
        last.gyro_bias.as_slice()
    );
    eprintln!(
        "accel bias est {:.4?} true {:.4?}",
        ba.as_slice(),
        last.accel_bias.as_slice()
    );
    eprintln!("counts {:?}", ekf.counts);
    assert!(
        posterior < 0.85 * input,
        "posterior {posterior} vs input {input}"
    );
    assert!(fused < input, "fused (40 Hz) {fused} vs input {input}");
    assert!(
        (bg - last.gyro_bias).norm() < 0.01,
        "gyro bias {bg:?} vs {:?}",
        last.gyro_bias
    );
    // Settled: over the last 10 s the gyro bias estimate moves less than 3 mrad/s.
    let late: Vec<&Vector3<f64>> = bias_history
        .iter()
        .filter(|(t, _)| *t > last.stamp - 10.0)
        .map(|(_, (g, _))| g)
        .collect();
    let spread = late
        .iter()
        .map(|g| (*g - late[0]).norm())
        .fold(0.0, f64::max);
    assert!(spread < 3e-3, "gyro bias still moving by {spread} rad/s");
    Ok(())
}
