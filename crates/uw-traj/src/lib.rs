#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! Trajectory I/O and accuracy metrics, defined as [evo] defines them so that every figure uwnav
//! reports can be recomputed with the tool the field trusts.
//!
//! # Definitions
//! A trajectory is a list of poses `P_i = world_from_body_i` with times `t_i`. `p_i` is the
//! position of `P_i`.
//!
//! - **Association** ([`associate`]): for each pose of the shorter trajectory, the pose of the
//!   other with the nearest time (after adding `offset_s` to the estimate's times); the pair is
//!   kept when `|Δt| <= max_diff_s` (default 0.01 s). As evo, a pose of the longer one may be
//!   matched twice.
//! - **Alignment** ([`align`]): Umeyama's least-squares `(s, R, t)` minimising
//!   `Σ |p_ref_i - (s R p_est_i + t)|²` over the first `n` pairs (all by default): SE(3) fixes
//!   `s = 1`, Sim(3) estimates it, scale-only applies `s` alone, none leaves the estimate.
//! - **APE** ([`ape`]): per pair, translation part `e_i = |p_ref_i - p_est_i|`; full pose
//!   `e_i = ‖P_ref_i⁻¹ P_est_i - I‖_F`; rotation angle `e_i = angle(R_ref_iᵀ R_est_i)` in degrees.
//! - **RPE** ([`rpe`]): for index pairs `(i, j)` chosen on the estimate (as evo; optionally on the reference),
//!   `E = (P_ref_i⁻¹ P_ref_j)⁻¹ (P_est_i⁻¹ P_est_j)` and `e = |trans(E)|` (or the angle of
//!   `rot(E)`). Pairs by frames: consecutive `(0, δ), (δ, 2δ), …`, or all `(i, i + δ)`. Pairs by
//!   metres, consecutive: index 0 is marked, then, walking the trajectory, each index where
//!   the path accumulated since the last mark (a sum of step lengths) reaches δ, and
//!   consecutive marks form pairs; all pairs: for each `i`, the later `j` whose path from `i`
//!   is nearest δ (the first of equals), kept when within `δ ± 0.1 δ`. A fractional step in
//!   frames counts its whole part. These are evo 1.38's rules (`filters.filter_pairs_by_path`
//!   and `filter_pairs_by_index`), checked against evo itself by `interop/tests/test_evo.py`.
//! - **Statistics** ([`Stats`]): `rmse = sqrt(Σe²/n)`, mean, median (mean of the two middle
//!   values for even `n`), population `std`, min, max, `sse = Σe²`.
//! - **Drift** ([`drift`]), as the KITTI odometry devkit: for every start frame (every
//!   `step_frames`) and segment length `L`, the first frame `j` whose reference path from the
//!   start exceeds `L`; `E = (P_est_i⁻¹ P_est_j)⁻¹ (P_ref_i⁻¹ P_ref_j)`; translational drift
//!   `100 |trans(E)| / L` in %, rotational drift `angle(E) / L` in deg per 100 m; both averaged
//!   over all segments. KITTI lengths are 100, 200, …, 800 m; the scaled variant for short runs
//!   uses 10 %, 20 %, …, 80 % of the reference path length.
//! - **Endpoint drift** ([`endpoint_drift_pct`]): `100 |p_ref_last - p_est_last| / L_path` with
//!   `L_path` the reference path length.
//!
//! Dependencies: `nalgebra` (poses, SVD for Umeyama), `serde` (reports), `thiserror` (the
//! crate's error); with the default `plot` feature, `plotters` (PNG plots, pure Rust; labels use
//! a TrueType font read from the system at run time, see `plot`) and `image` (PNG encoding).
//!
//! [evo]: https://github.com/MichaelGrupp/evo

mod align;
mod associate;
mod error;
mod io;
mod metrics;
#[cfg(feature = "plot")]
pub mod plot;
mod report;

pub use align::{Alignment, Sim3, align, umeyama};
pub use associate::{Matches, associate, match_by_index};
pub use error::TrajError;
pub use io::{
    ReadOptions, TUM_HEADER, TimeOrder, TrajectoryFormat, parse, push_tum_line, read, read_euroc,
    read_kitti, read_tum, write_kitti, write_tum,
};
pub use metrics::{
    DeltaUnit, Drift, DriftSegments, PoseRelation, RpeConfig, Stats, ape, drift,
    endpoint_drift_pct, path_length_m, rpe,
};
pub use report::{Association, EvalConfig, TrajReport, evaluate};

use nalgebra::Isometry3;
use uw_core::StampedPose;

/// A sequence of stamped poses `world_from_body`, in time order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trajectory {
    /// The poses, in time order.
    pub poses: Vec<StampedPose>,
}

impl Trajectory {
    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Whether there are no poses.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// The stamps, seconds.
    pub fn stamps_s(&self) -> impl Iterator<Item = f64> + '_ {
        self.poses.iter().map(|p| p.stamp.as_secs())
    }

    /// The poses `world_from_body`.
    pub fn isometries(&self) -> impl Iterator<Item = &Isometry3<f64>> + '_ {
        self.poses.iter().map(|p| &p.world_from_body)
    }
}
