#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! Shared vocabulary of uwnav and the traits every stage implements.
//!
//! Nothing heavy lives here, so that every stage crate, and a user who only wants the types, can
//! depend on it cheaply. Dependencies and why:
//! - `nalgebra`: poses (`Isometry3<f64>`), covariances (`Matrix6<f64>`) and points; the geometry
//!   type the whole Rust robotics ecosystem exchanges.
//! - `serde`: every type is saved in reports, configs and logs.
//! - `thiserror`: the one error type of this crate, [`CoreError`], and [`StageError`].
//!
//! Conventions that hold in every crate of the workspace:
//! - Units are SI and written into names (`_m`, `_s`, `_rad`, `_mps`) or carried by newtypes
//!   ([`Timestamp`]).
//! - A transform is named `target_from_source`: `world_from_body * point_in_body =
//!   point_in_world`.
//! - Frames: `world` is gravity-aligned, z up; `body` is the vehicle (x forward, y left, z up);
//!   `camera` is the optical frame (x right, y down, z forward); `map` is a SLAM tracker's own
//!   frame (its first keyframe's camera, in its own length unit until something ties it to the
//!   world: `world_from_map`).

mod camera;
pub mod data;
mod detection;
mod error;
mod geometry;
mod grid;
mod sensors;
mod time;
mod traits;

pub use camera::CameraIntrinsics;
pub use detection::{BoundingBox, ClassId, Detection};
pub use error::{CoreError, StageError, StageErrorKind};
pub use geometry::{PoseWithCovariance, StampedPose, rotation_from_matrix, skew, umeyama};
pub use grid::{CostMap, GridGeometry, NEIGHBOURS_8, Route, Target, Waypoint};
pub use sensors::{
    DepthSample, DvlSample, ImageFrame, ImuGravity, ImuSample, Measurement, PixelFormat,
    ThrustSample,
};
pub use time::Timestamp;
pub use traits::{
    Detector, EstimatorStep, GridMapper, MapObservation, Planner, SemanticMapPoint,
    SemanticWorldPoint, StampedMapPose, StateEstimator, TrackedFrame, Tracker, TrackingState,
};

/// Re-exported so that users name the same nalgebra version as the workspace.
pub use nalgebra;
