//! Loop closure: place recognition by bag of words, Sim(3) verification, pose-graph
//! optimisation.
//!
//! Each new keyframe is scored against every keyframe at least `min_keyframe_gap` keyframes
//! older ([`crate::vocabulary`]); the best few above both an absolute score and a fraction of
//! the score to the previous keyframe are verified geometrically. Verification matches the
//! current keyframe's map points to those of the candidate and its neighbours by descriptor,
//! places the current keyframe in the old map by PnP RANSAC on the old points and, optionally
//! (`correct_scale`), takes the scale between the maps as the median ratio of old to current
//! point depths in the current camera. Measured on the 62 s lawn-mower revisit (`cargo xtask
//! eval slam --sim 5 --area 10,6 --duration 62`, semantic gating on): keyframe APE 0.027 m
//! without loop closure, 0.020 m with pose-only correction, 0.050 m when the scale is corrected
//! too, and worse still with a similarity fitted to the 3D-3D pairs: young triangulated points
//! are too noisy to measure a drift of under 1 %. Accepted, the correction goes into a Sim(3)
//! pose graph over
//! all keyframes (sequential edges from the current estimates plus every loop edge so far),
//! optimised by Levenberg-Marquardt on a sparse Cholesky (`nalgebra-sparse`); points follow
//! their reference keyframe, and matched duplicates are fused into the old points.

use nalgebra::{
    DMatrix, DVector, SMatrix, SVector, Similarity3, Translation3, UnitQuaternion, Vector3,
};
use nalgebra_sparse::{CooMatrix, CscMatrix, factorization::CscCholesky};
use serde::{Deserialize, Serialize};
use uw_core::Timestamp;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopConfig {
    pub enabled: bool,
    /// Keyframes this recent are neighbours, not loop candidates.
    pub min_keyframe_gap: usize,
    /// Least bag-of-words score of a candidate.
    pub min_score: f32,
    /// Least ratio of a candidate's score to the score between the keyframe and its
    /// predecessor (what "the same place" scores right now).
    pub min_score_ratio: f32,
    /// Best-scoring candidates verified per keyframe.
    pub candidates: usize,
    /// Map points the similarity must explain.
    pub min_inliers: usize,
    pub graph_iterations: usize,
    /// Keyframes after a closure before the next may be closed.
    pub cooldown_keyframes: usize,
    /// Correct the map's scale at a loop too (median ratio of old to current point depths).
    /// Off by default: on our missions the monocular scale drifts by less than that estimate's
    /// noise (the ratios of one loop spread by ±4 %), and measured, correcting it made the
    /// trajectory worse (see the module docs); uw-pipeline takes scale from the EKF instead.
    pub correct_scale: bool,
    /// A vocabulary file (`Vocabulary::to_bytes` format) instead of the embedded one.
    pub vocabulary: Option<std::path::PathBuf>,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_keyframe_gap: 30,
            min_score: 0.03,
            min_score_ratio: 0.5,
            candidates: 3,
            min_inliers: 50,
            graph_iterations: 20,
            cooldown_keyframes: 10,
            correct_scale: false,
            vocabulary: None,
        }
    }
}

/// A closed loop, as logged by [`crate::MonoTracker::loop_closures`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopClosure {
    pub stamp: Timestamp,
    pub keyframe: usize,
    pub matched_keyframe: usize,
    pub matched_stamp: Timestamp,
    pub score: f32,
    pub inliers: usize,
    /// Scale of the correction: the monocular scale drift since the matched keyframe.
    pub scale: f64,
    /// How far the current keyframe moved, map units.
    pub correction: f64,
    /// Map points fused into older ones.
    pub fused_points: usize,
}

/// `measured = S_i⁻¹ S_j` between keyframes `i` and `j` (poses `world_from_camera`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct GraphEdge {
    pub i: usize,
    pub j: usize,
    pub measured: Similarity3<f64>,
}

type Vector7 = SVector<f64, 7>;
type Matrix7 = SMatrix<f64, 7, 7>;

/// `[t, ω, ln s]` of a similarity near the identity.
fn log7(e: &Similarity3<f64>) -> Vector7 {
    let t = e.isometry.translation.vector;
    let w = e.isometry.rotation.scaled_axis();
    Vector7::from_column_slice(&[t.x, t.y, t.z, w.x, w.y, w.z, e.scaling().ln()])
}

