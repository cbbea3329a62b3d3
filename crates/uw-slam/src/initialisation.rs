//! Initialisation (ORB-SLAM3's TwoViewReconstruction and its stereo start): the first map from
//! two monocular views, or, metric, from one rectified stereo pair.
//!
//! Two views: mutual ORB matches, then the essential matrix and a homography by RANSAC (the
//! homography when it explains a large share of the inliers: a camera looking down at a flat
//! seabed), each candidate motion scored by the points it triangulates. A homography's two
//! solutions that explain nearly as many points are told apart by gravity (the level plane)
//! when the caller gives it, else by the essential matrix's motion. The first camera is the map
//! frame; the median depth 1 sets the (arbitrary) monocular scale.

use nalgebra::{Isometry3, Point3, Translation3, UnitVector3, Vector3};
use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Vector};
use opencv::prelude::*;
use uw_core::{Detection, ImageFrame, StampedMapPose, Timestamp};

use crate::SlamError;
use crate::convert::{camera_matrix, isometry_from_cv};
use crate::features::{Features, MATCH_RATIO, best_match, match_mutual};
use crate::map::Keyframe;
use crate::tracker::{MonoTracker, State};
use crate::tracking::Repair;

/// RANSAC confidence and iterations of the essential matrix, and its inlier distance, pixels.
const ESSENTIAL_CONFIDENCE: f64 = 0.999;
const ESSENTIAL_ITERATIONS: i32 = 1000;
const ESSENTIAL_INLIER_PX: f64 = 1.0;
/// The homography's RANSAC reprojection threshold, pixels.
const HOMOGRAPHY_INLIER_PX: f64 = 1.5;
/// ORB-SLAM's rule: the homography when it explains more than this share of all inliers (its
/// threshold is 0.45 with its own error scales; 0.40 with our RANSAC thresholds). A seabed
/// scene is near-planar, where the essential matrix is ambiguous; KITTI's road scenes stay
/// below (0.38).
const HOMOGRAPHY_SHARE: f64 = 0.40;
/// The best candidate motion wins outright when it triangulates this many times the points
/// of the runner-up.
const CLEAR_WIN_RATIO: f64 = 1.3;
/// Frames after the reference kept to be posed once the map exists (a bounded wait: a long
/// initialisation keeps only the latest).
pub(crate) const MAX_PENDING_FRAMES: usize = 30;

/// How far the monocular initialisation attempts got: the best of each test a second view
/// must pass (matches with the reference, then their median parallax, then the points the
/// chosen geometry triangulates), for saying why a tracker never initialised.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct InitialisationAttempts {
    /// Second views tried.
    pub attempts: usize,
    /// The most matches any had with the reference.
    pub most_matches: usize,
    /// Over attempts with enough matches.
    pub most_parallax_px: f64,
    /// Over attempts with enough parallax; 0 when no geometry was clear.
    pub most_points: usize,
    /// Descriptor-matched attempts with enough matches and parallax that no motion explained
    /// (no model, or too few points): the matches are mostly wrong (the optical-flow fallback
    /// counts them).
    pub incoherent: usize,
}

impl InitialisationAttempts {
    /// The tests and their thresholds, in words.
    pub fn describe(&self, config: &crate::SlamConfig) -> String {
        format!(
            "at most {} matches with the reference (an initialisation needs {}), median \
             parallax at most {:.1} px (needs {}), at most {} points triangulated (needs {})",
            self.most_matches,
            config.init_min_matches,
            self.most_parallax_px,
            config.init_min_parallax_px,
            self.most_points,
            config.init_min_points
        )
    }
}

/// How an initialisation attempt ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AttemptEnd {
    /// The frame became the reference (the first, or the tracker is not initialising).
    NewReference,
    TooFewMatches,
    WaitingForParallax,
    /// Enough matches and parallax, but no motion explains them (no candidate model).
    NoClearGeometry,
    /// Two motions explain the matches about equally (a plane's two solutions).
    Ambiguous,
    /// The chosen motion triangulates too few points.
    TooFewPoints,
    Initialised,
}

