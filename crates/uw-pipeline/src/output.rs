//! A run's output folder.
//!
//! | file | what |
//! |---|---|
//! | `trajectory_fused.tum` | the estimator's `world_from_body` at every frame |
//! | `covariance_fused.txt` | the covariance of each of those poses: the stamp, then the 6x6 of `[position in world, world rotation vector]` row-major (m², m·rad, rad²) |
//! | `trajectory_slam.tum` | SLAM alone, put in the world by the map anchor (`world_from_body`) |
//! | `trajectory_slam_map.tum` | SLAM's raw `map_from_camera` (map units) |
//! | `ground_truth.tum` | the reference, when there is one |
//! | `detections.jsonl` | one line per detector result |
//! | `map.ply` | the semantic map in the world, class colours |
//! | `grid.json`, `grid.png` | the semantic grid (`SemanticGrid::load` reads it back) |
//! | `route.json`, `route.png` | every (re)plan and the last route over the grid |
//! | `run.mcap` | the run as a ROS 2 bag (see [`crate::mcap_out`]), unless `[mcap] enabled = false` |
//!
//! While a run goes, [`RunStream`] appends the fused and raw SLAM trajectories and the
//! detections to their files, whole lines, flushed at least once a second: a run killed part
//! way leaves them up to its last second. At the end [`write_run`] writes every file whole,
//! each under a temporary name renamed into place, so a kill or a full disk never leaves a
//! truncated summary (`grid.json`, `route.json`, `map.ply`) beside complete ones. What a kill
//! loses: the summaries and the world-frame SLAM trajectory (`trajectory_slam.tum` needs the
//! map anchor, which a run fixes as it goes), and up to a second of the streamed lines.
//!
//! [`prepare_folder`] refuses a folder that already holds files unless told to replace a
//! run's files, so two runs' outputs never mix.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point2};
use uw_core::{ImageFrame, SemanticWorldPoint};
use uw_grid::{Overlay, SemanticGrid};
use uw_traj::Trajectory;

use crate::mcap_out::{McapSummary, TopicRecorder};
use crate::{Pipeline, PipelineError, RunRecord, Stages};

fn out_err(path: &Path, reason: impl ToString) -> PipelineError {
    PipelineError::Output {
        path: path.into(),
        reason: reason.to_string(),
    }
}

/// Every file a run writes, `run.json` included: what [`prepare_folder`] replaces.
pub const RUN_FILES: [&str; 14] = [
    "trajectory_fused.tum",
    "covariance_fused.txt",
    "trajectory_slam.tum",
    "trajectory_slam_map.tum",
    "ground_truth.tum",
    "detections.jsonl",
    "map.ply",
    "grid.json",
    "grid.png",
    "route.json",
    "route.png",
    "cost_map.json",
    "run.mcap",
    "run.json",
];

/// Makes `dir` ready for a run: created if missing; if it holds files, refused unless
/// `replace`, which removes an earlier run's files (only [`RUN_FILES`] and temporaries left by
/// a killed write; anything else stays).
pub fn prepare_folder(dir: &Path, replace: bool) -> Result<(), PipelineError> {
    let io = |source| PipelineError::Io {
        path: dir.into(),
        source,
    };
    if dir.is_dir() {
        let entries: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(io)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        if !entries.is_empty() && !replace {
            return Err(out_err(
                dir,
                format!(
                    "holds {} files already (an earlier run?); choose another output folder, \
                     or --force to replace a run's files there",
                    entries.len()
                ),
            ));
        }
        for path in entries {
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
            let ours = RUN_FILES.contains(&name) || name.starts_with(TEMPORARY_PREFIX);
            if ours && path.is_file() {
                std::fs::remove_file(&path).map_err(|source| PipelineError::Io {
                    path: path.clone(),
                    source,
                })?;
            }
        }
    }
    std::fs::create_dir_all(dir).map_err(io)
}

/// The start of a temporary file's name while [`atomically`] writes it (the end stays the
/// file's own, so writers that choose the format by extension still do).
const TEMPORARY_PREFIX: &str = ".partial-";

