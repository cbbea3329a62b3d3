//! The mission pipeline: composes any [`uw_core::Detector`], [`uw_core::Tracker`],
//! [`uw_core::StateEstimator`], [`uw_core::GridMapper`] and [`uw_core::Planner`].
//!
//! Status: not implemented yet; it will land once the stages exist.
