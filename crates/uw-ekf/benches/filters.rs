//! Predict + update throughput on one core: PaperEkf (target >= 1,000,000 steps/s) and UwEkf
//! (target >= 200,000 steps/s). One step = one prediction and one measurement update (PaperEkf:
//! 6-DoF pose; UwEkf: an IMU propagation and a depth update, its most common pair).
#![allow(
    missing_docs,
    reason = "criterion_group! defines an undocumented public function"
)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Isometry3, Matrix6, Vector3, Vector6};
use uw_core::{DepthSample, ImuSample, Measurement, PoseWithCovariance, Timestamp};
use uw_ekf::{PaperEkf, PaperEkfConfig, UwEkf, UwEkfConfig};

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("filters");
    group.throughput(Throughput::Elements(1));
    let Ok(mut paper) = PaperEkf::new(PaperEkfConfig::default()) else {
        return;
    };
    paper.set_thrust(Vector3::new(5.0, 0.5, -0.2));
    let z = Vector6::new(0.1, 0.2, -5.0, 0.01, 0.02, 0.3);
    group.bench_function("paper_ekf_predict_update", |b| {
        b.iter(|| {
            paper.predict(0.1);
            black_box(paper.update_pose(&z).ok())
        })
    });
    let Ok(mut ekf) = UwEkf::new(UwEkfConfig {
        replay_window_s: 0.05,
        ..UwEkfConfig::default()
    }) else {
        return;
    };
    let mut cov = Matrix6::identity() * 1e-3;
    cov[(3, 3)] = 1e-4;
    let start = Measurement::VisualPose(PoseWithCovariance {
        stamp: Timestamp::from_nanos(0),
        world_from_body: Isometry3::translation(0.0, 0.0, -5.0),
        covariance: cov,
    });
    let _ = ekf.process_measurement(&start);
    let mut k: i64 = 0;
    group.bench_function("uw_ekf_imu_predict_depth_update", |b| {
        b.iter(|| {
            k += 1;
            let stamp = Timestamp::from_nanos(k * 5_000_000);
            let imu = Measurement::Imu(ImuSample {
                stamp,
                angular_velocity_radps: Vector3::new(0.001, -0.002, 0.01),
                linear_acceleration_mps2: Vector3::new(0.01, 0.0, 9.81),
            });
            let depth = Measurement::Depth(DepthSample {
                stamp,
                depth_m: 5.0,
                sigma_m: 0.02,
            });
            let _ = ekf.process_measurement(&imu);
            black_box(ekf.process_measurement(&depth).ok())
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
