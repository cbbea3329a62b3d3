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

/// Nearest-time association, exactly as evo 1.38's `associate_trajectories` (nearest time):
/// each pose of the shorter trajectory (the estimate when both are as long) takes the
/// nearest-in-time pose of the longer one, kept if `|Δt| <= max_diff_s`. `offset_s` is added
/// to the estimate's times (evo subtracts it from the reference's when the estimate is the
/// shorter one, and so does this, for the same rounding). Ties go to the earlier pose, except
/// that among repeated times of the longer trajectory the last one is taken (evo's binary
/// search lands after them). Both inputs must be sorted by time (the readers guarantee it).
pub fn associate(
    reference: &Trajectory,
    estimate: &Trajectory,
    max_diff_s: f64,
    offset_s: f64,
) -> Result<Matches, TrajError> {
    let estimate_longer = estimate.len() > reference.len();
    let (short, long): (Vec<f64>, Vec<f64>) = if estimate_longer {
        (
            reference.stamps_s().collect(),
            estimate.stamps_s().map(|t| t + offset_s).collect(),
        )
    } else {
        (
            estimate.stamps_s().collect(),
            reference.stamps_s().map(|t| t - offset_s).collect(),
        )
    };
    let mut pairs = Vec::with_capacity(short.len());
    for (i, &t) in short.iter().enumerate() {
        let Some(j) = nearest(&long, t, max_diff_s) else {
            continue;
        };
        pairs.push(if estimate_longer { (i, j) } else { (j, i) });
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
/// The index in sorted `stamps` nearest `t` within `max_diff_s`, by evo's rule: the first
/// stamp after `t` (binary search to the right) against the one before it, the earlier winning
/// ties.
fn nearest(stamps: &[f64], t: f64, max_diff_s: f64) -> Option<usize> {
    let (first, last) = (stamps.first()?, stamps.last()?);
    if t < first - max_diff_s || t > last + max_diff_s {
        return None;
    }
    let above = stamps.partition_point(|&s| s <= t).min(stamps.len() - 1);
    let diff_above = stamps[above] - t;
    let diff_below = above
        .checked_sub(1)
        .map_or(f64::INFINITY, |b| t - stamps[b]);
    if diff_above <= max_diff_s && diff_above < diff_below {
        Some(above)
    } else if diff_below <= max_diff_s && diff_below <= diff_above {
        Some(above - 1)
    } else {
        None
    }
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
        assert_eq!(nearest(&s, 0.0, 1.0), Some(0));
        assert_eq!(nearest(&s, 0.0, 0.5), None);
        assert_eq!(nearest(&s, 1.5, 1.0), Some(0));
        assert_eq!(nearest(&s, 1.6, 1.0), Some(1));
        assert_eq!(nearest(&s, 3.9, 1.0), Some(2));
        assert_eq!(nearest(&s, 9.0, 1.0), None);
        assert_eq!(nearest(&[], 1.0, 1.0), None);
        // Repeated times: the last of them, as evo's binary search to the right.
        assert_eq!(nearest(&[1.0, 2.0, 2.0, 2.0, 3.0], 2.0, 0.01), Some(3));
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