/// The first view of a monocular initialisation.
#[derive(Debug, Clone)]
pub(crate) struct InitReference {
    pub(crate) features: Features,
    pub(crate) stamp: Timestamp,
    /// Gravity in its camera frame, when the caller gave it ([`Tracker::observe_gravity`]).
    pub(crate) down_in_camera: Option<UnitVector3<f64>>,
    /// Where each of its features is in the latest frame, followed by optical flow (`None`
    /// once lost).
    pub(crate) tracked: Vec<Option<(f32, f32)>>,
}

impl InitReference {
    /// A frame's features as the reference, each followed from where it is.
    pub(crate) fn at(
        features: &Features,
        stamp: Timestamp,
        down_in_camera: Option<UnitVector3<f64>>,
    ) -> Self {
        Self {
            features: features.clone(),
            stamp,
            down_in_camera,
            tracked: features.points.iter().copied().map(Some).collect(),
        }
    }
}

/// Two unit-baseline motions that agree (rotation within 1 degree, direction within 5).
fn same_motion(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
    a.rotation.angle_to(&b.rotation) < 1f64.to_radians()
        && a.translation
            .vector
            .normalize()
            .dot(&b.translation.vector.normalize())
            > 5f64.to_radians().cos()
}

/// A candidate motion of a monocular initialisation: the second camera's `camera_from_map`
/// (unit baseline), what supports it (RANSAC inliers, then the triangulated points), and for
/// a homography's solutions the plane normal in the reference camera.
#[derive(Debug, Clone)]
pub(crate) struct InitCandidate<T> {
    motion: Isometry3<f64>,
    support: T,
    normal: Option<Vector3<f64>>,
}

/// Of a homography's two physical solutions, the one whose plane is level (normal along
/// gravity), when exactly one is: straight motion over a flat seabed leaves the two
/// indistinguishable by their points, and the false one's normal lies along the motion,
/// nearly horizontal. `None` when neither or both are near level (a wall, a slope seen while
/// descending): the caller falls back to the essential matrix.
fn level_plane_choice<'a, T>(
    two: &'a [InitCandidate<T>],
    down: &UnitVector3<f64>,
) -> Option<&'a InitCandidate<T>> {
    // Within 25 degrees of level, and the other at least 20 degrees further off.
    const LEVEL_DEG: f64 = 25.0;
    const MARGIN_DEG: f64 = 20.0;
    let tilt_deg = |n: &Vector3<f64>| {
        let cos = (n.dot(down) / n.norm().max(1e-12)).abs().min(1.0);
        cos.acos().to_degrees()
    };
    let [a, b] = two else { return None };
    let (ta, tb) = (tilt_deg(a.normal.as_ref()?), tilt_deg(b.normal.as_ref()?));
    let (level, t_level, t_other) = if ta <= tb { (a, ta, tb) } else { (b, tb, ta) };
    (t_level <= LEVEL_DEG && t_other - t_level >= MARGIN_DEG).then_some(level)
}

impl MonoTracker {
    pub(crate) fn is_initialisation_reference(&self, stamp: Timestamp) -> bool {
        matches!(&self.state, State::Initializing { reference: Some(r) } if r.stamp == stamp)
    }

    /// After a monocular initialisation: poses for the frames that waited for it.
    pub(crate) fn pose_initialisation_frames(&mut self) -> Result<(), SlamError> {
        if let Some(origin) = self.map.keyframes.get(self.map_origin_keyframe) {
            self.late_poses.push(StampedMapPose {
                stamp: origin.stamp,
                map_from_camera: origin.camera_from_map.inverse(),
            });
        }
        let origin = self
            .map
            .keyframes
            .get(self.map_origin_keyframe)
            .map(|k| k.camera_from_map);
        for (features, stamp) in std::mem::take(&mut self.pending_initialisation) {
            // Where descriptors alone do not place it (repetitive texture), a window search
            // around the map's origin does: every waiting frame was taken near it.
            let mut fix = self.relocalise(&features)?;
            if let (None, Some(origin)) = (&fix, origin) {
                fix = self.track_from(&features, &[], origin, Repair::Never)?;
            }
            if let Some((camera_from_map, _)) = fix {
                self.late_poses.push(StampedMapPose {
                    stamp,
                    map_from_camera: camera_from_map.inverse(),
                });
            }
        }
        Ok(())
    }

