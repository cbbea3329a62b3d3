//! A `uw-sim` mission through the pipeline: the renderer on its own thread feeding frames,
//! the sensor stream interleaved by timestamp, the simulator's ground truth for the metrics.

use std::collections::VecDeque;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use nalgebra::{Matrix6, Point2};
use serde::Serialize;
use uw_core::{
    ClassId, Detection, Detector, ImageFrame, Measurement, PoseWithCovariance, StageError,
    StageErrorKind, StampedPose, Timestamp,
};
use uw_ekf::UwEkf;
use uw_grid::{GridConfig, SemanticGrid};
use uw_plan::{AStarPlanner, route_metrics};
use uw_sim::Simulation;
use uw_slam::MonoTracker;
use uw_traj::{Alignment, Association, EvalConfig, Trajectory};

use crate::output::RunStream;
use crate::{
    DetectorChoice, EstimatorChoice, Pipeline, PipelineConfig, PipelineError, RunRecord, Stages,
};

/// Boxes the renderer computed, by frame stamp, for [`SimDetector`].
pub type SimBoxes = Arc<Mutex<VecDeque<(Timestamp, Vec<Detection>)>>>;

/// The simulator's box sensor as a [`Detector`]: it returns the boxes the renderer stored
/// for the frame's stamp (a perfect detector, so the other stages can be measured without a
/// network trained on rendered images).
#[derive(Debug)]
pub struct SimDetector {
    boxes: SimBoxes,
    names: Vec<String>,
}

impl SimDetector {
    /// A detector reading `boxes` (the simulator's ground-truth boxes of each frame).
    pub fn new(boxes: SimBoxes) -> Self {
        Self {
            boxes,
            names: ["plastic", "bio", "rov"].map(String::from).to_vec(),
        }
    }
}

impl Detector for SimDetector {
    fn detect(&mut self, frame: &ImageFrame) -> Result<Vec<Detection>, StageError> {
        let mut boxes = self
            .boxes
            .lock()
            .map_err(|_| StageError::new("sim-detector", StageErrorKind::Fatal, "poisoned"))?;
        // Frames come in order: older entries belong to skipped frames.
        while boxes
            .front()
            .is_some_and(|(s, _)| s.as_secs() < frame.stamp.as_secs())
        {
            boxes.pop_front();
        }
        match boxes.front() {
            Some((s, d)) if s.as_secs() == frame.stamp.as_secs() => Ok(d.clone()),
            _ => Err(StageError::new(
                "sim-detector",
                StageErrorKind::Unavailable,
                format!("no rendered boxes for the frame at {}", frame.stamp),
            )),
        }
    }

    fn class_names(&self) -> &[String] {
        &self.names
    }
}

/// The grid over the simulated survey area, with the obstacle band just above the seabed.
pub fn sim_grid_config(sim: &Simulation, base: &GridConfig) -> GridConfig {
    let [ax, ay] = sim.config.area_m;
    GridConfig {
        origin_m: [-1.0, -1.0],
        width_m: ax + 2.0,
        height_m: ay + 2.0,
        // Things that rise 0.8 m above the mean seabed reach the vehicle's layer.
        obstacle_band_m: [sim.world.mean_seabed_z_m + 0.8, 0.0],
        ..base.clone()
    }
}

