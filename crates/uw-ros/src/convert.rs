//! uwnav's types to ROS 2 messages and back, in REP-103/105 frames.
//!
//! | uwnav | ROS 2 frame | why |
//! |---|---|---|
//! | `world` (gravity-aligned, z up) | [`MAP`] | REP-105's fixed world frame; uwnav's x and y axes are the mission's, not east and north |
//! | — | [`ODOM`] | uwnav's filter is one global estimate with no separate odometry frame, so `map -> odom` is the identity and `odom -> base_link` carries the fused pose |
//! | `body` (x forward, y left, z up) | [`BASE_LINK`] | REP-103's body convention, the same axes |
//! | `camera` (x right, y down, z forward) | [`CAMERA`] | the optical convention REP-103 gives `*_optical` frames |
//! | a tracker's `map` (its own origin and monocular scale) | [`SLAM_MAP`] | not in the tf tree: its scale is not metres until the pipeline anchors it |
//!
//! Conventions uwnav adds where the messages leave a choice:
//! - `vision_msgs/Detection2D`: `results[0]` holds the class name and score; `id` holds the
//!   cleaning priority as `priority=<value>` (in [0, 1]; [`priority_of`] reads it back).
//! - `sensor_msgs/PointCloud2` of the semantic map: `x`, `y`, `z` (float32, metres), `class`
//!   (uint8, [`NO_CLASS`] for a point never seen in a box), `priority` (float32).
//! - `nav_msgs/OccupancyGrid`: 100 for a blocked cell (obstacle, inflated), 0 for a free one.
//! - `nav_msgs/Odometry`: the twist is not estimated; its covariance starts with -1, the
//!   `sensor_msgs` mark for "no estimate".
//! - Input DVL (`geometry_msgs/TwistWithCovarianceStamped`): the velocity is in the body frame;
//!   a first covariance element of -1 marks a sample without bottom lock.

use nalgebra::{Isometry3, Matrix6, Quaternion as NaQuaternion, Translation3, UnitQuaternion};
use uw_core::{
    CameraIntrinsics, CostMap, DepthSample, Detection, DvlSample, ImageFrame, ImuSample,
    PixelFormat, PoseWithCovariance as UwPose, SemanticWorldPoint, Timestamp, Waypoint,
};

use crate::RosError;
use crate::msg::*;

/// REP-105's world frame: uwnav's `world`.
pub const MAP: &str = "map";
/// REP-105's odometry frame (identity to `map`, see the module docs).
pub const ODOM: &str = "odom";
/// The vehicle body.
pub const BASE_LINK: &str = "base_link";
/// The camera, optical axes.
pub const CAMERA: &str = "camera";
/// A tracker's own map frame.
pub const SLAM_MAP: &str = "slam_map";
/// The `class` of a map point never seen inside a box.
pub const NO_CLASS: u8 = u8::MAX;

const NANOS_PER_S: i64 = 1_000_000_000;

fn content(topic: &str, reason: impl Into<String>) -> RosError {
    RosError::Content {
        topic: topic.into(),
        reason: reason.into(),
    }
}

/// A stamp as integer nanoseconds (rounded; negative before the clock's origin).
pub fn nanos_from_stamp(stamp: Timestamp) -> i64 {
    (stamp.as_secs() * 1e9).round() as i64
}

/// A stamp as a ROS time.
pub fn time_from_stamp(stamp: Timestamp) -> Time {
    let nanos = nanos_from_stamp(stamp);
    Time {
        sec: nanos.div_euclid(NANOS_PER_S) as i32,
        nanosec: nanos.rem_euclid(NANOS_PER_S) as u32,
    }
}

/// A ROS time as a stamp; `nanosec` of a second or more is refused.
pub fn stamp_from_time(time: Time) -> Result<Timestamp, RosError> {
    if i64::from(time.nanosec) >= NANOS_PER_S {
        return Err(content(
            "header.stamp",
            format!("nanosec {} is not below 1e9", time.nanosec),
        ));
    }
    Ok(Timestamp::from_nanos(
        i64::from(time.sec) * NANOS_PER_S + i64::from(time.nanosec),
    ))
}