    /// One initialisation attempt against the reference (the first call makes this frame
    /// the reference); true once the map exists. Descriptor matches that no motion explains
    /// (enough of them, with parallax, but no model, or too few points triangulated by the
    /// chosen one, in [`crate::SlamConfig::flow_fallback_attempts`] attempts) are mostly
    /// wrong, as on repetitive texture: optical flow is switched on from this frame, the new
    /// reference. Too few matches (turbid water, a bare view), too little parallax and a
    /// plane's two equal solutions (which more parallax or gravity resolves) do not count.
    pub(crate) fn try_initialise(
        &mut self,
        features: &Features,
        followed: &[(usize, usize)],
        stamp: Timestamp,
        detections: &[Detection],
    ) -> Result<bool, SlamError> {
        let end = self.attempt_initialisation(features, followed, stamp, detections)?;
        let attempts = &mut self.initialisation_attempts;
        if matches!(end, AttemptEnd::NoClearGeometry | AttemptEnd::TooFewPoints) && !self.flow_on {
            attempts.incoherent += 1;
        }
        let fallback = self.config.flow_fallback_attempts;
        if !self.flow_on && fallback > 0 && attempts.incoherent >= fallback {
            self.keep_flow_on();
            self.state = State::Initializing {
                reference: Some(InitReference::at(features, stamp, self.down_in_camera)),
            };
        }
        Ok(end == AttemptEnd::Initialised)
    }

