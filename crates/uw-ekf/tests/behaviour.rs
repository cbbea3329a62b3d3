//! UwEkf and PaperEkf behaviour: bad input, late input, gating, consistency, covariance shape.

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use uw_core::{
    DepthSample, DvlSample, ImuSample, Measurement, PoseWithCovariance, StateEstimator,
    ThrustSample, Timestamp,
};
use uw_ekf::{EkfError, PaperEkf, PaperEkfConfig, UwEkf, UwEkfConfig};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn t(s: f64) -> Timestamp {
    Timestamp::from_nanos((s * 1e9).round() as i64)
}

fn pose(s: f64, x: f64, y: f64) -> Measurement {
    let mut cov = Matrix6::zeros();
    for i in 0..3 {
        cov[(i, i)] = 0.05f64.powi(2);
        cov[(i + 3, i + 3)] = 0.01f64.powi(2);
    }
    Measurement::VisualPose(PoseWithCovariance {
        stamp: t(s),
        world_from_body: Isometry3::translation(x, y, -5.0),
        covariance: cov,
    })
}

fn imu(s: f64) -> Measurement {
    Measurement::Imu(ImuSample {
        stamp: t(s),
        angular_velocity_radps: Vector3::zeros(),
        linear_acceleration_mps2: Vector3::new(0.0, 0.0, 9.81),
    })
}

/// A vehicle at rest: IMU at 100 Hz, poses at 10 Hz, depth at 10 Hz.
fn at_rest(seconds: f64) -> Vec<Measurement> {
    let mut m = Vec::new();
    for k in 0..(seconds * 100.0) as usize {
        let s = k as f64 * 0.01;
        m.push(imu(s));
        if k % 10 == 5 {
            m.push(pose(s, 1.0, 2.0));
            m.push(Measurement::Depth(DepthSample {
                stamp: t(s),
                depth_m: 5.0,
                sigma_m: 0.02,
            }));
        }
    }
    m
}

#[test]
fn nan_input_is_rejected_and_state_untouched() -> TestResult {
    let mut ekf = UwEkf::new(UwEkfConfig::default())?;
    for m in at_rest(1.0) {
        ekf.process_measurement(&m)?;
    }
    let before = ekf.estimate().ok_or("no estimate")?;
    let bad = Measurement::Imu(ImuSample {
        stamp: t(1.5),
        angular_velocity_radps: Vector3::new(f64::NAN, 0.0, 0.0),
        linear_acceleration_mps2: Vector3::zeros(),
    });
    let err = ekf.process_measurement(&bad);
    assert!(matches!(err, Err(EkfError::NonFinite { .. })), "{err:?}");
    assert_eq!(ekf.estimate(), Some(before));
    let mut paper = PaperEkf::new(PaperEkfConfig::default())?;
    let bad_thrust = Measurement::Thrust(ThrustSample {
        stamp: t(0.0),
        force_in_body_n: Vector3::new(f64::INFINITY, 0.0, 0.0),
    });
    assert!(paper.process(&bad_thrust).is_err());
    Ok(())
}

#[test]
fn late_measurements_are_replayed_or_rejected() -> TestResult {
    let stream = at_rest(2.0);
    let mut in_order = UwEkf::new(UwEkfConfig::default())?;
    for m in &stream {
        in_order.process_measurement(m)?;
    }
    // The same stream with one depth sample delivered 0.3 s late.
    let late_index = stream
        .iter()
        .rposition(|m| matches!(m, Measurement::Depth(_)) && m.stamp().as_secs() < 1.7)
        .ok_or("no depth")?;
    let late_stamp = stream[late_index].stamp();
    let mut shuffled: Vec<Measurement> = stream.clone();
    let late = shuffled.remove(late_index);
    let insert_at = shuffled
        .iter()
        .position(|m| m.stamp().as_secs() > late_stamp.as_secs() + 0.3)
        .ok_or("end")?;
    shuffled.insert(insert_at, late);
    let mut replayed = UwEkf::new(UwEkfConfig::default())?;
    for m in &shuffled {
        replayed.process_measurement(m)?;
    }
    assert_eq!(replayed.counts.late_replayed, 1);
    let (a, b) = (
        in_order.estimate().ok_or("none")?,
        replayed.estimate().ok_or("none")?,
    );
    assert!(
        (a.world_from_body.translation.vector - b.world_from_body.translation.vector).norm() < 1e-9
    );
    assert!((a.covariance - b.covariance).abs().max() < 1e-12);
    // Older than the window: rejected with a reason, state untouched.
    let too_old = Measurement::Depth(DepthSample {
        stamp: t(0.5),
        depth_m: 5.0,
        sigma_m: 0.02,
    });
    let before = replayed.estimate();
    let err = replayed.process_measurement(&too_old);
    assert!(matches!(err, Err(EkfError::TooLate { .. })), "{err:?}");
    assert_eq!(replayed.estimate(), before);
    assert_eq!(replayed.counts.too_late, 1);
    Ok(())
}