/// A header at `stamp` in `frame`.
pub fn header(stamp: Timestamp, frame: &str) -> Header {
    Header {
        stamp: time_from_stamp(stamp),
        frame_id: frame.into(),
    }
}

fn quaternion(q: &UnitQuaternion<f64>) -> Quaternion {
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

/// An isometry (`parent_from_child`) as a pose of the child in the parent.
pub fn pose_from_isometry(parent_from_child: &Isometry3<f64>) -> Pose {
    let t = parent_from_child.translation.vector;
    Pose {
        position: Point {
            x: t.x,
            y: t.y,
            z: t.z,
        },
        orientation: quaternion(&parent_from_child.rotation),
    }
}

/// A pose back as `parent_from_child`; a non-finite value or a zero quaternion is refused, a
/// non-unit one normalised.
pub fn isometry_from_pose(pose: &Pose) -> Result<Isometry3<f64>, RosError> {
    let (p, q) = (pose.position, pose.orientation);
    let values = [p.x, p.y, p.z, q.x, q.y, q.z, q.w];
    if values.iter().any(|v| !v.is_finite()) || [q.x, q.y, q.z, q.w].iter().all(|v| *v == 0.0) {
        return Err(content("pose", format!("not a pose: {values:?}")));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(p.x, p.y, p.z),
        UnitQuaternion::from_quaternion(NaQuaternion::new(q.w, q.x, q.y, q.z)),
    ))
}

/// `parent_from_child` at `stamp` as a tf transform.
pub fn transform_stamped(
    stamp: Timestamp,
    parent: &str,
    child: &str,
    parent_from_child: &Isometry3<f64>,
) -> TransformStamped {
    let t = parent_from_child.translation.vector;
    TransformStamped {
        header: header(stamp, parent),
        child_frame_id: child.into(),
        transform: Transform {
            translation: Vector3 {
                x: t.x,
                y: t.y,
                z: t.z,
            },
            rotation: quaternion(&parent_from_child.rotation),
        },
    }
}

fn covariance36(m: &Matrix6<f64>) -> Covariance6 {
    let mut out = [0.0; 36];
    for (k, v) in out.iter_mut().enumerate() {
        *v = m[(k / 6, k % 6)];
    }
    out
}

/// The fused estimate as odometry: pose in [`MAP`] with its covariance (uwnav's
/// `[position, world rotation vector]` is ROS's `(x, y, z, rotation about X, Y, Z)` of the
/// parent frame), body [`BASE_LINK`], twist not estimated.
pub fn odometry(estimate: &UwPose) -> Odometry {
    let mut twist_covariance = [0.0; 36];
    twist_covariance[0] = -1.0;
    Odometry {
        header: header(estimate.stamp, MAP),
        child_frame_id: BASE_LINK.into(),
        pose: PoseWithCovariance {
            pose: pose_from_isometry(&estimate.world_from_body),
            covariance: covariance36(&estimate.covariance),
        },
        twist: TwistWithCovariance {
            twist: Twist::default(),
            covariance: twist_covariance,
        },
    }
}

/// A tracker's `map_from_camera` as a pose in [`SLAM_MAP`].
pub fn slam_pose(stamp: Timestamp, map_from_camera: &Isometry3<f64>) -> PoseStamped {
    PoseStamped {
        header: header(stamp, SLAM_MAP),
        pose: pose_from_isometry(map_from_camera),
    }
}

/// Reads back the cleaning priority of a detection written by [`detections`].
pub fn priority_of(detection: &Detection2D) -> Option<f32> {
    detection.id.strip_prefix("priority=")?.parse().ok()
}

