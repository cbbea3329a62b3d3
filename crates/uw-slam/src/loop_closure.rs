//! Loop closure: place recognition by bag of words, Sim(3) verification, pose-graph
//! optimisation.
//!
//! Each new keyframe is scored against every keyframe at least `min_keyframe_gap` keyframes
//! older ([`crate::vocabulary`]); the best few above both an absolute score and a fraction of
//! the score to the previous keyframe are verified geometrically once the same place has been
//! among them for `consistent_keyframes` keyframes in a row (ORB-SLAM's consistent groups).
//! Verification (on a thread of its own, its verdict taken at the next keyframe:
//! `loop_verification.rs`) matches the current keyframe's map points to those of the
//! candidate and its neighbours by descriptor, places the current keyframe in the old map by
//! PnP RANSAC on the old points and, optionally (`correct_scale`), takes the scale between the
//! maps as the median ratio of old to current point depths in the current camera. Measured on the 62 s lawn-mower
//! revisit (`cargo xtask eval slam --sim 5 --area 10,6 --duration 62`, semantic gating on),
//! before the consistency gate: keyframe APE 0.027 m
//! without loop closure, 0.020 m with pose-only correction, 0.050 m when the scale is corrected
//! too, and worse still with a similarity fitted to the 3D-3D pairs: young triangulated points
//! are too noisy to measure a drift of under 1 % (measured with a 10-keyframe cooldown and 4
//! loops; with today's 60 it closes 1 there, keyframe APE 0.021 m). Accepted, the correction
//! goes into a Sim(3) pose graph over all keyframes (sequential edges from the current
//! estimates plus every loop edge so far), optimised by Levenberg-Marquardt on faer's sparse
//! Cholesky (AMD ordering) on a thread of its own and applied a few keyframes later
//! (`loop_correction.rs`); points follow their reference keyframe, and matched duplicates are
//! fused into the old points.

use std::collections::BTreeMap;

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};
use nalgebra::{Point3, SMatrix, SVector, Similarity3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use uw_core::Timestamp;

use crate::SlamError;
use crate::tracker::MonoTracker;
use crate::vocabulary::Vocabulary;

/// Keyframes each side of a loop candidate whose points join its verification and, once the
/// loop is closed, the local map.
pub(crate) const CANDIDATE_NEIGHBOURS: usize = 2;

/// Default of [`LoopConfig::max_correction_per_path`].
const MAX_CORRECTION_PER_PATH: f64 = 0.2;

/// Default of [`LoopConfig::refusal_cooldown_keyframes`].
const REFUSAL_COOLDOWN_KEYFRAMES: usize = 10;

/// Default of [`LoopConfig::consistent_keyframes`].
const CONSISTENT_KEYFRAMES: usize = 3;

/// Default of [`LoopConfig::correction_delay_keyframes`]: at the keyframe cap a pose graph
/// takes 0.2-0.6 s on one core, about two keyframes (ten frames) of a simulated survey's
/// tracking. Delays of 0 to 3 move the 62 s revisit's frame APE within 0.0235-0.0269 m and the
/// 15-minute survey's within 1.25-3.62 m, by no trend (where its map bends decides it); 2 gave
/// 0.0238 and 1.25 m (`docs/results.md`, issue #22).
const CORRECTION_DELAY_KEYFRAMES: usize = 2;

/// Two candidates of consecutive keyframes this many keyframes apart or fewer are the same
/// place: their verification groups (each candidate and [`CANDIDATE_NEIGHBOURS`] either side)
/// overlap.
const SAME_PLACE_KEYFRAMES: usize = 2 * CANDIDATE_NEIGHBOURS;

/// A verified loop: `map_old_from_map_current` and the inlier `(current point, old point)`
/// pairs.
pub(crate) type LoopFix = (Similarity3<f64>, Vec<(usize, usize)>);

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
/// Settings of loop detection and correction.
pub struct LoopConfig {
    /// Whether loops are looked for at all.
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
    /// Iterations of the pose-graph optimisation.
    pub graph_iterations: usize,
    /// Keyframes after a closure before the next may be closed. On a lap flown again every
    /// loop is a re-closure of the same lap, and each correction bends the map that the next
    /// one measures: at 10 (about 3 s of survey), the 10-minute simulated survey's corrections
    /// grew tenfold a loop from 297 s until the map was lost at 470 s (4,694 of 6,001 frames
    /// tracked); at 60 (about 18 s) it tracks all 6,001 with corrections of at most 0.11 map
    /// units, for 2.20 -> 2.60 cm frame APE on the 62 s revisit, which then closes 1 loop
    /// instead of 4 (`docs/results.md`, issue #22).
    pub cooldown_keyframes: usize,
    /// Keyframes after a refused loop (see [`Self::max_correction_per_path`]) before loops are
    /// looked for again, doubled at each refusal that follows without a closure between, up to
    /// [`Self::cooldown_keyframes`]. A map that a loop would bend too far is still bent at the
    /// next keyframe, and each refusal by the pose graph costs a whole graph optimisation,
    /// O(live keyframes): retried at every keyframe, or every tenth on a map that stays bent,
    /// those set the tracking thread's slowest frames on a long mission (`docs/results.md`,
    /// issue #22).
    pub refusal_cooldown_keyframes: usize,
    /// Keyframes in a row, this one included, that must each have a place among their best
    /// [`Self::candidates`] before it is verified (ORB-SLAM's consistent groups; 1 verifies at
    /// once). A place the camera really revisits stays a candidate from keyframe to keyframe;
    /// a look-alike rarely does, and each failed verification costs a descriptor search and a
    /// PnP RANSAC (about 18 ms at a thousand live keyframes). 0 counts as 1.
    pub consistent_keyframes: usize,
    /// The largest correction a loop may make, as a share of the path the camera travelled
    /// since the map last agreed with the old place (the last closure, or the matched keyframe
    /// if later); the verified correction and the pose graph's are both held to it. Monocular
    /// drift is a few percent of the path; a correction beyond this is a map already bent or a
    /// place mistaken, and a graph that moves the keyframe further than that has loops that
    /// disagree. In the 15-minute simulated survey, healthy corrections were at most 6.5 % of
    /// their 18 s of path, the ones that broke the map 46 % and more, and a graph once moved a
    /// keyframe 62 map units for a loop within bounds (`docs/results.md`, issue #22). Refused,
    /// the map keeps its drift and the next keyframe tries again.
    pub max_correction_per_path: f64,
    /// Keyframes after a verified loop at which its correction is applied; its pose graph is
    /// optimised on a thread of its own meanwhile, while tracking goes on against the map as
    /// it was (`loop_correction.rs`). 0 optimises and applies at the loop's own keyframe, on
    /// the tracking thread. A thread is waited for at the keyframe where its correction is
    /// due, never applied when it happens to finish, so a run gives the same figures at every
    /// speed of the machine.
    pub correction_delay_keyframes: usize,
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
            cooldown_keyframes: 60,
            refusal_cooldown_keyframes: REFUSAL_COOLDOWN_KEYFRAMES,
            consistent_keyframes: CONSISTENT_KEYFRAMES,
            max_correction_per_path: MAX_CORRECTION_PER_PATH,
            correction_delay_keyframes: CORRECTION_DELAY_KEYFRAMES,
            correct_scale: false,
            vocabulary: None,
        }
    }
}

