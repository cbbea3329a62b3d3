//! The composition: see the crate docs.

use std::any::Any;
use std::time::Instant;

use nalgebra::{Isometry3, Point2, Vector3};
use uw_core::{
    CameraIntrinsics, Detection, Detector, GridMapper, ImageFrame, MapObservation, Measurement,
    Planner, PoseWithCovariance, SemanticWorldPoint, StageErrorKind, StampedMapPose, StampedPose,
    StateEstimator, Timestamp, Tracker, TrackingState,
};
use uw_plan::{MissionTarget, plan_mission_with};

use crate::detection::{DetectionResult, DetectionWorker};
use crate::record::{DetectionLine, FrameRecord, PlanRecord, RunRecord};
use crate::{MapAnchor, PipelineError, RunConfig, ScaleFit};

/// A [`GridMapper`] the output writer can look into (to save a `SemanticGrid` whole).
pub trait MapperObject: GridMapper {
    /// The mapper as `Any`, to downcast to its concrete type.
    fn as_any(&self) -> &dyn Any;
}

impl<T: GridMapper + Any> MapperObject for T {
    fn as_any(&self) -> &dyn Any {
        self
    }
}

/// The stages a pipeline composes.
pub struct Stages {
    /// The detector, on its own thread; `None` runs without detections.
    pub detector: Option<Box<dyn Detector>>,
    /// Visual SLAM.
    pub tracker: Box<dyn Tracker>,
    /// The filter that fuses the sensors.
    pub estimator: Box<dyn StateEstimator>,
    /// The semantic grid.
    pub mapper: Box<dyn MapperObject>,
    /// The route planner.
    pub planner: Box<dyn Planner>,
}

impl std::fmt::Debug for Stages {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stages")
            .field("detector", &self.detector.as_ref().map(|d| d.class_names()))
            .finish_non_exhaustive()
    }
}

/// The streams watched for silence, by [`Measurement::sensor_name`] (a pose input is not one).
const WATCHED_SENSORS: [&str; 4] = ["IMU", "depth", "DVL", "thrust"];

fn sensor_index(m: &Measurement) -> Option<usize> {
    WATCHED_SENSORS.iter().position(|n| *n == m.sensor_name())
}

/// The centre of the free cell nearest to `p_m` within `radius_m` (`p_m` itself when its
/// cell is free): a vehicle inside an inflated zone plans its way out from the closest cell
/// it may be in.
fn nearest_free(map: &uw_core::CostMap, p_m: Point2<f64>, radius_m: f64) -> Option<Point2<f64>> {
    let g = &map.geometry;
    let (col, row) = g.cell_of(&p_m)?;
    if !map.blocked[g.index(col, row)] {
        return Some(p_m);
    }
    let reach = (radius_m / g.resolution_m).ceil() as i64;
    (-reach..=reach)
        .flat_map(|dy| (-reach..=reach).map(move |dx| (dx, dy)))
        .filter_map(|(dx, dy)| {
            let (c, r) = (col as i64 + dx, row as i64 + dy);
            (c >= 0 && r >= 0 && (c as usize) < g.width && (r as usize) < g.height)
                .then_some((c as usize, r as usize))
        })
        .filter(|&(c, r)| !map.blocked[g.index(c, r)])
        .map(|(c, r)| g.center_of(c, r))
        .filter(|q| (q - p_m).norm() <= radius_m)
        .min_by(|a, b| (a - p_m).norm().total_cmp(&(b - p_m).norm()))
}

/// A frame at which the SLAM map is tied to the world: the fused camera pose and SLAM's.
#[derive(Debug, Clone, Copy)]
struct Reference {
    world_from_camera: Isometry3<f64>,
    map_from_camera: Isometry3<f64>,
}

impl Reference {
    /// world = world_from_camera · scaled(map_from_camera)⁻¹ · (scale · map).
    fn anchor(&self, scale: f64) -> MapAnchor {
        MapAnchor {
            world_from_map: self.world_from_camera
                * crate::anchor::scaled(&self.map_from_camera, scale).inverse(),
            scale,
        }
    }
}

