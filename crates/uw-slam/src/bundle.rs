//! Local bundle adjustment: Levenberg-Marquardt over a window of keyframe poses and the points
//! they observe, minimising Huber-robust reprojection error, with the points eliminated by the
//! Schur complement. The reduced camera system is `6 k x 6 k` for a window of `k` keyframes
//! (k ≤ 10), so it is solved densely with nalgebra's Cholesky; each point contributes a 3x3
//! block. Poses are perturbed on the left, `camera_from_map ← exp(δ) · camera_from_map`.

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix2x3, Matrix3, Matrix3x6, Matrix6x3, Point3, Translation3,
    UnitQuaternion, Vector2, Vector3, Vector6,
};
use uw_core::{CameraIntrinsics, skew};

/// One observation: keyframe (index into `poses`), point (index into `points`), pixel.
#[derive(Debug, Clone, Copy)]
pub struct Observation {
    /// Index of the observing keyframe in `poses`.
    pub pose: usize,
    /// Index of the observed point in `points`.
    pub point: usize,
    /// Where it was seen, pixels.
    pub pixel: (f64, f64),
}

#[derive(Debug, Clone, Copy)]
/// Settings of the bundle adjustment.
pub struct BundleConfig {
    /// Levenberg-Marquardt iterations.
    pub iterations: usize,
    /// Huber threshold, pixels (sqrt of chi-square 2 dof at 95 %).
    pub huber_px: f64,
}

impl Default for BundleConfig {
    fn default() -> Self {
        Self {
            iterations: 8,
            huber_px: 5.991f64.sqrt(),
        }
    }
}

/// One point's normal-equation blocks: index, `H_pp`, `b_p`, and `H_cp` per free camera.
type PointTerms = (
    usize,
    Matrix3<f64>,
    Vector3<f64>,
    Vec<(usize, Matrix6x3<f64>)>,
);

struct Linearised {
    residual: Vector2<f64>,
    /// d residual / d pose (6), d residual / d point (3).
    j_pose: nalgebra::Matrix2x6<f64>,
    j_point: Matrix2x3<f64>,
}

fn linearise(
    k: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    point: &Point3<f64>,
    pixel: (f64, f64),
) -> Option<Linearised> {
    let pc = pose * point;
    if pc.z <= 1e-6 {
        return None;
    }
    let (iz, iz2) = (1.0 / pc.z, 1.0 / (pc.z * pc.z));
    let projected = Vector2::new(k.fx * pc.x * iz + k.cx, k.fy * pc.y * iz + k.cy);
    let residual = Vector2::new(pixel.0, pixel.1) - projected;
    // d projection / d point_in_camera.
    let dp = Matrix2x3::new(
        k.fx * iz,
        0.0,
        -k.fx * pc.x * iz2,
        0.0,
        k.fy * iz,
        -k.fy * pc.y * iz2,
    );
    let mut d_pc_d_pose = Matrix3x6::zeros();
    d_pc_d_pose
        .fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    d_pc_d_pose
        .fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-skew(&pc.coords)));
    // Residual is observed - projected: its Jacobian is minus the projection's.
    Some(Linearised {
        residual,
        j_pose: -(dp * d_pc_d_pose),
        j_point: -(dp * pose.rotation.to_rotation_matrix().matrix()),
    })
}

fn huber_weight(r: f64, delta: f64) -> f64 {
    if r <= delta { 1.0 } else { delta / r }
}

/// Total robust cost.
fn cost(
    k: &CameraIntrinsics,
    poses: &[Isometry3<f64>],
    points: &[Point3<f64>],
    obs: &[Observation],
    delta: f64,
) -> f64 {
    obs.iter()
        .map(|o| {
            let pc = poses[o.pose] * points[o.point];
            if pc.z <= 1e-6 {
                return delta * delta * 10.0;
            }
            let r = Vector2::new(
                o.pixel.0 - (k.fx * pc.x / pc.z + k.cx),
                o.pixel.1 - (k.fy * pc.y / pc.z + k.cy),
            )
            .norm();
            if r <= delta {
                r * r
            } else {
                2.0 * delta * r - delta * delta
            }
        })
        .sum()
}

