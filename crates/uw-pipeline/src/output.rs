//! A run's output folder.
//!
//! | file | what |
//! |---|---|
//! | `trajectory_fused.tum` | the estimator's `world_from_body` at every frame |
//! | `trajectory_slam.tum` | SLAM alone, put in the world by the map anchor (`world_from_body`) |
//! | `trajectory_slam_map.tum` | SLAM's raw `map_from_camera` (map units) |
//! | `ground_truth.tum` | the reference, when there is one |
//! | `detections.jsonl` | one line per detector result |
//! | `map.ply` | the semantic map in the world, class colours |
//! | `grid.json`, `grid.png` | the semantic grid (`SemanticGrid::load` reads it back) |
//! | `route.json`, `route.png` | every (re)plan and the last route over the grid |

use std::io::Write;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point2};
use uw_core::SemanticWorldPoint;
use uw_grid::{Overlay, SemanticGrid};
use uw_traj::Trajectory;

use crate::{PipelineError, RunRecord, Stages};

fn out_err(path: &Path, reason: impl ToString) -> PipelineError {
    PipelineError::Output {
        path: path.into(),
        reason: reason.to_string(),
    }
}

/// Writes everything but `run.json` (the caller adds its own figures to that) and returns the
/// paths written.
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
            uw_traj::write_tum(&path, t)?;
            written.push(path);
        }
    }
    let path = dir.join("detections.jsonl");
    let mut lines = Vec::new();
    for d in &record.detections {
        serde_json::to_writer(&mut lines, d).map_err(|e| out_err(&path, e))?;
        lines.push(b'\n');
    }
    std::fs::File::create(&path)
        .and_then(|mut f| f.write_all(&lines))
        .map_err(|source| PipelineError::Io {
            path: path.clone(),
            source,
        })?;
    written.push(path);
    if let Some(anchor) = record.anchor {
        let points: Vec<SemanticWorldPoint> = stages
            .tracker
            .map_points()
            .iter()
            .map(|p| SemanticWorldPoint::from_map_point(p, anchor.point_in_world(&p.point_in_map)))
            .collect();
        let path = dir.join("map.ply");
        uw_slam::ply::write_ply(&path, &points).map_err(|e| out_err(&path, e))?;
        written.push(path);
    }
    let path = dir.join("route.json");
    let routes = serde_json::json!({
        "plans": record.plans,
        "last": record.plans.last(),
    });
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&routes).map_err(|e| out_err(&path, e))? + "\n",
    )
    .map_err(|source| PipelineError::Io {
        path: path.clone(),
        source,
    })?;
    written.push(path);
    match stages.mapper.as_any().downcast_ref::<SemanticGrid>() {
        Some(grid) => {
            let path = dir.join("grid.json");
            grid.save(&path).map_err(|e| out_err(&path, e))?;
            written.push(path);
            let path = dir.join("grid.png");
            grid.render_png(&path, &[]).map_err(|e| out_err(&path, e))?;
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
            grid.render_png(&path, &overlays)
                .map_err(|e| out_err(&path, e))?;
            written.push(path);
        }
        None => {
            let path = dir.join("cost_map.json");
            let map = stages.mapper.cost_map();
            std::fs::write(
                &path,
                serde_json::to_string(&map).map_err(|e| out_err(&path, e))?,
            )
            .map_err(|source| PipelineError::Io {
                path: path.clone(),
                source,
            })?;
            written.push(path);
        }
    }
    Ok(written)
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
