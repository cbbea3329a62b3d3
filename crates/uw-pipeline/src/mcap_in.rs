//! `uwnav run --mcap <bag.mcap>`: a recorded ROS 2 bag through the pipeline.
//!
//! Read from the topics of `[mcap_input]` ([`BagInputConfig`]):
//! - camera: `sensor_msgs/Image` (`mono8`, `rgb8`, `bgr8`) or `sensor_msgs/CompressedImage`
//!   (JPEG, PNG), with `sensor_msgs/CameraInfo` for the pinhole intrinsics;
//! - `sensor_msgs/Imu` (its frame taken as the body frame);
//! - depth: `sensor_msgs/FluidPressure` (converted with [`uw_ros::convert::Water`]) or
//!   `std_msgs/Float64` (metres, positive down, stamped with its log time: it has no header);
//! - DVL: `geometry_msgs/TwistWithCovarianceStamped` (body frame);
//! - thrust: `geometry_msgs/WrenchStamped` (the commanded force, body frame; optional, for the
//!   drag model);
//! - optional ground truth: `geometry_msgs/PoseStamped` or `nav_msgs/Odometry`;
//! - `/tf_static`: the camera's place on the body (`base_frame` to the camera info's frame).
//!
//! Messages are merged by header stamp. One stamped before the message before it on its own
//! topic is counted and noted (as the EuRoC path does); a message that does not decode is
//! skipped, counted and noted; a truncated bag (a recorder killed part way) runs on what was
//! read, with a note. A missing camera, camera info or IMU topic is an error that lists the
//! bag's topics; a missing depth or DVL topic is a note (the estimator goes on without it).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use uw_core::{CameraIntrinsics, ImageFrame, Measurement, StampedPose, Timestamp};
use uw_ros::convert::{self, Water};
use uw_ros::msg::{self, RosMessage};
use uw_ros::{BagMessage, BagReader};
use uw_traj::Trajectory;

use crate::PipelineError;
use crate::recorded::Recorded;

/// The largest camera read: 4K UHD. Frames are decoded whole into memory, one at a time.
pub const MAX_FRAME_PIXELS: u64 = 3840 * 2160;

/// Where `uwnav run --mcap` finds each sensor (`[mcap_input]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BagInputConfig {
    /// Camera images (`Image` or `CompressedImage`).
    pub image_topic: String,
    /// The camera's `CameraInfo`.
    pub camera_info_topic: String,
    /// The IMU.
    pub imu_topic: String,
    /// Depth (`FluidPressure` or `Float64` metres).
    pub depth_topic: String,
    /// DVL velocity.
    pub dvl_topic: String,
    /// Commanded thrust (optional).
    pub thrust_topic: String,
    /// A reference trajectory, when the bag has one (empty: none).
    pub ground_truth_topic: String,
    /// The body frame in `/tf_static`.
    pub base_frame: String,
    /// Hydrostatics for a pressure depth.
    pub water: Water,
    /// DVL sigma when the message's covariance is not positive, m/s.
    pub dvl_default_sigma_mps: f64,
}

impl Default for BagInputConfig {
    fn default() -> Self {
        Self {
            image_topic: "/camera/image_raw".into(),
            camera_info_topic: "/camera/camera_info".into(),
            imu_topic: "/imu/data".into(),
            depth_topic: "/depth".into(),
            dvl_topic: "/dvl/twist".into(),
            thrust_topic: "/thrust".into(),
            ground_truth_topic: "/ground_truth/pose".into(),
            base_frame: convert::BASE_LINK.into(),
            water: Water::default(),
            dvl_default_sigma_mps: 0.02,
        }
    }
}

/// A bag opened for a run: frames kept encoded, decoded one at a time.
#[derive(Debug)]
pub struct BagSequence {
    path: PathBuf,
    /// The frames' stamps and payloads, in stamp order.
    frames: Vec<(Timestamp, BagMessage)>,
    intrinsics: CameraIntrinsics,
    body_from_camera: Isometry3<f64>,
    measurements: Vec<Measurement>,
    ground_truth: Option<Trajectory>,
    notes: Vec<(String, String)>,
}