/// The running composition (see the crate docs).
#[allow(
    missing_debug_implementations,
    reason = "stage trait objects are not Debug; the record is public"
)]
pub struct Pipeline {
    run: RunConfig,
    tracker: Box<dyn Tracker>,
    estimator: Box<dyn StateEstimator>,
    mapper: Box<dyn MapperObject>,
    planner: Box<dyn Planner>,
    worker: Option<DetectionWorker>,
    intrinsics: CameraIntrinsics,
    body_from_camera: Isometry3<f64>,
    /// Where the map is tied to the world, once SLAM has a map.
    reference: Option<Reference>,
    scale: ScaleFit,
    scale_fixed: bool,
    slam_distrusted: bool,
    /// The estimator took the map anchor and gets map-frame poses.
    estimator_holds_map: bool,
    /// Last stamp of each sensor stream (see `WATCHED_SENSORS`).
    sensor_last_s: [Option<f64>; 4],
    latest_detections: Option<(Timestamp, Vec<Detection>)>,
    /// Since when the detector has been unreachable, and for how many frames.
    detector_outage: Option<(Timestamp, u64)>,
    /// Detector results waiting for a fused pose at their stamp.
    to_place: Vec<DetectionResult>,
    last_frame_stamp: Option<Timestamp>,
    last_plan_stamp: Option<Timestamp>,
    known_targets: Vec<Point2<f64>>,
    /// What the run produced so far.
    pub record: RunRecord,
}

impl Pipeline {
    /// Starts a pipeline; `start_fix` (the vehicle's pose where the mission starts, e.g. a
    /// surface GNSS fix and compass) initialises the estimator before SLAM has a map.
    pub fn new(
        stages: Stages,
        run: RunConfig,
        body_from_camera: Isometry3<f64>,
        start_fix: Option<PoseWithCovariance>,
    ) -> Result<Self, PipelineError> {
        let class_names: Vec<String> = stages
            .detector
            .as_ref()
            .map(|d| d.class_names().to_vec())
            .unwrap_or_default();
        let worker = match stages.detector {
            Some(d) => Some(
                DetectionWorker::spawn(d, run.detection_queue.max(1)).map_err(|source| {
                    PipelineError::Io {
                        path: "detector thread".into(),
                        source,
                    }
                })?,
            ),
            None => None,
        };
        let intrinsics = *stages.tracker.intrinsics();
        let mut p = Self {
            run,
            tracker: stages.tracker,
            estimator: stages.estimator,
            mapper: stages.mapper,
            planner: stages.planner,
            worker,
            intrinsics,
            body_from_camera,
            reference: None,
            scale: ScaleFit::default(),
            scale_fixed: false,
            slam_distrusted: false,
            estimator_holds_map: false,
            sensor_last_s: [None; 4],
            latest_detections: None,
            detector_outage: None,
            to_place: Vec::new(),
            last_frame_stamp: None,
            last_plan_stamp: None,
            known_targets: Vec::new(),
            record: RunRecord {
                class_names,
                ..RunRecord::default()
            },
        };
        if p.worker.is_none() {
            p.record.note(
                "no detector",
                "no detector: no feature gating, no labels, no targets".into(),
            );
        }
        if let Some(fix) = start_fix {
            p.process_measurement(&Measurement::VisualPose(fix));
        }
        Ok(p)
    }

    /// Feeds a non-camera measurement. Bad ones are refused, counted and noted; the run goes
    /// on.
    pub fn process_measurement(&mut self, m: &Measurement) {
        self.record.counts.measurements += 1;
        if let Some(k) = sensor_index(m) {
            self.sensor_last_s[k] = Some(m.stamp().as_secs());
        }
        let started = Instant::now();
        let result = m
            .validate()
            .map_err(|e| e.to_string())
            .and_then(|()| self.estimator.process(m).map_err(|e| e.to_string()));
        self.record.measurement_seconds += started.elapsed().as_secs_f64();
        if let Err(e) = result {
            self.record.counts.measurements_invalid += 1;
            let kind = m.sensor_name();
            self.record.note(
                format!("{kind} measurement refused"),
                format!(
                    "{kind} measurement refused at t={:.3} s: {e}",
                    m.stamp().as_secs()
                ),
            );
        }
    }

