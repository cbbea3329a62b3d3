use nalgebra::{Isometry3, Matrix4};
use serde::{Deserialize, Serialize};

use crate::{Matches, TrajError, Trajectory};

/// Summary of per-pose errors, evo's statistics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Root mean square.
    pub rmse: f64,
    /// Mean.
    pub mean: f64,
    /// Median (mean of the two middle values for an even count).
    pub median: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// Sum of squares.
    pub sse: f64,
    /// Number of values.
    pub count: usize,
}

impl Stats {
    /// Statistics of `errors`; `None` when empty. Invariant under reordering: sums are taken
    /// over the sorted values, so even the last bit does not depend on input order.
    pub fn of(errors: &[f64]) -> Option<Stats> {
        if errors.is_empty() {
            return None;
        }
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let nf = n as f64;
        let sse: f64 = sorted.iter().map(|e| e * e).sum();
        let mean = sorted.iter().sum::<f64>() / nf;
        let variance = sorted.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / nf;
        let median = if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
        Some(Stats {
            rmse: (sse / nf).sqrt(),
            mean,
            median,
            std: variance.sqrt(),
            min: sorted[0],
            max: sorted[n - 1],
            sse,
            count: n,
        })
    }
}

/// Which part of a pose error is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseRelation {
    /// Metres.
    TranslationPart,
    /// Frobenius norm of `E - I`, unitless (evo's "full transformation").
    FullTransformation,
    /// Degrees.
    RotationAngleDeg,
}

fn rotation_angle_deg(e: &Isometry3<f64>) -> f64 {
    e.rotation.angle().to_degrees()
}

/// Absolute pose error per matched pair (see the crate docs for the formulas).
pub fn ape(matches: &Matches, relation: PoseRelation) -> Vec<f64> {
    matches
        .reference
        .isometries()
        .zip(matches.estimate.isometries())
        .map(|(r, e)| match relation {
            PoseRelation::TranslationPart => (r.translation.vector - e.translation.vector).norm(),
            PoseRelation::FullTransformation => {
                ((r.inverse() * e).to_homogeneous() - Matrix4::identity()).norm()
            }
            PoseRelation::RotationAngleDeg => rotation_angle_deg(&(r.inverse() * e)),
        })
        .collect()
}

/// Unit of the RPE step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeltaUnit {
    /// Poses (index steps).
    Frames,
    /// Path length along the reference.
    #[serde(rename = "m")]
    Meters,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
/// Relative pose error settings, as evo's `evo_rpe`.
pub struct RpeConfig {
    /// The step between the poses of a pair.
    pub delta: f64,
    /// Its unit.
    pub unit: DeltaUnit,
    /// All pairs `(i, i + δ)` instead of consecutive ones.
    pub all_pairs: bool,
    /// Translation or rotation error.
    pub relation: PoseRelation,
    /// Choose the pairs on the reference instead of the estimate. evo (and so the default)
    /// chooses them on the estimate.
    pub pairs_from_reference: bool,
}

impl Default for RpeConfig {
    /// evo's default: 1 frame, consecutive pairs, translation.
    fn default() -> Self {
        Self {
            delta: 1.0,
            unit: DeltaUnit::Frames,
            all_pairs: false,
            relation: PoseRelation::TranslationPart,
            pairs_from_reference: false,
        }
    }
}

/// Distance between consecutive poses, metres (`steps[0]` is 0).
fn steps(trajectory: &Trajectory) -> Vec<f64> {
    let mut previous = None;
    trajectory
        .isometries()
        .map(|p| {
            previous
                .replace(p.translation.vector)
                .map_or(0.0, |q| (p.translation.vector - q).norm())
        })
        .collect()
}

/// Cumulative path length at each pose, metres.
fn cumulative_path(trajectory: &Trajectory) -> Vec<f64> {
    let mut total = 0.0;
    steps(trajectory)
        .into_iter()
        .map(|step| {
            total += step;
            total
        })
        .collect()
}

/// Reference path length in metres.
pub fn path_length_m(trajectory: &Trajectory) -> f64 {
    cumulative_path(trajectory).last().copied().unwrap_or(0.0)
}