/// Runs `write` on a temporary path beside `path`, then renames it to `path`: readers see the
/// old file or the whole new one, never a part.
fn atomically<E: ToString>(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), PipelineError> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let temporary = path.with_file_name(format!("{TEMPORARY_PREFIX}{name}"));
    if let Err(e) = write(&temporary) {
        let _ = std::fs::remove_file(&temporary);
        return Err(out_err(path, e));
    }
    std::fs::rename(&temporary, path).map_err(|source| PipelineError::Io {
        path: path.into(),
        source,
    })
}

/// Writes `bytes` to `path` through a temporary file (see `atomically`).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), PipelineError> {
    atomically(path, |t| std::fs::write(t, bytes))
}

/// Longest a streamed line waits in memory before it is written.
const STREAM_FLUSH: Duration = Duration::from_secs(1);

/// The run files that grow while a run goes (see the module docs).
#[derive(Debug)]
pub struct RunStream {
    files: [(PathBuf, std::fs::File, String); 3],
    /// Poses and detections already written: fused, SLAM map, detections.
    written: [usize; 3],
    last_flush: Instant,
    /// Why streaming stopped, if it did (the record still holds everything).
    pub failed: Option<String>,
    mcap: Option<TopicRecorder>,
    /// Why `run.mcap` stopped growing, if it did (the other files go on).
    pub mcap_failed: Option<String>,
    /// Why the live topics stopped, if they did.
    pub live_failed: Option<String>,
}

impl RunStream {
    /// Creates the streamed files in `dir` (which [`prepare_folder`] made ready): a folder
    /// that cannot be written fails here, before the run.
    pub fn create(dir: &Path) -> Result<Self, PipelineError> {
        let open = |name: &str, header: &str| -> Result<_, PipelineError> {
            let path = dir.join(name);
            let mut file = std::fs::File::create(&path).map_err(|source| PipelineError::Io {
                path: path.clone(),
                source,
            })?;
            file.write_all(header.as_bytes())
                .map_err(|source| PipelineError::Io {
                    path: path.clone(),
                    source,
                })?;
            Ok((path, file, String::new()))
        };
        Ok(Self {
            files: [
                open("trajectory_fused.tum", uw_traj::TUM_HEADER)?,
                open("trajectory_slam_map.tum", uw_traj::TUM_HEADER)?,
                open("detections.jsonl", "")?,
            ],
            written: [0; 3],
            last_flush: Instant::now(),
            failed: None,
            mcap: None,
            mcap_failed: None,
            live_failed: None,
        })
    }

    /// Also sends the run's topics as the run goes: `run.mcap`, live, or both.
    pub fn with_topics(mut self, recorder: TopicRecorder) -> Self {
        self.mcap = recorder.is_active().then_some(recorder);
        self
    }

    /// Takes what the pipeline gained with `frame`, the frame it just processed: the
    /// streamed files and, when there are any, the topics.
    pub fn after_frame(&mut self, pipeline: &Pipeline, frame: &ImageFrame) {
        self.append(&pipeline.record);
        if let Some(recorder) = &mut self.mcap {
            recorder.record(pipeline, frame);
            self.take_failures();
        }
    }

    fn take_failures(&mut self) {
        if let Some(recorder) = &self.mcap {
            let (bag, live) = recorder.failures();
            self.mcap_failed = self.mcap_failed.take().or(bag.map(String::from));
            self.live_failed = self.live_failed.take().or(live.map(String::from));
        }
    }

    /// Completes the topics with what the end of the run added; `run.mcap`'s summary, `None`
    /// when there is no bag (not asked for, or it failed: see [`RunStream::mcap_failed`]).
    pub fn finish_mcap(&mut self, record: &RunRecord, stages: &Stages) -> Option<McapSummary> {
        let summary = self.mcap.as_mut()?.finish(record, stages);
        self.take_failures();
        self.mcap = None;
        summary
    }

