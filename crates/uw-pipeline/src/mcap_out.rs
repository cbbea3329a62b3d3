//! The run's ROS 2 topics: `run.mcap`, the run as a ROS 2 bag (MCAP, `ros2msg` schemas, CDR),
//! for Foxglove, `ros2 bag` and any MCAP reader; and, with `[zenoh] publish`, the same messages
//! live over Zenoh ([`crate::remote`]). Frames and conventions: [`uw_ros::convert`].
//!
//! | topic | type | when |
//! |---|---|---|
//! | `/tf` | `tf2_msgs/TFMessage` | every fused pose: `map -> odom` (identity), `odom -> base_link`, `base_link -> camera` |
//! | `/uwnav/odometry` | `nav_msgs/Odometry` | every fused pose, with the filter's 6x6 covariance |
//! | `/uwnav/slam/pose` | `geometry_msgs/PoseStamped` | every tracked frame, SLAM alone in `slam_map` |
//! | `/uwnav/detections` | `vision_msgs/Detection2DArray` | every detector result |
//! | `/uwnav/camera/image/compressed` | `sensor_msgs/CompressedImage` (JPEG) | every `image_every_frames`-th frame |
//! | `/uwnav/camera/camera_info` | `sensor_msgs/CameraInfo` | with each image |
//! | `/uwnav/map/points` | `sensor_msgs/PointCloud2` | every map snapshot, and at the end |
//! | `/uwnav/grid` | `nav_msgs/OccupancyGrid` | with each map snapshot |
//! | `/uwnav/route` | `nav_msgs/Path` | every (re)plan |
//!
//! Messages are logged at their data's stamp. The recorder ends a chunk at least once a second
//! ([`TopicRecorder::record`]), so a run killed part way leaves a bag that the standard readers
//! read up to its last second; the final map, grid and route and the summary (the index that
//! lets a reader seek) are what such a bag lacks.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use uw_core::{ImageFrame, SemanticWorldPoint, Timestamp};
use uw_ros::{BagWriter, RosError, RosMessage, TopicSink, convert, msg};

use crate::remote::LiveSink;
use crate::{Pipeline, PipelineError, RunRecord, Stages};

/// What `run.mcap` holds (`[mcap]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct McapConfig {
    /// Write `run.mcap` beside the other run files.
    pub enabled: bool,
    /// Log every this many camera frames as a JPEG (0: no images).
    pub image_every_frames: usize,
    /// JPEG quality, 1-100.
    pub jpeg_quality: u8,
}

impl Default for McapConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            image_every_frames: 10,
            jpeg_quality: 85,
        }
    }
}

/// The topics, as the module docs list them.
pub mod topics {
    /// Transforms.
    pub const TF: &str = "/tf";
    /// The fused estimate.
    pub const ODOMETRY: &str = "/uwnav/odometry";
    /// SLAM alone.
    pub const SLAM_POSE: &str = "/uwnav/slam/pose";
    /// Detector results.
    pub const DETECTIONS: &str = "/uwnav/detections";
    /// Camera frames, JPEG.
    pub const IMAGE: &str = "/uwnav/camera/image/compressed";
    /// The camera model.
    pub const CAMERA_INFO: &str = "/uwnav/camera/camera_info";
    /// The semantic map.
    pub const MAP_POINTS: &str = "/uwnav/map/points";
    /// The obstacle grid.
    pub const GRID: &str = "/uwnav/grid";
    /// The collection route.
    pub const ROUTE: &str = "/uwnav/route";
}

/// Longest a finished message waits before its chunk is ended and written.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

fn log_time(stamp: Timestamp) -> u64 {
    convert::nanos_from_stamp(stamp).max(0) as u64
}

/// Sends the run's topics as the run goes (see the module docs) to `run.mcap`, to a live
/// sink (uw-zenoh's publisher), or to both: each message is encoded once.
pub struct TopicRecorder {
    bag: Option<(PathBuf, BagWriter)>,
    live: Option<LiveSink>,
    config: McapConfig,
    body_from_camera: Isometry3<f64>,
    /// Fused poses, SLAM poses, detections, plans and map snapshots already logged.
    written: [usize; 4],
    snapshots: u64,
    frames: usize,
    last_flush: Instant,
    /// Time spent converting, encoding and writing.
    busy: Duration,
    /// Messages per topic.
    messages: std::collections::BTreeMap<String, u32>,
    /// Why the bag, or the live sink, stopped (the other goes on).
    bag_failed: Option<String>,
    live_failed: Option<String>,
}