/// Relative tolerance of an all-pairs step in metres (evo's default `delta_tol`).
const ALL_PAIRS_RELATIVE_TOLERANCE: f64 = 0.1;

/// RPE index pairs, chosen as evo 1.38 chooses them (see the crate docs).
fn rpe_pairs(trajectory: &Trajectory, config: &RpeConfig) -> Vec<(usize, usize)> {
    let n = trajectory.len();
    match config.unit {
        DeltaUnit::Frames => {
            // evo takes the whole part of a fractional step; at least 1 here.
            let delta = (config.delta.trunc() as usize).max(1);
            if config.all_pairs {
                (0..n.saturating_sub(delta))
                    .map(|i| (i, i + delta))
                    .collect()
            } else {
                let ids: Vec<usize> = (0..n).step_by(delta).collect();
                ids.windows(2).map(|w| (w[0], w[1])).collect()
            }
        }
        DeltaUnit::Meters if config.all_pairs => {
            let path = cumulative_path(trajectory);
            let tolerance = ALL_PAIRS_RELATIVE_TOLERANCE * config.delta;
            // For each i, the later pose whose path from i is nearest δ (the first of equals),
            // kept within δ ± tolerance. The path only grows, so the nearest is the first pose
            // at or past δ or the first pose at the path of the one before it.
            (0..n.saturating_sub(1))
                .filter_map(|i| {
                    let target = path[i] + config.delta;
                    let later = &path[i + 1..];
                    let past = later.partition_point(|&d| d < target);
                    let before = past
                        .checked_sub(1)
                        .map(|b| later.partition_point(|&d| d < later[b]));
                    let error = |k: usize| (later[k] - path[i] - config.delta).abs();
                    let nearest = match (before, (past < later.len()).then_some(past)) {
                        (Some(b), Some(p)) => Some(if error(b) <= error(p) { b } else { p }),
                        (b, p) => b.or(p),
                    }?;
                    (error(nearest) <= tolerance).then_some((i, i + 1 + nearest))
                })
                .collect()
        }
        DeltaUnit::Meters => {
            // Consecutive: index 0, then each index where the path walked since the last mark
            // reaches δ; consecutive marks pair.
            let mut ids = vec![0];
            let mut since_mark = 0.0;
            for (i, step) in steps(trajectory).into_iter().enumerate().skip(1) {
                since_mark += step;
                if since_mark >= config.delta {
                    ids.push(i);
                    since_mark = 0.0;
                }
            }
            if n == 0 {
                ids.clear();
            }
            ids.windows(2).map(|w| (w[0], w[1])).collect()
        }
    }
}

/// Relative pose error per pose pair (see the crate docs for the pair selection).
pub fn rpe(matches: &Matches, config: &RpeConfig) -> Result<Vec<f64>, TrajError> {
    let chooser = if config.pairs_from_reference {
        &matches.reference
    } else {
        &matches.estimate
    };
    let unit = match config.unit {
        DeltaUnit::Frames => "frames",
        DeltaUnit::Meters => "m",
    };
    if !(config.delta.is_finite() && config.delta > 0.0) {
        return Err(TrajError::BadDelta {
            delta: config.delta,
            unit,
        });
    }
    let pairs = rpe_pairs(chooser, config);
    if pairs.is_empty() {
        let shortest = config.unit == DeltaUnit::Frames && config.delta.round() <= 1.0;
        return Err(TrajError::NoPairs {
            delta: config.delta,
            unit,
            hint: if shortest {
                "the matched trajectory has fewer than two poses"
            } else {
                "try a smaller delta"
            },
        });
    }
    let r = &matches.reference.poses;
    let e = &matches.estimate.poses;
    Ok(pairs
        .into_iter()
        .map(|(i, j)| {
            let delta_ref = r[i].world_from_body.inverse() * r[j].world_from_body;
            let delta_est = e[i].world_from_body.inverse() * e[j].world_from_body;
            let error = delta_ref.inverse() * delta_est;
            match config.relation {
                PoseRelation::TranslationPart => error.translation.vector.norm(),
                PoseRelation::FullTransformation => {
                    (error.to_homogeneous() - Matrix4::identity()).norm()
                }
                PoseRelation::RotationAngleDeg => rotation_angle_deg(&error),
            }
        })
        .collect())
}

