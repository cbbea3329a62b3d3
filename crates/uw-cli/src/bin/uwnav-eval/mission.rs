//! The whole pipeline on simulated missions (what `uwnav run --sim` does), for the report:
//! SLAM alone against fused, and the route the grid gave, per seed.

use std::path::Path;
use std::sync::Arc;

use anyhow::Result;
use serde_json::{Value, json};
use uw_pipeline::PipelineConfig;
use uw_pipeline::output::{run_json, write_run};
use uw_pipeline::sim::{Faults, run_mission};

pub struct MissionResult {
    pub json: Value,
    pub rows: Vec<Vec<String>>,
    pub data: String,
}

pub const HEADER: [&str; 9] = [
    "mission",
    "frames tracked",
    "map scale fit / fused / true",
    "SLAM alone RMSE [m]",
    "fused RMSE [m]",
    "fused drift [%]",
    "targets collected",
    "bio avoidance",
    "pipeline [frames/s]",
];

pub fn evaluate(seeds: &[u64], duration_s: f64, out: &Path) -> Result<MissionResult> {
    let mut config = PipelineConfig::default();
    // Reproducible figures: every frame waits for its boxes (the box sensor is instant).
    config.run.lockstep_detection = true;
    let (mut rows, mut runs) = (Vec::new(), Vec::new());
    let f = |v: Option<f64>, digits: usize| v.map_or("-".to_string(), |v| format!("{v:.digits$}"));
    for &seed in seeds {
        let mut sim_config = uw_sim::SimConfig::preset(uw_sim::Preset::Current, seed);
        sim_config.duration_s = duration_s;
        let sim = Arc::new(uw_sim::Simulation::new(sim_config)?);
        let outcome = run_mission(sim, &config, &Faults::default(), None, &mut |_, _| {})?;
        let dir = out.join(format!("seed{seed}"));
        write_run(
            &dir,
            &outcome.record,
            &outcome.stages,
            &outcome.body_from_camera,
            Some(&outcome.ground_truth),
        )?;
        let mut run = run_json(&outcome.record, &config, &outcome.data)?;
        run["metrics"] = serde_json::to_value(&outcome.metrics)?;
        std::fs::write(
            dir.join("run.json"),
            serde_json::to_string_pretty(&run)? + "\n",
        )?;
        let m = &outcome.metrics;
        let c = &outcome.record.counts;
        rows.push(vec![
            format!("seed {seed}"),
            format!("{}/{}", c.frames_tracked, m.frames),
            format!(
                "{} / {} / {}",
                f(m.map_scale, 2),
                f(m.estimator_map_scale, 2),
                f(m.true_scale, 2)
            ),
            f(m.slam_rmse_m, 3),
            f(m.fused_rmse_m, 3),
            f(m.fused_drift_pct, 1),
            format!("{}/{}", m.targets_collected, m.targets),
            match m.bio_avoidance_ok {
                Some(true) => "100 %".into(),
                Some(false) => "violated".into(),
                None => "-".into(),
            },
            format!("{:.1}", m.pipeline_frames_per_s),
        ]);
        runs.push(json!({ "seed": seed, "metrics": m, "counts": c, "notes": outcome.record.notes, "error": outcome.error }));
    }
    Ok(MissionResult {
        json: json!({ "runs": runs, "duration_s": duration_s, "preset": "current" }),
        rows,
        data: format!(
            "uw-sim preset current (current with gusts, sparse landmarks, 8 fish), {duration_s} s per seed, 10 Hz 640x480 camera, IMU 200 Hz, depth 10 Hz, DVL 5 Hz"
        ),
    })
}