/// A closed loop, as logged by [`crate::MonoTracker::loop_closures`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopClosure {
    /// Time of the keyframe that closed it.
    pub stamp: Timestamp,
    /// That keyframe.
    pub keyframe: usize,
    /// The old keyframe it matched.
    pub matched_keyframe: usize,
    /// The old keyframe's time.
    pub matched_stamp: Timestamp,
    /// Bag-of-words score of the match.
    pub score: f32,
    /// Map points the correction explained.
    pub inliers: usize,
    /// Scale of the correction: the monocular scale drift since the matched keyframe.
    pub scale: f64,
    /// How far the current keyframe moved, map units.
    pub correction: f64,
    /// Map points fused into older ones.
    pub fused_points: usize,
}

/// `measured = S_i⁻¹ S_j` between keyframes `i` and `j` (poses `map_from_camera`).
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

/// The loop candidates of the latest keyframe that looked for loops, each with the keyframes
/// in a row it has been one.
#[derive(Debug, Clone, Default)]
pub(crate) struct CandidateStreaks {
    keyframe: Option<usize>,
    streaks: Vec<(usize, usize)>,
}

impl CandidateStreaks {
    /// Records the candidates of keyframe `current` and returns each one's streak: one more
    /// than the longest of the previous keyframe's candidates at the same place
    /// ([`SAME_PLACE_KEYFRAMES`]), 1 where there is none or the previous keyframe did not
    /// look (a cooldown breaks every streak).
    pub(crate) fn update(&mut self, current: usize, candidates: &[usize]) -> Vec<usize> {
        let follows = current
            .checked_sub(1)
            .is_some_and(|previous| self.keyframe == Some(previous));
        let streaks: Vec<(usize, usize)> = candidates
            .iter()
            .map(|&c| {
                let before = self
                    .streaks
                    .iter()
                    .filter(|&&(old, _)| follows && old.abs_diff(c) <= SAME_PLACE_KEYFRAMES)
                    .map(|&(_, streak)| streak)
                    .max()
                    .unwrap_or(0);
                (c, before + 1)
            })
            .collect();
        self.keyframe = Some(current);
        self.streaks = streaks;
        self.streaks.iter().map(|&(_, streak)| streak).collect()
    }
}

