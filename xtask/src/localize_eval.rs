//! `cargo xtask eval localize`: SLAM alone against the paper's EKF and ours (Table 2).
//!
//! On a simulated mission the pose input is the simulator's noisy-pose sensor (drifting, as
//! visual SLAM does) until `uw-slam` feeds real SLAM poses; the report says so.

use std::path::Path;

use anyhow::Result;
use serde_json::{Value, json};
use uw_core::{Measurement, StampedPose, StateEstimator};
use uw_ekf::{PaperEkf, PaperEkfConfig, UwEkf, UwEkfConfig};
use uw_sim::{Preset, SimConfig, Simulation};
use uw_traj::plot::{self, Series};
use uw_traj::{Alignment, Association, EvalConfig, TrajReport, Trajectory, evaluate};

pub struct LocalizeResult {
    pub json: Value,
    pub rows: Vec<Vec<String>>,
    pub data: String,
}

pub const HEADER: [&str; 6] = [
    "estimator",
    "inputs",
    "RMSE [m]",
    "drift [%]",
    "endpoint drift [%]",
    "updates accepted / rejected",
];

/// Runs an estimator over the measurements, recording its pose after every pose-sensor
/// instant (the rate SLAM-only is measured at).
fn run(estimator: &mut dyn StateEstimator, measurements: &[Measurement]) -> (Trajectory, usize) {
    let mut out = Trajectory::default();
    let mut errors = 0;
    for m in measurements {
        if estimator.process(m).is_err() {
            errors += 1;
        }
        if matches!(m, Measurement::VisualPose(_)) {
            if let Some(e) = estimator.estimate() {
                out.poses.push(StampedPose {
                    stamp: e.stamp,
                    world_from_body: e.world_from_body,
                });
            }
        }
    }
    (out, errors)
}

fn eval_config() -> EvalConfig {
    EvalConfig {
        association: Some(Association {
            max_diff_s: 0.01,
            offset_s: 0.0,
        }),
        alignment: Alignment::None,
        ..EvalConfig::default()
    }
}

/// Corrupts `fraction` of the pose measurements with 2 m jumps (deterministic).
pub fn with_jumps(measurements: &[Measurement], fraction: f64) -> Vec<Measurement> {
    let mut k = 0u64;
    measurements
        .iter()
        .map(|m| match m {
            Measurement::VisualPose(p) => {
                k += 1;
                let h = k.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40;
                if (h as f64 / (1u64 << 24) as f64) < fraction {
                    let mut q = p.clone();
                    let dir = nalgebra::Vector3::new(
                        ((k * 7) % 5) as f64 - 2.0,
                        ((k * 3) % 7) as f64 - 3.0,
                        0.5,
                    )
                    .normalize();
                    q.world_from_body.translation.vector += dir * 2.0;
                    Measurement::VisualPose(q)
                } else {
                    m.clone()
                }
            }
            other => other.clone(),
        })
        .collect()
}

