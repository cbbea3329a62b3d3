//! Frame tracking (ORB-SLAM3's Tracking, less its state machine, which is
//! [`MonoTracker`]'s `step`): constant-velocity prediction, a guided projection search of the
//! local map (recently seen points) in a window around each projection, PnP with RANSAC seeded
//! by the prediction and Levenberg-Marquardt refinement on the inliers, then a second, tighter
//! search. A failed search falls back to relocalisation: global matching against every map
//! descriptor and PnP without a prior.
//!
//! The pose covariance is the inverse of the Gauss-Newton information of the inliers'
//! reprojection errors (1 px noise), in the `[δt_world, δθ_world]` convention of uw-core,
//! here for `map_from_camera`.

use std::collections::HashSet;

use nalgebra::{Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3};
use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Point3f, TermCriteria, Vector};
use opencv::prelude::*;
use uw_core::{CameraIntrinsics, Detection};

use crate::SlamError;
use crate::convert::{camera_matrix, cv_from_isometry, isometry_from_cv};
use crate::features::{
    Descriptor, Features, GUIDED_MATCH_RATIO, MATCH_RATIO, best_match, match_mutual,
};
use crate::map::{class_at, project};
use crate::tracker::{Links, MonoTracker};
use crate::vocabulary::Vocabulary;

/// Side of the cells that bucket features for the window search, pixels.
const SEARCH_CELL_PX: f32 = 32.0;
/// Keyframes, best bag-of-words scores first, whose points a relocalisation matches.
const RELOCALISATION_CANDIDATES: usize = 5;
/// Intervals within this fraction of the motion model's own count as the same rate.
const RATE_JITTER: f64 = 0.05;
/// The motion model is stretched over at most this many of its own intervals.
const MAX_MOTION_EXTRAPOLATION: f64 = 3.0;
/// Fewest correspondences PnP is tried on.
const MIN_PNP_PAIRS: usize = 6;
/// PnP RANSAC: iterations, confidence, and the reprojection distance of an inlier, pixels (the
/// same distance counts the inliers after refinement).
const PNP_ITERATIONS: i32 = 200;
const PNP_CONFIDENCE: f64 = 0.999;
pub(crate) const PNP_INLIER_PX: f64 = 3.0;
/// Levenberg-Marquardt refinement of a PnP pose: iterations and step size to stop at.
const PNP_REFINE_ITERATIONS: i32 = 20;
const PNP_REFINE_EPS: f64 = 1e-9;
/// A fitted pose that explains fewer than this share of the RANSAC inliers it was fitted to
/// has run away from them.
const MIN_KEPT_INLIER_SHARE: f64 = 0.5;
/// Step of the numerical Jacobian of the covariance, metres and radians.
const JACOBIAN_STEP: f64 = 1e-6;
/// Covariance scale reported when the information matrix is singular: unknown.
pub(crate) const UNKNOWN_COVARIANCE: f64 = 1e6;

/// A solved pose and its inlier `(map point, feature)` pairs.
pub(crate) type PoseFix = (Isometry3<f64>, Vec<(usize, usize)>);

/// OpenCV's PnP asserts on degenerate input (coincident points, a homography of zero norm
/// in its planar branch: `fabs(sc) > DBL_EPSILON`), which a long mission met once in 12,769
/// frames: such a frame is not posed, and the mission goes on. Other OpenCV errors stay errors.
fn degenerate_as_none<T>(result: opencv::Result<T>) -> Result<Option<T>, SlamError> {
    match result {
        Ok(value) => Ok(Some(value)),
        Err(e) if e.code == core::StsAssert => Ok(None),
        Err(e) => Err(e.into()),
    }
}

