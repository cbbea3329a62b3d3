//! A deterministic, seedable underwater mission simulator with ground truth.
//!
//! Status: not implemented yet. It will render camera frames and generate IMU, depth, DVL and
//! thrust streams as [`uw_core::Measurement`]s, with every object's class and pose known.