/// What a completed `run.mcap` holds, for `run.json`.
#[derive(Debug, Clone, Serialize)]
pub struct McapSummary {
    /// The bag.
    pub path: PathBuf,
    /// Messages per topic.
    pub messages: std::collections::BTreeMap<String, u32>,
    /// Seconds the recorder took over the whole run (conversion, JPEG, CDR, compression,
    /// writing), the figure to set against the run's wall time.
    pub writer_s: f64,
}

impl std::fmt::Debug for TopicRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TopicRecorder")
            .field("bag", &self.bag.as_ref().map(|(path, _)| path))
            .field("live", &self.live.is_some())
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

impl TopicRecorder {
    /// A recorder with no sink yet: add [`Self::with_bag`] or [`Self::with_live`].
    pub fn new(config: &McapConfig) -> Self {
        Self {
            bag: None,
            live: None,
            config: config.clone(),
            body_from_camera: Isometry3::identity(),
            written: [0; 4],
            snapshots: 0,
            frames: 0,
            last_flush: Instant::now(),
            busy: Duration::ZERO,
            messages: std::collections::BTreeMap::new(),
            bag_failed: None,
            live_failed: None,
        }
    }

    /// Also writes `dir/run.mcap` (created now).
    pub fn with_bag(mut self, dir: &Path) -> Result<Self, PipelineError> {
        let path = dir.join("run.mcap");
        let bag = BagWriter::create(&path).map_err(|e| bag_error(&path, e))?;
        self.bag = Some((path, bag));
        Ok(self)
    }

    /// Also sends every message to `sink` (the live topics).
    pub fn with_live(mut self, sink: LiveSink) -> Self {
        self.live = Some(sink);
        self
    }

    /// Whether it has a sink left.
    pub fn is_active(&self) -> bool {
        self.bag.is_some() || self.live.is_some()
    }

    /// Why `run.mcap` stopped growing, and why the live topics stopped, if they did.
    pub fn failures(&self) -> (Option<&str>, Option<&str>) {
        (self.bag_failed.as_deref(), self.live_failed.as_deref())
    }

    /// Logs what `pipeline` gained with `frame` (the frame it just processed). A sink that
    /// fails is dropped and says why in [`Self::failures`]; the other goes on.
    pub fn record(&mut self, pipeline: &Pipeline, frame: &ImageFrame) {
        let started = Instant::now();
        if let Err(e) = self.record_frame(pipeline, frame) {
            // Only conversions fail here (the sinks' own errors are taken in `write`).
            self.bag_failed.get_or_insert_with(|| e.to_string());
            self.bag = None;
        }
        self.busy += started.elapsed();
    }