impl MonoTracker {
    /// Map points seen recently and their projections under `pose`, matched to features within
    /// `radius`; one feature per point and point per feature (the closest descriptor wins).
    pub(crate) fn search_local_map(
        &self,
        features: &Features,
        pose: &Isometry3<f64>,
        radius: f32,
    ) -> Vec<(usize, usize)> {
        let (w, h) = (
            self.intrinsics.width_px as f64,
            self.intrinsics.height_px as f64,
        );
        // A coarse grid over the features for the window search.
        let gw = (w as f32 / SEARCH_CELL_PX).ceil() as usize + 1;
        let gh = (h as f32 / SEARCH_CELL_PX).ceil() as usize + 1;
        let mut grid: Vec<Vec<usize>> = vec![Vec::new(); gw * gh];
        for (k, &(x, y)) in features.points.iter().enumerate() {
            let (cx, cy) = (
                ((x / SEARCH_CELL_PX) as usize).min(gw - 1),
                ((y / SEARCH_CELL_PX) as usize).min(gh - 1),
            );
            grid[cy * gw + cx].push(k);
        }
        let mut best_for_feature: Vec<Option<(usize, u32)>> = vec![None; features.len()];
        for index in self
            .map
            .local_points(self.frame_index, self.config.local_map_frames)
        {
            let point = &self.map.points[index];
            let Some(q) = project(&self.intrinsics, pose, &point.position) else {
                continue;
            };
            let (u, v) = (q.x, q.y);
            if u < 0.0 || v < 0.0 || u >= w || v >= h {
                continue;
            }
            let (u, v) = (u as f32, v as f32);
            let (x0, x1) = (
                ((u - radius).max(0.0) / SEARCH_CELL_PX) as usize,
                (((u + radius) / SEARCH_CELL_PX) as usize).min(gw - 1),
            );
            let (y0, y1) = (
                ((v - radius).max(0.0) / SEARCH_CELL_PX) as usize,
                (((v + radius) / SEARCH_CELL_PX) as usize).min(gh - 1),
            );
            let candidates = (y0..=y1)
                .flat_map(|cy| (x0..=x1).map(move |cx| cy * gw + cx))
                .flat_map(|c| grid[c].iter().copied())
                .filter(|&k| {
                    let (x, y) = features.points[k];
                    (x - u).hypot(y - v) <= radius
                });
            if let Some((k, d)) = best_match(
                &point.descriptor,
                &features.descriptors,
                candidates,
                self.config.max_descriptor_distance,
                GUIDED_MATCH_RATIO,
            ) && best_for_feature[k].is_none_or(|(_, old)| d < old)
            {
                best_for_feature[k] = Some((index, d));
            }
        }
        best_for_feature
            .iter()
            .enumerate()
            .filter_map(|(k, m)| m.map(|(p, _)| (p, k)))
            .collect()
    }

    /// PnP on `(map point, feature)` pairs of this map ([`solve_pose`]).
    pub(crate) fn solve_pose(
        &self,
        features: &Features,
        pairs: &[(usize, usize)],
        guess: Option<&Isometry3<f64>>,
        repair: Repair,
    ) -> Result<Option<PoseFix>, SlamError> {
        solve_pose(&self.intrinsics, features, pairs, guess, repair, |p| {
            self.map.points[p].position
        })
    }

    /// The `(map point, feature)` pairs of this map within [`PNP_INLIER_PX`] of their
    /// projection from `pose` ([`inliers_of`]).
    pub(crate) fn inliers_of(
        &self,
        features: &Features,
        pose: &Isometry3<f64>,
        pairs: &[(usize, usize)],
    ) -> Vec<(usize, usize)> {
        inliers_of(&self.intrinsics, features, pose, pairs, |p| {
            self.map.points[p].position
        })
    }

    pub(crate) fn track_frame(
        &mut self,
        features: &Features,
        followed: &[(usize, usize)],
        motion: &Isometry3<f64>,
        repair: Repair,
    ) -> Result<Option<PoseFix>, SlamError> {
        self.track_from(features, followed, motion * self.camera_from_map, repair)
    }