    /// Runs one camera frame through detection, tracking, fusion, mapping and planning.
    /// A frame a stage refuses as bad input is counted and noted; only a fatal stage error
    /// stops the run (and what was recorded stays in [`Pipeline::record`]).
    pub fn process_frame(&mut self, index: usize, frame: &ImageFrame) -> Result<(), PipelineError> {
        let started = Instant::now();
        self.record.counts.frames += 1;
        if let Some(last) = self.last_frame_stamp
            && frame.stamp.as_secs() <= last.as_secs()
        {
            self.record.counts.frames_rejected += 1;
            self.record.note(
                "frame out of order",
                format!(
                    "frame {index} refused: stamp {} is not after {last}",
                    frame.stamp
                ),
            );
            return Ok(());
        }
        // A stream that was there and went quiet is a degraded mode worth a note.
        for (k, last) in self.sensor_last_s.iter().enumerate() {
            if let Some(last) = last
                && frame.stamp.as_secs() - last > self.run.sensor_timeout_s
            {
                let name = WATCHED_SENSORS[k];
                let text =
                    format!("{name} silent since t={last:.1} s: the estimator goes on without it");
                self.record.note(format!("{name} silent"), text);
            }
        }
        // Detection, never waiting unless in lockstep mode.
        if let Some(worker) = &self.worker {
            self.record.counts.detection_offered += 1;
            let mut results = Vec::new();
            if self.run.lockstep_detection {
                results.extend(worker.run_now(index, frame));
            } else {
                if !worker.offer(index, frame) {
                    self.record.counts.detection_skipped += 1;
                }
                results = worker.ready();
            }
            for r in results {
                self.take_detections(r);
            }
        }
        let (detections, age) = match &self.latest_detections {
            Some((stamp, d)) => {
                let age = frame.stamp - *stamp;
                if (0.0..=self.run.max_detection_age_s).contains(&age) {
                    (d.clone(), Some(age))
                } else {
                    (Vec::new(), None)
                }
            }
            None => (Vec::new(), None),
        };
        // Gravity in the camera from the estimator's attitude: a monocular initialisation
        // uses it to pick the level seabed.
        if let Some(estimate) = self.estimator.estimate() {
            let world_from_camera =
                estimate.world_from_body.rotation * self.body_from_camera.rotation;
            let down_in_camera = world_from_camera.inverse() * -Vector3::z_axis();
            self.tracker.observe_gravity(down_in_camera);
        }
        let t = Instant::now();
        let tracked = match self.tracker.track(frame, &detections) {
            Ok(tracked) => tracked,
            Err(e) if e.kind != StageErrorKind::Fatal => {
                self.record.counts.frames_rejected += 1;
                self.record.note(
                    "frame refused by the tracker",
                    format!("frame {index} refused by the tracker: {e}"),
                );
                return Ok(());
            }
            Err(e) => return Err(e.into()),
        };
        self.last_frame_stamp = Some(frame.stamp);
        let track_ms = t.elapsed().as_secs_f64() * 1e3;
        match tracked.state {
            TrackingState::Ok => self.record.counts.frames_tracked += 1,
            TrackingState::Lost => {
                self.record.counts.frames_lost += 1;
                self.record.note(
                    "SLAM lost",
                    "SLAM lost: the estimator carried on with IMU, DVL and depth".into(),
                );
            }
            TrackingState::Initializing => self.record.counts.frames_initialising += 1,
        }
        let t = Instant::now();
        if tracked.state == TrackingState::Ok {
            self.record.slam_map.push(StampedMapPose {
                stamp: frame.stamp,
                map_from_camera: tracked.map_from_camera,
            });
            self.fuse_slam(frame.stamp, &tracked.map_from_camera, &tracked.covariance);
        }
        let estimate = self.estimator.estimate();
        if let Some(e) = &estimate {
            self.record.fused.poses.push(StampedPose {
                stamp: frame.stamp,
                world_from_body: e.world_from_body,
            });
            self.record.fused_covariance.push(e.covariance);
        }
        let fuse_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        if let Some(e) = &estimate
            && index.is_multiple_of(self.run.pose_every_frames.max(1))
        {
            self.integrate(&MapObservation::Pose(e.clone()));
        }
        self.place_detections();
        if tracked.is_keyframe {
            self.record.counts.keyframes += 1;
            if self
                .record
                .counts
                .keyframes
                .is_multiple_of(self.run.map_every_keyframes.max(1) as u64)
            {
                self.send_map();
            }
        }
        let map_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        self.maybe_replan(frame.stamp, false);
        let plan_ms = t.elapsed().as_secs_f64() * 1e3;
        self.record.frames.push(FrameRecord {
            index,
            stamp_s: frame.stamp.as_secs(),
            state: tracked.state,
            inliers: tracked.inliers,
            keyframe: tracked.is_keyframe,
            detections_used: detections.len(),
            detection_age_s: age,
            track_ms,
            fuse_ms,
            map_ms,
            plan_ms,
            total_ms: started.elapsed().as_secs_f64() * 1e3,
        });
        Ok(())
    }