    /// Takes what `record` gained since the last call; writes it when a second has passed.
    pub fn append(&mut self, record: &RunRecord) {
        if self.failed.is_some() {
            return;
        }
        let [fused, slam, detections] = &mut self.files;
        for pose in &record.fused.poses[self.written[0].min(record.fused.poses.len())..] {
            uw_traj::push_tum_line(&mut fused.2, pose);
        }
        for pose in &record.slam_map[self.written[1].min(record.slam_map.len())..] {
            uw_traj::push_tum_line(&mut slam.2, &pose.as_trajectory_pose());
        }
        for d in &record.detections[self.written[2].min(record.detections.len())..] {
            match serde_json::to_string(d) {
                Ok(line) => {
                    detections.2.push_str(&line);
                    detections.2.push('\n');
                }
                Err(e) => self.failed = Some(e.to_string()),
            }
        }
        self.written = [
            record.fused.poses.len(),
            record.slam_map.len(),
            record.detections.len(),
        ];
        if self.last_flush.elapsed() >= STREAM_FLUSH {
            self.flush();
        }
    }

    /// Writes every pending line.
    pub fn flush(&mut self) {
        self.last_flush = Instant::now();
        for (path, file, pending) in &mut self.files {
            if pending.is_empty() {
                continue;
            }
            if let Err(e) = file.write_all(pending.as_bytes()) {
                self.failed = Some(format!("{}: {e}", path.display()));
                return;
            }
            pending.clear();
        }
    }
}

/// Writes everything but `run.json` (the caller adds its own figures to that) and returns the
/// paths written. Each file is written whole under a temporary name, then renamed.
pub fn write_run(
    dir: &Path,
    record: &RunRecord,
    stages: &Stages,
    body_from_camera: &Isometry3<f64>,
    ground_truth: Option<&Trajectory>,
) -> Result<Vec<PathBuf>, PipelineError> {
    std::fs::create_dir_all(dir).map_err(|source| PipelineError::Io {
        path: dir.into(),
        source,
    })?;
    let mut written = Vec::new();
    let slam_world = record.slam_world(body_from_camera);
    let raw = Trajectory {
        poses: record
            .slam_map
            .iter()
            .map(uw_core::StampedMapPose::as_trajectory_pose)
            .collect(),
    };
    for (name, t) in [
        ("trajectory_fused.tum", Some(&record.fused)),
        ("trajectory_slam.tum", Some(&slam_world)),
        ("trajectory_slam_map.tum", Some(&raw)),
        ("ground_truth.tum", ground_truth),
    ] {
        if let Some(t) = t {
            let path = dir.join(name);
            atomically(&path, |p| uw_traj::write_tum(p, t))?;
            written.push(path);
        }
    }
    let path = dir.join("covariance_fused.txt");
    write_atomically(&path, covariance_text(record).as_bytes())?;
    written.push(path);
    let path = dir.join("detections.jsonl");
    let mut lines = Vec::new();
    for d in &record.detections {
        serde_json::to_writer(&mut lines, d).map_err(|e| out_err(&path, e))?;
        lines.push(b'\n');
    }
    write_atomically(&path, &lines)?;
    written.push(path);
    if let Some(anchor) = record.anchor {
        let points: Vec<SemanticWorldPoint> = stages
            .tracker
            .map_points()
            .iter()
            .map(|p| SemanticWorldPoint::from_map_point(p, anchor.point_in_world(&p.point_in_map)))
            .collect();
        let path = dir.join("map.ply");
        atomically(&path, |p| uw_slam::ply::write_ply(p, &points))?;
        written.push(path);
    }
    let path = dir.join("route.json");
    let routes = serde_json::json!({
        "plans": record.plans,
        "last": record.plans.last(),
    });
    let text = serde_json::to_string_pretty(&routes).map_err(|e| out_err(&path, e))? + "\n";
    write_atomically(&path, text.as_bytes())?;
    written.push(path);
    match stages.mapper.as_any().downcast_ref::<SemanticGrid>() {
        Some(grid) => {
            let path = dir.join("grid.json");
            atomically(&path, |p| grid.save(p))?;
            written.push(path);
            let path = dir.join("grid.png");
            atomically(&path, |p| grid.render_png(p, &[]))?;
            written.push(path);
            let mut overlays = vec![Overlay {
                label: "fused trajectory".into(),
                points_m: xy(&record.fused),
                rgb: (30, 90, 220),
            }];
            if let Some(plan) = record.plans.last() {
                overlays.push(Overlay {
                    label: format!("route ({})", plan.reason),
                    points_m: plan.waypoints.iter().map(|w| w.position_m).collect(),
                    rgb: (230, 20, 200),
                });
            }
            let path = dir.join("route.png");
            atomically(&path, |p| grid.render_png(p, &overlays))?;
            written.push(path);
        }
        None => {
            let path = dir.join("cost_map.json");
            let map = stages.mapper.cost_map();
            let text = serde_json::to_string(&map).map_err(|e| out_err(&path, e))?;
            write_atomically(&path, text.as_bytes())?;
            written.push(path);
        }
    }
    Ok(written)
}