    /// [`Self::track_frame`] from a predicted pose: the local map searched around its
    /// projection (and flow's pairs), PnP, then a tight search with the refined pose.
    pub(crate) fn track_from(
        &self,
        features: &Features,
        followed: &[(usize, usize)],
        predicted: Isometry3<f64>,
        repair: Repair,
    ) -> Result<Option<PoseFix>, SlamError> {
        // The points optical flow followed first: flow finds the right tile corner where a
        // window search around the prediction finds its neighbours too.
        let mut pairs = followed.to_vec();
        if pairs.len() < 3 * self.config.min_inliers {
            pairs = self.search_local_map(features, &predicted, self.config.search_radius_px);
        }
        if pairs.len() < 3 * self.config.min_inliers {
            pairs = self.search_local_map(features, &predicted, self.config.search_radius_px * 3.0);
        }
        let Some((pose, _)) = self.solve_pose(features, &pairs, Some(&predicted), repair)? else {
            return Ok(None);
        };
        // Second pass: a tight search with the refined pose finds the points the prediction
        // missed.
        let mut pairs = self.search_local_map(features, &pose, self.config.search_radius_px / 3.0);
        // Flow's pairs that the refined pose confirms stay, where the search found nothing for
        // their point or feature: on repetitive texture its window holds the wrong twin too.
        let mut point_taken: HashSet<usize> = pairs.iter().map(|&(p, _)| p).collect();
        let mut feature_taken: HashSet<usize> = pairs.iter().map(|&(_, k)| k).collect();
        for (p, k) in self.inliers_of(features, &pose, followed) {
            if !point_taken.contains(&p) && !feature_taken.contains(&k) {
                point_taken.insert(p);
                feature_taken.insert(k);
                pairs.push((p, k));
            }
        }
        let Some((pose, _)) = self.solve_pose(features, &pairs, Some(&pose), repair)? else {
            return Ok(None);
        };
        let inliers = self.inliers_of(features, &pose, &pairs);
        Ok((inliers.len() >= self.config.min_inliers).then_some((pose, inliers)))
    }

    /// The constant-velocity model over `interval_s`: the last frame-to-frame motion, scaled
    /// (rotation angle and translation alike) by how much longer or shorter this interval is
    /// than the one it was measured over. Cameras that log at a low rate skip frames: a 2 s gap
    /// after 1 s steps is twice the motion.
    pub(crate) fn predicted_motion(&self, interval_s: Option<f64>) -> Isometry3<f64> {
        let Some(ratio) = self.motion_ratio(interval_s) else {
            return self.velocity;
        };
        let ratio = ratio.min(MAX_MOTION_EXTRAPOLATION);
        Isometry3::from_parts(
            Translation3::from(self.velocity.translation.vector * ratio),
            self.velocity.rotation.powf(ratio),
        )
    }

    /// After an interval unlike the motion model's own (a low-rate camera's gap), the motion
    /// whose prediction tracks the frame with the most inliers, with the frame's features from
    /// it: the model stretched over the interval, the model's own step, or none. A gap need
    /// not be motion (the vehicle slowed or stopped), and on repetitive texture a prediction a
    /// tile off is followed onto the neighbouring tile (`docs/results.md`, SUBVO, session 32).
    pub(crate) fn likeliest_gap_motion(
        &mut self,
        grey: &Mat,
        mask: &Mat,
        (features, links): (Features, Links),
        stretched: Isometry3<f64>,
    ) -> Result<(Features, Links, Isometry3<f64>), SlamError> {
        let mut candidates = vec![(features, links, stretched)];
        for motion in [self.velocity, Isometry3::identity()] {
            // Without flow the features do not depend on the motion.
            let (features, links) = if self.flow_on {
                self.features_of(grey, mask, &motion)?
            } else {
                (candidates[0].0.clone(), candidates[0].1.clone())
            };
            candidates.push((features, links, motion));
        }
        let best = self.likeliest_motion(&candidates)?;
        Ok(candidates.swap_remove(best))
    }

    /// The index of the `(features, links, motion)` whose prediction tracks the most inliers;
    /// the first of equals.
    pub(crate) fn likeliest_motion(
        &self,
        candidates: &[(Features, Links, Isometry3<f64>)],
    ) -> Result<usize, SlamError> {
        let mut best: Option<(usize, usize)> = None;
        for (index, (features, links, motion)) in candidates.iter().enumerate() {
            let predicted = motion * self.camera_from_map;
            let inliers = self
                .track_from(features, &links.points, predicted, Repair::Never)?
                .map_or(0, |(_, inliers)| inliers.len());
            if best.is_none_or(|(_, most)| inliers > most) {
                best = Some((index, inliers));
            }
        }
        Ok(best.map_or(0, |(index, _)| index))
    }

