//! A simulated mission through the real stages (MonoTracker, UwEkf, SemanticGrid, A*, the
//! simulator's box sensor on its own thread), end to end, outputs included.

use std::sync::Arc;

use uw_pipeline::output::{run_json, write_run};
use uw_pipeline::sim::{Faults, run_mission};
use uw_pipeline::{PipelineConfig, PipelineError};

fn sim(seed: u64, duration_s: f64) -> Result<Arc<uw_sim::Simulation>, PipelineError> {
    let mut config = uw_sim::SimConfig::preset(uw_sim::Preset::Current, seed);
    config.duration_s = duration_s;
    Ok(Arc::new(uw_sim::Simulation::new(config)?))
}

/// The APE of `estimate` against `truth` in the world frame as it is (no alignment), metres.
fn unaligned_ape_m(
    truth: &uw_traj::Trajectory,
    estimate: &uw_traj::Trajectory,
) -> Result<f64, PipelineError> {
    let (report, _) = uw_traj::evaluate(
        truth,
        estimate,
        &uw_traj::EvalConfig {
            association: Some(uw_traj::Association {
                max_diff_s: 0.01,
                offset_s: 0.0,
            }),
            alignment: uw_traj::Alignment::None,
            ..uw_traj::EvalConfig::default()
        },
    )?;
    Ok(report.ape.rmse)
}

fn lockstep() -> PipelineConfig {
    let mut config = PipelineConfig::default();
    config.run.lockstep_detection = true;
    config
}

#[test]
fn mission_fuses_better_than_slam_alone_and_routes_clear_of_bio() -> Result<(), PipelineError> {
    let config = lockstep();
    let outcome = run_mission(
        sim(1, 40.0)?,
        &config,
        &Faults::default(),
        None,
        &mut |_, _| {},
    )?;
    let m = &outcome.metrics;
    assert!(outcome.error.is_none(), "{:?}", outcome.error);
    assert!(
        outcome.record.counts.frames_tracked as f64 >= 0.95 * m.frames as f64,
        "{:?}",
        outcome.record.counts
    );
    let (slam, fused) = (
        m.slam_rmse_m.unwrap_or(f64::NAN),
        m.fused_rmse_m.unwrap_or(f64::NAN),
    );
    assert!(
        fused < slam,
        "fused {fused} m, SLAM alone {slam} m: {m:?} {:?}",
        outcome.record.notes
    );
    assert!(
        fused < 0.02 * m.length_m,
        "fused {fused} m over {} m",
        m.length_m
    );
    assert!(m.targets > 0 && m.targets_collected > 0, "{m:?}");
    assert!(
        m.bio_cells > 0,
        "the grid has no bio cell: nothing was avoided"
    );
    assert_eq!(m.bio_avoidance_ok, Some(true), "{m:?}");
    // The last plan (made on the final map), sampled every 2 cm between step ends (a route
    // may run along a cell edge or touch a corner: that is not entering the cell), stays in
    // free cells.
    let map = outcome.stages.mapper.cost_map();
    let plan = outcome
        .record
        .plans
        .last()
        .map(|p| p.waypoints.clone())
        .unwrap_or_default();
    for w in plan.windows(2) {
        let (a, b) = (w[0].position_m, w[1].position_m);
        let n = ((b - a).norm() / 0.02).ceil().max(1.0) as usize;
        for k in 0..n {
            let p = a + (b - a) * ((k as f64 + 0.5) / n as f64);
            let cell = map.geometry.cell_of(&p);
            assert!(
                cell.is_some_and(|(c, r)| !map.blocked[map.geometry.index(c, r)]),
                "route point {p:?} in a blocked cell {cell:?}; plan at {:?} ({:?}); notes {:?}",
                outcome.record.plans.last().map(|p| p.stamp_s),
                outcome.record.plans.last().map(|p| p.reason.clone()),
                outcome.record.notes
            );
        }
    }
    assert!(
        outcome.record.counts.slam_poses_fused > 100,
        "{:?}",
        outcome.record.counts
    );

    let dir = std::env::temp_dir().join(format!("uwnav-mission-{}", std::process::id()));
    let written = write_run(
        &dir,
        &outcome.record,
        &outcome.stages,
        &outcome.body_from_camera,
        Some(&outcome.ground_truth),
    )?;
    for name in [
        "trajectory_fused.tum",
        "trajectory_slam.tum",
        "ground_truth.tum",
        "detections.jsonl",
        "map.ply",
        "grid.json",
        "grid.png",
        "route.json",
        "route.png",
    ] {
        assert!(written.contains(&dir.join(name)), "{name} missing");
    }
    // The saved grid loads back to the same planner view.
    let grid = uw_grid::SemanticGrid::load(&dir.join("grid.json"))
        .map_err(|e| PipelineError::Config(e.to_string()))?;
    assert_eq!(grid.cost_map(), outcome.stages.mapper.cost_map());
    let lines = std::fs::read_to_string(dir.join("detections.jsonl")).map_err(|source| {
        PipelineError::Io {
            path: dir.clone(),
            source,
        }
    })?;
    assert_eq!(
        lines.lines().count() as u64,
        outcome.record.counts.detection_results
    );
    let json = run_json(&outcome.record, &config, &outcome.data)?;
    assert!(
        json["pipeline_frames_per_s"]
            .as_f64()
            .is_some_and(|f| f > 0.0)
    );
    std::fs::remove_dir_all(&dir).map_err(|source| PipelineError::Io { path: dir, source })?;
    Ok(())
}

