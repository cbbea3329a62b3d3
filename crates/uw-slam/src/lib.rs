//! Mapping: keyframe-based visual SLAM whose features are steered by detections.
//!
//! Status: not implemented yet. This crate will implement [`uw_core::Tracker`] (ORB front end,
//! PnP tracking, local bundle adjustment, loop closure, semantic map points). It exports nothing
//! until that works.