/// Which segment lengths a drift figure used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriftSegments {
    /// 100, 200, ..., 800 m, the KITTI benchmark.
    Kitti,
    /// 10 %, 20 %, ..., 80 % of the reference path, for short runs.
    Scaled,
}

/// KITTI-style drift.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Drift {
    /// Mean translational error per segment length, percent.
    pub translation_pct: f64,
    /// Mean rotational error per segment length, degrees per 100 m.
    pub rotation_deg_per_100m: f64,
    /// The segment lengths used.
    pub segments: DriftSegments,
    /// Number of (start, length) segments averaged.
    pub count: usize,
}

/// Drift over segments (KITTI devkit definition, start frames every `step_frames`). `None` when
/// no segment fits in the run.
pub fn drift(matches: &Matches, segments: DriftSegments, step_frames: usize) -> Option<Drift> {
    let path = cumulative_path(&matches.reference);
    let total = path.last().copied().unwrap_or(0.0);
    let lengths: Vec<f64> = match segments {
        DriftSegments::Kitti => (1..=8).map(|k| 100.0 * f64::from(k)).collect(),
        DriftSegments::Scaled => (1..=8).map(|k| total * 0.1 * f64::from(k)).collect(),
    };
    let r = &matches.reference.poses;
    let e = &matches.estimate.poses;
    let (mut t_sum, mut r_sum, mut count) = (0.0, 0.0, 0usize);
    for first in (0..r.len()).step_by(step_frames.max(1)) {
        for &length in lengths.iter().filter(|l| **l > 0.0) {
            let target = path[first] + length;
            // First frame whose path from `first` exceeds the length (strictly, as the devkit).
            let last = first + path[first..].partition_point(|&d| d <= target);
            if last >= r.len() {
                continue;
            }
            let delta_ref = r[first].world_from_body.inverse() * r[last].world_from_body;
            let delta_est = e[first].world_from_body.inverse() * e[last].world_from_body;
            let error = delta_est.inverse() * delta_ref;
            t_sum += error.translation.vector.norm() / length;
            r_sum += error.rotation.angle() / length;
            count += 1;
        }
    }
    (count > 0).then(|| Drift {
        translation_pct: 100.0 * t_sum / count as f64,
        rotation_deg_per_100m: (r_sum / count as f64).to_degrees() * 100.0,
        segments,
        count,
    })
}

