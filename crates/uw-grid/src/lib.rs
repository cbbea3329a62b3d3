#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! Decision, part one: the semantic grid the planner reads.
//!
//! [`SemanticGrid`] is a 2-D raster over the world's horizontal plane (10 cm cells by default).
//! Each cell holds: obstacle evidence (map points inside the obstacle height band), per-class
//! observation counts (majority class), cleaning priority, biological weight, localisation error
//! `err_loc` and an observation count. It implements [`uw_core::GridMapper`]: map points,
//! detections and fused poses are integrated incrementally, and [`SemanticGrid::cost_map`]
//! derives the planner's view:
//!
//! - **blocked**: cells with at least `min_obstacle_hits` points in the band, or whose majority
//!   class is an obstacle class (ROV, biological), inflated by `vehicle_radius_m`; biological
//!   cells are inflated by the larger `bio_clearance_m` instead.
//! - **bio_weight**: 1 inside the biological clearance, falling linearly to 0 at
//!   `bio_clearance_m + bio_soft_margin_m`.
//! - **moving things**: a detection frame clears the biological votes of the seabed cells it
//!   sees outside its biological boxes (within `bio_clear_range_m`): a fish that has swum on
//!   leaves no trail. Biological boxes give no obstacle evidence; their clearance keeps the
//!   vehicle off.
//! - **err_loc_m**: `min over poses (σ_i + err_growth_per_m · d(cell, p_i))`, capped at
//!   `err_loc_max_m`, where `σ_i` is the horizontal 1-σ position error of the fused pose `i`:
//!   small along the trajectory, growing away from it. Cells never near the trajectory hold the
//!   cap.
//! - **litter_density**: the targets within `litter_radius_m` of the cell, per area, over the
//!   map's largest (`litter.rs`), in [0, 1]: the paper's litter-density term reads it.
//!
//! Dependencies: `nalgebra` (points), `serde`/`serde_json` (save and load), `thiserror` (the
//! crate's error); with the default `plot` feature, `plotters` (PNG render with a legend, pure
//! Rust) and `image` (PNG encoding).

mod detections;
mod distance;
mod file;
mod grid;
mod litter;
#[cfg(feature = "plot")]
mod render;

pub use file::GRID_FORMAT_VERSION;
pub use grid::{GridConfig, GridError, MAX_CELLS, SemanticGrid};
#[cfg(feature = "plot")]
pub use render::Overlay;
pub use uw_core::Target;