/// One frame's boxes, in [`CAMERA`]; `class_names` indexed by class id (an id past its end
/// is written as its number).
pub fn detections(
    stamp: Timestamp,
    boxes: &[Detection],
    class_names: &[String],
) -> Detection2DArray {
    let header = header(stamp, CAMERA);
    Detection2DArray {
        header: header.clone(),
        detections: boxes
            .iter()
            .map(|d| {
                let b = &d.bbox;
                let class_id = class_names
                    .get(usize::from(d.class_id.0))
                    .cloned()
                    .unwrap_or_else(|| d.class_id.0.to_string());
                Detection2D {
                    header: header.clone(),
                    results: vec![ObjectHypothesisWithPose {
                        hypothesis: ObjectHypothesis {
                            class_id,
                            score: f64::from(d.score),
                        },
                        pose: PoseWithCovariance::default(),
                    }],
                    bbox: BoundingBox2D {
                        center: Pose2D {
                            position: Point2D {
                                // In f64: the corners come back exactly from centre and
                                // size (f32 sums would round).
                                x: 0.5 * (f64::from(b.x_min) + f64::from(b.x_max)),
                                y: 0.5 * (f64::from(b.y_min) + f64::from(b.y_max)),
                            },
                            theta: 0.0,
                        },
                        size_x: f64::from(b.x_max) - f64::from(b.x_min),
                        size_y: f64::from(b.y_max) - f64::from(b.y_min),
                    },
                    id: format!("priority={}", d.cleaning_priority),
                }
            })
            .collect(),
    }
}

/// The boxes of a [`detections`] message back as uwnav's: a hypothesis's `class_id` is looked
/// up in `class_names` (or read as a number), its cleaning priority read from the `id` (0 when
/// absent). A box that is not finite and ordered, or an unknown class, is an error naming it.
pub fn boxes_from_detections(
    message: &Detection2DArray,
    class_names: &[String],
) -> Result<Vec<Detection>, RosError> {
    let fail = |i: usize, reason: String| {
        content(Detection2DArray::NAME, format!("detection {i}: {reason}"))
    };
    message
        .detections
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let best = d
                .results
                .first()
                .ok_or_else(|| fail(i, "no class hypothesis".into()))?;
            let name = &best.hypothesis.class_id;
            let class = class_names
                .iter()
                .position(|n| n == name)
                .map(|p| u16::try_from(p).unwrap_or(u16::MAX))
                .or_else(|| name.parse::<u16>().ok())
                .ok_or_else(|| fail(i, format!("unknown class {name:?}")))?;
            let b = &d.bbox;
            let (half_x, half_y) = (0.5 * b.size_x, 0.5 * b.size_y);
            let bbox = uw_core::BoundingBox::new(
                (b.center.position.x - half_x) as f32,
                (b.center.position.y - half_y) as f32,
                (b.center.position.x + half_x) as f32,
                (b.center.position.y + half_y) as f32,
            )
            .map_err(|e| fail(i, e.to_string()))?;
            let score = best.hypothesis.score as f32;
            if !(0.0..=1.0).contains(&score) {
                return Err(fail(i, format!("score {score} outside [0, 1]")));
            }
            Ok(Detection {
                bbox,
                class_id: uw_core::ClassId(class),
                score,
                cleaning_priority: priority_of(d).unwrap_or(0.0),
            })
        })
        .collect()
}

/// Bytes of one point of [`map_points`]: x, y, z, class, 3 pad bytes, priority.
const POINT_STEP: u32 = 20;

/// The semantic map in [`MAP`] as an unordered cloud (fields in the module docs).
pub fn map_points(stamp: Timestamp, points: &[SemanticWorldPoint]) -> PointCloud2 {
    let field = |name: &str, offset, datatype| PointField {
        name: name.into(),
        offset,
        datatype,
        count: 1,
    };
    let mut data = Vec::with_capacity(points.len() * POINT_STEP as usize);
    for p in points {
        for v in [p.point_in_world.x, p.point_in_world.y, p.point_in_world.z] {
            data.extend_from_slice(&(v as f32).to_le_bytes());
        }
        let class = p
            .class_id
            .and_then(|c| u8::try_from(c.0).ok())
            .unwrap_or(NO_CLASS);
        data.extend_from_slice(&[class, 0, 0, 0]);
        data.extend_from_slice(&p.cleaning_priority.to_le_bytes());
    }
    PointCloud2 {
        header: header(stamp, MAP),
        height: 1,
        width: points.len() as u32,
        fields: vec![
            field("x", 0, PointField::FLOAT32),
            field("y", 4, PointField::FLOAT32),
            field("z", 8, PointField::FLOAT32),
            field("class", 12, PointField::UINT8),
            field("priority", 16, PointField::FLOAT32),
        ],
        is_bigendian: false,
        point_step: POINT_STEP,
        row_step: POINT_STEP * points.len() as u32,
        data,
        is_dense: true,
    }
}