fn bag_error(path: &Path, reason: impl Into<String>) -> PipelineError {
    PipelineError::Output {
        path: path.into(),
        reason: reason.into(),
    }
}

/// A message's header stamp, for every type read here that has one.
trait Stamped {
    fn header(&self) -> &msg::Header;
}

macro_rules! stamped {
    ($($t:ty),*) => {$(impl Stamped for $t { fn header(&self) -> &msg::Header { &self.header } })*};
}
stamped!(
    msg::Image,
    msg::CompressedImage,
    msg::CameraInfo,
    msg::Imu,
    msg::FluidPressure,
    msg::TwistWithCovarianceStamped,
    msg::WrenchStamped,
    msg::PoseStamped,
    msg::Odometry
);

/// Counts what went wrong per topic, for the notes.
#[derive(Default)]
struct Tally {
    undecodable: BTreeMap<String, (usize, String)>,
    out_of_order: BTreeMap<String, usize>,
    last_stamp: BTreeMap<String, f64>,
}

impl Tally {
    fn bad(&mut self, topic: &str, e: impl ToString) {
        let entry = self
            .undecodable
            .entry(topic.into())
            .or_insert((0, e.to_string()));
        entry.0 += 1;
    }

    fn stamp(&mut self, topic: &str, stamp: Timestamp) {
        let s = stamp.as_secs();
        if let Some(last) = self.last_stamp.insert(topic.into(), s)
            && s < last
        {
            *self.out_of_order.entry(topic.into()).or_insert(0) += 1;
        }
    }

    /// Decodes `m` as `M` and reads its stamp; a failure is counted and gives `None`.
    fn decode<M: RosMessage + Stamped>(&mut self, m: &BagMessage) -> Option<(Timestamp, M)> {
        let decoded = m
            .decode::<M>()
            .and_then(|d| Ok((convert::stamp_from_time(d.header().stamp)?, d)));
        match decoded {
            Ok((stamp, d)) => {
                self.stamp(&m.topic, stamp);
                Some((stamp, d))
            }
            Err(e) => {
                self.bad(&m.topic, e);
                None
            }
        }
    }
}