/// Final position error over reference path length, percent; `None` for a zero-length path.
pub fn endpoint_drift_pct(matches: &Matches) -> Option<f64> {
    let length = path_length_m(&matches.reference);
    let (r, e) = (
        matches.reference.poses.last()?,
        matches.estimate.poses.last()?,
    );
    (length > 0.0).then(|| {
        100.0 * (r.world_from_body.translation.vector - e.world_from_body.translation.vector).norm()
            / length
    })
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion};
    use uw_core::{StampedPose, Timestamp};

    use super::*;

    #[test]
    fn rpe_refuses_a_delta_that_is_not_positive_and_explains_no_pairs() {
        let m = straight(1.0);
        for delta in [0.0, -1.0, f64::NAN] {
            let config = RpeConfig {
                delta,
                ..RpeConfig::default()
            };
            assert!(
                matches!(rpe(&m, &config), Err(TrajError::BadDelta { .. })),
                "{delta}"
            );
        }
        let one = Matches {
            reference: Trajectory {
                poses: m.reference.poses[..1].to_vec(),
            },
            estimate: Trajectory {
                poses: m.estimate.poses[..1].to_vec(),
            },
        };
        let config = RpeConfig {
            delta: 1.0,
            ..RpeConfig::default()
        };
        let message = rpe(&one, &config).map_or_else(|e| e.to_string(), |_| String::new());
        assert!(message.ends_with("fewer than two poses"), "{message}");
    }

    /// A straight 1000 m run along x, one pose per metre; the estimate stretched by `scale`.
    fn straight(scale: f64) -> Matches {
        let make = |s: f64| Trajectory {
            poses: (0..=1000)
                .map(|i| StampedPose {
                    stamp: Timestamp::from_nanos(i * 1_000_000_000),
                    world_from_body: Isometry3::from_parts(
                        Translation3::new(i as f64 * s, 0.0, 0.0),
                        UnitQuaternion::identity(),
                    ),
                })
                .collect(),
        };
        Matches {
            reference: make(1.0),
            estimate: make(scale),
        }
    }

    #[test]
    fn drift_of_a_stretched_run_is_the_stretch() -> Result<(), String> {
        let m = straight(1.01);
        let kitti = drift(&m, DriftSegments::Kitti, 10).ok_or("no segment")?;
        // Segments end at the first frame beyond L, i.e. L + 1 m: error 0.01 (L + 1) / L.
        let expected: f64 = (1..=8)
            .map(|k| 100.0 * 0.01 * (100.0 * k as f64 + 1.0) / (100.0 * k as f64))
            .sum::<f64>()
            / 8.0;
        assert_eq!(kitti.segments, DriftSegments::Kitti);
        assert!(
            (kitti.translation_pct - expected).abs() < 0.01,
            "{kitti:?} vs {expected}"
        );
        assert!(kitti.rotation_deg_per_100m.abs() < 1e-9);
        let scaled = drift(&m, DriftSegments::Scaled, 10).ok_or("no segment")?;
        assert!((scaled.translation_pct - 1.0).abs() < 0.02, "{scaled:?}");
        let endpoint = endpoint_drift_pct(&m).ok_or("no endpoint")?;
        assert!((endpoint - 1.0).abs() < 1e-9, "{endpoint}");
        assert!(
            drift(&straight(1.0), DriftSegments::Kitti, 10)
                .is_some_and(|d| d.translation_pct < 1e-9)
        );
        Ok(())
    }

    #[test]
    fn rpe_pairs_by_frames_and_metres() {
        let m = straight(1.0);
        let frames = RpeConfig {
            delta: 10.0,
            ..RpeConfig::default()
        };
        assert_eq!(rpe_pairs(&m.reference, &frames)[..2], [(0, 10), (10, 20)]);
        let all = RpeConfig {
            all_pairs: true,
            ..frames
        };
        assert_eq!(rpe_pairs(&m.reference, &all).len(), 1001 - 10);
        let metres = RpeConfig {
            delta: 10.0,
            unit: DeltaUnit::Meters,
            ..RpeConfig::default()
        };
        // As evo 1.38: index 0 is the first mark, then every 10 m.
        assert_eq!(rpe_pairs(&m.reference, &metres)[..2], [(0, 10), (10, 20)]);
        // All pairs by metres: the nearest pose to 10 m on, within 1 m.
        let all_metres = RpeConfig {
            all_pairs: true,
            ..metres
        };
        let pairs = rpe_pairs(&m.reference, &all_metres);
        assert_eq!(pairs[..2], [(0, 10), (1, 11)]);
        // Near the end the nearest is under 10 m: 9 m is kept (within the tolerance), as evo.
        assert_eq!(pairs[pairs.len() - 2..], [(990, 1000), (991, 1000)]);
        assert_eq!(pairs.len(), 992);
        assert!(
            rpe(
                &m,
                &RpeConfig {
                    delta: 5000.0,
                    ..metres
                }
            )
            .is_err()
        );
    }

    #[test]
    fn stats_of_known_values() -> Result<(), String> {
        let s = Stats::of(&[3.0, 1.0, 2.0, 4.0]).ok_or("empty")?;
        assert_eq!(s.median, 2.5);
        assert_eq!(s.mean, 2.5);
        assert_eq!(s.sse, 30.0);
        assert!((s.rmse - 7.5f64.sqrt()).abs() < 1e-15);
        assert!((s.std - 1.25f64.sqrt()).abs() < 1e-15);
        assert_eq!((s.min, s.max, s.count), (1.0, 4.0, 4));
        assert!(Stats::of(&[]).is_none());
        Ok(())
    }
}