    /// Ends the run: waits for the detector's queued frames, sends the final map, plans once
    /// more and hands back the record and the stages (for the outputs).
    pub fn finish(mut self) -> (RunRecord, Stages) {
        if let Some(worker) = self.worker.take() {
            for r in worker.finish() {
                self.take_detections(r);
            }
        }
        if let Some((since, frames)) = self.detector_outage.take() {
            self.record.note(
                "detector unreachable at the end",
                format!(
                    "detector still unreachable at the end: {frames} frames without boxes since \
                     t={:.2} s",
                    since.as_secs()
                ),
            );
        }
        // A loop correction still being optimised goes into the final map.
        self.tracker.finish();
        self.place_detections();
        self.send_map();
        if let Some(stamp) = self.last_frame_stamp {
            self.maybe_replan(stamp, true);
        }
        let stages = Stages {
            detector: None,
            tracker: self.tracker,
            estimator: self.estimator,
            mapper: self.mapper,
            planner: self.planner,
        };
        (self.record, stages)
    }

    /// Whether frames are to be fed at the pace of their stamps ([`RunConfig::realtime`]).
    pub fn realtime(&self) -> bool {
        self.run.realtime
    }

    /// The camera model frames are tracked with.
    pub fn intrinsics(&self) -> &CameraIntrinsics {
        &self.intrinsics
    }

    fn take_detections(&mut self, r: DetectionResult) {
        self.record.counts.detection_results += 1;
        match &r.detections {
            Ok(d) => {
                if let Some((since, frames)) = self.detector_outage.take() {
                    self.record.note(
                        "detector back",
                        format!(
                            "detector back at t={:.2} s after {frames} frames without boxes \
                             (unreachable since t={:.2} s)",
                            r.stamp.as_secs(),
                            since.as_secs()
                        ),
                    );
                }
                self.record.detections.push(DetectionLine {
                    frame_index: r.frame_index,
                    stamp_s: r.stamp.as_secs(),
                    detector_ms: r.seconds * 1e3,
                    detections: d.clone(),
                });
                if self
                    .latest_detections
                    .as_ref()
                    .is_none_or(|(s, _)| s.as_secs() <= r.stamp.as_secs())
                {
                    self.latest_detections = Some((r.stamp, d.clone()));
                }
                self.to_place.push(r);
            }
            Err((StageErrorKind::Unavailable, e)) => {
                self.record.counts.detection_errors += 1;
                self.record.counts.detection_unreachable += 1;
                match &mut self.detector_outage {
                    Some((_, frames)) => *frames += 1,
                    None => {
                        self.detector_outage = Some((r.stamp, 1));
                        self.record.note(
                            "detector unreachable",
                            format!(
                                "detector unreachable since t={:.2} s (frame {}): {e}; going on \
                                 without boxes",
                                r.stamp.as_secs(),
                                r.frame_index
                            ),
                        );
                    }
                }
            }
            Err((_, e)) => {
                self.record.counts.detection_errors += 1;
                self.record.note(
                    "detector failed",
                    format!("detector failed on frame {}: {e}", r.frame_index),
                );
            }
        }
    }