impl BagSequence {
    /// Reads `path` with the topics of `config` (see the module docs for what is an error and
    /// what a note).
    pub fn open(path: &Path, config: &BagInputConfig) -> Result<Self, PipelineError> {
        let reader = BagReader::open(path).map_err(|e| bag_error(path, e.to_string()))?;
        let contents = reader
            .read(|_| true)
            .map_err(|e| bag_error(path, e.to_string()))?;
        let mut topics: BTreeMap<String, (String, usize)> = BTreeMap::new();
        for m in &contents.messages {
            let entry = topics.entry(m.topic.clone());
            entry.or_insert_with(|| (m.type_name.clone(), 0)).1 += 1;
        }
        let listing = || {
            topics
                .iter()
                .map(|(t, (ty, n))| format!("{t} ({ty}, {n})"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let require = |topic: &str, what: &str| -> Result<&str, PipelineError> {
            topics.get(topic).map(|(ty, _)| ty.as_str()).ok_or_else(|| {
                bag_error(
                    path,
                    format!(
                        "no {what} topic {topic:?} (set [mcap_input] in --config); the bag has: {}",
                        listing()
                    ),
                )
            })
        };
        let image_type = require(&config.image_topic, "camera")?.to_string();
        require(&config.camera_info_topic, "camera info")?;
        require(&config.imu_topic, "IMU")?;
        if ![msg::Image::NAME, msg::CompressedImage::NAME].contains(&image_type.as_str()) {
            return Err(bag_error(
                path,
                format!(
                    "{} carries {image_type}, not sensor_msgs/msg/Image or CompressedImage",
                    config.image_topic
                ),
            ));
        }
        let mut tally = Tally::default();
        let mut notes = Vec::new();
        let mut frames = Vec::new();
        let mut measurements = Vec::new();
        let mut ground_truth = Vec::new();
        let mut info: Option<msg::CameraInfo> = None;
        let mut statics: Vec<msg::TransformStamped> = Vec::new();
        for m in contents.messages {
            let t = m.topic.as_str();
            if t == config.image_topic {
                let stamp = if image_type == msg::Image::NAME {
                    tally.decode::<msg::Image>(&m).map(|(s, _)| s)
                } else {
                    tally.decode::<msg::CompressedImage>(&m).map(|(s, _)| s)
                };
                if let Some(stamp) = stamp {
                    frames.push((stamp, m));
                }
            } else if t == config.camera_info_topic {
                if info.is_none() {
                    info = tally.decode::<msg::CameraInfo>(&m).map(|(_, i)| i);
                }
            } else if t == config.imu_topic {
                if let Some((_, imu)) = tally.decode::<msg::Imu>(&m) {
                    match convert::imu_sample(&imu) {
                        Ok(s) => measurements.push(Measurement::Imu(s)),
                        Err(e) => tally.bad(t, e),
                    }
                }
            } else if t == config.depth_topic {
                let depth = if m.type_name == msg::Float64::NAME {
                    m.decode::<msg::Float64>().map(|d| uw_core::DepthSample {
                        stamp: Timestamp::from_nanos(m.log_time_ns as i64),
                        depth_m: d.data,
                        sigma_m: config.water.default_sigma_m,
                    })
                } else {
                    m.decode::<msg::FluidPressure>()
                        .and_then(|p| convert::depth_from_pressure(&p, &config.water))
                };
                match depth {
                    Ok(d) => {
                        tally.stamp(t, d.stamp);
                        measurements.push(Measurement::Depth(d));
                    }
                    Err(e) => tally.bad(t, e),
                }
            } else if t == config.dvl_topic {
                if let Some((_, twist)) = tally.decode::<msg::TwistWithCovarianceStamped>(&m) {
                    match convert::dvl_sample(&twist, config.dvl_default_sigma_mps) {
                        Ok(s) => measurements.push(Measurement::Dvl(s)),
                        Err(e) => tally.bad(t, e),
                    }
                }
            } else if t == config.thrust_topic {
                if let Some((_, wrench)) = tally.decode::<msg::WrenchStamped>(&m) {
                    match convert::thrust_sample(&wrench) {
                        Ok(s) => measurements.push(Measurement::Thrust(s)),
                        Err(e) => tally.bad(t, e),
                    }
                }
            } else if t == config.ground_truth_topic {
                let pose = if m.type_name == msg::Odometry::NAME {
                    tally
                        .decode::<msg::Odometry>(&m)
                        .map(|(s, o)| (s, o.pose.pose))
                } else {
                    tally
                        .decode::<msg::PoseStamped>(&m)
                        .map(|(s, p)| (s, p.pose))
                };
                if let Some((stamp, pose)) = pose {
                    match convert::isometry_from_pose(&pose) {
                        Ok(world_from_body) => ground_truth.push(StampedPose {
                            stamp,
                            world_from_body,
                        }),
                        Err(e) => tally.bad(t, e),
                    }
                }
            } else if t == "/tf_static" {
                match m.decode::<msg::TfMessage>() {
                    Ok(tf) => statics.extend(tf.transforms),
                    Err(e) => tally.bad(t, e),
                }
            }
        }
        let info = info.ok_or_else(|| {
            bag_error(
                path,
                format!("no {} message decodes", config.camera_info_topic),
            )
        })?;
        let intrinsics = convert::intrinsics(&info).map_err(|e| bag_error(path, e.to_string()))?;
        if info.d.iter().any(|d| *d != 0.0) {
            notes.push((
                "distortion ignored".into(),
                format!(
                    "{}: distortion {:?} is not modelled; give rectified images",
                    config.camera_info_topic, info.d
                ),
            ));
        }
        let camera_frame = &info.header.frame_id;
        let body_from_camera = match statics
            .iter()
            .find(|s| s.header.frame_id == config.base_frame && &s.child_frame_id == camera_frame)
        {
            Some(s) => {
                let tr = s.transform;
                convert::isometry_from_pose(&msg::Pose {
                    position: msg::Point {
                        x: tr.translation.x,
                        y: tr.translation.y,
                        z: tr.translation.z,
                    },
                    orientation: tr.rotation,
                })
                .map_err(|e| bag_error(path, format!("/tf_static: {e}")))?
            }
            None => {
                notes.push((
                    "no camera extrinsics".into(),
                    format!(
                        "/tf_static has no {} -> {camera_frame:?}: the camera is taken to sit \
                         at the body origin with the body's axes",
                        config.base_frame
                    ),
                ));
                Isometry3::identity()
            }
        };
        for (topic, what) in [(&config.depth_topic, "depth"), (&config.dvl_topic, "DVL")] {
            if !topics.contains_key(topic) {
                notes.push((
                    format!("no {what} topic"),
                    format!("no {what} topic {topic:?}: the estimator goes on without {what}"),
                ));
            }
        }
        for (topic, (count, first)) in &tally.undecodable {
            notes.push((
                format!("{topic} undecodable"),
                format!("{topic}: {count} messages skipped, the first: {first}"),
            ));
        }
        for (topic, count) in &tally.out_of_order {
            notes.push((
                format!("{topic} out of order"),
                format!(
                    "{topic}: {count} messages stamped before the one before them (merged by \
                     header stamp)"
                ),
            ));
        }
        if let Some(why) = contents.truncated {
            notes.push(("bag truncated".into(), format!("bag truncated: {why}")));
        }
        frames.sort_by(|a, b| a.0.total_cmp(&b.0));
        measurements.sort_by(|a, b| a.stamp().total_cmp(&b.stamp()));
        ground_truth.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
        Ok(Self {
            path: path.into(),
            frames,
            intrinsics,
            body_from_camera,
            measurements,
            ground_truth: (!ground_truth.is_empty()).then_some(Trajectory {
                poses: ground_truth,
            }),
            notes,
        })
    }
}

impl Recorded for BagSequence {
    fn describe(&self) -> String {
        format!(
            "ROS 2 bag {} ({} frames)",
            self.path.display(),
            self.frames.len()
        )
    }
    fn intrinsics(&self) -> CameraIntrinsics {
        self.intrinsics
    }
    fn body_from_camera(&self) -> Isometry3<f64> {
        self.body_from_camera
    }
    fn frame_stamps(&self) -> Vec<Timestamp> {
        self.frames.iter().map(|f| f.0).collect()
    }
    fn frame(&self, index: usize) -> Result<ImageFrame, String> {
        let (_, m) = self
            .frames
            .get(index)
            .ok_or_else(|| format!("frame {index} of {} does not exist", self.frames.len()))?;
        let frame = if m.type_name == msg::Image::NAME {
            m.decode::<msg::Image>()
                .and_then(|i| convert::image_frame(&i, "cam0"))
        } else {
            m.decode::<msg::CompressedImage>().and_then(|i| {
                let size = (self.intrinsics.width_px, self.intrinsics.height_px);
                convert::image_frame_from_compressed(&i, "cam0", size)
            })
        };
        frame.map_err(|e| format!("{} frame {index}: {e}", self.path.display()))
    }
    fn measurements(&self) -> &[Measurement] {
        &self.measurements
    }
    fn ground_truth(&self) -> Option<&Trajectory> {
        self.ground_truth.as_ref()
    }
    fn notes(&self) -> Vec<(String, String)> {
        self.notes.clone()
    }
}
