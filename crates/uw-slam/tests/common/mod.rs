//! Shared by the data-driven tests: uw-traj's error of a trajectory against the truth.

use uw_traj::{Alignment, Association, EvalConfig, TrajError, TrajReport, Trajectory};

/// The report of `estimate` against `reference`, poses matched by stamp (within 10 ms).
pub fn report(
    reference: &Trajectory,
    estimate: &Trajectory,
    alignment: Alignment,
) -> Result<TrajReport, TrajError> {
    let config = EvalConfig {
        alignment,
        association: Some(Association {
            max_diff_s: 0.01,
            offset_s: 0.0,
        }),
        ..EvalConfig::default()
    };
    Ok(uw_traj::evaluate(reference, estimate, &config)?.0)
}