/// Keyframes to wait after a refusal: `first` after a closure (or at the start), then twice the
/// previous wait at each further refusal, never more than `most` (nor less than `first`).
fn next_refusal_wait(previous: usize, first: usize, most: usize) -> usize {
    if previous == 0 {
        first
    } else {
        previous.saturating_mul(2).min(most.max(first))
    }
}

/// `exp(δ) · s`: the left perturbation the graph optimises.
fn perturbed(s: &Similarity3<f64>, d: &Vector7) -> Similarity3<f64> {
    Similarity3::from_parts(
        Translation3::new(d[0], d[1], d[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(d[3], d[4], d[5])),
        d[6].exp(),
    ) * s
}

/// The most a node's log-scale may change in one step (a factor of 10). A wilder step comes
/// from a near-singular system; taken, it once drove a scale to exactly zero (nalgebra refuses
/// that with a panic, 9 minutes into a soak). It is refused like a step that raises the cost.
const MAX_LOG_SCALE_STEP: f64 = std::f64::consts::LN_10;

/// [`perturbed`], or `None` for a step that is not finite or changes the scale too much.
fn stepped(s: &Similarity3<f64>, d: &Vector7) -> Option<Similarity3<f64>> {
    (d.iter().all(|v| v.is_finite()) && d[6].abs() <= MAX_LOG_SCALE_STEP).then(|| perturbed(s, d))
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

/// The damped normal matrix's lower triangle (`v + λ·max(v, 1e-9) + 1e-12` on the diagonal),
/// in a pattern fixed by the blocks' keys: every entry of a block is kept, zero or not, so one
/// symbolic factorisation serves every damping of the optimisation.
fn damped_lower(
    blocks: &BTreeMap<(usize, usize), Matrix7>,
    dim: usize,
    lambda: f64,
) -> Option<SparseColMat<usize, f64>> {
    let mut triplets = Vec::with_capacity(blocks.len() * 49);
    for (&(ca, cb), block) in blocks {
        if ca < cb {
            continue;
        }
        for r in 0..7 {
            for c in 0..7 {
                if ca == cb && r < c {
                    continue;
                }
                let mut v = block[(r, c)];
                if ca == cb && r == c {
                    v += lambda * v.max(1e-9) + 1e-12;
                }
                triplets.push(Triplet::new(ca + r, cb + c, v));
            }
        }
    }
    SparseColMat::try_new_from_triplets(dim, dim, &triplets).ok()
}

/// Whether every number of a node is finite.
pub(crate) fn is_finite(s: &Similarity3<f64>) -> bool {
    s.scaling().is_finite()
        && s.isometry.translation.vector.iter().all(|v| v.is_finite())
        && s.isometry.rotation.coords.iter().all(|v| v.is_finite())
}

/// Whether the pose graph moves the nodes' scales: only where the loops measure a scale.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum GraphScale {
    /// Seven degrees of freedom a node (monocular scale drift corrected).
    Free,
    /// Six: every node keeps its scale. Loops verified without a scale (their edges all say 1)
    /// leave the scale unobserved, and a free scale then absorbs the translation error of
    /// inconsistent loops instead: in a 10-minute simulated survey's second lap it scaled the
    /// points of the newest keyframes by up to 1.9 over successive loops, each loop's initial
    /// cost about ten times the last one's, until the graph's cost overflowed to NaN
    /// (`docs/results.md`, issue #22).
    Fixed,
}

/// Levenberg-Marquardt over the poses, node 0 fixed (the map frame); returns the final cost.
/// Jacobians are numerical (forward differences of the 7 perturbation coordinates, 6 with
/// [`GraphScale::Fixed`]), the normal
/// equations sparse: a chain of keyframes plus loop edges. They are solved by faer's sparse
/// Cholesky with its fill-reducing (AMD) ordering, analysed once per call: without an
/// ordering, each loop edge fills the factor along the whole chain between its ends, and that
/// was three quarters of a 7-minute soak's time.
pub(crate) fn optimise_pose_graph(
    nodes: &mut [Similarity3<f64>],
    edges: &[GraphEdge],
    iterations: usize,
    scale: GraphScale,
) -> f64 {
    // A fixed scale: its Jacobian column stays zero, so its gradient and step are zero.
    let dof = match scale {
        GraphScale::Free => 7,
        GraphScale::Fixed => 6,
    };
    let n = nodes.len();
    if n < 2 {
        return 0.0;
    }
    let dim = 7 * (n - 1);
    let column = |node: usize| (node > 0).then(|| 7 * (node - 1));
    let mut current = cost(nodes, edges);
    let mut lambda = 1e-4;
    let mut symbolic: Option<SymbolicLlt<usize>> = None;
    const H: f64 = 1e-7;
    for _ in 0..iterations {
        // Keyed by the blocks' first rows and columns in the normal matrix.
        let mut blocks: BTreeMap<(usize, usize), Matrix7> = BTreeMap::new();
        let mut gradient = vec![0.0; dim];
        for e in edges {
            let r = residual(nodes, e);
            let (si, sj) = (&nodes[e.i], &nodes[e.j]);
            let mut ji = Matrix7::zeros();
            let mut jj = Matrix7::zeros();
            for k in 0..dof {
                let d = Vector7::ith(k, H);
                ji.set_column(k, &((edge_residual(e, &perturbed(si, &d), sj) - r) / H));
                jj.set_column(k, &((edge_residual(e, si, &perturbed(sj, &d)) - r) / H));
            }
            for (a, ja) in [(e.i, &ji), (e.j, &jj)] {
                let Some(ca) = column(a) else { continue };
                let g = ja.transpose() * r;
                for (k, v) in g.iter().enumerate() {
                    gradient[ca + k] += v;
                }
                for (b, jb) in [(e.i, &ji), (e.j, &jj)] {
                    if let Some(cb) = column(b) {
                        *blocks.entry((ca, cb)).or_insert_with(Matrix7::zeros) +=
                            ja.transpose() * jb;
                    }
                }
            }
        }
        let rhs = Mat::from_fn(dim, 1, |i, _| -gradient[i]);
        let mut improved = false;
        for _ in 0..6 {
            let Some(matrix) = damped_lower(&blocks, dim, lambda) else {
                return current;
            };
            let analysed = match &symbolic {
                Some(s) => s.clone(),
                None => match SymbolicLlt::try_new(matrix.symbolic(), Side::Lower) {
                    Ok(s) => symbolic.insert(s).clone(),
                    Err(_) => return current,
                },
            };
            let Ok(factor) = Llt::try_new_with_symbolic(analysed, matrix.as_ref(), Side::Lower)
            else {
                lambda *= 10.0;
                continue;
            };
            let step = factor.solve(&rhs);
            let candidate: Option<Vec<Similarity3<f64>>> = (0..n)
                .map(|node| match node.checked_sub(1) {
                    None => Some(nodes[0]),
                    Some(c) => {
                        stepped(&nodes[node], &Vector7::from_fn(|k, _| step[(7 * c + k, 0)]))
                    }
                })
                .collect();
            let Some(candidate) = candidate else {
                lambda *= 10.0;
                continue;
            };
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

impl MonoTracker {
    /// Looks for an older keyframe showing the place the newest one sees, and closes the loop
    /// when one is verified (see [`crate::loop_closure`]).
    pub(crate) fn close_loop(&mut self) -> Result<(), SlamError> {
        self.settle_loop_verification()?;
        let config = self.config.loop_closure.clone();
        let n = self.map.keyframes.len();
        if !config.enabled || self.vocabulary.is_none() || n < config.min_keyframe_gap + 2 {
            return Ok(());
        }
        let current = n - 1;
        if let Some(due) = self.pending_correction.as_ref().map(|p| p.due_keyframe) {
            // One loop at a time; none is looked for at the keyframe that applies one (a
            // cooldown follows a closure or a refusal anyway).
            if current >= due {
                self.finish_loop_correction();
            }
            return Ok(());
        }
        let closed_recently = self
            .loop_closures
            .last()
            .is_some_and(|c| current < c.keyframe + config.cooldown_keyframes);
        let refused_recently = self.loops_paused_until.is_some_and(|k| current < k);
        if closed_recently || refused_recently {
            return Ok(());
        }
        let bow = &self.map.keyframes[current].bow;
        let neighbour = Vocabulary::score(bow, &self.map.keyframes[current - 1].bow);
        let threshold = config.min_score.max(config.min_score_ratio * neighbour);
        let mut scored: Vec<(usize, f32)> = (0..=current - config.min_keyframe_gap)
            .filter(|&j| !self.map.keyframes[j].culled)
            .map(|j| (j, Vocabulary::score(bow, &self.map.keyframes[j].bow)))
            .filter(|&(_, score)| score >= threshold)
            .collect();
        scored.sort_by(|a, b| b.1.total_cmp(&a.1));
        scored.truncate(config.candidates);
        let places: Vec<usize> = scored.iter().map(|&(c, _)| c).collect();
        let streaks = self.candidate_streaks.update(current, &places);
        let consistent: Vec<(usize, f32)> = scored
            .iter()
            .zip(streaks)
            .filter(|&(_, streak)| streak >= config.consistent_keyframes)
            .map(|(&c, _)| c)
            .collect();
        if consistent.is_empty() {
            return Ok(());
        }
        match self.loop_query(current, &consistent) {
            Some(query) => self.start_loop_verification(query),
            None => Ok(()),
        }
    }

    /// Counts a refused loop and pauses the search, the longer the more refusals in a row.
    pub(crate) fn refuse_loop(&mut self, current: usize) {
        let config = &self.config.loop_closure;
        self.refused_loops += 1;
        self.refusal_wait = next_refusal_wait(
            self.refusal_wait,
            config.refusal_cooldown_keyframes,
            config.cooldown_keyframes,
        );
        self.loops_paused_until = Some(current.saturating_add(self.refusal_wait));
    }

    /// Keyframe `k`'s centre in the map.
    pub(crate) fn centre(&self, k: usize) -> Point3<f64> {
        Point3::from(
            self.map.keyframes[k]
                .camera_from_map
                .inverse()
                .translation
                .vector,
        )
    }

    /// The most a loop may move the current keyframe, map units:
    /// [`LoopConfig::max_correction_per_path`] of the path since the map last agreed with the
    /// old place (the last closure's keyframe, or the candidate when that is later). The
    /// verified correction is held to it, and so is the pose graph's: a graph whose loops
    /// disagree can move the keyframe far beyond what its own loop measured.
    pub(crate) fn correction_limit(&self, current: usize, candidate: usize) -> f64 {
        let since = self
            .loop_closures
            .last()
            .map_or(candidate, |c| c.keyframe.max(candidate));
        let path: f64 = (since..current)
            .map(|k| (self.centre(k + 1) - self.centre(k)).norm())
            .sum();
        self.config.loop_closure.max_correction_per_path * path
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Point3};

    use super::*;
    use crate::test_scene::{Scene, TestResult, add_keyframe, tracker};

    /// Radius of the circuit the in-between keyframes of [`revisit`] fly, m: about 12.6 m of
    /// path, so that a drift of a few decimetres is a plausible monocular drift.
    const CIRCUIT_RADIUS_M: f64 = 2.0;

    /// A map that comes back to where it began: keyframe 0 sees `first`, the in-between
    /// keyframes (no points) fly a circle and drift linearly, and the last sees `last` from
    /// the start pose drifted by `drift` (so the same place looks the same through points
    /// shifted by `drift`).
    fn revisit(
        first: &Scene,
        last: &Scene,
        drift: Vector3<f64>,
    ) -> Result<MonoTracker, Box<dyn std::error::Error>> {
        let mut t = tracker(true)?;
        // One keyframe sees the old place again: verified at once, and corrected at once (the
        // consistency gate and the delayed correction have tests of their own).
        t.config.loop_closure.consistent_keyframes = 1;
        t.config.loop_closure.correction_delay_keyframes = 0;
        add_keyframe(&mut t, first, &mut Vec::new(), Isometry3::identity(), 0.0)?;
        let n = t.config.loop_closure.min_keyframe_gap + 2;
        let drifted = |share: f64| {
            let angle = share * std::f64::consts::TAU;
            let circuit = Vector3::new(angle.sin(), 0.0, 1.0 - angle.cos()) * CIRCUIT_RADIUS_M;
            let back = -drift * share - circuit;
            Isometry3::translation(back.x, back.y, back.z)
        };
        let empty = Scene {
            points: Vec::new(),
            descriptors: Vec::new(),
        };
        for j in 1..n {
            add_keyframe(
                &mut t,
                &empty,
                &mut Vec::new(),
                drifted(j as f64 / n as f64),
                j as f64,
            )?;
        }
        add_keyframe(
            &mut t,
            &last.moved(drift),
            &mut Vec::new(),
            drifted(1.0),
            n as f64,
        )?;
        Ok(t)
    }

    fn sim(x: f64, y: f64, yaw: f64, s: f64) -> Similarity3<f64> {
        Similarity3::from_parts(
            Translation3::new(x, y, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            s,
        )
    }

    /// A closed circuit of 40 poses (the truth), the chain of them that odometry biased by
    /// `bias` a step gives, its edges, and the loop edge measuring the last pose exactly
    /// against the first.
    fn drifted_circuit(
        bias: Similarity3<f64>,
    ) -> (Vec<Similarity3<f64>>, Vec<Similarity3<f64>>, Vec<GraphEdge>) {
        let truth: Vec<Similarity3<f64>> = (0..40)
            .map(|k| {
                let a = k as f64 / 40.0 * std::f64::consts::TAU;
                sim(5.0 * a.sin(), 5.0 - 5.0 * a.cos(), a, 1.0)
            })
            .collect();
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
        let last = truth.len() - 1;
        edges.push(GraphEdge {
            i: 0,
            j: last,
            measured: truth[0].inverse() * truth[last],
        });
        (truth, nodes, edges)
    }

    /// The largest distance between a node's position and the truth's.
    fn max_position_error(nodes: &[Similarity3<f64>], truth: &[Similarity3<f64>]) -> f64 {
        nodes
            .iter()
            .zip(truth)
            .map(|(a, b)| (a.isometry.translation.vector - b.isometry.translation.vector).norm())
            .fold(0.0, f64::max)
    }

    /// Odometry that drifted in heading and scale: the loop edge pulls the last node back
    /// onto the first, and the graph spreads the correction so that the poses come close to
    /// the truth, far closer than the drifted chain.
    #[test]
    fn loop_edge_removes_accumulated_drift() {
        let (truth, mut nodes, edges) = drifted_circuit(sim(0.01, 0.0, 0.004, 1.003));
        let before = max_position_error(&nodes, &truth);
        let final_cost = optimise_pose_graph(&mut nodes, &edges, 30, GraphScale::Free);
        let after = max_position_error(&nodes, &truth);
        assert!(final_cost.is_finite());
        assert!(after < 0.25 * before, "max error {before} -> {after}");
    }

    /// Loops verified without a scale: the graph spreads a heading and position drift and
    /// leaves every scale at 1, where a free scale takes up part of the error.
    #[test]
    fn a_fixed_scale_graph_corrects_the_pose_and_keeps_every_scale() {
        let (truth, mut nodes, edges) = drifted_circuit(sim(0.01, 0.002, 0.004, 1.0));
        let before = max_position_error(&nodes, &truth);
        let mut free = nodes.clone();
        optimise_pose_graph(&mut free, &edges, 30, GraphScale::Free);
        let final_cost = optimise_pose_graph(&mut nodes, &edges, 30, GraphScale::Fixed);
        let after = max_position_error(&nodes, &truth);
        assert!(final_cost.is_finite());
        assert!(after < 0.25 * before, "max error {before} -> {after}");
        assert!(nodes.iter().all(|n| n.scaling() == 1.0));
        // The free graph does move the scales on the same edges: the test sees the difference.
        assert!(free.iter().any(|n| (n.scaling() - 1.0).abs() > 1e-6));
    }

    #[test]
    fn a_revisit_is_found_verified_and_corrected() -> TestResult {
        let drift = Vector3::new(0.3, 0.0, 0.1);
        let scene = Scene::new(300, 11);
        let mut t = revisit(&scene, &scene, drift)?;
        let current = t.map.keyframes.len() - 1;
        // Verification: the similarity takes the drifted points onto the old ones.
        let query = t.loop_query(current, &[(0, 1.0)]).ok_or("no vocabulary")?;
        let found = query.verdict()?.found.ok_or("loop not verified")?;
        assert_eq!(found.candidate, 0);
        let (similarity, pairs) = found.fix;
        assert_eq!(pairs.len(), scene.points.len());
        let p = Point3::new(0.5, -0.2, 6.0);
        assert!((similarity * (p + drift) - p).norm() < 1e-3);
        // Detection and correction, as a new keyframe runs them.
        let points_before = t.map_point_count();
        let error = |t: &MonoTracker| {
            t.map.keyframes[current]
                .camera_from_map
                .translation
                .vector
                .norm()
        };
        let before = error(&t);
        t.close_loop()?;
        let closure = t.loop_closures().first().ok_or("no loop closed")?;
        assert_eq!((closure.keyframe, closure.matched_keyframe), (current, 0));
        assert_eq!(closure.fused_points, scene.points.len());
        assert_eq!(t.map_point_count(), points_before - scene.points.len());
        assert!(error(&t) < 0.1 * before, "{} -> {}", before, error(&t));
        Ok(())
    }

    /// A correction of a quarter of the path flown since the matched keyframe is a bent map or
    /// a mistaken place: verified, but refused, and the map keeps its poses. Allowed a larger
    /// share, the same loop is closed.
    #[test]
    fn a_correction_too_large_for_the_path_is_refused() -> TestResult {
        let drift = Vector3::new(3.0, 0.0, 1.0);
        let scene = Scene::new(300, 11);
        let mut t = revisit(&scene, &scene, drift)?;
        let before: Vec<Isometry3<f64>> =
            t.map.keyframes.iter().map(|k| k.camera_from_map).collect();
        t.close_loop()?;
        assert!(t.loop_closures().is_empty());
        assert_eq!(t.refused_loops(), 1);
        let after: Vec<Isometry3<f64>> =
            t.map.keyframes.iter().map(|k| k.camera_from_map).collect();
        assert_eq!(before, after);
        // Not tried again on the next keyframes.
        t.close_loop()?;
        assert_eq!(t.refused_loops(), 1);
        t.config.loop_closure.max_correction_per_path = 0.5;
        t.loops_paused_until = None; // as at the keyframe the wait ends
        t.close_loop()?;
        assert_eq!(t.loop_closures().len(), 1);
        Ok(())
    }

    /// A place is verified only once it has been a candidate of `consistent_keyframes`
    /// keyframes in a row: the first keyframe back at the start verifies nothing, the third
    /// closes the loop.
    #[test]
    fn a_revisit_is_verified_once_it_stays_a_candidate() -> TestResult {
        let drift = Vector3::new(0.3, 0.0, 0.1);
        let scene = Scene::new(300, 11);
        let mut t = revisit(&scene, &scene, drift)?;
        t.config.loop_closure.consistent_keyframes = 3;
        t.close_loop()?;
        assert_eq!((t.loop_verifications(), t.loop_closures().len()), (0, 0));
        let n = t.map.keyframes.len();
        for step in 1..=2 {
            let pose = t.map.keyframes[n - 1].camera_from_map
                * Isometry3::translation(0.01 * step as f64, 0.0, 0.0);
            add_keyframe(
                &mut t,
                &scene.moved(drift),
                &mut Vec::new(),
                pose,
                (n + step) as f64,
            )?;
            t.close_loop()?;
        }
        assert_eq!((t.loop_verifications(), t.loop_closures().len()), (1, 1));
        assert_eq!(t.loop_closures()[0].matched_keyframe, 0);
        Ok(())
    }

    /// Optimised on its own thread, a loop's correction is applied at the keyframe it is due,
    /// not before: the graph's keyframes then sit where a correction at once puts them, and
    /// the keyframes made meanwhile keep their place relative to the loop's keyframe. At the
    /// end of the input, `finish` applies a correction not yet due.
    #[test]
    fn a_delayed_correction_is_applied_where_it_is_due_and_carries_the_newer_keyframes()
    -> TestResult {
        let drift = Vector3::new(0.3, 0.0, 0.1);
        let scene = Scene::new(300, 11);
        let poses = |t: &MonoTracker| -> Vec<Isometry3<f64>> {
            t.map.keyframes.iter().map(|k| k.camera_from_map).collect()
        };
        let mut at_once = revisit(&scene, &scene, drift)?;
        at_once.close_loop()?;
        let corrected = poses(&at_once);
        let mut t = revisit(&scene, &scene, drift)?;
        t.config.loop_closure.correction_delay_keyframes = 2;
        let current = t.map.keyframes.len() - 1;
        let before = poses(&t);
        t.close_loop()?;
        assert!(t.loop_closures().is_empty());
        assert_eq!(poses(&t), before, "applied before it was due");
        // Verified on its own thread: the verdict is taken at the next keyframe.
        assert_eq!(t.loop_verifications(), 0);
        let mut added = Vec::new();
        for step in 1..=2 {
            let pose = before[current] * Isometry3::translation(0.05 * step as f64, 0.0, 0.0);
            added.push(pose);
            add_keyframe(
                &mut t,
                &Scene::new(100, 20 + step as u64),
                &mut Vec::new(),
                pose,
                (current + step + 1) as f64,
            )?;
            t.close_loop()?;
            assert_eq!(t.loop_verifications(), 1);
            assert_eq!(
                t.loop_closures().len(),
                usize::from(step == 2),
                "keyframe {step}"
            );
        }
        let after = poses(&t);
        for k in 0..=current {
            let apart = (after[k].inverse() * corrected[k])
                .translation
                .vector
                .norm();
            assert!(
                apart < 1e-9,
                "keyframe {k}: {apart} m from the correction at once"
            );
        }
        for (k, pose) in added.iter().enumerate().map(|(i, p)| (current + 1 + i, p)) {
            let was = before[current] * pose.inverse();
            let is = after[current] * after[k].inverse();
            let apart = (was.inverse() * is).translation.vector.norm();
            assert!(apart < 1e-9, "keyframe {k} left behind by {apart} m");
        }
        assert!(
            (after[current].translation.vector - before[current].translation.vector).norm() > 0.1
        );
        // Not yet due when the input ends: the tracker's `finish` applies it.
        let mut ended = revisit(&scene, &scene, drift)?;
        ended.config.loop_closure.correction_delay_keyframes = 5;
        ended.close_loop()?;
        assert!(ended.loop_closures().is_empty());
        uw_core::Tracker::finish(&mut ended);
        assert_eq!(ended.loop_closures().len(), 1);
        assert_eq!(poses(&ended), corrected);
        Ok(())
    }

    #[test]
    fn a_streak_grows_at_the_same_place_and_breaks_elsewhere_or_after_a_pause() {
        let mut streaks = CandidateStreaks::default();
        assert_eq!(streaks.update(40, &[3, 20]), [1, 1]);
        // 5 is within SAME_PLACE_KEYFRAMES of 3; 30 is nowhere near 20.
        assert_eq!(streaks.update(41, &[5, 30]), [2, 1]);
        assert_eq!(streaks.update(42, &[1, 6, 31]), [3, 3, 2]);
        // Keyframe 43 did not look (a cooldown): every streak starts again.
        assert_eq!(streaks.update(44, &[6]), [1]);
        assert_eq!(streaks.update(45, &[]), Vec::<usize>::new());
        assert_eq!(streaks.update(46, &[6]), [1]);
    }

    #[test]
    fn refusals_in_a_row_wait_twice_as_long_up_to_the_closure_cooldown() {
        let waits: Vec<usize> =
            std::iter::successors(Some(0), |&w| Some(next_refusal_wait(w, 10, 60)))
                .skip(1)
                .take(6)
                .collect();
        assert_eq!(waits, [10, 20, 40, 60, 60, 60]);
        assert_eq!(next_refusal_wait(0, 0, 60), 0);
        assert_eq!(next_refusal_wait(usize::MAX, 10, usize::MAX), usize::MAX);
        assert_eq!(next_refusal_wait(0, 80, 60), 80);
    }

    #[test]
    fn a_wild_step_is_refused_not_taken() -> TestResult {
        let s = sim(1.0, 2.0, 0.3, 1.5);
        let mut d = Vector7::zeros();
        d[6] = -800.0; // exp(-800) is 0.0 in f64: a similarity nalgebra would panic on.
        assert!(stepped(&s, &d).is_none());
        d[6] = f64::NAN;
        assert!(stepped(&s, &d).is_none());
        d[6] = 0.5;
        let taken = stepped(&s, &d).ok_or("a modest step refused")?;
        assert!((taken.scaling() - 1.5 * 0.5f64.exp()).abs() < 1e-12);
        // Two edges that each ask for a scale of 1e-300: the undamped step takes node 2's
        // log-scale to -1382, whose exp is 0.0. Optimised without a panic, to finite poses.
        let tiny = Similarity3::from_scaling(1e-300);
        let mut nodes = vec![Similarity3::identity(); 3];
        let edges = [
            GraphEdge {
                i: 0,
                j: 1,
                measured: tiny,
            },
            GraphEdge {
                i: 1,
                j: 2,
                measured: tiny,
            },
        ];
        let final_cost = optimise_pose_graph(&mut nodes, &edges, 20, GraphScale::Free);
        assert!(final_cost.is_finite());
        assert!(
            nodes.iter().all(|n| n.scaling() > 0.0
                && n.isometry.translation.vector.iter().all(|v| v.is_finite()))
        );
        Ok(())
    }

    #[test]
    fn a_culled_keyframe_is_corrected_with_the_live_one_before_it() -> TestResult {
        let drift = Vector3::new(0.3, 0.0, 0.1);
        let scene = Scene::new(300, 11);
        let mut t = revisit(&scene, &scene, drift)?;
        let current = t.map.keyframes.len() - 1;
        let culled: Vec<usize> = (2..current - 1).step_by(2).collect();
        for &k in &culled {
            t.map.keyframes[k].culled = true;
        }
        let before: Vec<Isometry3<f64>> =
            t.map.keyframes.iter().map(|k| k.camera_from_map).collect();
        t.close_loop()?;
        assert_eq!(t.loop_closures().len(), 1);
        let correction = |k: usize| t.map.keyframes[k].camera_from_map.inverse() * before[k];
        for &k in &culled {
            // Its correction is its predecessor's (up to the similarity's scale, which a
            // keyframe's rigid pose does not keep); the identity would mean it was left behind.
            let (ours, theirs) = (correction(k), correction(k - 1));
            let size = theirs.translation.vector.norm();
            let apart = (ours.inverse() * theirs).translation.vector.norm();
            assert!(size > 1e-3, "keyframe {k} not corrected");
            assert!(
                apart < 1e-3 * size,
                "keyframe {k}: {apart} m from its predecessor's"
            );
        }
        let error = t.map.keyframes[current]
            .camera_from_map
            .translation
            .vector
            .norm();
        assert!(error < 0.1 * drift.norm(), "{error}");
        Ok(())
    }

    #[test]
    fn a_place_never_seen_is_not_a_loop() -> TestResult {
        let (start, elsewhere) = (Scene::new(300, 11), Scene::new(300, 12));
        let mut t = revisit(&start, &elsewhere, Vector3::new(0.3, 0.0, 0.1))?;
        let current = t.map.keyframes.len() - 1;
        let query = t.loop_query(current, &[(0, 1.0)]).ok_or("no vocabulary")?;
        assert!(query.verdict()?.found.is_none());
        t.close_loop()?;
        assert!(t.loop_closures().is_empty());
        Ok(())
    }
}
