//! The whole pipeline on simulated missions (what `uwnav run --sim` does), for the report:
//! SLAM alone, the paper's EKF and ours (fused) in the paper's columns (RMSE in cm, drift in
//! %), and the route the grid gave, per seed.

use std::path::Path;
use std::sync::Arc;

use anyhow::Result;
use nalgebra::Matrix6;
use serde_json::{Value, json};
use uw_core::{Measurement, PoseWithCovariance};
use uw_ekf::{PaperEkf, PaperEkfConfig};
use uw_pipeline::PipelineConfig;
use uw_pipeline::PlanRecord;
use uw_pipeline::output::{run_json, write_run};
use uw_pipeline::sim::{Faults, run_mission};
use uw_traj::Trajectory;

pub struct MissionResult {
    pub json: Value,
    pub rows: Vec<Vec<String>>,
    pub data: String,
}

pub const HEADER: [&str; 11] = [
    "mission",
    "frames tracked",
    "map scale fit / fused / true",
    "SLAM alone RMSE [cm] / drift [%]",
    "PaperEkf RMSE [cm] / drift [%]",
    "UwEkf (fused) RMSE [cm] / drift [%]",
    "targets collected",
    "route [m]",
    "priority per 100 m",
    "bio avoidance",
    "pipeline [frames/s]",
];

/// The covariance given with each SLAM pose fed to PaperEkf. It does not read it (the paper's
/// filter uses its own R), so any valid value serves.
const PAPER_POSE_VARIANCE: f64 = 1e-4;

pub fn evaluate(seeds: &[u64], duration_s: f64, out: &Path) -> Result<MissionResult> {
    let mut config = PipelineConfig::default();
    // Reproducible figures: every frame waits for its boxes (the box sensor is instant).
    config.run.lockstep_detection = true;
    let (mut rows, mut runs) = (Vec::new(), Vec::new());
    let f = |v: Option<f64>, digits: usize| v.map_or("-".to_string(), |v| format!("{v:.digits$}"));
    let cm_and_drift = |rmse_m: Option<f64>, drift_pct: Option<f64>| {
        format!("{} / {}", f(rmse_m.map(|r| 100.0 * r), 1), f(drift_pct, 1))
    };
    for &seed in seeds {
        let mut sim_config = uw_sim::SimConfig::preset(uw_sim::Preset::Current, seed);
        sim_config.duration_s = duration_s;
        let sim = Arc::new(uw_sim::Simulation::new(sim_config)?);
        let outcome = run_mission(
            Arc::clone(&sim),
            &config,
            &Faults::default(),
            None,
            &mut |_, _| {},
        )?;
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
        let slam = outcome.record.slam_world(&outcome.body_from_camera);
        let paper = paper_ekf_on(&slam, sim.measurements())?;
        let (paper_rmse_m, paper_drift_pct) =
            crate::localize::rmse_and_drift(&outcome.ground_truth, &paper);
        let m = &outcome.metrics;
        let c = &outcome.record.counts;
        let efficiency = outcome.record.plans.last().and_then(collection_efficiency);
        rows.push(vec![
            format!("seed {seed}"),
            format!("{}/{}", c.frames_tracked, m.frames),
            format!(
                "{} / {} / {}",
                f(m.map_scale, 2),
                f(m.estimator_map_scale, 2),
                f(m.true_scale, 2)
            ),
            cm_and_drift(m.slam_rmse_m, m.slam_drift_pct),
            cm_and_drift(paper_rmse_m, paper_drift_pct),
            cm_and_drift(m.fused_rmse_m, m.fused_drift_pct),
            format!("{}/{}", m.targets_collected, m.targets),
            format!("{:.1}", m.route_length_m),
            f(efficiency, 2),
            match m.bio_avoidance_ok {
                Some(true) => "100 %".into(),
                Some(false) => "violated".into(),
                None => "-".into(),
            },
            format!("{:.1}", m.pipeline_frames_per_s),
        ]);
        runs.push(json!({
            "seed": seed, "metrics": m, "counts": c, "notes": outcome.record.notes,
            "error": outcome.error,
            "paper_ekf": { "rmse_m": paper_rmse_m, "drift_pct": paper_drift_pct, "poses": paper.len() },
            "collection_efficiency_per_100m": efficiency,
        }));
    }
    Ok(MissionResult {
        json: json!({ "runs": runs, "duration_s": duration_s, "preset": "current" }),
        rows,
        data: format!(
            "uw-sim preset current (current with gusts, sparse landmarks, 8 fish), {duration_s} s per seed, 10 Hz 640x480 camera, IMU 200 Hz, depth 10 Hz, DVL 5 Hz"
        ),
    })
}

/// The paper's EKF on what it takes in the paper: the pipeline's SLAM poses (put in the world by
/// the anchor, as "SLAM alone") and the commanded thrust, from the first SLAM pose on.
fn paper_ekf_on(slam: &Trajectory, simulated: &[Measurement]) -> Result<Trajectory> {
    let Some(first) = slam.poses.first().map(|p| p.stamp) else {
        return Ok(Trajectory::default());
    };
    let mut measurements: Vec<Measurement> = simulated
        .iter()
        .filter(|m| matches!(m, Measurement::Thrust(_)) && m.stamp() >= first)
        .cloned()
        .collect();
    for pose in &slam.poses {
        measurements.push(Measurement::VisualPose(PoseWithCovariance::new(
            pose.stamp,
            pose.world_from_body,
            Matrix6::identity() * PAPER_POSE_VARIANCE,
        )?));
    }
    // Stable: a thrust sample at a pose's instant comes first, as in the simulator's stream.
    measurements.sort_by(|a, b| a.stamp().total_cmp(&b.stamp()));
    let mut paper = PaperEkf::new(PaperEkfConfig::default())?;
    Ok(crate::localize::run(&mut paper, &measurements).0)
}

/// Table 3's collection efficiency on the final tour: the priorities of the targets it visits
/// per 100 m of route; `None` for an empty route.
fn collection_efficiency(plan: &PlanRecord) -> Option<f64> {
    let collected: f64 = plan
        .order
        .iter()
        .filter_map(|&k| plan.targets.get(k))
        .map(|t| t[2])
        .sum();
    (plan.length_m > 0.0).then(|| collected / plan.length_m * 100.0)
}