    /// Encodes `message` once and sends it to each sink.
    fn write<M: RosMessage>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        message: &M,
    ) -> Result<(), RosError> {
        let payload = uw_ros::cdr::encode(message)?;
        *self.messages.entry(topic.to_string()).or_insert(0) += 1;
        if let Some((path, bag)) = &mut self.bag
            && let Err(e) = bag.send(topic, M::NAME, log_time_ns, &payload)
        {
            self.bag_failed = Some(format!("{}: {e}", path.display()));
            self.bag = None;
        }
        if let Some(live) = &mut self.live
            && let Err(e) = live.send(topic, M::NAME, log_time_ns, &payload)
        {
            self.live_failed = Some(e.to_string());
            self.live = None;
        }
        Ok(())
    }

    fn flush(&mut self) {
        if let Some((path, bag)) = &mut self.bag
            && let Err(e) = TopicSink::flush(bag)
        {
            self.bag_failed = Some(format!("{}: {e}", path.display()));
            self.bag = None;
        }
        if let Some(live) = &mut self.live
            && let Err(e) = live.flush()
        {
            self.live_failed = Some(e.to_string());
            self.live = None;
        }
    }

    fn record_frame(&mut self, pipeline: &Pipeline, frame: &ImageFrame) -> Result<(), RosError> {
        let record = &pipeline.record;
        self.body_from_camera = *pipeline.body_from_camera();
        if record.fused.poses.len() > self.written[0]
            && let Some(estimate) = pipeline.estimate()
        {
            self.pose(&estimate)?;
        }
        self.written[0] = record.fused.poses.len();
        if self.config.image_every_frames > 0
            && self.frames.is_multiple_of(self.config.image_every_frames)
        {
            let stamp = log_time(frame.stamp);
            let image = convert::compressed_image(frame, self.config.jpeg_quality)?;
            self.write(topics::IMAGE, stamp, &image)?;
            let info = convert::camera_info(frame.stamp, pipeline.intrinsics());
            self.write(topics::CAMERA_INFO, stamp, &info)?;
        }
        self.frames += 1;
        if record.counts.map_snapshots > self.snapshots
            && let (Some(points), Some(stamp)) =
                (pipeline.map_in_world(), record.fused.poses.last())
        {
            self.snapshots = record.counts.map_snapshots;
            self.map(stamp.stamp, &points, &pipeline.cost_map())?;
        }
        self.common(record)?;
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.last_flush = Instant::now();
            self.flush();
        }
        Ok(())
    }

    /// Logs what the end of the run added (the last detections, the final map and plan) and
    /// completes the bag; the bag's summary, `None` without one (or when it failed: see
    /// [`Self::failures`]).
    pub fn finish(&mut self, record: &RunRecord, stages: &Stages) -> Option<McapSummary> {
        let started = Instant::now();
        if let Err(e) = self.finish_topics(record, stages) {
            self.bag_failed.get_or_insert_with(|| e.to_string());
            self.bag = None;
        }
        self.flush();
        let (path, bag) = self.bag.take()?;
        if let Err(e) = bag.finish() {
            self.bag_failed = Some(format!("{}: {e}", path.display()));
            return None;
        }
        Some(McapSummary {
            path,
            messages: self.messages.clone(),
            writer_s: (self.busy + started.elapsed()).as_secs_f64(),
        })
    }

    fn finish_topics(&mut self, record: &RunRecord, stages: &Stages) -> Result<(), RosError> {
        self.common(record)?;
        if let (Some(anchor), Some(last)) = (record.anchor, record.fused.poses.last()) {
            let points: Vec<SemanticWorldPoint> = stages
                .tracker
                .map_points()
                .iter()
                .map(|p| {
                    SemanticWorldPoint::from_map_point(p, anchor.point_in_world(&p.point_in_map))
                })
                .collect();
            self.map(last.stamp, &points, &stages.mapper.cost_map())?;
        }
        Ok(())
    }

    fn pose(&mut self, estimate: &uw_core::PoseWithCovariance) -> Result<(), RosError> {
        let stamp = estimate.stamp;
        let tf = msg::TfMessage {
            transforms: vec![
                convert::transform_stamped(
                    stamp,
                    convert::MAP,
                    convert::ODOM,
                    &Isometry3::identity(),
                ),
                convert::transform_stamped(
                    stamp,
                    convert::ODOM,
                    convert::BASE_LINK,
                    &estimate.world_from_body,
                ),
                convert::transform_stamped(
                    stamp,
                    convert::BASE_LINK,
                    convert::CAMERA,
                    &self.body_from_camera,
                ),
            ],
        };
        self.write(topics::TF, log_time(stamp), &tf)?;
        self.write(
            topics::ODOMETRY,
            log_time(stamp),
            &convert::odometry(estimate),
        )
    }

    fn map(
        &mut self,
        stamp: Timestamp,
        points: &[SemanticWorldPoint],
        cost_map: &uw_core::CostMap,
    ) -> Result<(), RosError> {
        let t = log_time(stamp);
        self.write(topics::MAP_POINTS, t, &convert::map_points(stamp, points))?;
        self.write(
            topics::GRID,
            t,
            &convert::occupancy_grid(stamp, cost_map, 0.0),
        )
    }

    /// SLAM poses, detections and plans the record gained.
    fn common(&mut self, record: &RunRecord) -> Result<(), RosError> {
        for p in record.slam_map.iter().skip(self.written[1]) {
            let pose = convert::slam_pose(p.stamp, &p.map_from_camera);
            self.write(topics::SLAM_POSE, log_time(p.stamp), &pose)?;
        }
        self.written[1] = record.slam_map.len();
        for line in record.detections.iter().skip(self.written[2]) {
            let stamp = Timestamp::new(line.stamp_s).map_err(|e| RosError::Content {
                topic: topics::DETECTIONS.into(),
                reason: e.to_string(),
            })?;
            let message = convert::detections(stamp, &line.detections, &record.class_names);
            self.write(topics::DETECTIONS, log_time(stamp), &message)?;
        }
        self.written[2] = record.detections.len();
        for plan in record.plans.iter().skip(self.written[3]) {
            let stamp = Timestamp::new(plan.stamp_s).map_err(|e| RosError::Content {
                topic: topics::ROUTE.into(),
                reason: e.to_string(),
            })?;
            let route = convert::path(stamp, &plan.waypoints, 0.0);
            self.write(topics::ROUTE, log_time(stamp), &route)?;
        }
        self.written[3] = record.plans.len();
        Ok(())
    }
}

fn bag_error(path: &Path, e: RosError) -> PipelineError {
    PipelineError::Output {
        path: path.into(),
        reason: e.to_string(),
    }
}