/// The cost map's obstacles as an occupancy grid in [`MAP`], at height `z_m`.
pub fn occupancy_grid(stamp: Timestamp, map: &CostMap, z_m: f64) -> OccupancyGrid {
    let g = &map.geometry;
    OccupancyGrid {
        header: header(stamp, MAP),
        info: MapMetaData {
            map_load_time: time_from_stamp(stamp),
            resolution: g.resolution_m as f32,
            width: g.width as u32,
            height: g.height as u32,
            origin: pose_from_isometry(&Isometry3::translation(g.origin_m.x, g.origin_m.y, z_m)),
        },
        data: map
            .blocked
            .iter()
            .map(|b| if *b { 100 } else { 0 })
            .collect(),
    }
}

/// A route as a path in [`MAP`] at height `z_m`, each pose facing the waypoint's heading.
pub fn path(stamp: Timestamp, waypoints: &[Waypoint], z_m: f64) -> Path {
    Path {
        header: header(stamp, MAP),
        poses: waypoints
            .iter()
            .map(|w| PoseStamped {
                header: header(stamp, MAP),
                pose: pose_from_isometry(&Isometry3::new(
                    nalgebra::Vector3::new(w.position_m.x, w.position_m.y, z_m),
                    nalgebra::Vector3::z() * w.heading_rad,
                )),
            })
            .collect(),
    }
}

fn vector(v: &Vector3) -> nalgebra::Vector3<f64> {
    nalgebra::Vector3::new(v.x, v.y, v.z)
}

/// An IMU message as a sample; the IMU frame is taken to be the body frame.
pub fn imu_sample(imu: &Imu) -> Result<ImuSample, RosError> {
    let sample = ImuSample {
        stamp: stamp_from_time(imu.header.stamp)?,
        angular_velocity_radps: vector(&imu.angular_velocity),
        linear_acceleration_mps2: vector(&imu.linear_acceleration),
    };
    sample
        .validate()
        .map_err(|e| content(MsgName::IMU, e.to_string()))?;
    Ok(sample)
}

/// Names used in error messages.
struct MsgName;
impl MsgName {
    const IMU: &'static str = "sensor_msgs/msg/Imu";
    const PRESSURE: &'static str = "sensor_msgs/msg/FluidPressure";
    const DVL: &'static str = "geometry_msgs/msg/TwistWithCovarianceStamped";
}

/// Hydrostatics for a pressure sensor: depth = (p - surface pressure) / (density · g).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Water {
    /// Water density, kg/m³ (1025 sea water, 997 fresh water at 25 °C).
    pub density_kgpm3: f64,
    /// Pressure at the surface, Pa.
    pub surface_pressure_pa: f64,
    /// Depth sigma when the message gives no variance, metres.
    pub default_sigma_m: f64,
}

impl Default for Water {
    /// Sea water under a standard atmosphere, 2 cm sigma.
    fn default() -> Self {
        Self {
            density_kgpm3: 1025.0,
            surface_pressure_pa: 101_325.0,
            default_sigma_m: 0.02,
        }
    }
}

/// Standard gravity, m/s².
const G_MPS2: f64 = 9.806_65;