    /// How much longer or shorter `interval_s` is than the motion model's own interval, where
    /// that is more than a steady frame rate's jitter; `None` where the model applies as it is.
    fn motion_ratio(&self, interval_s: Option<f64>) -> Option<f64> {
        let ratio = match (interval_s, self.velocity_interval_s) {
            (Some(now), Some(then)) if then > 0.0 => now / then,
            _ => return None,
        };
        ((ratio - 1.0).abs() > RATE_JITTER).then_some(ratio)
    }

    /// Whether the prediction over `interval_s` scales the motion model (a longer or shorter
    /// interval than the one it was measured over).
    pub(crate) fn motion_is_stretched(&self, interval_s: Option<f64>) -> bool {
        self.motion_ratio(interval_s).is_some()
    }

    /// The live points a relocalisation matches: those of the [`RELOCALISATION_CANDIDATES`]
    /// keyframes whose bag of words scores best against the frame's (ORB-SLAM's keyframe
    /// database), or every live point without a vocabulary. Matching every point made a lost
    /// frame cost O(map): two thirds of a soak's time by minute 8, the median frame 42 -> 180 ms.
    fn relocalisation_points(&self, features: &Features) -> Vec<usize> {
        let every = || {
            (0..self.map.points.len())
                .filter(|&p| self.map.points[p].alive)
                .collect()
        };
        if self.vocabulary.is_none() {
            return every();
        }
        let bow = self.bow_of(features);
        let mut scored: Vec<(usize, f32)> = self
            .map
            .keyframes
            .iter()
            .enumerate()
            .filter(|(_, k)| !k.culled)
            .map(|(j, k)| (j, Vocabulary::score(&bow, &k.bow)))
            .filter(|&(_, score)| score > 0.0)
            .collect();
        scored.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let mut seen = HashSet::new();
        let points: Vec<usize> = scored
            .iter()
            .take(RELOCALISATION_CANDIDATES)
            .flat_map(|&(j, _)| self.map.keyframes[j].point_of.iter().flatten().copied())
            .filter(|&p| self.map.points[p].alive && seen.insert(p))
            .collect();
        if points.is_empty() { every() } else { points }
    }

    pub(crate) fn relocalise(&mut self, features: &Features) -> Result<Option<PoseFix>, SlamError> {
        let alive = self.relocalisation_points(features);
        let descriptors: Vec<Descriptor> = alive
            .iter()
            .map(|&p| self.map.points[p].descriptor)
            .collect();
        let matches = match_mutual(
            &features.descriptors,
            &descriptors,
            self.config.max_descriptor_distance,
            MATCH_RATIO,
        );
        let pairs: Vec<(usize, usize)> = matches.iter().map(|&(k, p)| (alive[p], k)).collect();
        let Some((pose, _)) = self.solve_pose(features, &pairs, None, Repair::Never)? else {
            return Ok(None);
        };
        let inliers = self.inliers_of(features, &pose, &pairs);
        Ok((inliers.len() >= 2 * self.config.min_inliers).then_some((pose, inliers)))
    }

    /// Gauss-Newton information of the reprojection errors of `inliers` (1 px), inverted, in
    /// uw-core's `[δt_world, δθ_world]` convention for `map_from_camera`.
    pub(crate) fn covariance(
        &self,
        pose: &Isometry3<f64>,
        inliers: &[(usize, usize)],
    ) -> Matrix6<f64> {
        let map_from_camera = pose.inverse();
        let mut information = Matrix6::zeros();
        const H: f64 = JACOBIAN_STEP;
        for &(p, _) in inliers {
            let point = self.map.points[p].position;
            let base = project(&self.intrinsics, pose, &point);
            let Some(q0) = base else { continue };
            let mut jac = nalgebra::Matrix2x6::zeros();
            for axis in 0..6 {
                let mut delta = Vector3::zeros();
                delta[axis % 3] = H;
                let perturbed = if axis < 3 {
                    Isometry3::from_parts(
                        Translation3::from(map_from_camera.translation.vector + delta),
                        map_from_camera.rotation,
                    )
                } else {
                    Isometry3::from_parts(
                        map_from_camera.translation,
                        UnitQuaternion::from_scaled_axis(delta) * map_from_camera.rotation,
                    )
                };
                if let Some(q) = project(&self.intrinsics, &perturbed.inverse(), &point) {
                    jac[(0, axis)] = (q.x - q0.x) / H;
                    jac[(1, axis)] = (q.y - q0.y) / H;
                }
            }
            information += jac.transpose() * jac;
        }
        information.try_inverse().map_or_else(
            || Matrix6::identity() * UNKNOWN_COVARIANCE,
            |c| (c + c.transpose()) / 2.0,
        )
    }