#[test]
fn gating_rejects_a_two_metre_jump() -> TestResult {
    let mut ekf = UwEkf::new(UwEkfConfig::default())?;
    for m in at_rest(3.0) {
        ekf.process_measurement(&m)?;
    }
    let step = ekf.process_measurement(&pose(3.005, 3.0, 2.0))?;
    assert!(!step.accepted, "{step:?}");
    assert!(step.nis.is_some_and(|n| n > 100.0));
    assert_eq!(ekf.counts.pose_rejected, 1);
    let e = ekf.estimate().ok_or("none")?;
    assert!((e.world_from_body.translation.vector - Vector3::new(1.0, 2.0, -5.0)).norm() < 0.05);
    Ok(())
}

#[test]
fn thrust_drag_model_carries_the_filter_without_imu() -> TestResult {
    let mut ekf = UwEkf::new(UwEkfConfig::default())?;
    // Constant 10 N surge: terminal speed sqrt(10 / 0.8) = 3.5 m/s; poses at 1 Hz only.
    let mut x = 0.0;
    let mut v = 0.0;
    for k in 0..600 {
        let s = k as f64 * 0.05;
        ekf.process_measurement(&Measurement::Thrust(ThrustSample {
            stamp: t(s),
            force_in_body_n: Vector3::new(10.0, 0.0, 0.0),
        }))?;
        if k % 20 == 0 {
            ekf.process_measurement(&pose(s, x, 0.0))?;
        }
        let a = (10.0 - 0.8 * v * v) / 50.0;
        x += v * 0.05 + 0.5 * a * 0.0025;
        v += a * 0.05;
    }
    assert!(ekf.counts.model_predictions > 500);
    let vel = ekf.velocity_world_mps().ok_or("none")?;
    assert!((vel.x - v).abs() < 0.2, "{vel:?} vs {v}");
    Ok(())
}

#[test]
fn nees_is_consistent_on_a_linear_gaussian_case() -> TestResult {
    // PaperEkf without thrust is linear: x_{k+1} = x_k + w (Q), z_k = x_k + v (R).
    let runs = 50;
    let steps = 100;
    let config = PaperEkfConfig {
        adaptive_q: false,
        ..PaperEkfConfig::default()
    };
    let mut mean_nees = vec![0.0; steps];
    for run in 0..runs {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1000 + run);
        let q: Vec<Normal<f64>> = config
            .q_diag
            .iter()
            .map(|v| Normal::new(0.0, v.sqrt()))
            .collect::<Result<_, _>>()?;
        let r: Vec<Normal<f64>> = config
            .r_diag
            .iter()
            .map(|v| Normal::new(0.0, v.sqrt()))
            .collect::<Result<_, _>>()?;
        let p0: Vec<Normal<f64>> = config
            .initial_covariance_diag
            .iter()
            .map(|v| Normal::new(0.0, v.sqrt()))
            .collect::<Result<_, _>>()?;
        let mut truth = Vector6::new(1.0, 2.0, -5.0, 0.1, -0.05, 0.3);
        let mut ekf = PaperEkf::new(config.clone())?;
        ekf.initialise(
            t(0.0),
            truth + Vector6::from_fn(|i, _| p0[i].sample(&mut rng)),
        );
        for nees in mean_nees.iter_mut() {
            truth += Vector6::from_fn(|i, _| q[i].sample(&mut rng));
            ekf.predict(0.1);
            ekf.update_pose(&(truth + Vector6::from_fn(|i, _| r[i].sample(&mut rng))))?;
            let e = ekf.x - truth;
            let inv = ekf.p.try_inverse().ok_or("singular P")?;
            *nees += (e.transpose() * inv * e)[0] / runs as f64;
        }
    }
    // 95 % band of the mean of 50 chi-square(6) values: chi2(300) quantiles / 50.
    let (lo, hi) = (252.9 / 50.0, 350.8 / 50.0);
    let inside = mean_nees.iter().filter(|n| (lo..=hi).contains(*n)).count();
    let overall = mean_nees.iter().sum::<f64>() / steps as f64;
    eprintln!(
        "mean NEES {overall:.3} (expected 6), {inside}/{steps} steps inside [{lo:.2}, {hi:.2}]"
    );
    assert!(
        inside >= 90,
        "{inside} of {steps} steps inside the 95 % band"
    );
    assert!((5.7..=6.3).contains(&overall), "{overall}");
    Ok(())
}