    /// Anchors the map once SLAM has one, fits the scale over the warm-up, then fuses.
    ///
    /// The anchor's reference is the map's origin frame. While SLAM's path since then does
    /// not have the dead-reckoned shape (a fit that leaves more than `max_scale_residual`
    /// unexplained), nothing is fused.
    fn fuse_slam(
        &mut self,
        stamp: Timestamp,
        map_from_camera: &Isometry3<f64>,
        covariance: &nalgebra::Matrix6<f64>,
    ) {
        if self.reference.is_none() {
            let Some(origin) = self.tracker.map_origin_stamp() else {
                return;
            };
            let Some(world_from_body) = self.fused_at(origin) else {
                self.record.note(
                    "map not anchored",
                    "no fused pose at the SLAM map's origin yet: map not anchored".into(),
                );
                return;
            };
            self.reference = Some(Reference {
                world_from_camera: world_from_body * self.body_from_camera,
                map_from_camera: Isometry3::identity(),
            });
        }
        let Some(reference) = self.reference else {
            return;
        };
        if self.slam_distrusted {
            return;
        }
        if self.tracker.maps_started_after_loss() > 0 {
            // The anchor and the estimator's map states are the first map's; a new map's
            // poses are joined to it only by a guess. Until a new map is re-anchored, the
            // estimator goes on without SLAM.
            self.slam_distrusted = true;
            self.record.note(
                "SLAM started a new map",
                format!(
                    "SLAM lost track for good and started a new map (t={:.1} s): its poses are not fused in this run",
                    stamp.as_secs()
                ),
            );
            return;
        }
        if !self.scale_fixed {
            let Some(now) = self.estimator.estimate() else {
                return;
            };
            // Camera displacement in the world by the estimator, against SLAM's (map units,
            // from the reference camera, rotated into the world).
            let camera_now = now.world_from_body * self.body_from_camera;
            let world_d =
                camera_now.translation.vector - reference.world_from_camera.translation.vector;
            let world_from_map_rotation =
                reference.world_from_camera.rotation * reference.map_from_camera.rotation.inverse();
            let map_d = world_from_map_rotation
                * (map_from_camera.translation.vector
                    - reference.map_from_camera.translation.vector);
            self.scale.add(&world_d, &map_d);
            let scale = self.scale.scale();
            self.record.anchor = scale.map(|scale| reference.anchor(scale));
            if world_d.norm() < self.run.scale_warmup_m || scale.is_none() {
                return;
            }
            // SLAM must have the dead-reckoned shape before it is trusted; the fit keeps
            // accumulating until it does, or gives up (the reference is not moved: the
            // dead-reckoned attitude drifts without SLAM).
            let residual = self.scale.residual_fraction();
            if residual > self.run.max_scale_residual {
                if world_d.norm() > 4.0 * self.run.scale_warmup_m {
                    self.slam_distrusted = true;
                    self.record.note("SLAM disagrees with dead reckoning", format!(
                        "SLAM's path disagrees with dead reckoning ({:.0} % unexplained after {:.1} m, t={:.1} s): SLAM is not fused in this run",
                        residual * 100.0,
                        world_d.norm(),
                        stamp.as_secs()
                    ));
                }
                return;
            }
            self.scale_fixed = true;
            self.record.fusing_since = Some(stamp);
            if let Some(anchor) = self.record.anchor {
                // An estimator that can refine the scale gets the map itself.
                self.estimator_holds_map = self
                    .estimator
                    .anchor_map(
                        &anchor.world_from_map,
                        anchor.scale,
                        self.run.scale_prior_sigma,
                    )
                    .is_ok();
            }
            self.send_map();
        }
        let Some(anchor) = self.record.anchor else {
            return;
        };
        let measurement = if self.estimator_holds_map {
            crate::anchor::map_measurement(
                stamp,
                map_from_camera,
                covariance,
                &self.body_from_camera,
                self.estimator.map_scale().unwrap_or(anchor.scale),
                self.run.slam_min_sigma_m,
                self.run.slam_min_sigma_rad,
            )
        } else {
            anchor.body_measurement(
                stamp,
                map_from_camera,
                covariance,
                &self.body_from_camera,
                self.run.slam_scale_sigma,
                self.run.slam_min_sigma_m,
            )
        };
        match measurement.map_err(|e| e.to_string()).and_then(|m| {
            self.estimator
                .process(&Measurement::VisualPose(m))
                .map_err(|e| e.to_string())
        }) {
            Ok(step) if step.accepted => self.record.counts.slam_poses_fused += 1,
            Ok(_) => self.record.counts.slam_poses_rejected += 1,
            Err(e) => {
                self.record.counts.slam_poses_rejected += 1;
                self.record
                    .note("SLAM pose not fused", format!("SLAM pose not fused: {e}"));
            }
        }
    }

