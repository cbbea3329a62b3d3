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
    pub alignment: Alignment,
    /// Fit the alignment on the first N pairs only.
    pub align_first_n: Option<usize>,
    pub rpe: RpeConfig,
    /// Drift start frames every this many frames (KITTI: 10).
    pub drift_step_frames: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Association {
    pub max_diff_s: f64,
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
    pub matched_poses: usize,
    pub length_m: f64,
    pub alignment: Alignment,
    pub sim3: Sim3,
    pub ape: Stats,
    pub rpe: Stats,
    pub drift_pct: Option<f64>,
    pub drift_deg_per_100m: Option<f64>,
    pub drift: Option<Drift>,
    pub endpoint_drift_pct: Option<f64>,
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
