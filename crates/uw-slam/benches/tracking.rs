//! Tracking throughput at 640x480: a fresh tracker over 100 pre-rendered frames of a calm
//! uw-sim mission (feature extraction, matching, PnP, keyframes and local BA included; rendering
//! excluded). Target: at least 20 frames/s on the 2-core development machine.
#![allow(
    missing_docs,
    reason = "criterion_group! defines an undocumented public function"
)]

use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use uw_core::Tracker;
use uw_sim::{Preset, SimConfig, Simulation};
use uw_slam::{MonoTracker, SlamConfig};

fn bench(c: &mut Criterion) {
    let mut config = SimConfig::preset(Preset::Calm, 1);
    config.duration_s = 11.0;
    let Ok(sim) = Simulation::new(config) else {
        eprintln!("simulation failed");
        return;
    };
    let frames: Vec<_> = (0..100.min(sim.frame_count()))
        .filter_map(|i| sim.render(i).ok().map(|r| r.image))
        .collect();
    let intrinsics = *sim.intrinsics();
    let mut group = c.benchmark_group("tracking_640x480");
    group.sample_size(10);
    group.bench_function("100_frames", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let Ok(mut tracker) = MonoTracker::new(intrinsics, SlamConfig::default()) else {
                    return total;
                };
                let start = Instant::now();
                for f in &frames {
                    let _ = tracker.track(f, &[]);
                }
                total += start.elapsed();
            }
            total
        })
    });
    group.finish();
    // Criterion reports time per 100 frames; say it in frames per second too.
    if let Ok(mut tracker) = MonoTracker::new(intrinsics, SlamConfig::default()) {
        let start = Instant::now();
        for f in &frames {
            let _ = tracker.track(f, &[]);
        }
        println!(
            "tracking 640x480: {:.1} frames/s over {} frames",
            frames.len() as f64 / start.elapsed().as_secs_f64(),
            frames.len()
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