fn psd(m: &Matrix6<f64>) -> Result<(), TestCaseError> {
    prop_assert!(
        (m - m.transpose()).abs().max() <= 1e-12 * m.abs().max().max(1.0),
        "asymmetric"
    );
    let min = m.symmetric_eigen().eigenvalues.min();
    prop_assert!(min >= -1e-12 * m.abs().max().max(1.0), "eigenvalue {min}");
    Ok(())
}

#[derive(Debug, Clone)]
enum Op {
    Imu(f64, [f64; 6]),
    Pose(f64, [f64; 3]),
    Depth(f64, f64),
    Dvl(f64, [f64; 3], bool),
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        (0.001f64..0.05, prop::array::uniform6(-3.0f64..3.0)).prop_map(|(dt, v)| Op::Imu(dt, v)),
        (0.001f64..0.5, prop::array::uniform3(-5.0f64..5.0)).prop_map(|(dt, v)| Op::Pose(dt, v)),
        (0.001f64..0.5, -20.0f64..0.0).prop_map(|(dt, d)| Op::Depth(dt, d)),
        (
            0.001f64..0.5,
            prop::array::uniform3(-2.0f64..2.0),
            any::<bool>()
        )
            .prop_map(|(dt, v, l)| Op::Dvl(dt, v, l)),
    ]
}

proptest! {
    #[test]
    fn covariance_stays_symmetric_psd(ops in prop::collection::vec(op(), 1..120)) {
        let mut ekf = UwEkf::new(UwEkfConfig::default()).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let mut paper = PaperEkf::new(PaperEkfConfig::default()).map_err(|e| TestCaseError::fail(e.to_string()))?;
        ekf.process_measurement(&pose(0.0, 0.0, 0.0)).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let _ = paper.process(&pose(0.0, 0.0, 0.0));
        let mut s = 0.0;
        for o in ops {
            let m = match o {
                Op::Imu(dt, v) => { s += dt; Measurement::Imu(ImuSample { stamp: t(s), angular_velocity_radps: Vector3::new(v[0], v[1], v[2]) * 0.3, linear_acceleration_mps2: Vector3::new(v[3], v[4], v[5] + 9.81) }) }
                Op::Pose(dt, p) => { s += dt; let Measurement::VisualPose(mut q) = pose(s, p[0], p[1]) else { continue }; q.world_from_body = Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), UnitQuaternion::from_euler_angles(p[2] * 0.1, p[0] * 0.1, p[1] * 0.3)); Measurement::VisualPose(q) }
                Op::Depth(dt, d) => { s += dt; Measurement::Depth(DepthSample { stamp: t(s), depth_m: -d, sigma_m: 0.05 }) }
                Op::Dvl(dt, v, lock) => { s += dt; Measurement::Dvl(DvlSample { stamp: t(s), velocity_in_body_mps: Vector3::new(v[0], v[1], v[2]), sigma_mps: 0.02, bottom_lock: lock }) }
            };
            let _ = ekf.process_measurement(&m);
            let _ = paper.process(&m);
            if let Some(e) = ekf.estimate() { psd(&e.covariance)?; }
            if let Some(e) = paper.estimate() { psd(&e.covariance)?; psd(&paper.p)?; }
        }
    }
}

#[test]
fn configs_read_from_toml_with_paper_defaults() -> TestResult {
    let paper: PaperEkfConfig = toml::from_str("adaptive_q = false\n")?;
    assert_eq!(paper.q_diag, [1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6]);
    assert_eq!(paper.r_diag, [1e-3, 1e-3, 1e-3, 1e-5, 1e-5, 1e-5]);
    assert_eq!(
        (paper.mass_kg, paper.dv, paper.dc, paper.adaptive_q),
        (50.0, 0.5, 0.3, false)
    );
    let ours: UwEkfConfig =
        toml::from_str("gating = false\nmap_scale = 0.5\nestimate_map_scale = true\n")?;
    assert!(!ours.gating && ours.estimate_map_scale && ours.map_scale == 0.5);
    let back: UwEkfConfig = toml::from_str(&toml::to_string(&ours)?)?;
    assert_eq!(back, ours);
    Ok(())
}
