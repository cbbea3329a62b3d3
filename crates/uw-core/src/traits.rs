//! The stage traits. Each is object-safe and `Send`, so the pipeline can hold any
//! implementation as `Box<dyn Trait>` and move it to its own thread.

use nalgebra::{Isometry3, Matrix6, Point2, Point3, UnitVector3};
use serde::{Deserialize, Serialize};

use crate::{
    CameraIntrinsics, ClassId, CostMap, Detection, ImageFrame, Measurement, PoseWithCovariance,
    Route, StageError, Target, Timestamp,
};

/// Finds objects in camera images.
///
/// Contract: boxes are in pixels of the frame passed in (not of the network input), clipped to
/// the image; `score` in [0, 1]; `cleaning_priority` set from the class. An error of kind
/// `InvalidInput` means this frame was unusable (wrong format, empty) and the detector's state is
/// unchanged.
pub trait Detector: Send {
    /// Boxes in `frame`; an unusable frame is an `InvalidInput` error.
    fn detect(&mut self, frame: &ImageFrame) -> Result<Vec<Detection>, StageError>;
    /// Names indexed by [`ClassId`].
    fn class_names(&self) -> &[String];
}

/// Visual SLAM state after a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum TrackingState {
    /// Not enough parallax or features yet to build the first map.
    Initializing,
    /// Tracking: the pose of this frame is estimated.
    Ok,
    /// Tracking failed on this frame; the tracker will try to relocalise on later ones.
    Lost,
}

/// What a [`Tracker`] reports for one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackedFrame {
    /// The frame's time.
    pub stamp: Timestamp,
    /// Camera pose in the SLAM map frame (the tracker's own: its origin, axes and, for a
    /// monocular tracker, its scale). Meaningful only when `state` is `Ok`.
    pub map_from_camera: Isometry3<f64>,
    /// Covariance of the pose, same 6-vector convention as [`PoseWithCovariance`].
    pub covariance: Matrix6<f64>,
    /// Whether the pose is meaningful.
    pub state: TrackingState,
    /// Map points matched and kept as inliers by the pose optimisation.
    pub inliers: usize,
    /// Whether this frame became a keyframe of the map.
    pub is_keyframe: bool,
}

/// A camera pose in a SLAM map frame at a time: what a tracker knows before anything ties its
/// map to the world ([`crate::StampedPose`] is `world_from_body`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StampedMapPose {
    /// The frame's time.
    pub stamp: Timestamp,
    /// Camera pose in the SLAM map frame.
    pub map_from_camera: Isometry3<f64>,
}

impl StampedMapPose {
    /// As a [`crate::StampedPose`] whose world is the map and whose body is the camera: for
    /// trajectory files and for evaluation, where an alignment (Sim(3) for a monocular map)
    /// finds `world_from_map`.
    pub fn as_trajectory_pose(&self) -> crate::StampedPose {
        crate::StampedPose {
            stamp: self.stamp,
            world_from_body: self.map_from_camera,
        }
    }
}

/// A 3-D point of a tracker's map with the semantics of the boxes it was seen in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SemanticMapPoint {
    /// In the SLAM map frame, like [`TrackedFrame::map_from_camera`].
    pub point_in_map: Point3<f64>,
    /// Majority class over its observations; `None` when never seen inside a box.
    pub class_id: Option<ClassId>,
    /// Cleaning priority of that class, in [0, 1].
    pub cleaning_priority: f32,
    /// Frames it was observed in.
    pub observations: u32,
}

/// A labelled point in the world frame: a [`SemanticMapPoint`] once its map is tied to the
/// world, as a grid mapper integrates it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SemanticWorldPoint {
    /// Its position in the world, metres.
    pub point_in_world: Point3<f64>,
    /// Majority class over its observations; `None` when never seen inside a box.
    pub class_id: Option<ClassId>,
    /// Cleaning priority of that class, in [0, 1].
    pub cleaning_priority: f32,
    /// Frames it was observed in.
    pub observations: u32,
}

impl SemanticWorldPoint {
    /// `point`'s semantics at `point_in_world`, its position carried into the world.
    pub fn from_map_point(point: &SemanticMapPoint, point_in_world: Point3<f64>) -> Self {
        Self {
            point_in_world,
            class_id: point.class_id,
            cleaning_priority: point.cleaning_priority,
            observations: point.observations,
        }
    }
}

/// Visual SLAM: estimates the camera pose from images and builds a map.
///
/// Contract: frames arrive in increasing timestamp order (an older frame is `InvalidInput`);
/// `detections` belong to this frame and may be empty. The map frame is fixed at initialisation;
/// monocular trackers document their scale.
pub trait Tracker: Send {
    /// Tracks one frame, with the detections found in it.
    fn track(
        &mut self,
        frame: &ImageFrame,
        detections: &[Detection],
    ) -> Result<TrackedFrame, StageError>;
    /// The camera model the tracker uses.
    fn intrinsics(&self) -> &CameraIntrinsics;
    /// Gravity ("down") in the camera frame of the next frame to be tracked, for example from
    /// the accelerometer averaged over a short window. Optional: a monocular tracker uses it
    /// to tell a level seabed from the false solution of a planar initialisation.
    fn observe_gravity(&mut self, _down_in_camera: UnitVector3<f64>) {}
    /// The current map, labelled.
    fn map_points(&self) -> Vec<SemanticMapPoint>;
    /// Completes work still running beside tracking (for example a loop correction being
    /// optimised on its own thread) so that the map and poses include every frame given. A
    /// pipeline calls it once its input ends. By default there is none.
    fn finish(&mut self) {}
    /// Stamp of the frame whose camera is the map frame's origin, once there is a map. A
    /// pipeline anchors the map in the world with the vehicle's pose at that instant.
    fn map_origin_stamp(&self) -> Option<Timestamp> {
        None
    }
    /// How many new maps the tracker has started after losing track for good (each placed
    /// where the one before lost track, joined by a guess, not by a merge). A pipeline that
    /// anchored the first map should not take a later map's poses as the first map's.
    fn maps_started_after_loss(&self) -> usize {
        0
    }
}

