//! What a run produced, kept as it goes ([`RunRecord`]): per-frame timings, detections,
//! plans, counts, SLAM and fused trajectories, and notes on degraded modes.

use nalgebra::Isometry3;
use serde::Serialize;
use uw_core::{Detection, StampedMapPose, StampedPose, Timestamp, TrackingState, Waypoint};
use uw_traj::Trajectory;

use crate::MapAnchor;

/// One camera frame's passage through the pipeline.
#[derive(Debug, Clone, Serialize)]
pub struct FrameRecord {
    /// Frame number, from 0.
    pub index: usize,
    /// Its time, seconds.
    pub stamp_s: f64,
    /// What the tracker made of it.
    pub state: TrackingState,
    /// Map points the tracker kept as inliers.
    pub inliers: usize,
    /// Whether it became a keyframe.
    pub keyframe: bool,
    /// Boxes handed to the tracker and how old they were (0 in lockstep mode).
    pub detections_used: usize,
    /// Age of those boxes, seconds.
    pub detection_age_s: Option<f64>,
    /// Tracking time, ms.
    pub track_ms: f64,
    /// Fusion time, ms.
    pub fuse_ms: f64,
    /// Mapping time, ms.
    pub map_ms: f64,
    /// Planning time, ms.
    pub plan_ms: f64,
    /// The frame's whole time in the pipeline, ms.
    pub total_ms: f64,
}

/// One detector result as written to `detections.jsonl`.
#[derive(Debug, Clone, Serialize)]
pub struct DetectionLine {
    /// The frame detected.
    pub frame_index: usize,
    /// Its time, seconds.
    pub stamp_s: f64,
    /// Detector time, ms.
    pub detector_ms: f64,
    /// The boxes.
    pub detections: Vec<Detection>,
}

/// One (re)planning of the collection tour.
#[derive(Debug, Clone, Serialize)]
pub struct PlanRecord {
    /// When, seconds.
    pub stamp_s: f64,
    /// Why it replanned (first plan, new targets, ...).
    pub reason: String,
    /// Where the vehicle was, world metres.
    pub start_m: [f64; 2],
    /// Targets known then: x, y, priority.
    pub targets: Vec<[f64; 3]>,
    /// Visiting order (indices into `targets`) and the ones with no path.
    pub order: Vec<usize>,
    /// Targets with no path.
    pub unreachable: Vec<usize>,
    /// Length of the tour, metres.
    pub length_m: f64,
    /// Planning time, ms.
    pub planning_ms: f64,
    /// The tour's route.
    pub waypoints: Vec<Waypoint>,
}

/// What happened, counted.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Counts {
    /// Camera frames in.
    pub frames: u64,
    /// Frames tracked.
    pub frames_tracked: u64,
    /// Frames lost.
    pub frames_lost: u64,
    /// Frames before SLAM initialised.
    pub frames_initialising: u64,
    /// Frames a stage refused as bad input (wrong size, out of order).
    pub frames_rejected: u64,
    /// Frames offered to the detector.
    pub detection_offered: u64,
    /// Frames the detector was busy for: skipped, tracking went on.
    pub detection_skipped: u64,
    /// Detector results received.
    pub detection_results: u64,
    /// Frames the detector failed on (those it could not be reached for included).
    pub detection_errors: u64,
    /// Frames left without boxes because the detector was unreachable (a remote service
    /// down, a dropped link, a reply later than its timeout).
    pub detection_unreachable: u64,
    /// Detections that arrived before there was a fused pose to place them with.
    pub detections_unplaced: u64,
    /// Sensor measurements fed to the estimator.
    pub measurements: u64,
    /// Refused as invalid (NaN, infinity) or failed in the estimator.
    pub measurements_invalid: u64,
    /// SLAM poses the estimator accepted.
    pub slam_poses_fused: u64,
    /// SLAM poses it rejected.
    pub slam_poses_rejected: u64,
    /// Keyframes made.
    pub keyframes: u64,
    /// Map snapshots handed to the grid.
    pub map_snapshots: u64,
    /// Tours planned.
    pub plans: u64,
    /// Plans that failed.
    pub plan_failures: u64,
}