/// `exp(δ) · s`: the left perturbation the graph optimises.
fn perturbed(s: &Similarity3<f64>, d: &Vector7) -> Similarity3<f64> {
    Similarity3::from_parts(
        Translation3::new(d[0], d[1], d[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(d[3], d[4], d[5])),
        d[6].exp(),
    ) * s
}

fn edge_residual(e: &GraphEdge, si: &Similarity3<f64>, sj: &Similarity3<f64>) -> Vector7 {
    log7(&(e.measured.inverse() * si.inverse() * sj))
}

fn residual(nodes: &[Similarity3<f64>], e: &GraphEdge) -> Vector7 {
    edge_residual(e, &nodes[e.i], &nodes[e.j])
}

fn cost(nodes: &[Similarity3<f64>], edges: &[GraphEdge]) -> f64 {
    edges
        .iter()
        .map(|e| residual(nodes, e).norm_squared())
        .sum()
}

/// Levenberg-Marquardt over the poses, node 0 fixed (the map frame); returns the final cost.
/// Jacobians are numerical (forward differences of the 7 perturbation coordinates), the normal
/// equations sparse: a chain of keyframes plus a few loop edges.
pub(crate) fn optimise_pose_graph(
    nodes: &mut [Similarity3<f64>],
    edges: &[GraphEdge],
    iterations: usize,
) -> f64 {
    let n = nodes.len();
    if n < 2 {
        return 0.0;
    }
    let dim = 7 * (n - 1);
    let column = |node: usize| (node > 0).then(|| 7 * (node - 1));
    let mut current = cost(nodes, edges);
    let mut lambda = 1e-4;
    const H: f64 = 1e-7;
    for _ in 0..iterations {
        let mut blocks: std::collections::HashMap<(usize, usize), Matrix7> =
            std::collections::HashMap::new();
        let mut gradient = DVector::zeros(dim);
        for e in edges {
            let r = residual(nodes, e);
            let (si, sj) = (&nodes[e.i], &nodes[e.j]);
            let mut ji = Matrix7::zeros();
            let mut jj = Matrix7::zeros();
            for k in 0..7 {
                let d = Vector7::ith(k, H);
                ji.set_column(k, &((edge_residual(e, &perturbed(si, &d), sj) - r) / H));
                jj.set_column(k, &((edge_residual(e, si, &perturbed(sj, &d)) - r) / H));
            }
            for (a, ja) in [(e.i, &ji), (e.j, &jj)] {
                let Some(ca) = column(a) else { continue };
                let mut g = gradient.rows_mut(ca, 7);
                g += ja.transpose() * r;
                for (b, jb) in [(e.i, &ji), (e.j, &jj)] {
                    if column(b).is_some() {
                        *blocks.entry((a, b)).or_insert_with(Matrix7::zeros) += ja.transpose() * jb;
                    }
                }
            }
        }
        let mut improved = false;
        for _ in 0..6 {
            let mut coo = CooMatrix::new(dim, dim);
            for (&(a, b), block) in &blocks {
                let (Some(ca), Some(cb)) = (column(a), column(b)) else {
                    continue;
                };
                for r in 0..7 {
                    for c in 0..7 {
                        let mut v = block[(r, c)];
                        if a == b && r == c {
                            v += lambda * v.max(1e-9) + 1e-12;
                        }
                        if v != 0.0 {
                            coo.push(ca + r, cb + c, v);
                        }
                    }
                }
            }
            let Ok(factor) = CscCholesky::factor(&CscMatrix::from(&coo)) else {
                lambda *= 10.0;
                continue;
            };
            let step: DMatrix<f64> = factor.solve(&(-&gradient));
            let mut candidate = nodes.to_vec();
            for node in 1..n {
                let d =
                    Vector7::from_iterator(step.column(0).rows(7 * (node - 1), 7).iter().copied());
                candidate[node] = perturbed(&nodes[node], &d);
            }
            let next = cost(&candidate, edges);
            if next < current {
                nodes.copy_from_slice(&candidate);
                improved = current - next > 1e-12 * current.max(1e-12);
                current = next;
                lambda = (lambda / 10.0).max(1e-9);
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    current
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim(x: f64, y: f64, yaw: f64, s: f64) -> Similarity3<f64> {
        Similarity3::from_parts(
            Translation3::new(x, y, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            s,
        )
    }

    /// A square loop whose odometry drifted in heading and scale: the loop edge pulls the last
    /// node back onto the first, and the graph spreads the correction so that the poses come
    /// close to the truth, far closer than the drifted chain.
    #[test]
    fn loop_edge_removes_accumulated_drift() {
        let truth: Vec<Similarity3<f64>> = (0..40)
            .map(|k| {
                let a = k as f64 / 40.0 * std::f64::consts::TAU;
                sim(5.0 * a.sin(), 5.0 - 5.0 * a.cos(), a, 1.0)
            })
            .collect();
        // Odometry with a small bias per step: a little yaw and a little scale.
        let bias = sim(0.01, 0.0, 0.004, 1.003);
        let mut nodes = vec![truth[0]];
        let mut edges = Vec::new();
        for k in 1..truth.len() {
            let step = truth[k - 1].inverse() * truth[k] * bias;
            nodes.push(nodes[k - 1] * step);
            edges.push(GraphEdge {
                i: k - 1,
                j: k,
                measured: step,
            });
        }
        // Loop: the last pose measured exactly against the first.
        let last = truth.len() - 1;
        edges.push(GraphEdge {
            i: 0,
            j: last,
            measured: truth[0].inverse() * truth[last],
        });
        let error = |nodes: &[Similarity3<f64>]| {
            nodes
                .iter()
                .zip(&truth)
                .map(|(a, b)| {
                    (a.isometry.translation.vector - b.isometry.translation.vector).norm()
                })
                .fold(0.0, f64::max)
        };
        let before = error(&nodes);
        let final_cost = optimise_pose_graph(&mut nodes, &edges, 30);
        let after = error(&nodes);
        assert!(final_cost.is_finite());
        assert!(after < 0.25 * before, "max error {before} -> {after}");
    }
}
