#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! Localisation: filters that fuse the SLAM pose with IMU, depth and DVL.
//!
//! - [`PaperEkf`]: the paper's filter as a reproducible reference. State
//!   `[x, y, z, roll, pitch, yaw]`; the surge velocity follows the drag model
//!   `v' = (F − Dv v|v| − Dc |v| v) / m` from the thrust input (`m = 50`, `Dv = 0.5`,
//!   `Dc = 0.3`, per body axis, explicit Euler) and moves the position through the current
//!   attitude; `Q = diag(1e-4 ×3, 1e-6 ×3)`, `R = diag(1e-3 ×3, 1e-5 ×3)`, a 6-DoF pose
//!   observation with `H = I`, and the adaptive Q: after each update
//!   `q_scale ← clamp((1 − β) q_scale + β · NIS / 6, 1, q_scale_max)`, which raises Q while
//!   innovations exceed their prediction.
//! - [`UwEkf`]: the filter to run. An error-state EKF over position, velocity, orientation
//!   (quaternion, error as a body-frame rotation vector), gyro bias, accelerometer bias and the
//!   log of the monocular map scale (16 error states). IMU propagation; updates from the SLAM
//!   pose (full or position only, mapped through a configured `world_from_map` and the
//!   estimated scale), depth, DVL body velocity; the thrust/drag model propagates when no IMU
//!   has arrived for `imu_timeout_s`. Every update is chi-square gated (rejections counted with
//!   their NIS), measurement noise adapts by Sage-Husa with a forgetting factor (kept positive
//!   definite by an eigenvalue floor), covariances update in Joseph form, and a measurement up to
//!   `replay_window_s` late is inserted and the later ones replayed; older ones are rejected with
//!   [`EkfError::TooLate`]. NaN or infinite inputs are rejected before the state is touched.
//!
//! Covariances leave the filters in `uw-core`'s convention (world-frame position, then
//! world-frame rotation vector).
//!
//! Dependencies: `nalgebra` (fixed-size matrices), `serde` (configuration, TOML or JSON by the
//! caller), `thiserror`. No native libraries: this crate stays usable alone.

mod error_state;
mod eskf;
mod paper;

pub use eskf::{UwEkf, UwEkfConfig, UwEkfCounts};
pub use paper::{PaperEkf, PaperEkfConfig};

use uw_core::{StageError, StageErrorKind, Timestamp};

/// Errors of both filters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EkfError {
    /// A NaN or infinite input, refused before the state is touched.
    #[error("{what} is not finite ({value})")]
    NonFinite {
        /// The quantity.
        what: &'static str,
        /// The value given.
        value: f64,
    },
    /// A measurement older than the replay window allows.
    #[error(
        "measurement at {stamp} is older than the replay window (latest {latest}, window {window_s} s)"
    )]
    TooLate {
        /// The measurement's time.
        stamp: Timestamp,
        /// The newest time the filter has seen.
        latest: Timestamp,
        /// The replay window, seconds.
        window_s: f64,
    },
    /// A setting out of range, named.
    #[error("invalid filter configuration: {0}")]
    Config(String),
    /// The innovation covariance could not be inverted (degenerate noise settings).
    #[error("innovation covariance is not invertible")]
    Singular,
}

impl From<EkfError> for StageError {
    fn from(e: EkfError) -> Self {
        let kind = match e {
            EkfError::Config(_) => StageErrorKind::Fatal,
            EkfError::Singular => StageErrorKind::Unavailable,
            _ => StageErrorKind::InvalidInput,
        };
        StageError::new("ekf", kind, e)
    }
}

/// Chi-square quantile for gating: `dof` degrees of freedom at probability 0.999 (tabulated;
/// the gate rejects one good measurement in a thousand).
pub fn chi2_999(dof: usize) -> f64 {
    const TABLE: [f64; 6] = [10.828, 13.816, 16.266, 18.467, 20.515, 22.458];
    TABLE[dof.clamp(1, 6) - 1]
}
