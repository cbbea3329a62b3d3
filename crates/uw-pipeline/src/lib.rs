//! The mission pipeline: composes any [`uw_core::Detector`], [`uw_core::Tracker`],
//! [`uw_core::StateEstimator`], [`uw_core::GridMapper`] and [`uw_core::Planner`].
//!
//! Status: the live composition is not implemented yet; the library exports nothing. The
//! `uwnav-eval` binary (behind `cargo xtask eval` and `cargo xtask sim`) composes the stages
//! that exist for measurement.
