#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! The mission pipeline: composes any [`uw_core::Detector`], [`uw_core::Tracker`],
//! [`uw_core::StateEstimator`], [`uw_core::GridMapper`] and [`uw_core::Planner`] into one live
//! run: frames and sensors in, detections, fused pose, semantic grid and a collection route
//! out.
//!
//! - [`Pipeline`] is the composition. Sensor measurements and camera frames are fed in
//!   timestamp order. Detection runs on its own thread behind a bounded queue: a frame the
//!   detector cannot take is skipped and counted, so tracking never waits on the network
//!   (unless [`RunConfig::lockstep_detection`] asks for the reproducible offline mode).
//! - [`MapAnchor`] puts the monocular SLAM map into the world: the fused pose at the map's
//!   origin frame fixes position and orientation, and a least-squares fit of SLAM
//!   displacements to the fused (IMU, DVL, depth) ones over the first metres fixes the scale.
//!   Until then SLAM poses are not fused.
//! - [`sim`] drives a `uw-sim` mission through the pipeline (the renderer on its own thread),
//!   with the simulator's box sensor as an optional [`uw_core::Detector`].
//! - [`output`] writes a run's folder: TUM trajectories, detections as JSON lines, the
//!   semantic map (PLY), the grid (JSON + PNG), the route (JSON + PNG) and `run.json`;
//!   [`mcap_out`] the same run as a ROS 2 bag, `run.mcap`.
//! - [`recorded`] runs a recorded sequence: a EuRoC-layout folder ([`euroc`]) or a ROS 2 bag
//!   ([`mcap_in`]).
//!
//! Dependencies: `uw-*` for the stages (`uw-ros` for the ROS 2 messages and MCAP bags); `nalgebra` (poses); `serde`/`serde_json`/`toml`
//! (configuration and outputs); `thiserror` (the library's error enum). The command-line tools
//! that run it (`uwnav`, `uwnav-eval`) live in the `uw-cli` crate.

pub mod anchor;
pub mod config;
mod detection;
pub mod euroc;
pub mod mcap_in;
pub mod mcap_out;
pub mod output;
mod pipeline;
mod record;
pub mod recorded;
pub mod remote;
pub mod sim;

pub use anchor::{MapAnchor, ScaleFit};
pub use config::{
    DetectorChoice, EstimatorChoice, FrameCodec, PipelineConfig, RemoteDetectorConfig, RunConfig,
    ZenohConfig,
};
pub use pipeline::{MapperObject, Pipeline, Stages};
pub use record::{Counts, DetectionLine, FrameRecord, MAX_NOTES, PlanRecord, RunRecord};

/// Errors of the pipeline library.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A stage failed in a way the run cannot go on from.
    #[error("{0}")]
    Stage(#[from] uw_core::StageError),
    /// A configuration that does not parse or is out of range, named.
    #[error("configuration: {0}")]
    Config(String),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// An output folder or file that cannot be used (not empty, not writable).
    #[error("{path}: {reason}")]
    Output {
        /// The folder or file.
        path: std::path::PathBuf,
        /// Why.
        reason: String,
    },
    /// The simulator refused its configuration.
    #[error(transparent)]
    Sim(#[from] uw_sim::SimError),
    /// A trajectory could not be read or scored.
    #[error(transparent)]
    Traj(#[from] uw_traj::TrajError),
    /// A sequence could not be read.
    #[error(transparent)]
    Slam(#[from] uw_slam::SlamError),
}