    pub(crate) fn observe(
        &mut self,
        inliers: &[(usize, usize)],
        features: &Features,
        detections: &[Detection],
    ) {
        for &(p, k) in inliers {
            self.map.saw(p, self.frame_index);
            let point = &mut self.map.points[p];
            point.observations += 1;
            if let Some(d) = class_at(detections, features.points[k]) {
                let c = usize::from(d.class_id.0);
                if point.class_votes.len() <= c {
                    point.class_votes.resize(c + 1, 0);
                }
                point.class_votes[c] += 1;
                point.priority = point.priority.max(d.cleaning_priority);
            }
        }
    }
}

/// OpenCV's point lists for `(map point, feature)` pairs, the points placed by `position_of`.
fn correspondences(
    features: &Features,
    pairs: &[(usize, usize)],
    position_of: &impl Fn(usize) -> Point3<f64>,
) -> (Vector<Point3f>, Vector<Point2f>) {
    let object = pairs
        .iter()
        .map(|&(p, _)| {
            let q = position_of(p);
            Point3f::new(q.x as f32, q.y as f32, q.z as f32)
        })
        .collect();
    let image = pairs
        .iter()
        .map(|&(_, k)| Point2f::new(features.points[k].0, features.points[k].1))
        .collect();
    (object, image)
}

/// Whether [`solve_pose`] repairs a RANSAC fit that ran away from its own consensus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Repair {
    /// The fit as OpenCV returns it.
    Never,
    /// A guessed fit that keeps under [`MIN_KEPT_INLIER_SHARE`] of its consensus is solved
    /// again from the consensus alone (and refused if that keeps as few).
    RunAway,
}

/// PnP on `(map point, feature)` pairs, the points placed by `position_of` (a map's, or a
/// snapshot's on another thread); RANSAC seeded by `guess` when given, then LM on the
/// inliers. Returns the pose and the inlier pairs.
pub(crate) fn solve_pose(
    intrinsics: &CameraIntrinsics,
    features: &Features,
    pairs: &[(usize, usize)],
    guess: Option<&Isometry3<f64>>,
    repair: Repair,
    position_of: impl Fn(usize) -> Point3<f64>,
) -> Result<Option<PoseFix>, SlamError> {
    if pairs.len() < MIN_PNP_PAIRS {
        return Ok(None);
    }
    let (object, image) = correspondences(features, pairs, &position_of);
    let k = camera_matrix(intrinsics)?;
    let (mut rvec, mut tvec) = match guess {
        Some(g) => cv_from_isometry(g)?,
        None => (Mat::default(), Mat::default()),
    };
    let mut inliers = Mat::default();
    let found = degenerate_as_none(calib3d::solve_pnp_ransac(
        &object,
        &image,
        &k,
        &core::no_array(),
        &mut rvec,
        &mut tvec,
        guess.is_some(),
        PNP_ITERATIONS,
        PNP_INLIER_PX as f32,
        PNP_CONFIDENCE,
        &mut inliers,
        calib3d::SOLVEPNP_ITERATIVE,
    ))?;
    if found != Some(true) || inliers.rows() < MIN_PNP_PAIRS as i32 {
        return Ok(None);
    }
    let inlier_pairs: Vec<(usize, usize)> = (0..inliers.rows())
        .filter_map(|r| {
            inliers
                .at::<i32>(r)
                .ok()
                .and_then(|&i| pairs.get(i as usize).copied())
        })
        .collect();
    let (object_in, image_in) = correspondences(features, &inlier_pairs, &position_of);
    if refine_lm(&object_in, &image_in, &k, &mut rvec, &mut tvec)?.is_none() {
        return Ok(None);
    }
    let pose = isometry_from_cv(&rvec, &tvec)?;
    let keeps_consensus = |pose: &Isometry3<f64>| {
        inliers_of(intrinsics, features, pose, &inlier_pairs, &position_of).len() as f64
            >= MIN_KEPT_INLIER_SHARE * inlier_pairs.len() as f64
    };
    if repair == Repair::Never || guess.is_none() || keeps_consensus(&pose) {
        return Ok(Some((pose, inlier_pairs)));
    }
    // OpenCV 4.6's RANSAC with a guess fits its consensus from the pose of its last random
    // sample (its callback writes each sample's pose into the caller's vectors), and that fit
    // can settle far from the consensus (281 inliers, 1 kept, in a long survey). The
    // consensus itself is sound.
    Ok(fit_consensus(&object_in, &image_in, &k)?
        .filter(|pose| keeps_consensus(pose))
        .map(|pose| (pose, inlier_pairs)))
}