/// Builds the configured stages; `sim_boxes` is needed for [`DetectorChoice::Sim`].
pub fn build_stages(
    config: &PipelineConfig,
    intrinsics: uw_core::CameraIntrinsics,
    grid: GridConfig,
    sim_boxes: Option<SimBoxes>,
) -> Result<Stages, PipelineError> {
    let stage = |stage: &'static str, e: String| {
        PipelineError::Stage(StageError::new(stage, StageErrorKind::Fatal, e))
    };
    let detector: Option<Box<dyn Detector>> = match (&config.detector, sim_boxes) {
        (DetectorChoice::None, _) => None,
        (DetectorChoice::Sim, Some(boxes)) => Some(Box::new(SimDetector::new(boxes))),
        (DetectorChoice::Sim, None) => {
            return Err(PipelineError::Config(
                "detector kind \"sim\" works only on simulated runs; give a YOLO model".into(),
            ));
        }
        (DetectorChoice::Yolo { model, config }, _) => Some(Box::new(
            uw_detect::YoloDetector::load(model, config.clone())
                .map_err(|e| stage("detect", e.to_string()))?,
        )),
        (DetectorChoice::Remote(remote), _) => {
            Some(crate::remote::remote_detector(remote, &config.zenoh)?)
        }
    };
    Ok(Stages {
        detector,
        tracker: Box::new(
            MonoTracker::new(intrinsics, config.slam.clone())
                .map_err(|e| stage("slam", e.to_string()))?,
        ),
        estimator: match config.estimator {
            EstimatorChoice::Uw => {
                Box::new(UwEkf::new(config.ekf.clone()).map_err(|e| stage("ekf", e.to_string()))?)
            }
            EstimatorChoice::Paper => Box::new(
                uw_ekf::PaperEkf::new(config.paper_ekf.clone())
                    .map_err(|e| stage("ekf", e.to_string()))?,
            ),
        },
        mapper: Box::new(SemanticGrid::new(grid).map_err(|e| stage("grid", e.to_string()))?),
        planner: Box::new(AStarPlanner::new(config.planner)),
    })
}

/// Feeds measurements and frames in timestamp order: every measurement up to a frame's stamp,
/// then the frame, then what is left; `stream`, when given, gets the record after each frame.
/// Returns why it stopped early, if it did.
pub fn drive(
    pipeline: &mut Pipeline,
    measurements: &[Measurement],
    frames: impl Iterator<Item = Result<(usize, ImageFrame), String>>,
    mut stream: Option<&mut RunStream>,
    progress: &mut dyn FnMut(usize),
) -> Option<String> {
    let mut measurements = measurements.iter().peekable();
    let mut clock: Option<(f64, std::time::Instant)> = None;
    for msg in frames {
        let (i, frame) = match msg {
            Ok(f) => f,
            Err(e) => return Some(e),
        };
        if pipeline.realtime() {
            let (first_s, started) =
                *clock.get_or_insert((frame.stamp.as_secs(), std::time::Instant::now()));
            let due =
                std::time::Duration::from_secs_f64((frame.stamp.as_secs() - first_s).max(0.0));
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        while let Some(m) = measurements.next_if(|m| m.stamp().as_secs() <= frame.stamp.as_secs()) {
            pipeline.process_measurement(m);
        }
        let result = pipeline.process_frame(i, &frame);
        if let Some(s) = stream.as_deref_mut() {
            s.after_frame(pipeline, &frame);
        }
        if let Err(e) = result {
            return Some(e.to_string());
        }
        progress(i);
    }
    for m in measurements {
        pipeline.process_measurement(m);
    }
    if let Some(s) = stream {
        s.append(&pipeline.record);
        s.flush();
        if let Some(why) = &s.failed {
            pipeline.record.note(
                "streaming stopped",
                format!("streaming the run files stopped: {why}"),
            );
        }
    }
    None
}

/// Localisation, mapping and planning figures of a run against the simulator's truth.
#[derive(Debug, Clone, Serialize)]
pub struct MissionMetrics {
    /// Camera frames run.
    pub frames: usize,
    /// Wall time of the run, seconds.
    pub wall_s: f64,
    /// Frames per second of wall time, rendering included (it runs on its own thread).
    pub frames_per_s: f64,
    /// Frames per second of the pipeline's own time per frame (detection overlaps).
    pub pipeline_frames_per_s: f64,
    /// Length of the true path, metres.
    pub length_m: f64,
    /// SLAM alone, put in the world by the anchor (no alignment to the truth), and the fused
    /// estimate on the same frames, and the fused estimate on every frame.
    pub slam_rmse_m: Option<f64>,
    /// SLAM alone: drift over the path, percent.
    pub slam_drift_pct: Option<f64>,
    /// Fused estimate on the SLAM frames: RMSE against the truth, metres.
    pub fused_rmse_m: Option<f64>,
    /// Fused estimate: drift over the path, percent.
    pub fused_drift_pct: Option<f64>,
    /// Fused estimate on every frame: RMSE, metres.
    pub fused_all_frames_rmse_m: Option<f64>,
    /// SLAM after a Sim(3) alignment to the truth: its shape, whatever the anchor.
    pub slam_sim3_rmse_m: Option<f64>,
    /// Frames SLAM tracked.
    pub slam_frames: usize,
    /// The warm-up fit (what SLAM alone uses), the estimator's scale at the end, and the
    /// Sim(3) scale of SLAM's whole path against the truth.
    pub map_scale: Option<f64>,
    /// The estimator's map scale at the end.
    pub estimator_map_scale: Option<f64>,
    /// The Sim(3) scale of SLAM's path against the truth.
    pub true_scale: Option<f64>,
    /// Targets the grid found.
    pub targets: usize,
    /// Targets the final route reaches.
    pub targets_collected: usize,
    /// Length of the final route, metres.
    pub route_length_m: f64,
    /// Closest approach of the route to a biological cell, metres.
    pub min_bio_clearance_m: Option<f64>,
    /// Whether the route keeps the required biological clearance.
    pub bio_avoidance_ok: Option<bool>,
    /// Biological cells in the grid.
    pub bio_cells: usize,
}

/// A finished simulated run.
#[derive(Debug)]
pub struct SimOutcome {
    /// What the pipeline produced.
    pub record: RunRecord,
    /// The stages, returned for inspection (the grid, the map).
    pub stages: Stages,
    /// The vehicle's true trajectory.
    pub ground_truth: Trajectory,
    /// The figures against the truth.
    pub metrics: MissionMetrics,
    /// What data the run was on, in words.
    pub data: String,
    /// Where the camera sits on the vehicle.
    pub body_from_camera: nalgebra::Isometry3<f64>,
    /// A stage error that ended the run early (what was computed is kept).
    pub error: Option<String>,
}

/// Faults injected into a simulated run, to exercise the degraded modes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Faults {
    /// The first IMU sample after this time carries NaN.
    pub nan_imu_at_s: Option<f64>,
    /// The DVL stream stops here (no more samples).
    pub dvl_stops_at_s: Option<f64>,
    /// This frame arrives truncated (half its bytes).
    pub corrupt_frame: Option<usize>,
    /// The camera sees nothing (black frames) from the first to the second time, seconds: a
    /// sediment cloud, a covered lens.
    pub camera_blind_s: Option<(f64, f64)>,
}

