//! `cargo xtask eval localize` (`uwnav-eval eval localize`): SLAM alone against the paper's EKF and ours (Table 2).
//!
//! On a simulated mission the pose input is the simulator's noisy-pose sensor (drifting, as
//! visual SLAM does), which isolates the estimators; `mission.rs` measures them on uw-slam's
//! poses through the pipeline.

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
    "RMSE [cm]",
    "drift [%]",
    "endpoint drift [%]",
    "updates accepted / rejected",
];

/// Runs an estimator over the measurements, recording its pose after every pose-sensor
/// instant (the rate SLAM-only is measured at).
pub(crate) fn run(
    estimator: &mut dyn StateEstimator,
    measurements: &[Measurement],
) -> (Trajectory, usize) {
    let mut out = Trajectory::default();
    let mut errors = 0;
    for m in measurements {
        if estimator.process(m).is_err() {
            errors += 1;
        }
        let estimate = matches!(m, Measurement::VisualPose(_))
            .then(|| estimator.estimate())
            .flatten();
        if let Some(e) = estimate {
            out.poses.push(StampedPose {
                stamp: e.stamp,
                world_from_body: e.world_from_body,
            });
        }
    }
    (out, errors)
}

/// The pose measurements alone: what "SLAM alone" is measured on.
fn pose_inputs(measurements: &[Measurement]) -> Trajectory {
    let poses = measurements
        .iter()
        .filter_map(|m| match m {
            Measurement::VisualPose(p) => Some(StampedPose {
                stamp: p.stamp,
                world_from_body: p.world_from_body,
            }),
            _ => None,
        })
        .collect();
    Trajectory { poses }
}

/// `localize_top.png`: ground truth and each labelled estimate from above.
fn plot_against_truth(
    out: &Path,
    title: &str,
    truth: &Trajectory,
    estimates: &[(String, Trajectory)],
) -> Result<()> {
    let series: Vec<Series<'_>> = std::iter::once(Series {
        label: "ground truth",
        trajectory: truth,
    })
    .chain(estimates.iter().map(|(l, t)| Series {
        label: l.as_str(),
        trajectory: t,
    }))
    .collect();
    plot::trajectories_top_view(&out.join("localize_top.png"), title, &series)?;
    Ok(())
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

