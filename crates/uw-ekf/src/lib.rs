//! Localisation: filters that fuse the SLAM pose with IMU, depth and DVL.
//!
//! Status: not implemented yet. This crate will implement [`uw_core::StateEstimator`] twice:
//! `PaperEkf` (the paper's filter, as a reference) and `UwEkf` (error-state EKF with biases,
//! gating and adaptive noise). It must never depend on `ort` or `opencv` (checked by
//! `cargo xtask test`).