/// Everything a run produced, kept as it goes so a run that stops early loses nothing.
#[derive(Debug, Clone, Default)]
pub struct RunRecord {
    /// One record per camera frame.
    pub frames: Vec<FrameRecord>,
    /// Every detector result.
    pub detections: Vec<DetectionLine>,
    /// Tracked camera poses in the SLAM map frame (`map_from_camera`).
    pub slam_map: Vec<StampedMapPose>,
    /// The estimator's `world_from_body` after each frame.
    pub fused: Trajectory,
    /// The covariance of each of those poses (`[position in world, world rotation vector]`).
    pub fused_covariance: Vec<nalgebra::Matrix6<f64>>,
    /// Every plan.
    pub plans: Vec<PlanRecord>,
    /// What happened, counted.
    pub counts: Counts,
    /// Degraded modes and refused inputs, in words: the first note of each kind (at most
    /// [`MAX_NOTES`] kinds).
    pub notes: Vec<String>,
    /// How many times each kind of note arose, the first included: repeats are counted, not
    /// kept.
    pub note_counts: std::collections::BTreeMap<String, usize>,
    /// How the SLAM map was tied to the world, once it was.
    pub anchor: Option<MapAnchor>,
    /// Stamp at which SLAM poses started being fused.
    pub fusing_since: Option<Timestamp>,
    /// Seconds spent in the estimator on non-camera measurements.
    pub measurement_seconds: f64,
    /// The detector's class names, indexed by class id (empty without a detector).
    pub class_names: Vec<String>,
}

/// Kinds of note a run keeps the text of.
pub const MAX_NOTES: usize = 64;

impl RunRecord {
    /// Keeps `text` if it is the first note of its `kind` (a name without times or frame
    /// numbers, which the text may hold); counts it either way.
    pub fn note(&mut self, kind: impl Into<String>, text: String) {
        let count = self.note_counts.entry(kind.into()).or_insert(0);
        *count += 1;
        if *count == 1 && self.notes.len() < MAX_NOTES {
            self.notes.push(text);
        }
    }

    /// SLAM alone in the world: every tracked pose through the final anchor
    /// (`world_from_body`).
    pub fn slam_world(&self, body_from_camera: &Isometry3<f64>) -> Trajectory {
        let Some(anchor) = self.anchor else {
            return Trajectory::default();
        };
        let camera_from_body = body_from_camera.inverse();
        Trajectory {
            poses: self
                .slam_map
                .iter()
                .map(|p| StampedPose {
                    stamp: p.stamp,
                    world_from_body: anchor.world_from_camera(&p.map_from_camera)
                        * camera_from_body,
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn notes_are_kept_once_per_kind_and_counted() {
        let mut record = RunRecord::default();
        for t in 0..100 {
            record.note("SLAM lost", format!("SLAM lost at t={t} s"));
        }
        record.note("IMU silent", "IMU silent since t=3.0 s".into());
        record.note("DVL silent", "DVL silent since t=4.0 s".into());
        assert_eq!(
            record.notes,
            [
                "SLAM lost at t=0 s",
                "IMU silent since t=3.0 s",
                "DVL silent since t=4.0 s"
            ]
        );
        assert_eq!(record.note_counts["SLAM lost"], 100);
        assert_eq!(record.note_counts["DVL silent"], 1);
        // Past the cap on kinds, texts are dropped but still counted.
        for k in 0..MAX_NOTES {
            record.note(format!("kind {k}"), format!("note {k}"));
        }
        assert_eq!(record.notes.len(), MAX_NOTES);
        assert_eq!(record.note_counts.len(), MAX_NOTES + 3);
    }
}