pub fn evaluate_sim(
    seed: u64,
    preset: Preset,
    duration_s: f64,
    out: &Path,
) -> Result<LocalizeResult> {
    let mut config = SimConfig::preset(preset, seed);
    config.duration_s = duration_s;
    let sim = Simulation::new(config)?;
    let truth = Trajectory {
        poses: sim
            .ground_truth()
            .iter()
            .map(|s| StampedPose {
                stamp: s.stamp,
                world_from_body: s.world_from_body,
            })
            .collect(),
    };
    let clean = sim.measurements().to_vec();
    let jumps = with_jumps(&clean, 0.05);
    let mut rows = Vec::new();
    let mut results = serde_json::Map::new();
    let mut plotted = Vec::new();
    for (case, measurements) in [("clean", &clean), ("5 % of poses with 2 m jumps", &jumps)] {
        let slam = Trajectory {
            poses: measurements
                .iter()
                .filter_map(|m| match m {
                    Measurement::VisualPose(p) => Some(StampedPose {
                        stamp: p.stamp,
                        world_from_body: p.world_from_body,
                    }),
                    _ => None,
                })
                .collect(),
        };
        let mut paper = PaperEkf::new(PaperEkfConfig::default())?;
        let (paper_traj, paper_errors) = run(&mut paper, measurements);
        let mut ours = UwEkf::new(UwEkfConfig::default())?;
        let (ours_traj, ours_errors) = run(&mut ours, measurements);
        let counts = ours.counts.clone();
        let biases = ours.biases();
        let entries: [(&str, &str, &Trajectory, String); 3] = [
            ("SLAM alone (noisy pose sensor)", "pose", &slam, "-".into()),
            (
                "PaperEkf (paper's Q, R, adaptive Q)",
                "pose + thrust",
                &paper_traj,
                format!("errors {paper_errors}"),
            ),
            (
                "UwEkf (error-state, gated, adaptive R)",
                "IMU + depth + DVL + pose",
                &ours_traj,
                format!(
                    "pose {}/{}, depth {}/{}, DVL {}/{}{}",
                    counts.pose_accepted,
                    counts.pose_rejected,
                    counts.depth_accepted,
                    counts.depth_rejected,
                    counts.dvl_accepted,
                    counts.dvl_rejected,
                    if ours_errors > 0 {
                        format!(", errors {ours_errors}")
                    } else {
                        String::new()
                    }
                ),
            ),
        ];
        let mut case_json = serde_json::Map::new();
        for (name, inputs, traj, updates) in entries {
            let (report, matches): (TrajReport, _) = evaluate(&truth, traj, &eval_config())?;
            rows.push(vec![
                format!("{name}, {case}"),
                inputs.to_string(),
                format!("{:.3}", report.ape.rmse),
                report.drift_pct.map_or("-".into(), |d| format!("{d:.2}")),
                report
                    .endpoint_drift_pct
                    .map_or("-".into(), |d| format!("{d:.2}")),
                updates,
            ]);
            case_json.insert(name.to_string(), json!({
                "rmse_m": report.ape.rmse, "drift_pct": report.drift_pct, "endpoint_drift_pct": report.endpoint_drift_pct,
                "length_m": report.length_m, "matched_poses": report.matched_poses,
            }));
            if case == "clean" {
                plotted.push((
                    name.split(' ').next().unwrap_or(name).to_string(),
                    matches.estimate,
                ));
            }
        }
        case_json.insert("uwekf_counts".into(), serde_json::to_value(&counts)?);
        case_json.insert(
            "uwekf_biases".into(),
            json!(biases.map(
                |(g, a)| json!({"gyro_radps": [g.x, g.y, g.z], "accel_mps2": [a.x, a.y, a.z]})
            )),
        );
        results.insert(case.to_string(), Value::Object(case_json));
    }
    let series: Vec<Series<'_>> = std::iter::once(Series {
        label: "ground truth",
        trajectory: &truth,
    })
    .chain(plotted.iter().map(|(l, t)| Series {
        label: l.as_str(),
        trajectory: t,
    }))
    .collect();
    plot::trajectories_top_view(
        &out.join("localize_top.png"),
        "localisation on a simulated mission",
        &series,
    )?;
    let true_bias = sim.ground_truth().last().map(|s| {
        json!({
            "gyro_radps": [s.gyro_bias_radps.x, s.gyro_bias_radps.y, s.gyro_bias_radps.z],
            "accel_mps2": [s.accel_bias_mps2.x, s.accel_bias_mps2.y, s.accel_bias_mps2.z],
        })
    });
    let json = json!({
        "input": "uw-sim noisy-pose sensor standing in for SLAM (uw-slam not yet wired in)",
        "sim": { "seed": seed, "preset": format!("{preset:?}").to_lowercase(), "duration_s": duration_s },
        "true_final_biases": true_bias,
        "results": results,
    });
    std::fs::write(
        out.join("localize.json"),
        serde_json::to_string_pretty(&json)? + "\n",
    )?;
    Ok(LocalizeResult {
        json,
        rows,
        data: format!(
            "uw-sim seed {seed}, preset {preset:?}, {duration_s:.0} s; truth at 200 Hz, estimates at the 10 Hz pose instants, no alignment (shared world frame)"
        ),
    })
}
