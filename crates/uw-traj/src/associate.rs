use crate::{TrajError, Trajectory};

/// Two trajectories cut down to matched pairs: `reference.poses[k]` pairs with
/// `estimate.poses[k]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Matches {
    /// Reference poses, one per pair.
    pub reference: Trajectory,
    /// Estimate poses, in the same order.
    pub estimate: Trajectory,
}

impl Matches {
    /// Number of pairs.
    pub fn len(&self) -> usize {
        self.reference.len()
    }

    /// Whether there are no pairs.
    pub fn is_empty(&self) -> bool {
        self.reference.is_empty()
    }
}

/// Nearest-time association, as evo's `associate_trajectories`: each pose of the shorter
/// trajectory takes the nearest-in-time pose of the longer one (ties to the earlier), kept if
/// `|Δt| <= max_diff_s`; `offset_s` is added to the estimate's times before matching. Both
/// inputs must be sorted by time (the readers guarantee it).
pub fn associate(
    reference: &Trajectory,
    estimate: &Trajectory,
    max_diff_s: f64,
    offset_s: f64,
) -> Result<Matches, TrajError> {
    let reference_stamps: Vec<f64> = reference.stamps_s().collect();
    let estimate_stamps: Vec<f64> = estimate.stamps_s().map(|t| t + offset_s).collect();
    let estimate_longer = estimate.len() > reference.len();
    let (short, long) = if estimate_longer {
        (&reference_stamps, &estimate_stamps)
    } else {
        (&estimate_stamps, &reference_stamps)
    };
    let mut pairs = Vec::with_capacity(short.len());
    for (i, &t) in short.iter().enumerate() {
        let Some(j) = nearest(long, t) else { continue };
        if (long[j] - t).abs() <= max_diff_s {
            pairs.push(if estimate_longer { (i, j) } else { (j, i) });
        }
    }
    if pairs.is_empty() {
        return Err(TrajError::NoMatches {
            max_diff_s,
            offset_s,
        });
    }
    Ok(Matches {
        reference: Trajectory {
            poses: pairs
                .iter()
                .map(|&(r, _)| reference.poses[r].clone())
                .collect(),
        },
        estimate: Trajectory {
            poses: pairs
                .iter()
                .map(|&(_, e)| estimate.poses[e].clone())
                .collect(),
        },
    })
}

/// Pairs poses by index, for formats without times (KITTI); lengths must agree.
pub fn match_by_index(reference: &Trajectory, estimate: &Trajectory) -> Result<Matches, TrajError> {
    if reference.len() != estimate.len() {
        return Err(TrajError::LengthMismatch {
            reference: reference.len(),
            estimate: estimate.len(),
        });
    }
    if reference.is_empty() {
        return Err(TrajError::TooFewPoses { needed: 1, got: 0 });
    }
    Ok(Matches {
        reference: reference.clone(),
        estimate: estimate.clone(),
    })
}

/// Index of the value nearest `t` in sorted `stamps`; the earlier one on a tie, as argmin.
fn nearest(stamps: &[f64], t: f64) -> Option<usize> {
    if stamps.is_empty() {
        return None;
    }
    let upper = stamps.partition_point(|&s| s < t);
    if upper == 0 {
        return Some(0);
    }
    if upper == stamps.len() {
        return Some(upper - 1);
    }
    let (below, above) = (t - stamps[upper - 1], stamps[upper] - t);
    Some(if below <= above { upper - 1 } else { upper })
}

#[cfg(test)]
mod tests {
    use nalgebra::Isometry3;
    use uw_core::{StampedPose, Timestamp};

    use super::*;

    fn traj(stamps: &[f64]) -> Result<Trajectory, uw_core::CoreError> {
        let poses = stamps
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                Ok(StampedPose {
                    stamp: Timestamp::new(t)?,
                    world_from_body: Isometry3::translation(i as f64, 0.0, 0.0),
                })
            })
            .collect::<Result<_, uw_core::CoreError>>()?;
        Ok(Trajectory { poses })
    }

    #[test]
    fn nearest_with_ties_and_bounds() {
        let s = [1.0, 2.0, 3.0];
        assert_eq!(nearest(&s, 0.0), Some(0));
        assert_eq!(nearest(&s, 1.5), Some(0));
        assert_eq!(nearest(&s, 1.6), Some(1));
        assert_eq!(nearest(&s, 9.0), Some(2));
        assert_eq!(nearest(&[], 1.0), None);
    }

    #[test]
    fn associates_within_max_diff_and_offset() -> Result<(), Box<dyn std::error::Error>> {
        let reference = traj(&[0.0, 0.1, 0.2, 0.3, 0.4, 0.5])?;
        let estimate = traj(&[0.105, 0.3, 0.42])?;
        let m = associate(&reference, &estimate, 0.01, 0.0)?;
        let r: Vec<f64> = m.reference.stamps_s().collect();
        assert_eq!(r, vec![0.1, 0.3]);
        let shifted = associate(&reference, &estimate, 0.01, -0.02)?;
        let r: Vec<f64> = shifted.reference.stamps_s().collect();
        assert_eq!(r, vec![0.4]);
        assert!(matches!(
            associate(&reference, &estimate, 0.001, 5.0),
            Err(TrajError::NoMatches { .. })
        ));
        Ok(())
    }
}