/// A pressure reading as a depth (see [`Water`]).
pub fn depth_from_pressure(
    pressure: &FluidPressure,
    water: &Water,
) -> Result<DepthSample, RosError> {
    let pascal_per_m = water.density_kgpm3 * G_MPS2;
    let sigma_m = if pressure.variance > 0.0 {
        pressure.variance.sqrt() / pascal_per_m
    } else {
        water.default_sigma_m
    };
    let sample = DepthSample {
        stamp: stamp_from_time(pressure.header.stamp)?,
        depth_m: (pressure.fluid_pressure - water.surface_pressure_pa) / pascal_per_m,
        sigma_m,
    };
    sample
        .validate()
        .map_err(|e| content(MsgName::PRESSURE, e.to_string()))?;
    Ok(sample)
}

/// A DVL velocity (body frame) as a sample: sigma from the mean of the linear variances
/// (`default_sigma_mps` when they are not positive); bottom lock lost when the first
/// covariance element is -1.
pub fn dvl_sample(
    twist: &TwistWithCovarianceStamped,
    default_sigma_mps: f64,
) -> Result<DvlSample, RosError> {
    let c = &twist.twist.covariance;
    let bottom_lock = c[0] != -1.0;
    let variance = (c[0] + c[7] + c[14]) / 3.0;
    let sample = DvlSample {
        stamp: stamp_from_time(twist.header.stamp)?,
        velocity_in_body_mps: vector(&twist.twist.twist.linear),
        sigma_mps: if bottom_lock && variance > 0.0 {
            variance.sqrt()
        } else {
            default_sigma_mps
        },
        bottom_lock,
    };
    sample
        .validate()
        .map_err(|e| content(MsgName::DVL, e.to_string()))?;
    Ok(sample)
}

/// A commanded force (body frame) as a thrust sample.
pub fn thrust_sample(wrench: &WrenchStamped) -> Result<uw_core::ThrustSample, RosError> {
    let force_in_body_n = vector(&wrench.wrench.force);
    if force_in_body_n.iter().any(|v| !v.is_finite()) {
        return Err(content(
            WrenchStamped::NAME,
            format!("force {force_in_body_n:?} is not finite"),
        ));
    }
    Ok(uw_core::ThrustSample {
        stamp: stamp_from_time(wrench.header.stamp)?,
        force_in_body_n,
    })
}

/// A raw image as a frame: `mono8`, `rgb8` and `bgr8` (converted to RGB); any other encoding
/// (16-bit, Bayer, YUV) is refused by name.
pub fn image_frame(image: &Image, camera: &str) -> Result<ImageFrame, RosError> {
    let (format, swap) = match image.encoding.as_str() {
        "mono8" | "8UC1" => (PixelFormat::Gray8, false),
        "rgb8" => (PixelFormat::Rgb8, false),
        "bgr8" | "8UC3" => (PixelFormat::Rgb8, true),
        other => {
            return Err(content(
                Image::NAME,
                format!("encoding {other:?} is not read (mono8, rgb8 or bgr8)"),
            ));
        }
    };
    let row = image.width as usize * format.channels();
    let step = image.step as usize;
    if step < row || image.data.len() < step * image.height as usize {
        return Err(content(
            Image::NAME,
            format!(
                "{}x{} {} needs {} bytes per row and {} rows; step {}, {} bytes",
                image.width,
                image.height,
                image.encoding,
                row,
                image.height,
                image.step,
                image.data.len()
            ),
        ));
    }
    let mut data = Vec::with_capacity(row * image.height as usize);
    for r in image.data.chunks(step).take(image.height as usize) {
        data.extend_from_slice(&r[..row]);
    }
    if swap {
        for px in data.chunks_exact_mut(3) {
            px.swap(0, 2);
        }
    }
    ImageFrame::new(
        stamp_from_time(image.header.stamp)?,
        camera,
        image.width,
        image.height,
        format,
        data,
    )
    .map_err(|e| content(Image::NAME, e.to_string()))
}

/// A frame as a raw image (`mono8` or `rgb8`) in [`CAMERA`].
pub fn image(frame: &ImageFrame) -> Image {
    let (encoding, channels) = match frame.format {
        PixelFormat::Gray8 => ("mono8", 1),
        PixelFormat::Rgb8 => ("rgb8", 3),
    };
    Image {
        header: header(frame.stamp, CAMERA),
        height: frame.height_px,
        width: frame.width_px,
        encoding: encoding.into(),
        is_bigendian: 0,
        step: frame.width_px * channels,
        data: frame.data.clone(),
    }
}

