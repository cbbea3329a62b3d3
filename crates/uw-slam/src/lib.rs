#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! Mapping: keyframe-based monocular visual SLAM whose features are steered by detections.
//!
//! Status, honestly: [`MonoTracker`] (a [`uw_core::Tracker`]) initialises from two views (or,
//! metric, from a rectified stereo pair), tracks every frame by projection search and PnP
//! against a local map of triangulated ORB points, adds keyframes and new points, relocalises
//! after a loss, keeps features off boxes of dynamic classes, labels map points with the
//! classes of the boxes they were seen in, runs a local bundle adjustment at every keyframe and
//! closes loops (bag of words, PnP verification, Sim(3) pose graph, point fusion). Not here:
//! stereo after initialisation (later points are monocular), and, without an IMU, a monocular
//! initialisation that never starts from a wrong geometry: over a flat seabed the homography's
//! two solutions explain a straight start equally, and about one start in five picks the wrong
//! one. Given gravity ([`uw_core::Tracker::observe_gravity`]) the tracker takes the level plane
//! and these starts succeed (`docs/results.md`).
//!
//! The tracker follows ORB-SLAM3's seams, one file a stage:
//! - [`tracker`]: [`MonoTracker`], the state machine (initialising, tracking, lost) over the
//!   stages below.
//! - `initialisation`: the first map from two views (essential matrix or homography) or a
//!   stereo pair.
//! - `tracking`: a frame posed against the local map (motion model, guided search, PnP), and
//!   relocalisation.
//! - `local_mapping`: keyframes, new points, culling; `local_bundle`: the local bundle
//!   adjustment, on a thread of its own, finished at the next frame.
//! - `revisits`: a map bounded by the places seen (keyframes revisiting a covered place are
//!   culled with the points only they hold).
//! - [`loop_closure`]: loop detection, verification and the Sim(3) pose graph. Verification
//!   runs on a thread of its own, its verdict taken at the next keyframe
//!   (`loop_verification.rs`); the correction is optimised on another and applied a fixed
//!   number of keyframes later (`loop_correction.rs`).
//! - [`matches`](mod@matches): the latest frame's accepted matches as pixels, for scoring against a truth.
//! - `map`: points, keyframes, triangulation; `convert`: nalgebra to OpenCV and back.
//! - [`config`]: the tracker settings, [`SlamConfig`].
//! - [`contrast`]: optional CLAHE before extraction.
//! - [`features`]: grid-spread ORB (OpenCV) and Hamming matching.
//! - [`bundle`]: local bundle adjustment (Schur complement, LM, Huber).
//! - [`vocabulary`]: the ORB vocabulary tree (trained on our data, embedded) and tf-idf scores.
//! - [`ply`]: the semantic map as a PLY point cloud with class colours.
//! - [`static_mask`]: burned-in overlays (a date stamp) found from the images and masked.
//! - [`kitti`]: the KITTI odometry layout (`image_0/`, `calib.txt`, `times.txt`).
//! - [`euroc`]: EuRoC camera streams (`mav0/cam0`, `cam1`; uw-sim writes the same layout).
//!
//! Dependencies: `opencv` (ORB, essential matrix, PnP, triangulation, image decoding,
//! undistortion), `nalgebra` (poses), `faer` (the pose graph's sparse Cholesky with a
//! fill-reducing ordering, which nalgebra-sparse lacks),
//! `rand` (seeded RANSAC samples, vocabulary training), `serde` (configuration),
//! `serde_json` (uw-sim's `sim.json` camera), `thiserror`. For tests only: `proptest`
//! (invariants of the map's bookkeeping), `uw-sim` and `uw-traj` (missions with ground truth
//! and their scores), `criterion` (the tracking bench).

pub mod bundle;
pub mod config;
pub mod contrast;
mod convert;
pub mod euroc;
pub mod features;
mod flow;
mod initialisation;
pub mod kitti;
mod local_bundle;
mod local_mapping;
pub mod loop_closure;
mod loop_correction;
mod loop_verification;
mod map;
pub mod matches;
pub mod ply;
mod recovery;
mod revisits;
pub mod static_mask;
#[cfg(test)]
mod test_scene;
pub mod tracker;
mod tracking;
pub mod vocabulary;

pub use config::SlamConfig;
pub use initialisation::InitialisationAttempts;
pub use tracker::MonoTracker;

/// Errors of the SLAM crate.
#[derive(Debug, thiserror::Error)]
pub enum SlamError {
    /// A frame not after the one before it.
    #[error("frame at {stamp_s} s is not after the previous one at {last_s} s")]
    OutOfOrder {
        /// Its time, seconds.
        stamp_s: f64,
        /// The previous frame's time, seconds.
        last_s: f64,
    },
    /// A frame of another size than the camera's.
    #[error("frame is {got:?} pixels, the camera {expected:?}")]
    FrameSize {
        /// Its width and height.
        got: (u32, u32),
        /// The camera's.
        expected: (u32, u32),
    },
    /// A frame whose buffer does not hold its declared pixels.
    #[error("frame at {stamp_s} s: {bytes} bytes for {width}x{height} {format:?}")]
    FrameBuffer {
        /// Its time, seconds.
        stamp_s: f64,
        /// Bytes in the buffer.
        bytes: usize,
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
        /// Declared pixel format.
        format: uw_core::PixelFormat,
    },
    /// A file that is wrong as a whole.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A malformed line of a text file.
    #[error("{path}:{line}: {reason}")]
    Parse {
        /// The file.
        path: std::path::PathBuf,
        /// The line, 1-based.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// An image file OpenCV cannot decode.
    #[error("{path}: not a decodable image")]
    Image {
        /// The file.
        path: std::path::PathBuf,
    },
    /// OpenCV failed.
    #[error("opencv: {0}")]
    OpenCv(#[from] opencv::Error),
    /// A setting out of range.
    #[error("{setting} = {value}: expected {expected}")]
    Setting {
        /// The setting, as the configuration names it.
        setting: &'static str,
        /// Its value.
        value: String,
        /// What it may be.
        expected: &'static str,
    },
    /// A shared type refused a value.
    #[error("{0}")]
    Core(#[from] uw_core::CoreError),
}