/// APE RMSE (metres, unaligned) and drift (percent) of `estimate` against `truth`, as Table 2
/// measures them; `None` for fewer than 3 poses or no association.
pub(crate) fn rmse_and_drift(
    truth: &Trajectory,
    estimate: &Trajectory,
) -> (Option<f64>, Option<f64>) {
    if estimate.len() < 3 {
        return (None, None);
    }
    match evaluate(truth, estimate, &eval_config()) {
        Ok((report, _)) => (Some(report.ape.rmse), report.drift_pct),
        Err(_) => (None, None),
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
        let slam = pose_inputs(measurements);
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
                format!("{:.1}", 100.0 * report.ape.rmse),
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
    plot_against_truth(out, "localisation on a simulated mission", &truth, &plotted)?;
    let true_bias = sim.ground_truth().last().map(|s| {
        json!({
            "gyro_radps": [s.gyro_bias_radps.x, s.gyro_bias_radps.y, s.gyro_bias_radps.z],
            "accel_mps2": [s.accel_bias_mps2.x, s.accel_bias_mps2.y, s.accel_bias_mps2.z],
        })
    });
    let json = json!({
        "input": "uw-sim noisy-pose sensor standing in for SLAM (uw-slam through the pipeline: Table 2b)",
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

/// EuRoC: the real IMU with pose updates made from the ground truth (2 Hz, 5 cm / 1 degree
/// noise, seed 42), since no SLAM runs on it yet; SLAM alone is those noisy poses.
pub fn evaluate_euroc(dir: &Path, out: &Path) -> Result<LocalizeResult> {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let truth_path = uw_pipeline::euroc::ground_truth_path(dir)
        .ok_or_else(|| anyhow::anyhow!("{}: no ground truth in mav0/", dir.display()))?;
    let truth = uw_traj::read_euroc(&truth_path)?;
    let imu_path = dir.join("mav0/imu0/data.csv");
    let mut measurements: Vec<Measurement> = uw_pipeline::euroc::read_imu(&imu_path)?
        .into_iter()
        .map(Measurement::Imu)
        .collect();
    let (first, last) = (
        measurements.first().map(Measurement::stamp),
        measurements.last().map(Measurement::stamp),
    );
    let (Some(first), Some(last)) = (first, last) else {
        anyhow::bail!("{}: no IMU samples", imu_path.display())
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(42);
    let (pn, rn) = (
        Normal::new(0.0, 0.05)?,
        Normal::new(0.0, 1f64.to_radians())?,
    );
    let mut cov = nalgebra::Matrix6::zeros();
    for i in 0..3 {
        cov[(i, i)] = 0.05f64.powi(2);
        cov[(i + 3, i + 3)] = 1f64.to_radians().powi(2);
    }
    let in_window: Vec<&StampedPose> = truth
        .poses
        .iter()
        .filter(|p| p.stamp >= first && p.stamp <= last)
        .collect();
    let mut previous: Option<f64> = None;
    for p in in_window {
        if previous.is_some_and(|t| p.stamp.as_secs() - t < 0.5 - 1e-6) {
            continue;
        }
        previous = Some(p.stamp.as_secs());
        let mut n = |d: &Normal<f64>| {
            nalgebra::Vector3::new(d.sample(&mut rng), d.sample(&mut rng), d.sample(&mut rng))
        };
        let (dp, dr) = (n(&pn), n(&rn));
        let noisy = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::from(p.world_from_body.translation.vector + dp),
            nalgebra::UnitQuaternion::from_scaled_axis(dr) * p.world_from_body.rotation,
        );
        measurements.push(Measurement::VisualPose(uw_core::PoseWithCovariance::new(
            p.stamp, noisy, cov,
        )?));
    }
    measurements.sort_by(|a, b| a.stamp().total_cmp(&b.stamp()));
    // Start at the first pose: nothing anchors the filters before it.
    let start = measurements
        .iter()
        .position(|m| matches!(m, Measurement::VisualPose(_)))
        .unwrap_or(0);
    let measurements = &measurements[start..];
    let slam = pose_inputs(measurements);
    let mut paper = PaperEkf::new(PaperEkfConfig::default())?;
    let (paper_traj, _) = run(&mut paper, measurements);
    let config = UwEkfConfig {
        accel_noise_mps2: 0.5,
        accel_bias_walk: 3e-3,
        adaptive_forgetting: 1.0,
        ..UwEkfConfig::default()
    };
    let mut ours = UwEkf::new(config)?;
    let (ours_traj, _) = run(&mut ours, measurements);
    let mut rows = Vec::new();
    let mut results = serde_json::Map::new();
    let mut plotted = Vec::new();
    for (name, inputs, traj) in [
        ("SLAM alone (ground truth + noise)", "pose 2 Hz", &slam),
        ("PaperEkf", "pose", &paper_traj),
        ("UwEkf", "IMU 200 Hz + pose", &ours_traj),
    ] {
        let (report, matches) = evaluate(&truth, traj, &eval_config())?;
        plotted.push((
            name.split(' ').next().unwrap_or(name).to_string(),
            matches.estimate,
        ));
        rows.push(vec![
            name.into(),
            inputs.into(),
            format!("{:.2}", 100.0 * report.ape.rmse),
            report.drift_pct.map_or("-".into(), |d| format!("{d:.2}")),
            report
                .endpoint_drift_pct
                .map_or("-".into(), |d| format!("{d:.2}")),
            "-".into(),
        ]);
        results.insert(name.into(), json!({ "rmse_m": report.ape.rmse, "drift_pct": report.drift_pct, "endpoint_drift_pct": report.endpoint_drift_pct }));
    }
    plot_against_truth(out, "localisation on EuRoC V1_02", &truth, &plotted)?;
    let biases = ours
        .biases()
        .map(|(g, a)| json!({ "gyro_radps": [g.x, g.y, g.z], "accel_mps2": [a.x, a.y, a.z] }));
    let json = json!({ "input": "EuRoC V1_02 IMU; pose = ground truth at 2 Hz + 5 cm / 1 deg noise (seed 42)", "results": results, "uwekf_biases": biases });
    std::fs::write(
        out.join("localize.json"),
        serde_json::to_string_pretty(&json)? + "\n",
    )?;
    Ok(LocalizeResult {
        json,
        rows,
        data: format!("{}: real IMU, {:.1} s", dir.display(), last - first),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figure(r: &LocalizeResult, case: &str, who: &str, what: &str) -> f64 {
        let key = r.json["results"][case]
            .as_object()
            .and_then(|o| o.keys().find(|k| k.starts_with(who)).cloned())
            .unwrap_or_default();
        r.json["results"][case][key][what]
            .as_f64()
            .unwrap_or(f64::NAN)
    }

    fn rmse(r: &LocalizeResult, case: &str, who: &str) -> f64 {
        figure(r, case, who, "rmse_m")
    }

    #[test]
    fn uwekf_beats_slam_alone_and_the_paper_filter_and_gates_jumps() -> Result<()> {
        for seed in [1, 2] {
            let out =
                std::env::temp_dir().join(format!("uwnav-localize-{seed}-{}", std::process::id()));
            std::fs::create_dir_all(&out)?;
            let r = evaluate_sim(seed, Preset::Current, 60.0, &out)?;
            let (slam, paper, ours) = (
                rmse(&r, "clean", "SLAM"),
                rmse(&r, "clean", "PaperEkf"),
                rmse(&r, "clean", "UwEkf"),
            );
            let jumped = rmse(&r, "5 % of poses with 2 m jumps", "UwEkf");
            eprintln!(
                "seed {seed}: SLAM {slam:.3}, PaperEkf {paper:.3}, UwEkf {ours:.3}, UwEkf with jumps {jumped:.3}"
            );
            assert!(
                ours < slam && ours < paper,
                "seed {seed}: {ours} vs SLAM {slam}, paper {paper}"
            );
            let drift = |who| figure(&r, "clean", who, "drift_pct");
            assert!(
                drift("UwEkf") < drift("SLAM") && drift("UwEkf") < drift("PaperEkf"),
                "seed {seed}: drift"
            );
            assert!(
                jumped <= 1.2 * ours,
                "seed {seed}: {jumped} with jumps vs {ours} clean"
            );
            let rejected =
                r.json["results"]["5 % of poses with 2 m jumps"]["uwekf_counts"]["pose_rejected"]
                    .as_u64()
                    .unwrap_or(0);
            assert!(rejected >= 20, "seed {seed}: only {rejected} poses gated");
            std::fs::remove_dir_all(&out)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod scale_tests {
    use super::*;

    #[test]
    fn monocular_map_scale_is_estimated_from_depth_dvl_and_imu() -> Result<()> {
        // SLAM in map units of half a metre: every pose position divided by 2.
        let mut config = SimConfig::preset(Preset::Calm, 3);
        config.duration_s = 60.0;
        let sim = Simulation::new(config)?;
        let measurements: Vec<Measurement> = sim
            .measurements()
            .iter()
            .map(|m| match m {
                Measurement::VisualPose(p) => {
                    let mut q = p.clone();
                    q.world_from_body.translation.vector /= 2.0;
                    q.covariance.fixed_view_mut::<3, 3>(0, 0).scale_mut(0.25);
                    Measurement::VisualPose(q)
                }
                other => other.clone(),
            })
            .collect();
        let mut ekf = UwEkf::new(UwEkfConfig {
            estimate_map_scale: true,
            map_scale: 1.5,
            gating: false,
            ..UwEkfConfig::default()
        })?;
        for m in &measurements {
            let _ = ekf.process_measurement(m);
        }
        let scale = ekf.map_scale();
        eprintln!("estimated map scale {scale:.4} (true 2)");
        assert!((scale - 2.0).abs() < 0.05, "{scale}");
        Ok(())
    }
}