/// `covariance_fused.txt` (see the module docs).
fn covariance_text(record: &RunRecord) -> String {
    let mut text = String::from(
        "# timestamp, then the covariance of [position in world, world rotation vector], \
         6x6 row-major\n",
    );
    for (pose, covariance) in record.fused.poses.iter().zip(&record.fused_covariance) {
        text.push_str(&format!("{:.9}", pose.stamp.as_secs()));
        for row in 0..6 {
            for col in 0..6 {
                text.push_str(&format!(" {}", covariance[(row, col)]));
            }
        }
        text.push('\n');
    }
    text
}

/// Mean, 95th percentile and max of a list of milliseconds.
fn timing(ms: &mut [f64]) -> serde_json::Value {
    if ms.is_empty() {
        return serde_json::Value::Null;
    }
    ms.sort_by(f64::total_cmp);
    let mean = ms.iter().sum::<f64>() / ms.len() as f64;
    let p95 = ms[((ms.len() - 1) as f64 * 0.95).round() as usize];
    serde_json::json!({ "mean_ms": mean, "p95_ms": p95, "max_ms": ms[ms.len() - 1], "count": ms.len() })
}

/// `run.json`'s common part: data, configuration, counts, notes, the anchor and the time per
/// stage (per frame; detection on its own thread).
pub fn run_json(
    record: &RunRecord,
    config: &crate::PipelineConfig,
    data: &str,
) -> Result<serde_json::Value, PipelineError> {
    let per =
        |f: fn(&crate::FrameRecord) -> f64| -> Vec<f64> { record.frames.iter().map(f).collect() };
    let mut detection: Vec<f64> = record.detections.iter().map(|d| d.detector_ms).collect();
    let fps = record.frames.len() as f64
        / (record.frames.iter().map(|f| f.total_ms).sum::<f64>() / 1e3).max(1e-9);
    let config = serde_json::to_value(config).map_err(|e| PipelineError::Config(e.to_string()))?;
    Ok(serde_json::json!({
        "data": data,
        "frames_processed": record.frames.len(),
        "pipeline_frames_per_s": fps,
        "counts": record.counts,
        "notes": record.notes,
        "note_counts": record.note_counts,
        "anchor": record.anchor,
        "fusing_since_s": record.fusing_since.map(|s| s.as_secs()),
        "plans": record.plans.len(),
        "stage_timing": {
            "detection (own thread)": timing(&mut detection),
            "tracking": timing(&mut per(|f| f.track_ms)),
            "fusion (SLAM pose)": timing(&mut per(|f| f.fuse_ms)),
            "mapping": timing(&mut per(|f| f.map_ms)),
            "planning": timing(&mut per(|f| f.plan_ms)),
            "frame total": timing(&mut per(|f| f.total_ms)),
            "estimator, other sensors (total s)": record.measurement_seconds,
        },
        "config": config,
    }))
}

fn xy(t: &Trajectory) -> Vec<Point2<f64>> {
    t.poses
        .iter()
        .map(|p| {
            let v = p.world_from_body.translation.vector;
            Point2::new(v.x, v.y)
        })
        .collect()
}