    /// The fused `world_from_body` recorded closest to `stamp` (within half a frame at 10 Hz).
    fn fused_at(&self, stamp: Timestamp) -> Option<Isometry3<f64>> {
        let poses = &self.record.fused.poses;
        let i = poses.partition_point(|p| p.stamp.as_secs() < stamp.as_secs());
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| poses.get(j))
            .map(|p| ((p.stamp - stamp).abs(), p.world_from_body))
            .filter(|(d, _)| *d <= 0.06)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, pose)| pose)
    }

    fn integrate(&mut self, observation: &MapObservation) {
        if let Err(e) = self.mapper.integrate(observation) {
            self.record.note(
                "grid refused an observation",
                format!("grid refused an observation: {e}"),
            );
        }
    }

    /// Detector results into the grid, each with the fused camera pose of its own frame.
    fn place_detections(&mut self) {
        let pending = std::mem::take(&mut self.to_place);
        for r in pending {
            let Ok(detections) = r.detections else {
                continue;
            };
            // A frame without boxes goes in too: it shows where moving things are not.
            match self.fused_at(r.stamp) {
                Some(world_from_body) => self.integrate(&MapObservation::Detections {
                    world_from_camera: world_from_body * self.body_from_camera,
                    intrinsics: self.intrinsics,
                    detections,
                    range_m: self.run.detection_range_m,
                }),
                None if self
                    .last_frame_stamp
                    .is_some_and(|s| s.as_secs() < r.stamp.as_secs()) =>
                {
                    // Its frame has not been fused yet (lockstep order): keep it.
                    self.to_place.push(DetectionResult {
                        detections: Ok(detections),
                        ..r
                    });
                }
                None => self.record.counts.detections_unplaced += 1,
            }
        }
    }

    /// The whole SLAM map, in the world, to the grid (once the map is anchored and scaled).
    fn send_map(&mut self) {
        let Some(points) = self.map_in_world() else {
            return;
        };
        self.record.counts.map_snapshots += 1;
        self.integrate(&MapObservation::MapSnapshot(points));
    }

    /// The SLAM map in the world as the grid gets it, once the map is anchored and scaled:
    /// points seen from enough keyframes, through the anchor with the estimator's scale.
    pub fn map_in_world(&self) -> Option<Vec<SemanticWorldPoint>> {
        let mut anchor = self.record.anchor.filter(|_| self.scale_fixed)?;
        if let Some(scale) = self.estimator.map_scale() {
            anchor.scale = scale;
        }
        Some(
            self.tracker
                .map_points()
                .iter()
                // A point seen from few views is often a bad triangulation, and would be an
                // obstacle.
                .filter(|p| p.observations >= self.run.min_point_observations)
                .map(|p| {
                    SemanticWorldPoint::from_map_point(p, anchor.point_in_world(&p.point_in_map))
                })
                .collect(),
        )
    }

    /// The estimator's current `world_from_body` with its covariance.
    pub fn estimate(&self) -> Option<PoseWithCovariance> {
        self.estimator.estimate()
    }

    /// The grid's current cost map.
    pub fn cost_map(&self) -> uw_core::CostMap {
        self.mapper.cost_map()
    }

    /// Where the camera is on the body.
    pub fn body_from_camera(&self) -> &Isometry3<f64> {
        &self.body_from_camera
    }

    /// Plans the collection tour when targets first appear, when a new one appears or when
    /// the current route is blocked, at most every `replan_interval_s`; `force` plans now.
    fn maybe_replan(&mut self, stamp: Timestamp, force: bool) {
        if !force
            && self
                .last_plan_stamp
                .is_some_and(|t| stamp - t < self.run.replan_interval_s)
        {
            return;
        }
        let Some(position) = self.estimator.estimate() else {
            return;
        };
        let targets: Vec<uw_core::Target> = self
            .mapper
            .targets()
            .into_iter()
            .filter(|t| t.cells >= self.run.min_target_cells)
            .collect();
        if targets.is_empty() {
            return;
        }
        let map = self.mapper.cost_map();
        let new_target = targets.iter().any(|t| {
            self.known_targets
                .iter()
                .all(|k| (k - t.position_m).norm() > self.run.new_target_distance_m)
        });
        let blocked = self.record.plans.last().is_some_and(|p| {
            p.waypoints.iter().any(|w| {
                map.geometry
                    .cell_of(&w.position_m)
                    .is_some_and(|(c, r)| map.blocked[map.geometry.index(c, r)])
            })
        });
        let reason = if force {
            "end of run"
        } else if self.record.plans.is_empty() {
            "first targets"
        } else if new_target {
            "new target"
        } else if blocked {
            "route blocked"
        } else {
            return;
        };
        self.last_plan_stamp = Some(stamp);
        let start = position.world_from_body.translation.vector.xy();
        let Some(start_m) = nearest_free(&map, Point2::new(start.x, start.y), 2.0) else {
            self.record.counts.plan_failures += 1;
            self.record.note(
                "no free cell to plan from",
                format!(
                    "planning at t={:.1} s: no free cell within 2 m of ({:.2}, {:.2})",
                    stamp.as_secs(),
                    start.x,
                    start.y
                ),
            );
            return;
        };
        // Debris is picked up from the nearest cell the vehicle may be in, within reach.
        let mission_targets: Vec<MissionTarget> = targets
            .iter()
            .map(|t| MissionTarget {
                position_m: nearest_free(&map, t.position_m, self.run.collect_reach_m)
                    .unwrap_or(t.position_m),
                priority: t.priority,
            })
            .collect();
        let t = Instant::now();
        match plan_mission_with(&map, start_m, &mission_targets, self.planner.as_mut()) {
            Ok(plan) => {
                self.record.counts.plans += 1;
                self.known_targets = targets.iter().map(|t| t.position_m).collect();
                self.record.plans.push(PlanRecord {
                    stamp_s: stamp.as_secs(),
                    reason: reason.into(),
                    start_m: [start_m.x, start_m.y],
                    targets: targets
                        .iter()
                        .map(|t| [t.position_m.x, t.position_m.y, f64::from(t.priority)])
                        .collect(),
                    order: plan.order,
                    unreachable: plan.unreachable.iter().map(|(k, _)| *k).collect(),
                    length_m: plan.total_length_m,
                    planning_ms: t.elapsed().as_secs_f64() * 1e3,
                    waypoints: plan.legs.iter().flat_map(|l| l.waypoints.clone()).collect(),
                });
            }
            Err(e) => {
                self.record.counts.plan_failures += 1;
                self.record.note(
                    "planning failed",
                    format!(
                        "planning at t={:.1} s from ({:.2}, {:.2}) failed: {e}",
                        stamp.as_secs(),
                        start_m.x,
                        start_m.y
                    ),
                );
            }
        }
    }
}
