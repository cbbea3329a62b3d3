use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::{Matches, TrajError};

/// Which transform to estimate between estimate and reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// Rotation and translation (Umeyama with scale fixed to 1).
    Se3,
    /// Rotation, translation and scale, for monocular estimates.
    Sim3,
    /// Scale only (about the origin), as evo's `--correct_scale` without `--align`.
    Scale,
    /// Leave the estimate as it is.
    None,
}

impl std::fmt::Display for Alignment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Alignment::Se3 => "SE(3)",
            Alignment::Sim3 => "Sim(3)",
            Alignment::Scale => "scale",
            Alignment::None => "no",
        })
    }
}

/// A similarity `p ↦ s R p + t`, taking estimate coordinates to reference coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sim3 {
    /// `s`.
    pub scale: f64,
    /// `R` and `t`.
    pub reference_from_estimate: Isometry3<f64>,
}

impl Sim3 {
    /// `s = 1`, `R = I`, `t = 0`.
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            reference_from_estimate: Isometry3::identity(),
        }
    }

    /// Applies the similarity to a pose: position scaled then moved, orientation rotated.
    pub fn apply(&self, world_from_body: &Isometry3<f64>) -> Isometry3<f64> {
        let r = self.reference_from_estimate.rotation;
        let p = self.reference_from_estimate.translation.vector
            + r * (world_from_body.translation.vector * self.scale);
        Isometry3::from_parts(Translation3::from(p), r * world_from_body.rotation)
    }

    /// Applies the similarity to a point: `s R p + t`.
    pub fn apply_point(&self, point_in_estimate: &Point3<f64>) -> Point3<f64> {
        self.reference_from_estimate * (point_in_estimate * self.scale)
    }
}

/// Umeyama (1991) alignment of the matched estimate onto the reference, fitted on the first
/// `first_n` pairs (all when `None`), applied to every estimate pose. Returns the transform used.
pub fn align(
    matches: &mut Matches,
    method: Alignment,
    first_n: Option<usize>,
) -> Result<Sim3, TrajError> {
    check_finite(matches)?;
    if method == Alignment::None {
        return Ok(Sim3::identity());
    }
    let n = first_n.unwrap_or(matches.len()).min(matches.len());
    if n < 3 {
        return Err(TrajError::TooFewPoses { needed: 3, got: n });
    }
    let positions = |t: &crate::Trajectory| -> Vec<Point3<f64>> {
        t.isometries()
            .take(n)
            .map(|p| Point3::from(p.translation.vector))
            .collect()
    };
    let (x, y) = (positions(&matches.estimate), positions(&matches.reference));
    let (rotation, translation, scale) = umeyama(&x, &y, method != Alignment::Se3)?;
    let sim3 = if method == Alignment::Scale {
        Sim3 {
            scale,
            reference_from_estimate: Isometry3::identity(),
        }
    } else {
        Sim3 {
            scale,
            reference_from_estimate: Isometry3::from_parts(
                Translation3::from(translation),
                uw_core::rotation_from_matrix(&rotation),
            ),
        }
    };
    for pose in &mut matches.estimate.poses {
        pose.world_from_body = sim3.apply(&pose.world_from_body);
    }
    Ok(sim3)
}

/// Every pose of both sides finite: a NaN would make every figure NaN (or, inside the
/// alignment's rotation fit, never return).
fn check_finite(matches: &Matches) -> Result<(), TrajError> {
    let sides = [
        ("reference", &matches.reference),
        ("estimate", &matches.estimate),
    ];
    for (which, trajectory) in sides {
        let bad = trajectory.poses.iter().enumerate().find(|(_, p)| {
            let (t, q) = (
                &p.world_from_body.translation.vector,
                p.world_from_body.rotation.coords,
            );
            !(t.iter().all(|v| v.is_finite()) && q.iter().all(|v| v.is_finite()))
        });
        if let Some((index, pose)) = bad {
            return Err(TrajError::NonFinite {
                which,
                index,
                stamp_s: pose.stamp.as_secs(),
            });
        }
    }
    Ok(())
}

/// Umeyama's fit (in uw-core, which uw-slam shares), with this crate's error.
pub fn umeyama(
    x: &[Point3<f64>],
    y: &[Point3<f64>],
    with_scale: bool,
) -> Result<(Matrix3<f64>, Vector3<f64>, f64), TrajError> {
    uw_core::umeyama(x, y, with_scale).ok_or(TrajError::Degenerate(
        "positions do not spread (or the SVD did not converge)",
    ))
}