    fn attempt_initialisation(
        &mut self,
        features: &Features,
        followed: &[(usize, usize)],
        stamp: Timestamp,
        detections: &[Detection],
    ) -> Result<AttemptEnd, SlamError> {
        let down_in_camera = self.down_in_camera;
        let here = || InitReference::at(features, stamp, down_in_camera);
        let reference = match &mut self.state {
            State::Initializing { reference: Some(r) } => r.clone(),
            State::Initializing { reference } => {
                *reference = Some(here());
                return Ok(AttemptEnd::NewReference);
            }
            _ => return Ok(AttemptEnd::NewReference),
        };
        let (reference_features, reference_stamp) = (&reference.features, reference.stamp);
        // Followed by optical flow, each reference feature is its own current feature.
        let matches = if self.flow_on {
            followed.to_vec()
        } else {
            match_mutual(
                &reference_features.descriptors,
                &features.descriptors,
                self.config.max_descriptor_distance,
                MATCH_RATIO,
            )
        };
        let attempts = &mut self.initialisation_attempts;
        attempts.attempts += 1;
        attempts.most_matches = attempts.most_matches.max(matches.len());
        if matches.len() < self.config.init_min_matches {
            // Too far from the reference to ever initialise with it: start again from here.
            if matches.len() < self.config.init_min_matches / 2 {
                self.state = State::Initializing {
                    reference: Some(here()),
                };
            }
            return Ok(AttemptEnd::TooFewMatches);
        }
        let mut shifts: Vec<f64> = matches
            .iter()
            .map(|&(i, j)| {
                let (a, b) = (reference_features.points[i], features.points[j]);
                f64::from((a.0 - b.0).hypot(a.1 - b.1))
            })
            .collect();
        shifts.sort_by(f64::total_cmp);
        let parallax_px = shifts[shifts.len() / 2];
        let attempts = &mut self.initialisation_attempts;
        attempts.most_parallax_px = attempts.most_parallax_px.max(parallax_px);
        if parallax_px < self.config.init_min_parallax_px {
            return Ok(AttemptEnd::WaitingForParallax);
        }
        let p1: Vector<Point2f> = matches
            .iter()
            .map(|&(i, _)| {
                Point2f::new(
                    reference_features.points[i].0,
                    reference_features.points[i].1,
                )
            })
            .collect();
        let p2: Vector<Point2f> = matches
            .iter()
            .map(|&(_, j)| Point2f::new(features.points[j].0, features.points[j].1))
            .collect();
        let k = camera_matrix(&self.intrinsics)?;
        let reference_pose = Isometry3::identity();
        // Two models, as ORB-SLAM: the essential matrix (general scenes) and a homography
        // (planar ones: a camera looking down at the seabed). Each candidate motion is judged by
        // the points it triangulates; the best wins if clearly ahead of the runner-up.
        let mut e_mask = Mat::default();
        let e = calib3d::find_essential_mat(
            &p1,
            &p2,
            &k,
            calib3d::RANSAC,
            ESSENTIAL_CONFIDENCE,
            ESSENTIAL_INLIER_PX,
            ESSENTIAL_ITERATIONS,
            &mut e_mask,
        )?;
        let mut h_mask = Mat::default();
        let h =
            calib3d::find_homography(&p1, &p2, &mut h_mask, calib3d::RANSAC, HOMOGRAPHY_INLIER_PX)?;
        let count = |m: &Mat| core::count_non_zero(m).unwrap_or(0) as f64;
        let (n_e, n_h) = (
            if e.rows() == 3 { count(&e_mask) } else { 0.0 },
            if h.rows() == 3 { count(&h_mask) } else { 0.0 },
        );
        let share = if n_h + n_e > 0.0 {
            n_h / (n_h + n_e)
        } else {
            0.0
        };
        let use_homography = share > HOMOGRAPHY_SHARE;
        // The essential matrix's motion (cheirality-checked by recoverPose): the model of a
        // general scene, and the tie-breaker between a homography's two physical solutions.
        let essential_motion = if e.rows() == 3 && e.cols() == 3 {
            let (mut r, mut t) = (Mat::default(), Mat::default());
            calib3d::recover_pose_estimated(&e, &p1, &p2, &k, &mut r, &mut t, &mut e_mask)?;
            let mut rvec = Mat::default();
            calib3d::rodrigues(&r, &mut rvec, &mut core::no_array())?;
            Some(isometry_from_cv(&rvec, &t)?)
        } else {
            None
        };
        // Candidate motions, with the plane normal (reference camera) of a homography's.
        let mut candidates: Vec<InitCandidate<&Mat>> = Vec::new();
        if use_homography {
            let (mut rs, mut ts, mut ns) = (
                Vector::<Mat>::new(),
                Vector::<Mat>::new(),
                Vector::<Mat>::new(),
            );
            calib3d::decompose_homography_mat(&h, &k, &mut rs, &mut ts, &mut ns)?;
            for ((r, t), n) in rs.iter().zip(ts.iter()).zip(ns.iter()) {
                let normal = Vector3::new(
                    *n.at_2d::<f64>(0, 0)?,
                    *n.at_2d::<f64>(1, 0)?,
                    *n.at_2d::<f64>(2, 0)?,
                );
                let mut rvec = Mat::default();
                calib3d::rodrigues(&r, &mut rvec, &mut core::no_array())?;
                let mut pose = isometry_from_cv(&rvec, &t)?;
                // A homography's translation is scaled by the plane distance: normalise.
                let norm = pose.translation.vector.norm();
                if norm > 1e-9 {
                    pose.translation.vector /= norm;
                }
                candidates.push(InitCandidate {
                    motion: pose,
                    support: &h_mask,
                    normal: Some(normal),
                });
            }
        } else if let Some(motion) = essential_motion {
            candidates.push(InitCandidate {
                motion,
                support: &e_mask,
                normal: None,
            });
        }
        // Each candidate with the points it triangulates.
        let mut scored = Vec::new();
        for c in &candidates {
            let kept = self.triangulate(
                &reference_pose,
                reference_features,
                &c.motion,
                features,
                &matches,
                Some(c.support),
            )?;
            scored.push(InitCandidate {
                motion: c.motion,
                support: kept,
                normal: c.normal,
            });
        }
        scored.sort_by_key(|s| std::cmp::Reverse(s.support.len()));
        let Some(best) = scored.first() else {
            return Ok(AttemptEnd::NoClearGeometry);
        };
        let runner_up = scored.get(1).map_or(0, |s| s.support.len());
        let chosen = if best.support.len() as f64 >= CLEAR_WIN_RATIO * runner_up as f64 {
            Some(best)
        } else {
            // A planar scene explains both homography solutions equally well. Gravity tells
            // the seabed's normal from the false one; without it, keep the solution the
            // essential matrix agrees with, or wait for more parallax.
            reference
                .down_in_camera
                .and_then(|down| level_plane_choice(&scored[..scored.len().min(2)], &down))
                .or_else(|| {
                    essential_motion
                        .and_then(|m| scored.iter().take(2).find(|s| same_motion(&s.motion, &m)))
                })
        };
        let Some(InitCandidate {
            motion: second,
            support: kept,
            ..
        }) = chosen.cloned()
        else {
            return Ok(AttemptEnd::Ambiguous);
        };
        let attempts = &mut self.initialisation_attempts;
        attempts.most_points = attempts.most_points.max(kept.len());
        if kept.len() < self.config.init_min_points {
            return Ok(AttemptEnd::TooFewPoints);
        }
        // Scale: median depth 1 in the first camera, as ORB-SLAM does; a map started after a
        // loss takes the old map's step instead, from where the old one left off (the
        // median depth of the new view is not the old one's: measured 3x off on the pool).
        let mut depths: Vec<f64> = kept.iter().map(|(_, _, p)| p.z).collect();
        depths.sort_by(f64::total_cmp);
        let (reference_pose, s) = match self.map_link.take() {
            Some(link) => (
                link.camera_from_map,
                link.scale(
                    self.frame_index.saturating_sub(1),
                    second.translation.vector.norm(),
                ),
            ),
            None => (reference_pose, 1.0 / depths[depths.len() / 2].max(1e-9)),
        };
        let second = Isometry3::from_parts(
            Translation3::from(second.translation.vector * s),
            second.rotation,
        ) * reference_pose;
        let map_from_reference = reference_pose.inverse();
        let reference_features = reference_features.clone();
        let mut first_kf = Keyframe {
            stamp: reference_stamp,
            camera_from_map: reference_pose,
            point_of: vec![None; reference_features.len()],
            bow: self.bow_of(&reference_features),
            culled: false,
            features: reference_features,
        };
        let mut second_kf = Keyframe {
            stamp,
            camera_from_map: second,
            point_of: vec![None; features.len()],
            bow: self.bow_of(features),
            culled: false,
            features: features.clone(),
        };
        let pairs: Vec<(usize, usize)> = kept.iter().map(|&(i, j, _)| (i, j)).collect();
        self.record_triangulated(reference_stamp, &first_kf.features, features, pairs);
        for (i, j, p) in kept {
            let index = self.add_point(
                map_from_reference * (p * s),
                features.descriptors[j],
                features.points[j],
                detections,
                0,
            );
            first_kf.point_of[i] = Some(index);
            second_kf.point_of[j] = Some(index);
        }
        self.settle_local_mapping()?;
        self.settle_loop_verification()?;
        self.map_origin_keyframe = self.map.keyframes.len();
        self.map.keyframes.push(first_kf);
        self.map.keyframes.push(second_kf);
        self.camera_from_map = second;
        self.velocity = Isometry3::identity();
        self.frames_since_keyframe = 0;
        self.state = State::Tracking;
        Ok(AttemptEnd::Initialised)
    }