/// Optimises `poses[i]` for `i` not in `fixed` and every point; returns the final cost.
/// Every observation must index into `poses` and `points`.
pub fn adjust(
    k: &CameraIntrinsics,
    poses: &mut [Isometry3<f64>],
    fixed: &[bool],
    points: &mut [Point3<f64>],
    obs: &[Observation],
    config: &BundleConfig,
) -> f64 {
    // Free poses get consecutive blocks.
    let mut block = vec![None; poses.len()];
    let mut n_free = 0;
    for (i, b) in block.iter_mut().enumerate() {
        if !fixed[i] {
            *b = Some(n_free);
            n_free += 1;
        }
    }
    // Indexed by point, not hashed: the normal equations are summed in the same order every
    // run, so a run is reproducible to the bit.
    let mut by_point: Vec<Vec<usize>> = vec![Vec::new(); points.len()];
    for (n, o) in obs.iter().enumerate() {
        by_point[o.point].push(n);
    }
    let mut lambda = 1e-3;
    let mut current = cost(k, poses, points, obs, config.huber_px);
    for _ in 0..config.iterations {
        let dim = 6 * n_free;
        let mut s = DMatrix::<f64>::zeros(dim, dim);
        let mut rhs = DVector::<f64>::zeros(dim);
        // Per point: H_pp, b_p and its H_cp blocks, kept for back-substitution.
        let mut point_terms: Vec<PointTerms> = Vec::new();
        for (p, list) in by_point.iter().enumerate().filter(|(_, l)| !l.is_empty()) {
            let mut hpp = Matrix3::zeros();
            let mut bp = Vector3::zeros();
            let mut hcp: Vec<(usize, Matrix6x3<f64>)> = Vec::new();
            for &n in list {
                let o = obs[n];
                let Some(l) = linearise(k, &poses[o.pose], &points[p], o.pixel) else {
                    continue;
                };
                let w = huber_weight(l.residual.norm(), config.huber_px);
                hpp += w * l.j_point.transpose() * l.j_point;
                bp -= w * l.j_point.transpose() * l.residual;
                if let Some(c) = block[o.pose] {
                    let hcc = w * l.j_pose.transpose() * l.j_pose;
                    let bc = -w * l.j_pose.transpose() * l.residual;
                    let mut view = s.view_mut((6 * c, 6 * c), (6, 6));
                    view += hcc;
                    let mut r = rhs.rows_mut(6 * c, 6);
                    r += bc;
                    hcp.push((c, w * l.j_pose.transpose() * l.j_point));
                }
            }
            for i in 0..3 {
                hpp[(i, i)] *= 1.0 + lambda;
            }
            point_terms.push((p, hpp, bp, hcp));
        }
        for v in 0..dim {
            s[(v, v)] *= 1.0 + lambda;
        }
        // Schur complement of the points.
        let mut inverses = Vec::with_capacity(point_terms.len());
        for (_, hpp, bp, hcp) in &point_terms {
            let Some(inv) = hpp.try_inverse() else {
                inverses.push(None);
                continue;
            };
            for (a, ha) in hcp {
                let t = ha * inv;
                let mut r = rhs.rows_mut(6 * a, 6);
                r -= t * bp;
                for (b, hb) in hcp {
                    let mut view = s.view_mut((6 * a, 6 * b), (6, 6));
                    view -= t * hb.transpose();
                }
            }
            inverses.push(Some(inv));
        }
        let delta_c = if dim > 0 {
            match s.clone().cholesky() {
                Some(ch) => ch.solve(&rhs),
                None => {
                    lambda *= 10.0;
                    continue;
                }
            }
        } else {
            DVector::zeros(0)
        };
        let (old_poses, old_points) = (poses.to_vec(), points.to_vec());
        for (i, b) in block.iter().enumerate() {
            if let Some(c) = b {
                let d: Vector6<f64> = delta_c.fixed_rows::<6>(6 * c).into_owned();
                let update = Isometry3::from_parts(
                    Translation3::from(Vector3::new(d[0], d[1], d[2])),
                    UnitQuaternion::from_scaled_axis(Vector3::new(d[3], d[4], d[5])),
                );
                poses[i] = update * poses[i];
            }
        }
        for ((p, _, bp, hcp), inv) in point_terms.iter().zip(&inverses) {
            let Some(inv) = inv else { continue };
            let mut b = *bp;
            for (c, h) in hcp {
                let dc: Vector6<f64> = delta_c.fixed_rows::<6>(6 * c).into_owned();
                b -= h.transpose() * dc;
            }
            points[*p] += inv * b;
        }
        let new = cost(k, poses, points, obs, config.huber_px);
        if new < current {
            current = new;
            lambda = (lambda / 10.0).max(1e-7);
        } else {
            poses.copy_from_slice(&old_poses);
            points.copy_from_slice(&old_points);
            lambda *= 10.0;
        }
    }
    current
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three cameras looking at a cloud; perturbed poses and points return to the truth.
    #[test]
    fn recovers_perturbed_poses_and_points() {
        let k = crate::test_scene::intrinsics();
        let truth_poses: Vec<Isometry3<f64>> = (0..4)
            .map(|i| {
                Isometry3::from_parts(
                    Translation3::new(-0.3 * i as f64, 0.02 * i as f64, 0.0),
                    UnitQuaternion::from_euler_angles(0.0, 0.02 * i as f64, 0.0),
                )
            })
            .collect();
        let truth_points: Vec<Point3<f64>> = (0..60)
            .map(|j| {
                let j = j as f64;
                Point3::new(
                    (j * 0.37).sin() * 2.0,
                    (j * 0.73).cos(),
                    4.0 + (j * 0.21).sin(),
                )
            })
            .collect();
        let mut obs = Vec::new();
        for (i, pose) in truth_poses.iter().enumerate() {
            for (j, p) in truth_points.iter().enumerate() {
                let pc = pose * p;
                obs.push(Observation {
                    pose: i,
                    point: j,
                    pixel: (k.fx * pc.x / pc.z + k.cx, k.fy * pc.y / pc.z + k.cy),
                });
            }
        }
        let mut poses = truth_poses.clone();
        for p in poses.iter_mut().skip(2) {
            *p = Isometry3::from_parts(
                Translation3::new(0.02, -0.01, 0.03),
                UnitQuaternion::from_euler_angles(0.005, -0.004, 0.003),
            ) * *p;
        }
        let mut points: Vec<Point3<f64>> = truth_points
            .iter()
            .enumerate()
            .map(|(j, p)| p + Vector3::new(0.02, -0.03, 0.05) * ((j % 3) as f64 - 1.0))
            .collect();
        let fixed = [true, true, false, false];
        let before = cost(&k, &poses, &points, &obs, 2.45);
        let after = adjust(
            &k,
            &mut poses,
            &fixed,
            &mut points,
            &obs,
            &BundleConfig {
                iterations: 20,
                ..BundleConfig::default()
            },
        );
        assert!(after < 1e-6 * before.max(1.0), "{before} -> {after}");
        for (p, t) in poses.iter().zip(&truth_poses) {
            assert!((p.translation.vector - t.translation.vector).norm() < 1e-4);
        }
    }
}
