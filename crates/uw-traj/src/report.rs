//! One call from two trajectories to every figure, as `cargo xtask eval traj` and the
//! localisation evaluations report them.

use serde::{Deserialize, Serialize};

use crate::{
    Alignment, DeltaUnit, Drift, DriftSegments, Matches, PoseRelation, RpeConfig, Sim3, Stats,
    TrajError, Trajectory, align, ape, associate, drift, endpoint_drift_pct, match_by_index,
    path_length_m, rpe,
};

/// How two trajectories are compared.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// `None`: pair by index (formats without times).
    pub association: Option<Association>,
    /// How the estimate is aligned to the reference.
    pub alignment: Alignment,
    /// Fit the alignment on the first N pairs only.
    pub align_first_n: Option<usize>,
    /// Relative pose error settings.
    pub rpe: RpeConfig,
    /// Drift start frames every this many frames (KITTI: 10).
    pub drift_step_frames: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
/// Association by time, as evo's `--t_max_diff` and `--t_offset`.
pub struct Association {
    /// Largest time difference of a pair, seconds.
    pub max_diff_s: f64,
    /// Offset added to the estimate's times, seconds.
    pub offset_s: f64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            association: Some(Association {
                max_diff_s: 0.01,
                offset_s: 0.0,
            }),
            alignment: Alignment::Se3,
            align_first_n: None,
            rpe: RpeConfig::default(),
            drift_step_frames: 10,
        }
    }
}

/// Every figure of one comparison. `drift_pct` uses KITTI segments when the reference path is at
/// least 800 m long, else the scaled segments (10-80 % of the path).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajReport {
    /// Pose pairs compared.
    pub matched_poses: usize,
    /// Path length of the reference, metres.
    pub length_m: f64,
    /// The alignment applied.
    pub alignment: Alignment,
    /// The similarity found.
    pub sim3: Sim3,
    /// Absolute pose error (translation part), metres.
    pub ape: Stats,
    /// Relative pose error (as configured).
    pub rpe: Stats,
    /// KITTI-style translational drift, percent (`None` when too short).
    pub drift_pct: Option<f64>,
    /// KITTI-style rotational drift, degrees per 100 m.
    pub drift_deg_per_100m: Option<f64>,
    /// The drift in full.
    pub drift: Option<Drift>,
    /// Final position error over path length, percent.
    pub endpoint_drift_pct: Option<f64>,
    /// The settings used.
    pub config: EvalConfig,
}

/// Associates (or pairs by index), aligns and measures. Returns the aligned matches too, for
/// plots.
pub fn evaluate(
    reference: &Trajectory,
    estimate: &Trajectory,
    config: &EvalConfig,
) -> Result<(TrajReport, Matches), TrajError> {
    let mut matches = match config.association {
        Some(a) => associate(reference, estimate, a.max_diff_s, a.offset_s)?,
        None => match_by_index(reference, estimate)?,
    };
    let sim3 = align(&mut matches, config.alignment, config.align_first_n)?;
    let ape = Stats::of(&ape(&matches, PoseRelation::TranslationPart))
        .ok_or(TrajError::TooFewPoses { needed: 1, got: 0 })?;
    let rpe_errors = rpe(&matches, &config.rpe)?;
    let rpe = Stats::of(&rpe_errors).ok_or(TrajError::NoPairs {
        delta: config.rpe.delta,
        unit: if config.rpe.unit == DeltaUnit::Meters {
            "m"
        } else {
            "frames"
        },
        hint: "try a smaller delta",
    })?;
    let length_m = path_length_m(&matches.reference);
    let segments = if length_m >= 800.0 {
        DriftSegments::Kitti
    } else {
        DriftSegments::Scaled
    };
    let drift = drift(&matches, segments, config.drift_step_frames);
    let report = TrajReport {
        matched_poses: matches.len(),
        length_m,
        alignment: config.alignment,
        sim3,
        ape,
        rpe,
        drift_pct: drift.map(|d| d.translation_pct),
        drift_deg_per_100m: drift.map(|d| d.rotation_deg_per_100m),
        drift,
        endpoint_drift_pct: endpoint_drift_pct(&matches),
        config: *config,
    };
    Ok((report, matches))
}