fn color_type(format: PixelFormat) -> image::ExtendedColorType {
    match format {
        PixelFormat::Gray8 => image::ExtendedColorType::L8,
        PixelFormat::Rgb8 => image::ExtendedColorType::Rgb8,
    }
}

/// An image that does not read, named with its declared format.
fn unreadable(image: &CompressedImage, e: &dyn std::fmt::Display) -> RosError {
    content(
        CompressedImage::NAME,
        format!("format {:?}: {e}", image.format),
    )
}

/// A frame as a JPEG in [`CAMERA`] (`quality` 1-100).
pub fn compressed_image(frame: &ImageFrame, quality: u8) -> Result<CompressedImage, RosError> {
    let color = color_type(frame.format);
    let mut data = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut data, quality.clamp(1, 100))
        .encode(&frame.data, frame.width_px, frame.height_px, color)
        .map_err(|e| content(CompressedImage::NAME, e.to_string()))?;
    Ok(CompressedImage {
        header: header(frame.stamp, CAMERA),
        format: "jpeg".into(),
        data,
    })
}

/// A frame as a PNG in [`CAMERA`]: lossless, so a detector on the far side sees the very
/// pixels (fast compression: a camera stream, not an archive).
pub fn compressed_image_png(frame: &ImageFrame) -> Result<CompressedImage, RosError> {
    use image::ImageEncoder as _;
    let color = color_type(frame.format);
    let mut data = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut data,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    )
    .write_image(&frame.data, frame.width_px, frame.height_px, color)
    .map_err(|e| content(CompressedImage::NAME, e.to_string()))?;
    Ok(CompressedImage {
        header: header(frame.stamp, CAMERA),
        format: "png".into(),
        data,
    })
}

fn compressed_reader(
    image: &CompressedImage,
) -> Result<image::ImageReader<std::io::Cursor<&Vec<u8>>>, RosError> {
    image::ImageReader::new(std::io::Cursor::new(&image.data))
        .with_guessed_format()
        .map_err(|e| unreadable(image, &e))
}

/// Width and height of a JPEG or PNG image, from its header alone (nothing is decoded), so a
/// receiver can refuse an image too large for it before decoding it.
pub fn compressed_image_size(image: &CompressedImage) -> Result<(u32, u32), RosError> {
    compressed_reader(image)?
        .into_dimensions()
        .map_err(|e| unreadable(image, &e))
}

/// A JPEG or PNG image as a frame (grey stays grey, colour becomes RGB). Its size must be
/// `width_px` x `height_px` (the camera's): the header is read first, so an image claiming
/// another size is refused before anything is allocated for it.
pub fn image_frame_from_compressed(
    image: &CompressedImage,
    camera: &str,
    (width_px, height_px): (u32, u32),
) -> Result<ImageFrame, RosError> {
    let fail = |e: &dyn std::fmt::Display| unreadable(image, e);
    let (w, h) = compressed_image_size(image)?;
    if (w, h) != (width_px, height_px) {
        return Err(fail(&format!(
            "{w}x{h} px, but the camera is {width_px}x{height_px}"
        )));
    }
    let mut limits = image::Limits::default();
    // Decoded RGBA at most, with room for the decoder's own buffers.
    limits.max_alloc = Some(2 * 4 * u64::from(w) * u64::from(h) + (1 << 20));
    let mut decoder = compressed_reader(image)?;
    decoder.limits(limits);
    let decoded = decoder.decode().map_err(|e| fail(&e))?;
    let stamp = stamp_from_time(image.header.stamp)?;
    let frame = match decoded {
        image::DynamicImage::ImageLuma8(g) => {
            ImageFrame::new(stamp, camera, w, h, PixelFormat::Gray8, g.into_raw())
        }
        other => ImageFrame::new(
            stamp,
            camera,
            w,
            h,
            PixelFormat::Rgb8,
            other.to_rgb8().into_raw(),
        ),
    };
    frame.map_err(|e| content(CompressedImage::NAME, e.to_string()))
}