    /// Metric initialisation from a rectified stereo pair (the right camera `baseline_m` along
    /// the left camera's x axis): left features matched to right ones on the same row
    /// (±`stereo_row_px`) at positive disparity, with the usual descriptor ratio test, give
    /// points at depth `fx · baseline / disparity`. The left camera is the map frame, in
    /// metres; tracking then goes on monocularly on the left images, and the scale carries
    /// over to every point triangulated later. Returns `false` when too few points are found
    /// (still initialising) or when the tracker is already initialised.
    pub fn initialise_stereo(
        &mut self,
        left: &ImageFrame,
        right: &ImageFrame,
        baseline_m: f64,
        detections: &[Detection],
    ) -> Result<bool, SlamError> {
        if !(baseline_m.is_finite() && baseline_m > 0.0) {
            return Err(SlamError::Invalid {
                path: "stereo".into(),
                reason: format!("baseline {baseline_m} m must be positive"),
            });
        }
        if !matches!(self.state, State::Initializing { .. }) {
            return Ok(false);
        }
        for frame in [left, right] {
            self.check_frame(frame)?;
        }
        let (grey, mask) = self.grey_and_mask(left, detections)?;
        let features = self.extractor.extract(&grey, &mask)?;
        let (grey_right, _) = self.grey_and_mask(right, &[])?;
        let full = Mat::new_rows_cols_with_default(
            grey_right.rows(),
            grey_right.cols(),
            core::CV_8UC1,
            core::Scalar::all(255.0),
        )?;
        let right_features = self.extractor.extract(&grey_right, &full)?;
        let k = self.intrinsics;
        let max_disparity = (k.fx * baseline_m / self.config.stereo_min_depth_m) as f32;
        let row_px = self.config.stereo_row_px;
        let mut points = Vec::new();
        for (i, &(x, y)) in features.points.iter().enumerate() {
            let candidates = right_features
                .points
                .iter()
                .enumerate()
                .filter(|(_, (xr, yr))| {
                    (y - yr).abs() <= row_px && x - xr > 0.5 && x - xr <= max_disparity
                })
                .map(|(j, _)| j);
            let Some((j, _)) = best_match(
                &features.descriptors[i],
                &right_features.descriptors,
                candidates,
                self.config.max_descriptor_distance,
                MATCH_RATIO,
            ) else {
                continue;
            };
            let disparity = f64::from(x - right_features.points[j].0);
            let z = k.fx * baseline_m / disparity;
            let point_in_camera = Point3::new(
                (f64::from(x) - k.cx) * z / k.fx,
                (f64::from(y) - k.cy) * z / k.fy,
                z,
            );
            points.push((i, point_in_camera));
        }
        if points.len() < self.config.init_min_points {
            return Ok(false);
        }
        self.last_stamp = Some(left.stamp);
        self.frame_index += 1;
        let mut keyframe = Keyframe {
            stamp: left.stamp,
            camera_from_map: Isometry3::identity(),
            point_of: vec![None; features.len()],
            bow: self.bow_of(&features),
            culled: false,
            features: features.clone(),
        };
        for (i, point) in points {
            let index = self.add_point(
                point,
                features.descriptors[i],
                features.points[i],
                detections,
                0,
            );
            keyframe.point_of[i] = Some(index);
        }
        self.map.points.iter_mut().for_each(|p| p.observations = 1);
        self.settle_local_mapping()?;
        self.settle_loop_verification()?;
        self.map.keyframes.push(keyframe);
        self.camera_from_map = Isometry3::identity();
        self.velocity = Isometry3::identity();
        self.frames_since_keyframe = 0;
        self.state = State::Tracking;
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_scene::{Scene, TestResult, camera_at, stamp, tracker};

    #[test]
    fn level_plane_choice_needs_exactly_one_level_normal() {
        let c = |support: char, normal: Option<Vector3<f64>>| InitCandidate {
            motion: Isometry3::identity(),
            support,
            normal,
        };
        let down = UnitVector3::new_normalize(Vector3::new(0.0, 0.7, 0.7));
        let seabed = Some(Vector3::new(0.0, 0.72, 0.69));
        let along_motion = Some(Vector3::new(0.0, -0.7, 0.7));
        let wall = Some(Vector3::new(1.0, 0.0, 0.0));
        let pick = |two: &[InitCandidate<char>]| level_plane_choice(two, &down).map(|c| c.support);
        let two = [c('f', along_motion), c('s', seabed)];
        assert_eq!(pick(&two), Some('s'));
        // A normal pointing up, not down, is just as level.
        assert_eq!(
            pick(&[c('s', seabed.map(|n| -n)), c('f', along_motion)]),
            Some('s')
        );
        // Neither is level (a wall), one candidate only, or one without a normal: no choice.
        assert_eq!(pick(&[c('w', wall), c('f', along_motion)]), None);
        assert_eq!(pick(&two[..1]), None);
        assert_eq!(pick(&[c('e', None), c('s', seabed)]), None);
    }

    #[test]
    fn two_views_of_a_general_scene_give_the_true_motion_and_shape() -> TestResult {
        let scene = Scene::new(300, 1);
        let mut t = tracker(false)?;
        let truth = camera_at(Vector3::new(0.3, 0.02, 0.1));
        let (first, first_index) = scene.seen_from(&Isometry3::identity());
        let (second, _) = scene.seen_from(&truth);
        // The first view becomes the reference, the second initialises.
        assert!(!t.try_initialise(&first, &[], stamp(0.0)?, &[])?);
        assert!(t.try_initialise(&second, &[], stamp(1.0)?, &[])?);
        let attempts = t.initialisation_attempts();
        assert!(
            attempts.most_points >= t.config.init_min_points && attempts.most_parallax_px > 5.0
        );
        assert!(matches!(t.state, State::Tracking));
        assert_eq!(t.map.keyframes.len(), 2);
        assert!(t.map.alive_points() >= t.config.init_min_points);
        // The motion up to scale.
        let motion = t.camera_from_map;
        assert!(motion.rotation.angle_to(&truth.rotation) < 1e-3);
        let direction = |m: &Isometry3<f64>| m.translation.vector.normalize();
        assert!(direction(&motion).dot(&direction(&truth)) > 0.9999);
        // The shape up to the same scale: median depth 1 in the first camera.
        let scale = motion.translation.vector.norm() / truth.translation.vector.norm();
        let first_kf = &t.map.keyframes[0];
        for (k, p) in first_kf.point_of.iter().enumerate() {
            let Some(p) = p else { continue };
            let truth_m = scene.points[first_index[k]];
            assert!((t.map.points[*p].position - truth_m * scale).norm() < 1e-3 * scale);
        }
        Ok(())
    }

    #[test]
    fn a_view_sharing_nothing_with_the_reference_replaces_it() -> TestResult {
        let mut t = tracker(false)?;
        let (first, _) = Scene::new(200, 2).seen_from(&Isometry3::identity());
        let (other, _) = Scene::new(200, 3).seen_from(&Isometry3::identity());
        assert!(!t.try_initialise(&first, &[], stamp(0.0)?, &[])?);
        assert!(!t.try_initialise(&other, &[], stamp(1.0)?, &[])?);
        assert!(t.is_initialisation_reference(stamp(1.0)?));
        assert!(t.map.keyframes.is_empty());
        let attempts = t.initialisation_attempts();
        assert_eq!((attempts.attempts, attempts.most_matches), (1, 0));
        assert!(
            attempts
                .describe(&t.config)
                .starts_with("at most 0 matches with the reference")
        );
        Ok(())
    }

    #[test]
    fn descriptor_matches_that_no_motion_explains_switch_optical_flow_on() -> TestResult {
        use rand::SeedableRng;
        use rand::seq::SliceRandom;
        let scene = Scene::new(300, 21);
        let fallback = tracker(false)?.config.flow_fallback_attempts;
        // Repetitive texture: every corner's descriptor is also another corner's, so mutual
        // matches pair the wrong corners (shuffled descriptors); the views move enough for
        // parallax.
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let view = |k: usize| scene.seen_from(&camera_at(Vector3::new(0.1 * k as f64, 0.0, 0.0)));
        let mut t = tracker(false)?;
        for k in 0..=fallback {
            let (mut features, _) = view(k);
            features.descriptors.shuffle(&mut rng);
            t.frame_index += 1;
            assert!(!t.try_initialise(&features, &[], stamp(k as f64)?, &[])?);
            assert_eq!(t.flow_on, k == fallback, "frame {k}");
        }
        assert_eq!(t.optical_flow_since(), Some(fallback));
        assert_eq!(t.initialisation_attempts().incoherent, fallback);
        assert!(t.is_initialisation_reference(stamp(fallback as f64)?));
        // The same views with their own descriptors initialise, and flow stays off.
        let mut t = tracker(false)?;
        assert!(!t.try_initialise(&view(0).0, &[], stamp(0.0)?, &[])?);
        assert!(t.try_initialise(&view(1).0, &[], stamp(1.0)?, &[])?);
        assert_eq!(t.optical_flow_since(), None);
        Ok(())
    }
}
