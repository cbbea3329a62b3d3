//! Decision, part two: route planning on the semantic grid.
//!
//! Status: not implemented yet. This crate will implement [`uw_core::Planner`] (A* over
//! (cell, heading) with the paper's semantic cost, B-spline smoothing, tour ordering). It must
//! never depend on `ort` or `opencv` (checked by `cargo xtask test`).