/// Attitude variance of the start fix, rad² (a compass and the IMU's gravity at the surface).
const START_FIX_ATTITUDE_VARIANCE: f64 = 1e-4;

/// The pose the mission starts from (a surface GNSS fix and compass), with the configured
/// position sigma.
pub(crate) fn start_fix(
    run: &crate::RunConfig,
    stamp: uw_core::Timestamp,
    world_from_body: nalgebra::Isometry3<f64>,
) -> Result<PoseWithCovariance, PipelineError> {
    let sigma = run.start_fix_sigma_m;
    let mut cov = Matrix6::identity() * (sigma * sigma);
    for i in 3..6 {
        cov[(i, i)] = START_FIX_ATTITUDE_VARIANCE;
    }
    PoseWithCovariance::new(stamp, world_from_body, cov)
        .map_err(|e| PipelineError::Config(e.to_string()))
}

/// Runs the mission; `progress(done, total)` after each frame. A fatal stage error ends the
/// run early: the outcome keeps what was computed and says why in `error`.
///
/// `stream`, when given, gets the run's files as they grow (see [`crate::output`]).
pub fn run_mission(
    sim: Arc<Simulation>,
    config: &PipelineConfig,
    faults: &Faults,
    stream: Option<&mut RunStream>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<SimOutcome, PipelineError> {
    let boxes: SimBoxes = Arc::default();
    let intrinsics = *sim.intrinsics();
    let grid = sim_grid_config(&sim, &config.grid);
    let stages = build_stages(config, intrinsics, grid, Some(boxes.clone()))?;
    let body_from_camera = sim.body_from_camera();
    let start = sim
        .frame_ground_truth(0)
        .ok_or_else(|| PipelineError::Config("the simulation has no frames".into()))?;
    let fix = start_fix(&config.run, start.stamp, start.world_from_body)?;
    let mut pipeline = Pipeline::new(stages, config.run.clone(), body_from_camera, Some(fix))?;
    let default = GridConfig::default();
    let [ax, ay] = sim.config.area_m;
    let (configured, used) = (&config.grid, sim_grid_config(&sim, &config.grid));
    if configured.origin_m != default.origin_m
        || configured.width_m != default.width_m
        || configured.height_m != default.height_m
        || configured.obstacle_band_m != default.obstacle_band_m
    {
        pipeline.record.note(
            "grid placement",
            format!(
                "grid: the simulated {ax} x {ay} m survey sets origin_m {:?}, width_m {}, \
                 height_m {} and obstacle_band_m {:?}; the configured ones are not used",
                used.origin_m, used.width_m, used.height_m, used.obstacle_band_m
            ),
        );
    }
    let n = sim.frame_count();
    // The renderer runs ahead on its own thread.
    let (tx, rx) = mpsc::sync_channel::<Result<(usize, ImageFrame), String>>(4);
    let renderer = {
        let sim = sim.clone();
        let boxes = boxes.clone();
        std::thread::Builder::new()
            .name("uwnav-render".into())
            .spawn(move || {
                for i in 0..n {
                    let msg = sim.render(i).map_err(|e| e.to_string()).map(|r| {
                        let d = sim.truth_boxes(&r);
                        if let Ok(mut b) = boxes.lock() {
                            b.push_back((r.image.stamp, d));
                        }
                        (i, r.image)
                    });
                    if tx.send(msg).is_err() {
                        return;
                    }
                }
            })
            .map_err(|source| PipelineError::Io {
                path: "renderer thread".into(),
                source,
            })?
    };
    // The simulator's own drifting pose sensor stands in for SLAM elsewhere; here SLAM is
    // real, so it is left out.
    let mut nan_pending = faults.nan_imu_at_s;
    let faulty: Vec<Measurement> = sim
        .measurements()
        .iter()
        .filter(|m| !matches!(m, Measurement::VisualPose(_)))
        .filter(|m| {
            !matches!(m, Measurement::Dvl(_))
                || faults
                    .dvl_stops_at_s
                    .is_none_or(|t| m.stamp().as_secs() < t)
        })
        .map(|m| match m {
            Measurement::Imu(s) if nan_pending.is_some_and(|t| s.stamp.as_secs() >= t) => {
                nan_pending = None;
                let mut s = *s;
                s.linear_acceleration_mps2.x = f64::NAN;
                Measurement::Imu(s)
            }
            _ => m.clone(),
        })
        .collect();
    let started = Instant::now();
    let frames = rx.into_iter().map(|msg| {
        msg.map(|(i, mut frame)| {
            if faults.corrupt_frame == Some(i) {
                frame.data.truncate(frame.data.len() / 2);
            }
            if let Some((from, to)) = faults.camera_blind_s
                && (from..to).contains(&frame.stamp.as_secs())
            {
                frame.data.fill(0);
            }
            (i, frame)
        })
        .map_err(|e| format!("renderer: {e}"))
    });
    let error = drive(&mut pipeline, &faulty, frames, stream, &mut |i| {
        progress(i + 1, n)
    });
    let _ = renderer.join();
    let (record, stages) = pipeline.finish();
    let wall_s = started.elapsed().as_secs_f64();
    let ground_truth = Trajectory {
        poses: (0..n)
            .filter_map(|i| sim.frame_ground_truth(i))
            .map(|g| StampedPose {
                stamp: g.stamp,
                world_from_body: g.world_from_body,
            })
            .collect(),
    };
    let metrics = mission_metrics(&record, &stages, &ground_truth, &body_from_camera, wall_s)?;
    let data = format!(
        "uw-sim seed {}, preset {:?}, {} s ({n} frames at {} Hz, {}x{} px)",
        sim.config.seed,
        sim.config.preset,
        sim.config.duration_s,
        sim.config.camera_rate_hz,
        sim.config.width_px,
        sim.config.height_px
    );
    Ok(SimOutcome {
        record,
        stages,
        ground_truth,
        metrics,
        data,
        body_from_camera,
        error,
    })
}

fn rmse_and_drift(
    truth: &Trajectory,
    estimate: &Trajectory,
    alignment: Alignment,
) -> (Option<f64>, Option<f64>) {
    if estimate.len() < 3 {
        return (None, None);
    }
    let config = EvalConfig {
        association: Some(Association {
            max_diff_s: 0.01,
            offset_s: 0.0,
        }),
        alignment,
        ..EvalConfig::default()
    };
    match uw_traj::evaluate(truth, estimate, &config) {
        Ok((r, _)) => (Some(r.ape.rmse), r.drift_pct),
        Err(_) => (None, None),
    }
}

pub(crate) fn mission_metrics(
    record: &RunRecord,
    stages: &Stages,
    truth: &Trajectory,
    body_from_camera: &nalgebra::Isometry3<f64>,
    wall_s: f64,
) -> Result<MissionMetrics, PipelineError> {
    let slam = record.slam_world(body_from_camera);
    let slam_stamps: Vec<f64> = slam.poses.iter().map(|p| p.stamp.as_secs()).collect();
    let fused_on_slam = Trajectory {
        poses: record
            .fused
            .poses
            .iter()
            .filter(|p| {
                slam_stamps
                    .binary_search_by(|s| s.total_cmp(&p.stamp.as_secs()))
                    .is_ok()
            })
            .cloned()
            .collect(),
    };
    let (slam_rmse_m, slam_drift_pct) = rmse_and_drift(truth, &slam, Alignment::None);
    let (fused_rmse_m, fused_drift_pct) = rmse_and_drift(truth, &fused_on_slam, Alignment::None);
    let (fused_all_frames_rmse_m, _) = rmse_and_drift(truth, &record.fused, Alignment::None);
    // The Sim(3) check of SLAM's own shape, on the raw map-frame poses.
    let slam_raw = Trajectory {
        poses: record
            .slam_map
            .iter()
            .map(|p| StampedPose {
                stamp: p.stamp,
                world_from_body: p.map_from_camera * body_from_camera.inverse(),
            })
            .collect(),
    };
    let (slam_sim3_rmse_m, _) = rmse_and_drift(truth, &slam_raw, Alignment::Sim3);
    let true_scale = if slam_raw.len() >= 3 {
        uw_traj::evaluate(
            truth,
            &slam_raw,
            &EvalConfig {
                association: Some(Association {
                    max_diff_s: 0.01,
                    offset_s: 0.0,
                }),
                alignment: Alignment::Sim3,
                ..EvalConfig::default()
            },
        )
        .ok()
        .map(|(r, _)| r.sim3.scale)
    } else {
        None
    };
    let frames = record.frames.len();
    let busy_s: f64 =
        record.frames.iter().map(|f| f.total_ms).sum::<f64>() / 1e3 + record.measurement_seconds;
    let plan = record.plans.last();
    let (mut min_clearance, mut avoidance, mut bio_cells) = (None, None, 0);
    if let (Some(plan), Some(grid)) = (plan, stages.mapper.as_any().downcast_ref::<SemanticGrid>())
    {
        let g = *grid.geometry();
        let bio: Vec<Point2<f64>> = (0..g.height)
            .flat_map(|r| (0..g.width).map(move |c| (c, r)))
            .filter(|&(c, r)| grid.class_at(c, r) == Some(ClassId::BIO))
            .map(|(c, r)| g.center_of(c, r))
            .collect();
        bio_cells = bio.len();
        let route = uw_core::Route {
            waypoints: plan.waypoints.clone(),
            length_m: plan.length_m,
            expanded_nodes: 0,
        };
        let m = route_metrics(&route, &g, &bio, grid.config().bio_clearance_m);
        min_clearance = Some(m.min_bio_clearance_m);
        avoidance = Some(m.bio_avoidance_ok);
    }
    Ok(MissionMetrics {
        frames,
        wall_s,
        frames_per_s: frames as f64 / wall_s.max(1e-9),
        pipeline_frames_per_s: frames as f64 / busy_s.max(1e-9),
        length_m: uw_traj::path_length_m(truth),
        slam_rmse_m,
        slam_drift_pct,
        fused_rmse_m,
        fused_drift_pct,
        fused_all_frames_rmse_m,
        slam_sim3_rmse_m,
        slam_frames: slam.len(),
        map_scale: record.anchor.map(|a| a.scale),
        estimator_map_scale: stages.estimator.map_scale(),
        true_scale,
        targets: plan.map_or(0, |p| p.targets.len()),
        targets_collected: plan.map_or(0, |p| p.order.len()),
        route_length_m: plan.map_or(0.0, |p| p.length_m),
        min_bio_clearance_m: min_clearance,
        bio_avoidance_ok: avoidance,
        bio_cells,
    })
}
