//! Frames rendered per second at 640 x 480 (target >= 30 on this 2-core machine), per preset.
#![allow(
    missing_docs,
    reason = "criterion_group! defines an undocumented public function"
)]

use criterion::{Criterion, criterion_group, criterion_main};
use uw_sim::{Preset, SimConfig, Simulation};

fn bench(c: &mut Criterion) {
    for preset in [Preset::Calm, Preset::Turbid] {
        let mut config = SimConfig::preset(preset, 3);
        config.duration_s = 30.0;
        let Ok(sim) = Simulation::new(config) else {
            return;
        };
        let mut i = 0;
        c.bench_function(&format!("render_640x480_{preset:?}").to_lowercase(), |b| {
            b.iter(|| {
                i = (i + 1) % sim.frame_count();
                sim.render(i).map(|f| f.image.data.len()).ok()
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