/// The pose that sees `object` at `image`, from no start: SQPnP (globally optimal), then
/// Levenberg-Marquardt; `None` on degenerate input.
fn fit_consensus(
    object: &Vector<Point3f>,
    image: &Vector<Point2f>,
    k: &Mat,
) -> Result<Option<Isometry3<f64>>, SlamError> {
    let (mut rvec, mut tvec) = (Mat::default(), Mat::default());
    let solved = degenerate_as_none(calib3d::solve_pnp(
        object,
        image,
        k,
        &core::no_array(),
        &mut rvec,
        &mut tvec,
        false,
        calib3d::SOLVEPNP_SQPNP,
    ))?;
    if solved != Some(true) || refine_lm(object, image, k, &mut rvec, &mut tvec)?.is_none() {
        return Ok(None);
    }
    Ok(Some(isometry_from_cv(&rvec, &tvec)?))
}

/// Levenberg-Marquardt on the reprojection error of `object` seen at `image`, from and into
/// `rvec`, `tvec`; `None` on degenerate input.
fn refine_lm(
    object: &Vector<Point3f>,
    image: &Vector<Point2f>,
    k: &Mat,
    rvec: &mut Mat,
    tvec: &mut Mat,
) -> Result<Option<()>, SlamError> {
    let criteria = TermCriteria::new(
        core::TermCriteria_COUNT + core::TermCriteria_EPS,
        PNP_REFINE_ITERATIONS,
        PNP_REFINE_EPS,
    )?;
    Ok(degenerate_as_none(calib3d::solve_pnp_refine_lm(
        object,
        image,
        k,
        &core::no_array(),
        rvec,
        tvec,
        criteria,
    ))?
    .map(|_| ()))
}