/// What one estimator step did, for logs and consistency checks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EstimatorStep {
    /// Whether the measurement changed the state (false: rejected by gating, or only buffered).
    pub accepted: bool,
    /// Normalised innovation squared of an update, `None` for a prediction.
    pub nis: Option<f64>,
}

/// Fuses sensors into a pose with covariance.
///
/// Contract: measurements are fed in timestamp order (an estimator may buffer and replay a
/// slightly late one, and documents its window). A NaN or infinite measurement is rejected with
/// an `InvalidInput` error and leaves the state untouched. [`StateEstimator::estimate`] gives
/// `world_from_body` and its covariance, `None` before initialisation.
pub trait StateEstimator: Send {
    /// Feeds one measurement, in timestamp order.
    fn process(&mut self, measurement: &Measurement) -> Result<EstimatorStep, StageError>;
    /// The current `world_from_body` with its covariance; `None` before initialisation.
    fn estimate(&self) -> Option<PoseWithCovariance>;
    /// Ties a SLAM map to the world: from now on [`Measurement::VisualPose`] is
    /// `map_from_body` in map units, with `world = world_from_map · (scale · map)`, and the
    /// estimator refines `scale` (prior sigma of its logarithm given). Estimators that cannot
    /// answer `Unavailable`, and the caller then converts poses to the world itself.
    fn anchor_map(
        &mut self,
        _world_from_map: &Isometry3<f64>,
        _scale: f64,
        _log_scale_sigma: f64,
    ) -> Result<(), StageError> {
        Err(StageError::new(
            "estimator",
            crate::StageErrorKind::Unavailable,
            "this estimator does not estimate a map scale",
        ))
    }
    /// The map scale in use after [`StateEstimator::anchor_map`].
    fn map_scale(&self) -> Option<f64> {
        None
    }
}

/// Evidence a grid mapper integrates.
#[allow(
    clippy::large_enum_variant,
    reason = "observations arrive at frame rate; the size difference is irrelevant there"
)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum MapObservation {
    /// Labelled points from SLAM, world frame, added to what is there.
    MapPoints(Vec<SemanticWorldPoint>),
    /// The whole current SLAM map, world frame: replaces the previous snapshot (bundle
    /// adjustment moves points and culling removes them, so a live map is re-sent whole).
    MapSnapshot(Vec<SemanticWorldPoint>),
    /// A fused pose: the vehicle was here with this uncertainty (feeds `err_loc`).
    Pose(PoseWithCovariance),
    /// Detections in a frame taken from `world_from_camera`, placed with `range_m` (box centre
    /// ray at that range) when no map point falls inside a box.
    Detections {
        /// Where the camera was when it took the frame.
        world_from_camera: Isometry3<f64>,
        /// The camera model of the frame.
        intrinsics: CameraIntrinsics,
        /// The frame's detections.
        detections: Vec<Detection>,
        /// Range along the box-centre ray used when no map point falls in a box, metres.
        range_m: f64,
    },
}

/// Builds the semantic grid the planner uses.
///
/// Contract: integration is incremental and order-independent for map points (a
/// [`MapObservation::MapSnapshot`] replaces only the previous snapshot); an observation
/// outside the grid's extent is ignored and counted, not an error.
pub trait GridMapper: Send {
    /// Integrates one observation; one outside the grid is ignored and counted.
    fn integrate(&mut self, observation: &MapObservation) -> Result<(), StageError>;
    /// The current planner view.
    fn cost_map(&self) -> CostMap;
    /// Things to collect, highest priority first (none by default).
    fn targets(&self) -> Vec<Target> {
        Vec::new()
    }
}

/// Plans a route on a cost map.
///
/// Contract: the route starts in the start cell and ends in the goal cell, never enters a
/// blocked cell and never cuts the corner of one. A start or goal outside the map or blocked is
/// `InvalidInput`; no path is `Unavailable`.
pub trait Planner: Send {
    /// Plans a route from `start_m` to `goal_m` (world, metres) on `map`.
    fn plan(
        &mut self,
        map: &CostMap,
        start_m: Point2<f64>,
        goal_m: Point2<f64>,
    ) -> Result<Route, StageError>;
}

#[cfg(test)]
mod tests {
    use super::*;

    // Compile-time proof that every stage trait is object-safe and its objects are Send.
    fn assert_send<T: Send + ?Sized>() {}

    #[test]
    fn traits_are_object_safe_and_send() {
        assert_send::<Box<dyn Detector>>();
        assert_send::<Box<dyn Tracker>>();
        assert_send::<Box<dyn StateEstimator>>();
        assert_send::<Box<dyn GridMapper>>();
        assert_send::<Box<dyn Planner>>();
    }
}
