//! A recorded sequence (a EuRoC-layout folder, a ROS 2 bag) run through the pipeline.

use nalgebra::Isometry3;
use uw_core::{CameraIntrinsics, ImageFrame, Measurement, Timestamp};
use uw_traj::Trajectory;

use crate::PipelineError;

/// What a recorded sequence offers the pipeline.
pub trait Recorded {
    /// A line saying what the data is, for `run.json` and the summary.
    fn describe(&self) -> String;
    /// The camera model.
    fn intrinsics(&self) -> CameraIntrinsics;
    /// Where the camera is on the body.
    fn body_from_camera(&self) -> Isometry3<f64>;
    /// The camera frames' stamps, in order.
    fn frame_stamps(&self) -> Vec<Timestamp>;
    /// Frame `index`, decoded; an unreadable one is an error naming it.
    fn frame(&self, index: usize) -> Result<ImageFrame, String>;
    /// Every non-camera measurement, in timestamp order.
    fn measurements(&self) -> &[Measurement];
    /// The reference trajectory, when there is one.
    fn ground_truth(&self) -> Option<&Trajectory>;
    /// Degraded modes found while reading it: `(kind, text)` notes for the run.
    fn notes(&self) -> Vec<(String, String)> {
        Vec::new()
    }
}

/// Runs the sequence through the pipeline; the grid is centred on the start, whose pose is the
/// first ground-truth pose (the start fix; identity without ground truth). Metrics against the
/// ground truth when there is one.
pub fn run_recorded(
    seq: &dyn Recorded,
    config: &crate::PipelineConfig,
    stream: Option<&mut crate::output::RunStream>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<crate::sim::SimOutcome, PipelineError> {
    let stamps = seq.frame_stamps();
    let first = *stamps
        .first()
        .ok_or_else(|| PipelineError::Config(format!("{}: no frames", seq.describe())))?;
    let start = seq
        .ground_truth()
        .and_then(|t| {
            t.poses
                .iter()
                .find(|p| p.stamp.as_secs() >= first.as_secs() - 0.05)
        })
        .map_or(Isometry3::identity(), |p| p.world_from_body);
    let fix = crate::sim::start_fix(&config.run, first, start)?;
    let g = &config.grid;
    let grid = uw_grid::GridConfig {
        origin_m: [
            start.translation.x - 0.5 * g.width_m,
            start.translation.y - 0.5 * g.height_m,
        ],
        ..g.clone()
    };
    let body_from_camera = seq.body_from_camera();
    let stages = crate::sim::build_stages(config, seq.intrinsics(), grid, None)?;
    let mut pipeline =
        crate::Pipeline::new(stages, config.run.clone(), body_from_camera, Some(fix))?;
    if seq.ground_truth().is_none() {
        pipeline.record.note(
            "no ground truth",
            "no ground truth: the start fix is the identity".into(),
        );
    }
    for (kind, text) in seq.notes() {
        pipeline.record.note(kind, text);
    }
    let n = stamps.len();
    let started = std::time::Instant::now();
    let frames = (0..n).map(|i| seq.frame(i).map(|f| (i, f)));
    let error = crate::sim::drive(
        &mut pipeline,
        seq.measurements(),
        frames,
        stream,
        &mut |i| progress(i + 1, n),
    );
    let (record, stages) = pipeline.finish();
    let wall_s = started.elapsed().as_secs_f64();
    let ground_truth = seq.ground_truth().cloned().unwrap_or_default();
    let metrics =
        crate::sim::mission_metrics(&record, &stages, &ground_truth, &body_from_camera, wall_s)?;
    Ok(crate::sim::SimOutcome {
        record,
        stages,
        ground_truth,
        metrics,
        data: seq.describe(),
        body_from_camera,
        error,
    })
}