#[test]
fn a_new_slam_map_after_a_blind_camera_is_not_fused_into_the_first() -> Result<(), PipelineError> {
    let faults = Faults {
        camera_blind_s: Some((14.0, 16.0)),
        ..Faults::default()
    };
    let outcome = run_mission(sim(1, 21.0)?, &lockstep(), &faults, None, &mut |_, _| {})?;
    assert!(outcome.error.is_none(), "{:?}", outcome.error);
    let notes = outcome.record.notes.join("\n");
    let fused_before = outcome.record.fusing_since.map(|t| t.as_secs());
    assert!(
        fused_before.is_some_and(|t| t < 14.0),
        "fusing since {fused_before:?}; {notes}"
    );
    assert!(
        notes.contains("SLAM lost track for good and started a new map"),
        "{notes}"
    );
    // The estimator goes on without SLAM: a fused pose for every frame to the end, close to
    // the truth (DVL, IMU and depth hold it over 5 s).
    let rmse = unaligned_ape_m(&outcome.ground_truth, &outcome.record.fused)?;
    assert!(rmse < 0.3, "fused rmse {rmse}");
    let last = outcome.record.fused.poses.last().map(|p| p.stamp.as_secs());
    assert!(last.is_some_and(|t| t > 20.8), "{last:?}");
    Ok(())
}

#[test]
fn bad_input_is_refused_and_the_run_goes_on() -> Result<(), PipelineError> {
    let faults = Faults {
        nan_imu_at_s: Some(3.0),
        dvl_stops_at_s: Some(8.0),
        corrupt_frame: Some(50),
        ..Faults::default()
    };
    let outcome = run_mission(sim(1, 12.0)?, &lockstep(), &faults, None, &mut |_, _| {})?;
    let c = &outcome.record.counts;
    assert!(outcome.error.is_none(), "{:?}", outcome.error);
    assert_eq!(c.measurements_invalid, 1, "{c:?}");
    assert_eq!(c.frames_rejected, 1, "{c:?}");
    assert_eq!(c.frames, 121);
    let notes = outcome.record.notes.join("\n");
    assert!(
        notes.contains("IMU measurement refused at t=3.0"),
        "{notes}"
    );
    assert!(notes.contains("frame 50 refused by the tracker"), "{notes}");
    // Every frame after the bad ones still has a fused pose, to the end of the run.
    let last = outcome.record.fused.poses.last().map(|p| p.stamp.as_secs());
    assert!(last.is_some_and(|t| t > 11.8), "{last:?}");
    assert!(notes.contains("DVL silent since t=7.8"), "{notes}");
    // Until the DVL stops the estimate stays good; after it, IMU alone drifts (no bound).
    let before = |t: &uw_traj::Trajectory| uw_traj::Trajectory {
        poses: t
            .poses
            .iter()
            .filter(|p| p.stamp.as_secs() < 8.0)
            .cloned()
            .collect(),
    };
    let rmse = unaligned_ape_m(
        &before(&outcome.ground_truth),
        &before(&outcome.record.fused),
    )?;
    assert!(rmse < 0.3, "fused rmse before the DVL stopped: {rmse}");
    Ok(())
}

#[test]
fn the_papers_filter_composes_too() -> Result<(), PipelineError> {
    // PaperEkf cannot hold the map anchor: the pipeline hands it world poses instead.
    let config = PipelineConfig {
        estimator: uw_pipeline::EstimatorChoice::Paper,
        ..lockstep()
    };
    let outcome = run_mission(
        sim(1, 15.0)?,
        &config,
        &Faults::default(),
        None,
        &mut |_, _| {},
    )?;
    let m = &outcome.metrics;
    assert!(outcome.error.is_none(), "{:?}", outcome.error);
    assert_eq!(m.estimator_map_scale, None);
    assert!(
        outcome.record.counts.slam_poses_fused > 50,
        "{:?}",
        outcome.record.counts
    );
    let fused = m.fused_rmse_m.unwrap_or(f64::NAN);
    assert!(fused < 0.5, "PaperEkf fused rmse {fused} m: {m:?}");
    Ok(())
}