/// The `(map point, feature)` pairs within [`PNP_INLIER_PX`] of their projection from `pose`,
/// the points placed by `position_of`.
pub(crate) fn inliers_of(
    intrinsics: &CameraIntrinsics,
    features: &Features,
    pose: &Isometry3<f64>,
    pairs: &[(usize, usize)],
    position_of: impl Fn(usize) -> Point3<f64>,
) -> Vec<(usize, usize)> {
    pairs
        .iter()
        .copied()
        .filter(|&(p, k)| {
            project(intrinsics, pose, &position_of(p)).is_some_and(|q| {
                let (x, y) = features.points[k];
                (q.x - f64::from(x)).hypot(q.y - f64::from(y)) <= PNP_INLIER_PX
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use proptest::prelude::*;

    use super::*;
    use crate::test_scene::{Scene, TestResult, add_keyframe, intrinsics, tracker};
    use crate::tracker::State;

    /// A tracker whose map holds `scene` at its true positions, seen by a keyframe at the
    /// origin, tracking from there.
    fn mapped(scene: &Scene) -> Result<MonoTracker, Box<dyn std::error::Error>> {
        let mut t = tracker(false)?;
        add_keyframe(&mut t, scene, &mut Vec::new(), Isometry3::identity(), 0.0)?;
        t.state = State::Tracking;
        Ok(t)
    }

    #[test]
    fn a_frame_near_the_prediction_is_tracked_to_its_true_pose() -> TestResult {
        let scene = Scene::new(300, 5);
        let mut t = mapped(&scene)?;
        let truth = Isometry3::new(
            Vector3::new(0.05, -0.02, -0.1),
            Vector3::new(0.0, 0.01, 0.0),
        );
        let (features, _) = scene.seen_from(&truth);
        let (pose, inliers) = t
            .track_frame(&features, &[], &Isometry3::identity(), Repair::Never)?
            .ok_or("not tracked")?;
        assert!((pose.translation.vector - truth.translation.vector).norm() < 1e-4);
        assert!(pose.rotation.angle_to(&truth.rotation) < 1e-5);
        assert_eq!(inliers.len(), features.len());
        // The covariance is symmetric, positive and small with hundreds of exact inliers.
        let covariance = t.covariance(&pose, &inliers);
        assert!((covariance - covariance.transpose()).norm() < 1e-12);
        assert!((0..6).all(|i| covariance[(i, i)] > 0.0 && covariance[(i, i)] < 1e-3));
        Ok(())
    }

    #[test]
    fn after_a_gap_the_motion_the_frame_shows_is_kept() -> TestResult {
        let scene = Scene::new(300, 8);
        let mut t = mapped(&scene)?;
        // The camera steps 1 m to its right per interval; the frame after a gap of three
        // intervals is seen from three steps on, from one, or from where the camera stopped.
        // A step's error moves the points 60-125 px, past the widest search window, so only
        // the right prediction finds them (descriptors are unique here, so any found are right).
        let step = Isometry3::translation(-1.0, 0.0, 0.0);
        let stretched = Isometry3::translation(-3.0, 0.0, 0.0);
        t.velocity = step;
        let motions = [stretched, step, Isometry3::identity()];
        for (expected, truth) in motions.iter().enumerate() {
            let (features, _) = scene.seen_from(truth);
            let candidates: Vec<_> = motions
                .iter()
                .map(|&m| (features.clone(), Links::default(), m))
                .collect();
            assert_eq!(t.likeliest_motion(&candidates)?, expected);
        }
        // Equals keep the first: the stretched model, as without the other predictions.
        let (features, _) = scene.seen_from(&Isometry3::identity());
        let same = vec![(features, Links::default(), Isometry3::identity()); 2];
        assert_eq!(t.likeliest_motion(&same)?, 0);
        Ok(())
    }

    #[test]
    fn relocalisation_needs_no_prior_and_refuses_a_strange_place() -> TestResult {
        let scene = Scene::new(300, 6);
        let mut t = mapped(&scene)?;
        // Far from the prediction (the identity): a guided search would miss it.
        let truth = Isometry3::new(Vector3::new(0.6, 0.1, 0.8), Vector3::new(0.0, 0.15, 0.05));
        let (features, _) = scene.seen_from(&truth);
        let (pose, _) = t.relocalise(&features)?.ok_or("not relocalised")?;
        assert!((pose.translation.vector - truth.translation.vector).norm() < 1e-4);
        let (elsewhere, _) = Scene::new(300, 7).seen_from(&truth);
        assert!(t.relocalise(&elsewhere)?.is_none());
        assert!(
            t.track_frame(&elsewhere, &[], &Isometry3::identity(), Repair::Never)?
                .is_none()
        );
        Ok(())
    }

    #[test]
    fn with_a_vocabulary_relocalisation_matches_the_best_keyframes_points_only() -> TestResult {
        let here = Scene::new(300, 6);
        let mut t = tracker(true)?;
        let mut index = Vec::new();
        add_keyframe(&mut t, &here, &mut index, Isometry3::identity(), 0.0)?;
        // More unrelated places than candidates are matched.
        for k in 0..2 * RELOCALISATION_CANDIDATES {
            let elsewhere = Scene::new(300, 100 + k as u64);
            add_keyframe(
                &mut t,
                &elsewhere,
                &mut Vec::new(),
                Isometry3::identity(),
                1.0 + k as f64,
            )?;
        }
        t.state = State::Tracking;
        let truth = Isometry3::new(Vector3::new(0.6, 0.1, 0.8), Vector3::new(0.0, 0.15, 0.05));
        let (features, _) = here.seen_from(&truth);
        let candidates = t.relocalisation_points(&features);
        let ours: HashSet<usize> = index.iter().flatten().copied().collect();
        assert!(
            ours.iter().all(|p| candidates.contains(p)),
            "the place's own points"
        );
        assert!(candidates.len() < t.map.alive_points(), "not every point");
        let (pose, _) = t.relocalise(&features)?.ok_or("not relocalised")?;
        assert!((pose.translation.vector - truth.translation.vector).norm() < 1e-4);
        Ok(())
    }

    #[test]
    fn pnp_keeps_the_pose_with_a_third_of_the_pairs_wrong() -> TestResult {
        let scene = Scene::new(300, 8);
        let t = mapped(&scene)?;
        assert_eq!(
            t.map.points.len(),
            scene.points.len(),
            "every point seen from the origin"
        );
        let truth = Isometry3::new(Vector3::new(0.1, 0.0, -0.2), Vector3::new(0.02, 0.0, 0.0));
        let (features, seen) = scene.seen_from(&truth);
        // Map point p is scene point p (one keyframe added them in order of sight).
        let mut pairs: Vec<(usize, usize)> = (0..features.len()).map(|k| (seen[k], k)).collect();
        let n = pairs.len();
        for k in (0..n).step_by(3) {
            pairs[k].0 = seen[(k + n / 2) % n];
        }
        let (pose, inliers) = t
            .solve_pose(&features, &pairs, None, Repair::Never)?
            .ok_or("no pose")?;
        assert!((pose.translation.vector - truth.translation.vector).norm() < 1e-4);
        assert!(inliers.len() >= n - n.div_ceil(3));
        assert_eq!(t.inliers_of(&features, &pose, &pairs).len(), inliers.len());
        Ok(())
    }

    #[test]
    fn a_consensus_is_fitted_without_a_start() -> TestResult {
        let scene = Scene::new(200, 9);
        let truth = Isometry3::new(Vector3::new(0.3, -0.1, 0.5), Vector3::new(0.05, -0.2, 0.1));
        let (features, seen) = scene.seen_from(&truth);
        let pairs: Vec<(usize, usize)> = (0..features.len()).map(|k| (seen[k], k)).collect();
        let (object, image) = correspondences(&features, &pairs, &|p| scene.points[p]);
        let pose =
            fit_consensus(&object, &image, &camera_matrix(&intrinsics())?)?.ok_or("no pose")?;
        assert!((pose.translation.vector - truth.translation.vector).norm() < 1e-4);
        assert!(pose.rotation.angle_to(&truth.rotation) < 1e-5);
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Whatever the guess and however many pairs are wrong, a repaired fit is refused
        /// rather than returned away from its own consensus.
        #[test]
        fn a_repaired_pose_keeps_its_consensus(
            seed in 0u64..1_000,
            wrong_every in 2usize..8,
            guess_m in prop::array::uniform3(-2.0f64..2.0),
            guess_rad in prop::array::uniform3(-1.5f64..1.5),
        ) {
            let scene = Scene::new(150, seed);
            let truth = Isometry3::new(Vector3::new(0.1, 0.0, -0.2), Vector3::new(0.0, 0.05, 0.0));
            let (features, seen) = scene.seen_from(&truth);
            let n = features.len();
            let mut pairs: Vec<(usize, usize)> = (0..n).map(|k| (seen[k], k)).collect();
            for k in (0..n).step_by(wrong_every) {
                pairs[k].0 = seen[(k + n / 2) % n];
            }
            let guess = Isometry3::new(Vector3::from(guess_m), Vector3::from(guess_rad)) * truth;
            let fix = solve_pose(&intrinsics(), &features, &pairs, Some(&guess), Repair::RunAway, |p| scene.points[p])
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            if let Some((pose, inliers)) = fix {
                let kept = inliers_of(&intrinsics(), &features, &pose, &inliers, |p| scene.points[p]);
                prop_assert!(kept.len() as f64 >= MIN_KEPT_INLIER_SHARE * inliers.len() as f64,
                    "{} of {} kept", kept.len(), inliers.len());
            }
        }
    }

    #[test]
    fn an_opencv_assertion_in_pnp_is_no_pose_and_other_errors_stay_errors() {
        let assertion = opencv::Error::new(core::StsAssert, "fabs(sc) > DBL_EPSILON");
        assert!(matches!(
            degenerate_as_none::<bool>(Err(assertion)),
            Ok(None)
        ));
        let bad_argument = opencv::Error::new(core::StsBadArg, "a wrong matrix type");
        assert!(degenerate_as_none::<bool>(Err(bad_argument)).is_err());
        assert!(matches!(degenerate_as_none(Ok(true)), Ok(Some(true))));
    }
}
