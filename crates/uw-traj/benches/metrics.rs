//! APE + RPE throughput on a long synthetic trajectory (target: 100,000 poses under 100 ms on
//! one core).
#![allow(
    missing_docs,
    reason = "criterion_group! defines an undocumented public function"
)]

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use uw_core::{StampedPose, Timestamp};
use uw_traj::{DeltaUnit, Matches, PoseRelation, RpeConfig, Stats, Trajectory, ape, rpe};

fn helix(n: usize, wobble: f64) -> Trajectory {
    let poses = (0..n)
        .map(|i| {
            let s = i as f64 * 0.01;
            StampedPose {
                stamp: Timestamp::from_nanos(i as i64 * 10_000_000),
                world_from_body: Isometry3::from_parts(
                    Translation3::new(
                        10.0 * s.cos() + wobble * (7.0 * s).sin(),
                        10.0 * s.sin(),
                        0.1 * s,
                    ),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, s + wobble * s.cos()),
                ),
            }
        })
        .collect();
    Trajectory { poses }
}

fn bench(c: &mut Criterion) {
    let matches = Matches {
        reference: helix(100_000, 0.0),
        estimate: helix(100_000, 0.05),
    };
    let config = RpeConfig {
        delta: 10.0,
        unit: DeltaUnit::Meters,
        ..RpeConfig::default()
    };
    c.bench_function("ape_rpe_100k_poses", |b| {
        b.iter(|| {
            let a = Stats::of(&ape(&matches, PoseRelation::TranslationPart));
            let r = rpe(&matches, &config).ok().and_then(|e| Stats::of(&e));
            (a, r)
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