/// Pinhole intrinsics from a camera info (distortion is not modelled: a non-zero `d` is for
/// the caller to note).
pub fn intrinsics(info: &CameraInfo) -> Result<CameraIntrinsics, RosError> {
    let k = info.k;
    let intrinsics = CameraIntrinsics {
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        width_px: info.width,
        height_px: info.height,
    };
    if ![k[0], k[4], k[2], k[5]].iter().all(|v| v.is_finite()) || k[0] <= 0.0 || k[4] <= 0.0 {
        return Err(content(
            CameraInfo::NAME,
            format!("k = {k:?} is not a pinhole camera matrix"),
        ));
    }
    Ok(intrinsics)
}

/// Camera info for uwnav's pinhole model (no distortion).
pub fn camera_info(stamp: Timestamp, intrinsics: &CameraIntrinsics) -> CameraInfo {
    let CameraIntrinsics { fx, fy, cx, cy, .. } = *intrinsics;
    CameraInfo {
        header: header(stamp, CAMERA),
        height: intrinsics.height_px,
        width: intrinsics.width_px,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    proptest! {
        #[test]
        fn stamps_survive_ros_time(nanos in -2_000_000_000_000_000i64..2_000_000_000_000_000) {
            let stamp = Timestamp::from_nanos(nanos);
            let back = stamp_from_time(time_from_stamp(stamp))
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            // f64 seconds hold about 16 digits: nanoseconds survive to 2^53 ns (104 days).
            prop_assert!((back.as_secs() - stamp.as_secs()).abs() <= 1e-9 * stamp.as_secs().abs().max(1.0));
            prop_assert!(time_from_stamp(stamp).nanosec < 1_000_000_000);
        }

        #[test]
        fn poses_survive_the_message(
            t in proptest::array::uniform3(-100.0f64..100.0),
            r in proptest::array::uniform3(-3.0f64..3.0),
        ) {
            let x = Isometry3::new(t.into(), r.into());
            let back = isometry_from_pose(&pose_from_isometry(&x))
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert!((back.to_homogeneous() - x.to_homogeneous()).abs().max() < 1e-12);
        }
        #[test]
        fn boxes_survive_the_detection_message(
            corners in proptest::collection::vec(proptest::array::uniform4(0.0f32..2000.0), 0..8),
            classes in proptest::collection::vec(0u16..4, 8),
            scores in proptest::collection::vec(0.0f32..=1.0, 8),
        ) {
            let names: Vec<String> = ["plastic", "bio", "rov"].map(String::from).into();
            let boxes: Vec<Detection> = corners
                .iter()
                .enumerate()
                .map(|(i, c)| {
                    let bbox = uw_core::BoundingBox::new(
                        c[0].min(c[2]), c[1].min(c[3]), c[0].max(c[2]), c[1].max(c[3]),
                    )
                    .map_err(|e| TestCaseError::fail(e.to_string()))?;
                    Ok(Detection {
                        bbox,
                        class_id: uw_core::ClassId(classes[i]),
                        score: scores[i],
                        cleaning_priority: f32::from(classes[i]) / 4.0,
                    })
                })
                .collect::<Result<_, TestCaseError>>()?;
            let message = detections(Timestamp::from_nanos(5), &boxes, &names);
            let back = boxes_from_detections(&message, &names)
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!(back.len(), boxes.len());
            for (b, d) in back.iter().zip(&boxes) {
                prop_assert_eq!(b.class_id, d.class_id);
                prop_assert_eq!(b.score, d.score);
                prop_assert_eq!(b.cleaning_priority, d.cleaning_priority);
                for (x, y) in [(b.bbox.x_min, d.bbox.x_min), (b.bbox.y_min, d.bbox.y_min),
                               (b.bbox.x_max, d.bbox.x_max), (b.bbox.y_max, d.bbox.y_max)] {
                    prop_assert_eq!(x, y);
                }
            }
        }
    }

    #[test]
    fn png_frames_come_back_pixel_for_pixel() -> Result<(), RosError> {
        let (w, h) = (37, 11);
        for (format, channels) in [(PixelFormat::Gray8, 1), (PixelFormat::Rgb8, 3)] {
            let data: Vec<u8> = (0..w * h * channels).map(|i| (i * 7 % 251) as u8).collect();
            let frame = ImageFrame::new(Timestamp::from_nanos(42), "cam0", w, h, format, data)
                .map_err(|e| content("test", e.to_string()))?;
            let png = compressed_image_png(&frame)?;
            assert_eq!(png.format, "png");
            let back = image_frame_from_compressed(&png, "cam0", (w, h))?;
            assert_eq!(back, frame);
        }
        Ok(())
    }

    #[test]
    fn detections_from_another_model_are_refused_by_name() {
        let message = Detection2DArray {
            detections: vec![Detection2D {
                results: vec![ObjectHypothesisWithPose {
                    hypothesis: ObjectHypothesis {
                        class_id: "whale".into(),
                        score: 0.5,
                    },
                    ..Default::default()
                }],
                ..Default::default()
            }],
            ..Default::default()
        };
        let e = boxes_from_detections(&message, &["plastic".into()]).err();
        assert!(e.is_some_and(|e| e.to_string().contains("unknown class \"whale\"")));
    }

    #[test]
    fn pressure_becomes_depth() -> Result<(), RosError> {
        let water = Water::default();
        let p = FluidPressure {
            header: header(Timestamp::from_nanos(1), "depth"),
            fluid_pressure: water.surface_pressure_pa + 10.0 * 1025.0 * G_MPS2,
            variance: 0.0,
        };
        let d = depth_from_pressure(&p, &water)?;
        assert!((d.depth_m - 10.0).abs() < 1e-12);
        assert_eq!(d.sigma_m, water.default_sigma_m);
        Ok(())
    }

    #[test]
    fn images_refuse_what_they_cannot_read() {
        let mut raw = Image {
            width: 4,
            height: 2,
            encoding: "mono16".into(),
            step: 8,
            data: vec![0; 16],
            ..Image::default()
        };
        let e = image_frame(&raw, "cam0").err().map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.contains("\"mono16\" is not read")));
        raw.encoding = "mono8".into();
        raw.data.truncate(10);
        assert!(image_frame(&raw, "cam0").is_err());
        raw.data = (0..16).collect();
        // Padded rows: 4 pixels of each 8-byte row.
        let f = image_frame(&raw, "cam0").map(|f| f.data);
        assert_eq!(f.ok(), Some(vec![0, 1, 2, 3, 8, 9, 10, 11]));
    }

    #[test]
    fn bgr_becomes_rgb_and_jpeg_round_trips() -> Result<(), RosError> {
        let raw = Image {
            width: 1,
            height: 1,
            encoding: "bgr8".into(),
            step: 3,
            data: vec![1, 2, 3],
            ..Image::default()
        };
        assert_eq!(image_frame(&raw, "cam0")?.data, [3, 2, 1]);
        let gray = ImageFrame::new(
            Timestamp::from_nanos(5),
            "cam0",
            16,
            8,
            PixelFormat::Gray8,
            vec![128; 128],
        )
        .map_err(|e| content("test", e.to_string()))?;
        let jpeg = compressed_image(&gray, 90)?;
        let back = image_frame_from_compressed(&jpeg, "cam0", (16, 8))?;
        assert_eq!(
            (back.width_px, back.height_px, back.format),
            (16, 8, PixelFormat::Gray8)
        );
        assert!(back.data.iter().all(|v| v.abs_diff(128) <= 2));
        let e = image_frame_from_compressed(&jpeg, "cam0", (640, 480)).err();
        assert!(e.is_some_and(|e| e.to_string().contains("16x8 px, but the camera is 640x480")));
        Ok(())
    }

    #[test]
    fn priority_is_read_back() {
        let d = Detection2D {
            id: "priority=0.75".into(),
            ..Detection2D::default()
        };
        assert_eq!(priority_of(&d), Some(0.75));
    }
}
