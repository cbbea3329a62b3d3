//! [`MonoTracker`]: monocular keyframe tracking against a local map.
//!
//! - Initialisation from two views: mutual ORB matches, essential matrix and homography with
//!   RANSAC (the homography when it explains a large share of the inliers), triangulation;
//!   points kept when they lie in front of both cameras, reproject within
//!   `max_reprojection_px` and see enough parallax. A homography's two solutions that explain
//!   nearly as many points are told apart by gravity (the level plane) when the caller gives
//!   it, else by the essential matrix's motion. The first camera is the map frame; the
//!   baseline sets the (arbitrary) monocular scale.
//! - Tracking: constant-velocity prediction, projection search of the local map (recently seen
//!   points) in a window around each projection, PnP with RANSAC seeded by the prediction, then
//!   Levenberg-Marquardt refinement on the inliers and a second, tighter projection search.
//! - Keyframes when the frame has moved on (every `keyframe_interval` frames or when tracking
//!   thins out); new points are triangulated from matches between the new keyframe's and the
//!   previous keyframe's unassociated features, with the same checks.
//! - Lost tracking: relocalisation by global matching against the map's descriptors and PnP
//!   without a prior.
//!
//! The pose covariance is the inverse of the Gauss-Newton information of the inliers'
//! reprojection errors (1 px noise), in the `[δt_world, δθ_world]` convention of uw-core.

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Rotation3, Translation3, UnitQuaternion, UnitVector3,
    Vector3,
};
use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Point3f, TermCriteria, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use uw_core::{
    CameraIntrinsics, ClassId, Detection, ImageFrame, SemanticMapPoint, StageError, StageErrorKind,
    Timestamp, TrackedFrame, Tracker, TrackingState,
};

use std::collections::HashMap;

use nalgebra::Similarity3;

use crate::SlamError;
use crate::bundle::{BundleConfig, Observation};
use crate::features::{Descriptor, Extractor, FeatureConfig, Features, best_match, match_mutual};
use crate::loop_closure::{GraphEdge, LoopClosure, LoopConfig, optimise_pose_graph};
use crate::vocabulary::{BowVector, Vocabulary};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlamConfig {
    pub features: FeatureConfig,
    /// Matches needed to try an initialisation.
    pub init_min_matches: usize,
    /// Median pixel displacement needed before initialising (parallax).
    pub init_min_parallax_px: f64,
    pub init_min_points: usize,
    pub max_reprojection_px: f64,
    /// Minimum angle between the two rays of a triangulated point, degrees.
    pub min_parallax_deg: f64,
    /// Projection search window, pixels (first pass; the second pass uses a third of it).
    pub search_radius_px: f32,
    pub max_descriptor_distance: u32,
    pub min_inliers: usize,
    pub keyframe_interval: usize,
    /// A frame also becomes a keyframe when it tracks fewer than this fraction of the points
    /// the newest keyframe holds (the view has moved on).
    pub keyframe_tracked_ratio: f64,
    /// Points not seen for this many frames leave the local map.
    pub local_map_frames: usize,
    /// Keyframes in the local bundle adjustment.
    pub ba_window: usize,
    /// Older keyframes observing the window's points that join the bundle adjustment, fixed
    /// (the nearest ones first).
    pub ba_fixed_neighbours: usize,
    /// Classes whose boxes get no features (moving things: bio by default).
    pub dynamic_classes: Vec<ClassId>,
    /// A dynamic box covering more than this fraction of the image does not mask features:
    /// a moving object is never most of the view, and masking it would lose the frame to
    /// one false detection.
    pub max_mask_fraction: f64,
    pub loop_closure: LoopConfig,
    /// Stereo initialisation: how far off the left feature's row a right match may lie,
    /// pixels (a rectified pair puts it on the same row).
    pub stereo_row_px: f32,
    /// Stereo initialisation: nearest depth searched, metres (bounds the disparity).
    pub stereo_min_depth_m: f64,
}

impl Default for SlamConfig {
    fn default() -> Self {
        Self {
            features: FeatureConfig::default(),
            init_min_matches: 100,
            init_min_parallax_px: 5.0,
            init_min_points: 80,
            max_reprojection_px: 2.0,
            min_parallax_deg: 0.5,
            search_radius_px: 15.0,
            max_descriptor_distance: 64,
            min_inliers: 20,
            keyframe_interval: 3,
            keyframe_tracked_ratio: 0.6,
            local_map_frames: 15,
            ba_window: 8,
            ba_fixed_neighbours: 4,
            dynamic_classes: vec![ClassId::BIO],
            max_mask_fraction: 0.25,
            loop_closure: LoopConfig::default(),
            stereo_row_px: 1.5,
            stereo_min_depth_m: 0.3,
        }
    }
}

/// A solved pose and its inlier `(map point, feature)` pairs.
type PoseFix = (Isometry3<f64>, Vec<(usize, usize)>);

/// A verified loop: `world_old_from_world_current` and the inlier `(current point, old point)`
/// pairs.
type LoopFix = (Similarity3<f64>, Vec<(usize, usize)>);

#[derive(Debug, Clone)]
struct MapPoint {
    position: Point3<f64>,
    descriptor: Descriptor,
    observations: u32,
    last_seen: usize,
    /// Votes per class id (index), from the boxes it was seen in.
    class_votes: Vec<u32>,
    priority: f32,
    /// The keyframe it was triangulated from: a loop correction moves it with that keyframe.
    reference_keyframe: usize,
    /// False once fused into an older point by a loop closure.
    alive: bool,
}

#[derive(Debug, Clone)]
struct Keyframe {
    stamp: Timestamp,
    camera_from_world: Isometry3<f64>,
    features: Features,
    /// Map point of each feature.
    point_of: Vec<Option<usize>>,
    /// Bag-of-words vector (empty without loop closure).
    bow: BowVector,
}

/// The first view of a monocular initialisation.
#[derive(Debug, Clone)]
struct InitReference {
    features: Features,
    stamp: Timestamp,
    /// Gravity in its camera frame, when the caller gave it ([`Tracker::observe_gravity`]).
    down_in_camera: Option<UnitVector3<f64>>,
}

#[derive(Debug)]
enum State {
    Initializing { reference: Option<InitReference> },
    Tracking,
    Lost,
}

#[derive(Debug)]
pub struct MonoTracker {
    config: SlamConfig,
    intrinsics: CameraIntrinsics,
    extractor: Extractor,
    state: State,
    map: Vec<MapPoint>,
    keyframes: Vec<Keyframe>,
    camera_from_world: Isometry3<f64>,
    velocity: Isometry3<f64>,
    frame_index: usize,
    frames_since_keyframe: usize,
    last_stamp: Option<Timestamp>,
    vocabulary: Option<Vocabulary>,
    /// Every accepted loop edge, kept for later pose-graph optimisations.
    loop_edges: Vec<GraphEdge>,
    loop_closures: Vec<LoopClosure>,
    /// Frames after the initialisation reference, waiting for a map to be posed in.
    pending_initialisation: Vec<(Features, Timestamp)>,
    /// `world_from_camera` of frames reported `Initializing`, posed once the map existed.
    late_poses: Vec<(Timestamp, Isometry3<f64>)>,
    /// The latest gravity hint, for the next frame.
    down_in_camera: Option<UnitVector3<f64>>,
}

fn camera_matrix(k: &CameraIntrinsics) -> opencv::Result<Mat> {
    Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
}

fn project(
    k: &CameraIntrinsics,
    camera_from_world: &Isometry3<f64>,
    p: &Point3<f64>,
) -> Option<(f64, f64, f64)> {
    let point_in_camera = camera_from_world * p;
    if point_in_camera.z <= 1e-6 {
        return None;
    }
    Some((
        k.fx * point_in_camera.x / point_in_camera.z + k.cx,
        k.fy * point_in_camera.y / point_in_camera.z + k.cy,
        point_in_camera.z,
    ))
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

/// A candidate motion of a monocular initialisation: the second camera's `camera_from_world`
/// (unit baseline), what supports it (RANSAC inliers, then the triangulated points), and for
/// a homography's solutions the plane normal in the reference camera.
#[derive(Debug, Clone)]
struct InitCandidate<T> {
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

fn isometry_from_cv(rvec: &Mat, tvec: &Mat) -> opencv::Result<Isometry3<f64>> {
    let mut r = Mat::default();
    calib3d::rodrigues(rvec, &mut r, &mut core::no_array())?;
    let m = Matrix3::from_fn(|i, j| *r.at_2d::<f64>(i as i32, j as i32).unwrap_or(&0.0));
    let t = Vector3::new(
        *tvec.at::<f64>(0)?,
        *tvec.at::<f64>(1)?,
        *tvec.at::<f64>(2)?,
    );
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Ok(Isometry3::from_parts(Translation3::from(t), rotation))
}

fn cv_from_isometry(pose: &Isometry3<f64>) -> opencv::Result<(Mat, Mat)> {
    let r = pose.rotation.to_rotation_matrix();
    let m = r.matrix();
    let rm = Mat::from_slice_2d(&[
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ])?;
    let mut rvec = Mat::default();
    calib3d::rodrigues(&rm, &mut rvec, &mut core::no_array())?;
    let t = pose.translation.vector;
    let tvec = Mat::from_slice(&[t.x, t.y, t.z])?
        .reshape(1, 3)?
        .try_clone()?;
    Ok((rvec, tvec))
}

fn projection_matrix(
    k: &CameraIntrinsics,
    camera_from_world: &Isometry3<f64>,
) -> opencv::Result<Mat> {
    let m = camera_from_world.to_homogeneous();
    let mut rows = [[0.0f64; 4]; 3];
    for (i, row) in rows.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            let (kr0, kr1, kr2) = match i {
                0 => (k.fx, 0.0, k.cx),
                1 => (0.0, k.fy, k.cy),
                _ => (0.0, 0.0, 1.0),
            };
            *v = kr0 * m[(0, j)] + kr1 * m[(1, j)] + kr2 * m[(2, j)];
        }
    }
    Mat::from_slice_2d(&rows)
}

impl MonoTracker {
    pub fn new(intrinsics: CameraIntrinsics, config: SlamConfig) -> Result<Self, SlamError> {
        let vocabulary = match (&config.loop_closure.vocabulary, config.loop_closure.enabled) {
            (_, false) => None,
            (None, true) => Some(Vocabulary::embedded()?),
            (Some(path), true) => Some(Vocabulary::load(path)?),
        };
        Ok(Self {
            extractor: Extractor::new(config.features.clone())?,
            vocabulary,
            loop_edges: Vec::new(),
            loop_closures: Vec::new(),
            pending_initialisation: Vec::new(),
            late_poses: Vec::new(),
            down_in_camera: None,
            config,
            intrinsics,
            state: State::Initializing { reference: None },
            map: Vec::new(),
            keyframes: Vec::new(),
            camera_from_world: Isometry3::identity(),
            velocity: Isometry3::identity(),
            frame_index: 0,
            frames_since_keyframe: 0,
            last_stamp: None,
        })
    }

    pub fn keyframe_count(&self) -> usize {
        self.keyframes.len()
    }

    pub fn map_point_count(&self) -> usize {
        self.map.iter().filter(|p| p.alive).count()
    }

    /// The loops closed so far, in order.
    pub fn loop_closures(&self) -> &[LoopClosure] {
        &self.loop_closures
    }

    /// Poses (`world_from_camera`) of frames that [`Tracker::track`] reported
    /// `Initializing`, found once the monocular initialisation succeeded: the reference frame
    /// (the map origin, identity) and each frame between it and the initialising one that PnP
    /// places in the first map. Drained by the call; a trajectory export merges them by stamp.
    pub fn take_late_poses(&mut self) -> Vec<(Timestamp, Isometry3<f64>)> {
        std::mem::take(&mut self.late_poses)
    }

    fn is_initialisation_reference(&self, stamp: Timestamp) -> bool {
        matches!(&self.state, State::Initializing { reference: Some(r) } if r.stamp == stamp)
    }

    /// After a monocular initialisation: poses for the frames that waited for it.
    fn pose_initialisation_frames(&mut self) -> Result<(), SlamError> {
        if let Some(origin) = self.keyframes.first() {
            self.late_poses
                .push((origin.stamp, origin.camera_from_world.inverse()));
        }
        for (features, stamp) in std::mem::take(&mut self.pending_initialisation) {
            if let Some((camera_from_world, _)) = self.relocalise(&features)? {
                self.late_poses.push((stamp, camera_from_world.inverse()));
            }
        }
        Ok(())
    }

    fn bow_of(&self, features: &Features) -> BowVector {
        self.vocabulary
            .as_ref()
            .map(|v| v.transform(&features.descriptors))
            .unwrap_or_default()
    }

    /// Keyframes' stamps and poses `world_from_camera` (after bundle adjustment).
    pub fn keyframe_poses(&self) -> Vec<(Timestamp, Isometry3<f64>)> {
        self.keyframes
            .iter()
            .map(|k| (k.stamp, k.camera_from_world.inverse()))
            .collect()
    }

    fn grey_and_mask(
        &self,
        frame: &ImageFrame,
        detections: &[Detection],
    ) -> Result<(Mat, Mat), SlamError> {
        let (w, h) = (frame.width_px as i32, frame.height_px as i32);
        let grey = crate::features::grey_image(frame)?;
        let mut mask =
            Mat::new_rows_cols_with_default(h, w, core::CV_8UC1, core::Scalar::all(255.0))?;
        let image_area = f64::from(w) * f64::from(h);
        for d in detections
            .iter()
            .filter(|d| self.config.dynamic_classes.contains(&d.class_id))
        {
            let b = d.bbox.clipped(w as f32, h as f32);
            if f64::from(b.width() * b.height()) > self.config.max_mask_fraction * image_area {
                continue;
            }
            let rect = core::Rect::new(
                b.x_min as i32,
                b.y_min as i32,
                (b.width().ceil() as i32).max(1),
                (b.height().ceil() as i32).max(1),
            );
            imgproc::rectangle(
                &mut mask,
                rect,
                core::Scalar::all(0.0),
                imgproc::FILLED,
                imgproc::LINE_8,
                0,
            )?;
        }
        Ok((grey, mask))
    }

    /// The class box (if any) a pixel falls in, for labelling map points.
    fn class_at(detections: &[Detection], (x, y): (f32, f32)) -> Option<&Detection> {
        detections
            .iter()
            .filter(|d| {
                d.bbox.x_min <= x && x <= d.bbox.x_max && d.bbox.y_min <= y && y <= d.bbox.y_max
            })
            .max_by(|a, b| a.score.total_cmp(&b.score))
    }

    fn try_initialise(
        &mut self,
        features: &Features,
        stamp: Timestamp,
        detections: &[Detection],
    ) -> Result<bool, SlamError> {
        let down_in_camera = self.down_in_camera;
        let here = || InitReference {
            features: features.clone(),
            stamp,
            down_in_camera,
        };
        let reference = match &mut self.state {
            State::Initializing { reference: Some(r) } => r.clone(),
            State::Initializing { reference } => {
                *reference = Some(here());
                return Ok(false);
            }
            _ => return Ok(false),
        };
        let (reference_features, reference_stamp) = (&reference.features, reference.stamp);
        let matches = match_mutual(
            &reference_features.descriptors,
            &features.descriptors,
            self.config.max_descriptor_distance,
            0.8,
        );
        if matches.len() < self.config.init_min_matches {
            // Too far from the reference to ever initialise with it: start again from here.
            if matches.len() < self.config.init_min_matches / 2 {
                self.state = State::Initializing {
                    reference: Some(here()),
                };
            }
            return Ok(false);
        }
        let mut shifts: Vec<f64> = matches
            .iter()
            .map(|&(i, j)| {
                let (a, b) = (reference_features.points[i], features.points[j]);
                f64::from((a.0 - b.0).hypot(a.1 - b.1))
            })
            .collect();
        shifts.sort_by(f64::total_cmp);
        if shifts[shifts.len() / 2] < self.config.init_min_parallax_px {
            return Ok(false);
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
            0.999,
            1.0,
            1000,
            &mut e_mask,
        )?;
        let mut h_mask = Mat::default();
        let h = calib3d::find_homography(&p1, &p2, &mut h_mask, calib3d::RANSAC, 1.5)?;
        let count = |m: &Mat| core::count_non_zero(m).unwrap_or(0) as f64;
        let (n_e, n_h) = (
            if e.rows() == 3 { count(&e_mask) } else { 0.0 },
            if h.rows() == 3 { count(&h_mask) } else { 0.0 },
        );
        // ORB-SLAM's rule: the homography when it explains a large share of the inliers (its
        // threshold is 0.45 with its own error scales; 0.40 with our RANSAC thresholds). A
        // seabed scene is near-planar, where the essential matrix is ambiguous; KITTI's road
        // scenes stay below (0.38).
        let share = if n_h + n_e > 0.0 {
            n_h / (n_h + n_e)
        } else {
            0.0
        };
        let use_homography = share > 0.40;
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
            return Ok(false);
        };
        let runner_up = scored.get(1).map_or(0, |s| s.support.len());
        let chosen = if best.support.len() as f64 >= 1.3 * runner_up as f64 {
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
            return Ok(false);
        };
        if kept.len() < self.config.init_min_points {
            return Ok(false);
        }
        // Scale: median depth 1 in the first camera, as ORB-SLAM does.
        let mut depths: Vec<f64> = kept.iter().map(|(_, _, p)| p.z).collect();
        depths.sort_by(f64::total_cmp);
        let s = 1.0 / depths[depths.len() / 2].max(1e-9);
        let second = Isometry3::from_parts(
            Translation3::from(second.translation.vector * s),
            second.rotation,
        );
        let reference_features = reference_features.clone();
        let mut first_kf = Keyframe {
            stamp: reference_stamp,
            camera_from_world: reference_pose,
            point_of: vec![None; reference_features.len()],
            bow: self.bow_of(&reference_features),
            features: reference_features,
        };
        let mut second_kf = Keyframe {
            stamp,
            camera_from_world: second,
            point_of: vec![None; features.len()],
            bow: self.bow_of(features),
            features: features.clone(),
        };
        for (i, j, p) in kept {
            let index = self.add_point(
                p * s,
                features.descriptors[j],
                features.points[j],
                detections,
                0,
            );
            first_kf.point_of[i] = Some(index);
            second_kf.point_of[j] = Some(index);
        }
        self.keyframes.push(first_kf);
        self.keyframes.push(second_kf);
        self.camera_from_world = second;
        self.velocity = Isometry3::identity();
        self.frames_since_keyframe = 0;
        self.state = State::Tracking;
        Ok(true)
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
                0.8,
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
            camera_from_world: Isometry3::identity(),
            point_of: vec![None; features.len()],
            bow: self.bow_of(&features),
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
        self.map.iter_mut().for_each(|p| p.observations = 1);
        self.keyframes.push(keyframe);
        self.camera_from_world = Isometry3::identity();
        self.velocity = Isometry3::identity();
        self.frames_since_keyframe = 0;
        self.state = State::Tracking;
        Ok(true)
    }

    fn add_point(
        &mut self,
        position: Point3<f64>,
        descriptor: Descriptor,
        pixel: (f32, f32),
        detections: &[Detection],
        reference_keyframe: usize,
    ) -> usize {
        let mut point = MapPoint {
            position,
            descriptor,
            observations: 2,
            last_seen: self.frame_index,
            class_votes: Vec::new(),
            priority: 0.0,
            reference_keyframe,
            alive: true,
        };
        if let Some(d) = Self::class_at(detections, pixel) {
            let c = usize::from(d.class_id.0);
            point.class_votes.resize(c + 1, 0);
            point.class_votes[c] += 1;
            point.priority = d.cleaning_priority;
        }
        self.map.push(point);
        self.map.len() - 1
    }

    /// Triangulates matches `(i in a, j in b)` between two posed views; returns those passing
    /// cheirality, reprojection and parallax checks, with the point in the world.
    fn triangulate(
        &self,
        a_pose: &Isometry3<f64>,
        a: &Features,
        b_pose: &Isometry3<f64>,
        b: &Features,
        matches: &[(usize, usize)],
        mask: Option<&Mat>,
    ) -> Result<Vec<(usize, usize, Point3<f64>)>, SlamError> {
        let chosen: Vec<(usize, usize)> = matches
            .iter()
            .enumerate()
            .filter(|(n, _)| mask.is_none_or(|m| m.at::<u8>(*n as i32).is_ok_and(|v| *v != 0)))
            .map(|(_, m)| *m)
            .collect();
        if chosen.is_empty() {
            return Ok(Vec::new());
        }
        let pa: Vector<Point2f> = chosen
            .iter()
            .map(|&(i, _)| Point2f::new(a.points[i].0, a.points[i].1))
            .collect();
        let pb: Vector<Point2f> = chosen
            .iter()
            .map(|&(_, j)| Point2f::new(b.points[j].0, b.points[j].1))
            .collect();
        let mut points4 = Mat::default();
        calib3d::triangulate_points(
            &projection_matrix(&self.intrinsics, a_pose)?,
            &projection_matrix(&self.intrinsics, b_pose)?,
            &pa,
            &pb,
            &mut points4,
        )?;
        let mut points4_f64 = Mat::default();
        points4.convert_to(&mut points4_f64, core::CV_64F, 1.0, 0.0)?;
        let (centre_a, centre_b) = (
            a_pose.inverse().translation.vector,
            b_pose.inverse().translation.vector,
        );
        let min_cos = self.config.min_parallax_deg.to_radians().cos();
        let mut out = Vec::new();
        for (n, &(i, j)) in chosen.iter().enumerate() {
            let col = n as i32;
            let w = *points4_f64.at_2d::<f64>(3, col)?;
            if w.abs() < 1e-12 {
                continue;
            }
            let p = Point3::new(
                *points4_f64.at_2d::<f64>(0, col)? / w,
                *points4_f64.at_2d::<f64>(1, col)? / w,
                *points4_f64.at_2d::<f64>(2, col)? / w,
            );
            let ok = |pose: &Isometry3<f64>, px: (f32, f32)| {
                project(&self.intrinsics, pose, &p).is_some_and(|(u, v, _)| {
                    (u - f64::from(px.0)).hypot(v - f64::from(px.1))
                        <= self.config.max_reprojection_px
                })
            };
            if !ok(a_pose, a.points[i]) || !ok(b_pose, b.points[j]) {
                continue;
            }
            let (ra, rb) = (
                (p.coords - centre_a).normalize(),
                (p.coords - centre_b).normalize(),
            );
            if ra.dot(&rb) > min_cos {
                continue;
            }
            out.push((i, j, p));
        }
        Ok(out)
    }

    /// Map points seen recently and their projections under `pose`, matched to features within
    /// `radius`; one feature per point and point per feature (the closest descriptor wins).
    fn search_local_map(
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
        const CELL: f32 = 32.0;
        let gw = (w as f32 / CELL).ceil() as usize + 1;
        let gh = (h as f32 / CELL).ceil() as usize + 1;
        let mut grid: Vec<Vec<usize>> = vec![Vec::new(); gw * gh];
        for (k, &(x, y)) in features.points.iter().enumerate() {
            let (cx, cy) = (
                ((x / CELL) as usize).min(gw - 1),
                ((y / CELL) as usize).min(gh - 1),
            );
            grid[cy * gw + cx].push(k);
        }
        let mut best_for_feature: Vec<Option<(usize, u32)>> = vec![None; features.len()];
        for (index, point) in self.map.iter().enumerate() {
            if !point.alive
                || self.frame_index.saturating_sub(point.last_seen) > self.config.local_map_frames
            {
                continue;
            }
            let Some((u, v, _)) = project(&self.intrinsics, pose, &point.position) else {
                continue;
            };
            if u < 0.0 || v < 0.0 || u >= w || v >= h {
                continue;
            }
            let (u, v) = (u as f32, v as f32);
            let (x0, x1) = (
                ((u - radius).max(0.0) / CELL) as usize,
                (((u + radius) / CELL) as usize).min(gw - 1),
            );
            let (y0, y1) = (
                ((v - radius).max(0.0) / CELL) as usize,
                (((v + radius) / CELL) as usize).min(gh - 1),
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
                0.9,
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

    /// OpenCV's point lists for `(map point, feature)` pairs.
    fn correspondences(
        &self,
        features: &Features,
        pairs: &[(usize, usize)],
    ) -> (Vector<Point3f>, Vector<Point2f>) {
        let object = pairs
            .iter()
            .map(|&(p, _)| {
                let q = self.map[p].position;
                Point3f::new(q.x as f32, q.y as f32, q.z as f32)
            })
            .collect();
        let image = pairs
            .iter()
            .map(|&(_, k)| Point2f::new(features.points[k].0, features.points[k].1))
            .collect();
        (object, image)
    }

    /// PnP on `(map point, feature)` pairs; RANSAC seeded by `guess` when given, then LM on the
    /// inliers. Returns the pose and the inlier pairs.
    fn solve_pose(
        &self,
        features: &Features,
        pairs: &[(usize, usize)],
        guess: Option<&Isometry3<f64>>,
    ) -> Result<Option<PoseFix>, SlamError> {
        if pairs.len() < 6 {
            return Ok(None);
        }
        let (object, image) = self.correspondences(features, pairs);
        let k = camera_matrix(&self.intrinsics)?;
        let (mut rvec, mut tvec) = match guess {
            Some(g) => cv_from_isometry(g)?,
            None => (Mat::default(), Mat::default()),
        };
        let mut inliers = Mat::default();
        let found = calib3d::solve_pnp_ransac(
            &object,
            &image,
            &k,
            &core::no_array(),
            &mut rvec,
            &mut tvec,
            guess.is_some(),
            200,
            3.0,
            0.999,
            &mut inliers,
            calib3d::SOLVEPNP_ITERATIVE,
        )?;
        if !found || inliers.rows() < 6 {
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
        let (object_in, image_in) = self.correspondences(features, &inlier_pairs);
        let criteria =
            TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 20, 1e-9)?;
        calib3d::solve_pnp_refine_lm(
            &object_in,
            &image_in,
            &k,
            &core::no_array(),
            &mut rvec,
            &mut tvec,
            criteria,
        )?;
        Ok(Some((isometry_from_cv(&rvec, &tvec)?, inlier_pairs)))
    }

    /// Pairs whose reprojection under `pose` is within 3 px.
    fn inliers_of(
        &self,
        features: &Features,
        pose: &Isometry3<f64>,
        pairs: &[(usize, usize)],
    ) -> Vec<(usize, usize)> {
        pairs
            .iter()
            .copied()
            .filter(|&(p, k)| {
                project(&self.intrinsics, pose, &self.map[p].position).is_some_and(|(u, v, _)| {
                    let (x, y) = features.points[k];
                    (u - f64::from(x)).hypot(v - f64::from(y)) <= 3.0
                })
            })
            .collect()
    }

    fn track_frame(&mut self, features: &Features) -> Result<Option<PoseFix>, SlamError> {
        let predicted = self.velocity * self.camera_from_world;
        let mut pairs = self.search_local_map(features, &predicted, self.config.search_radius_px);
        if pairs.len() < 3 * self.config.min_inliers {
            pairs = self.search_local_map(features, &predicted, self.config.search_radius_px * 3.0);
        }
        let Some((pose, _)) = self.solve_pose(features, &pairs, Some(&predicted))? else {
            return Ok(None);
        };
        // Second pass: a tight search with the refined pose finds the points the prediction
        // missed.
        let pairs = self.search_local_map(features, &pose, self.config.search_radius_px / 3.0);
        let Some((pose, _)) = self.solve_pose(features, &pairs, Some(&pose))? else {
            return Ok(None);
        };
        let inliers = self.inliers_of(features, &pose, &pairs);
        Ok((inliers.len() >= self.config.min_inliers).then_some((pose, inliers)))
    }

    fn relocalise(&mut self, features: &Features) -> Result<Option<PoseFix>, SlamError> {
        let alive: Vec<usize> = (0..self.map.len()).filter(|&p| self.map[p].alive).collect();
        let descriptors: Vec<Descriptor> = alive.iter().map(|&p| self.map[p].descriptor).collect();
        let matches = match_mutual(
            &features.descriptors,
            &descriptors,
            self.config.max_descriptor_distance,
            0.8,
        );
        let pairs: Vec<(usize, usize)> = matches.iter().map(|&(k, p)| (alive[p], k)).collect();
        let Some((pose, _)) = self.solve_pose(features, &pairs, None)? else {
            return Ok(None);
        };
        let inliers = self.inliers_of(features, &pose, &pairs);
        Ok((inliers.len() >= 2 * self.config.min_inliers).then_some((pose, inliers)))
    }

    fn make_keyframe(
        &mut self,
        stamp: Timestamp,
        features: &Features,
        pose: Isometry3<f64>,
        inliers: &[(usize, usize)],
        detections: &[Detection],
    ) -> Result<(), SlamError> {
        let mut point_of = vec![None; features.len()];
        for &(p, k) in inliers {
            point_of[k] = Some(p);
        }
        if let Some(last) = self.keyframes.last() {
            let free_new: Vec<usize> = (0..features.len())
                .filter(|&k| point_of[k].is_none())
                .collect();
            let free_old: Vec<usize> = (0..last.features.len())
                .filter(|&k| last.point_of[k].is_none())
                .collect();
            let a: Vec<Descriptor> = free_old
                .iter()
                .map(|&k| last.features.descriptors[k])
                .collect();
            let b: Vec<Descriptor> = free_new.iter().map(|&k| features.descriptors[k]).collect();
            let matches: Vec<(usize, usize)> =
                match_mutual(&a, &b, self.config.max_descriptor_distance, 0.8)
                    .into_iter()
                    .map(|(i, j)| (free_old[i], free_new[j]))
                    .collect();
            let last_pose = last.camera_from_world;
            let last_features = last.features.clone();
            let new_points =
                self.triangulate(&last_pose, &last_features, &pose, features, &matches, None)?;
            let last_index = self.keyframes.len() - 1;
            for (i, j, p) in new_points {
                let index = self.add_point(
                    p,
                    features.descriptors[j],
                    features.points[j],
                    detections,
                    last_index + 1,
                );
                point_of[j] = Some(index);
                self.keyframes[last_index].point_of[i] = Some(index);
            }
        }
        self.keyframes.push(Keyframe {
            stamp,
            camera_from_world: pose,
            features: features.clone(),
            point_of,
            bow: self.bow_of(features),
        });
        self.frames_since_keyframe = 0;
        self.local_bundle_adjustment();
        self.close_loop()
    }

    /// Looks for an older keyframe showing the place the newest one sees, and closes the loop
    /// when one is verified (see [`crate::loop_closure`]).
    fn close_loop(&mut self) -> Result<(), SlamError> {
        let config = self.config.loop_closure.clone();
        let n = self.keyframes.len();
        if !config.enabled || self.vocabulary.is_none() || n < config.min_keyframe_gap + 2 {
            return Ok(());
        }
        let current = n - 1;
        if self
            .loop_closures
            .last()
            .is_some_and(|c| current < c.keyframe + config.cooldown_keyframes)
        {
            return Ok(());
        }
        let bow = &self.keyframes[current].bow;
        let neighbour = Vocabulary::score(bow, &self.keyframes[current - 1].bow);
        let threshold = config.min_score.max(config.min_score_ratio * neighbour);
        let mut scored: Vec<(usize, f32)> = (0..=current - config.min_keyframe_gap)
            .map(|j| (j, Vocabulary::score(bow, &self.keyframes[j].bow)))
            .filter(|&(_, score)| score >= threshold)
            .collect();
        scored.sort_by(|a, b| b.1.total_cmp(&a.1));
        for &(candidate, score) in scored.iter().take(config.candidates) {
            if let Some((similarity, pairs)) = self.verify_loop(current, candidate)? {
                self.apply_loop(current, candidate, score, similarity, &pairs);
                break;
            }
        }
        Ok(())
    }

    /// Matches the current keyframe's map points to those of the candidate and its two
    /// neighbours each side by descriptor, then places the current keyframe in the old map by
    /// PnP RANSAC on the old points (pixel-accurate, unlike a fit to noisy triangulated
    /// points). With `correct_scale`, the scale between the maps is the median ratio of the
    /// depths, in the current camera, of each matched old point and the current point of the
    /// same feature; otherwise 1. Returns
    /// `world_old_from_world_current` and the inlier `(current point, old point)` pairs.
    fn verify_loop(&self, current: usize, candidate: usize) -> Result<Option<LoopFix>, SlamError> {
        let config = &self.config.loop_closure;
        let kf = &self.keyframes[current];
        let ours: Vec<(usize, usize)> = kf
            .point_of
            .iter()
            .enumerate()
            .filter_map(|(k, p)| p.filter(|&p| self.map[p].alive).map(|p| (k, p)))
            .collect();
        let shared: std::collections::HashSet<usize> = ours.iter().map(|&(_, p)| p).collect();
        let Some(vocabulary) = &self.vocabulary else {
            return Ok(None);
        };
        // Features of the old place with their points, once per point, grouped by vocabulary
        // node: a current feature is compared only with those of its own node (DBoW2's direct
        // index), a tenth of the all-pairs work.
        let level = vocabulary.grouping_level();
        let mut theirs: Vec<(Descriptor, usize)> = Vec::new();
        let mut by_node: HashMap<u32, Vec<usize>> = HashMap::new();
        let mut seen = std::collections::HashSet::new();
        let last_old = (candidate + 2).min(current.saturating_sub(config.min_keyframe_gap));
        for old in candidate.saturating_sub(2)..=last_old {
            let old_kf = &self.keyframes[old];
            for (k, p) in old_kf.point_of.iter().enumerate() {
                if let Some(p) = *p
                    && self.map[p].alive
                    && !shared.contains(&p)
                    && seen.insert(p)
                {
                    let descriptor = old_kf.features.descriptors[k];
                    by_node
                        .entry(vocabulary.node(&descriptor, level))
                        .or_default()
                        .push(theirs.len());
                    theirs.push((descriptor, p));
                }
            }
        }
        let their_descriptors: Vec<Descriptor> = theirs.iter().map(|t| t.0).collect();
        // Best current feature per old point (the closest descriptor wins).
        let mut best_for_old: HashMap<usize, (usize, u32)> = HashMap::new();
        for (i, &(k, _)) in ours.iter().enumerate() {
            let descriptor = &kf.features.descriptors[k];
            let Some(group) = by_node.get(&vocabulary.node(descriptor, level)) else {
                continue;
            };
            if let Some((j, d)) = best_match(
                descriptor,
                &their_descriptors,
                group.iter().copied(),
                self.config.max_descriptor_distance,
                0.8,
            ) && best_for_old.get(&j).is_none_or(|&(_, old)| d < old)
            {
                best_for_old.insert(j, (i, d));
            }
        }
        let mut matches: Vec<(usize, usize)> =
            best_for_old.iter().map(|(&j, &(i, _))| (i, j)).collect();
        // Hash order is not the run's: sort, so that the same run closes the same loops.
        matches.sort_unstable();
        if matches.len() < config.min_inliers {
            return Ok(None);
        }
        // (old point, current feature) for PnP; the current point of each feature.
        let pairs: Vec<(usize, usize)> = matches
            .iter()
            .map(|&(i, j)| (theirs[j].1, ours[i].0))
            .collect();
        let current_point: HashMap<usize, usize> = ours.iter().copied().collect();
        let Some((camera_from_world_old, _)) = self.solve_pose(&kf.features, &pairs, None)? else {
            return Ok(None);
        };
        let inliers = self.inliers_of(&kf.features, &camera_from_world_old, &pairs);
        if inliers.len() < config.min_inliers {
            return Ok(None);
        }
        let mut ratios: Vec<f64> = inliers
            .iter()
            .filter_map(|&(old, k)| {
                let depth_old = (camera_from_world_old * self.map[old].position).z;
                let depth_ours =
                    (kf.camera_from_world * self.map[*current_point.get(&k)?].position).z;
                (depth_old > 0.0 && depth_ours > 0.0).then(|| depth_old / depth_ours)
            })
            .collect();
        if ratios.is_empty() || ratios.len() < config.min_inliers {
            return Ok(None);
        }
        ratios.sort_by(f64::total_cmp);
        let scale = if config.correct_scale {
            ratios[ratios.len() / 2]
        } else {
            1.0
        };
        let similarity = Similarity3::from_isometry(camera_from_world_old.inverse(), 1.0)
            * Similarity3::from_scaling(scale)
            * Similarity3::from_isometry(kf.camera_from_world, 1.0);
        let fused = inliers
            .iter()
            .filter_map(|&(old, k)| Some((*current_point.get(&k)?, old)))
            .collect();
        Ok(Some((similarity, fused)))
    }

    /// Corrects the map with a verified loop: pose graph over all keyframes, points moved with
    /// their reference keyframe, matched points fused into the old ones, the old place brought
    /// back into the local map.
    fn apply_loop(
        &mut self,
        current: usize,
        candidate: usize,
        score: f32,
        world_old_from_world_current: Similarity3<f64>,
        pairs: &[(usize, usize)],
    ) {
        let poses: Vec<Similarity3<f64>> = self
            .keyframes
            .iter()
            .map(|k| Similarity3::from_isometry(k.camera_from_world.inverse(), 1.0))
            .collect();
        let corrected_current = world_old_from_world_current * poses[current];
        self.loop_edges.push(GraphEdge {
            i: candidate,
            j: current,
            measured: poses[candidate].inverse() * corrected_current,
        });
        let mut edges: Vec<GraphEdge> = (1..poses.len())
            .map(|i| GraphEdge {
                i: i - 1,
                j: i,
                measured: poses[i - 1].inverse() * poses[i],
            })
            .collect();
        edges.extend(self.loop_edges.iter().copied());
        let mut nodes = poses.clone();
        optimise_pose_graph(
            &mut nodes,
            &edges,
            self.config.loop_closure.graph_iterations,
        );
        for point in self.map.iter_mut().filter(|p| p.alive) {
            let r = point.reference_keyframe.min(nodes.len() - 1);
            let point_in_camera = self.keyframes[r].camera_from_world * point.position;
            point.position = nodes[r] * point_in_camera;
        }
        for (kf, node) in self.keyframes.iter_mut().zip(&nodes) {
            kf.camera_from_world = node.isometry.inverse();
        }
        // Fuse the current duplicates into the old points.
        let mut merged: HashMap<usize, usize> = HashMap::new();
        for &(ours, theirs) in pairs {
            if ours != theirs && !merged.contains_key(&theirs) {
                merged.insert(ours, theirs);
            }
        }
        for (&ours, &theirs) in &merged {
            let observations = self.map[ours].observations;
            self.map[ours].alive = false;
            self.map[theirs].observations += observations;
        }
        for kf in &mut self.keyframes {
            for p in kf.point_of.iter_mut().flatten() {
                if let Some(&theirs) = merged.get(p) {
                    *p = theirs;
                }
            }
        }
        // The old place joins the local map, so tracking continues against it.
        for old in candidate.saturating_sub(2)..=(candidate + 2).min(current) {
            for p in self.keyframes[old].point_of.iter().flatten() {
                self.map[*p].last_seen = self.frame_index;
            }
        }
        let before = poses[current].isometry.translation.vector;
        let after = nodes[current].isometry.translation.vector;
        self.velocity.translation.vector *= nodes[current].scaling();
        self.camera_from_world = self.keyframes[current].camera_from_world;
        self.loop_closures.push(LoopClosure {
            stamp: self.keyframes[current].stamp,
            keyframe: current,
            matched_keyframe: candidate,
            matched_stamp: self.keyframes[candidate].stamp,
            score,
            inliers: pairs.len(),
            scale: world_old_from_world_current.scaling(),
            correction: (after - before).norm(),
            fused_points: merged.len(),
        });
    }

    /// Bundle adjustment of the last `ba_window` keyframes and their points, with up to
    /// `ba_fixed_neighbours` older keyframes that see those points held fixed. Observations
    /// that end far off are dropped.
    fn local_bundle_adjustment(&mut self) {
        let n = self.keyframes.len();
        let window = self.config.ba_window.min(n);
        if window < 3 {
            return;
        }
        let first = n - window;
        let mut point_slot: HashMap<usize, usize> = HashMap::new();
        let mut points = Vec::new();
        let mut obs = Vec::new();
        for (w, kf) in self.keyframes[first..].iter().enumerate() {
            for (f, p) in kf.point_of.iter().enumerate() {
                let Some(p) = *p else { continue };
                let slot = *point_slot.entry(p).or_insert_with(|| {
                    points.push(self.map[p].position);
                    points.len() - 1
                });
                let (x, y) = kf.features.points[f];
                obs.push(Observation {
                    pose: w,
                    point: slot,
                    pixel: (f64::from(x), f64::from(y)),
                });
            }
        }
        let mut poses: Vec<Isometry3<f64>> = self.keyframes[first..]
            .iter()
            .map(|k| k.camera_from_world)
            .collect();
        // Older keyframes that see the window's points join, fixed, as in ORB-SLAM's local BA:
        // their observations tie the window to the map behind it, which holds the scale (4 of
        // them: KITTI 07 0.31 -> 0.23 m APE, calm preset seed 3 0.061 -> 0.017 m). Then the
        // oldest window keyframe alone is fixed; a young map, with no older keyframes, fixes
        // two (gauge and scale).
        let mut outside = 0;
        for older in (0..first).rev() {
            if outside >= self.config.ba_fixed_neighbours {
                break;
            }
            let kf = &self.keyframes[older];
            let pose = window + outside;
            let seen = kf.point_of.iter().enumerate().filter_map(|(f, p)| {
                let slot = *point_slot.get(&(*p)?)?;
                let (x, y) = kf.features.points[f];
                Some(Observation {
                    pose,
                    point: slot,
                    pixel: (f64::from(x), f64::from(y)),
                })
            });
            let before = obs.len();
            obs.extend(seen);
            if obs.len() > before {
                poses.push(kf.camera_from_world);
                outside += 1;
            }
        }
        let fixed_in_window = if outside > 0 { 1 } else { 2 };
        let fixed: Vec<bool> = (0..window + outside)
            .map(|w| w < fixed_in_window || w >= window)
            .collect();
        crate::bundle::adjust(
            &self.intrinsics,
            &mut poses,
            &fixed,
            &mut points,
            &obs,
            &BundleConfig::default(),
        );
        for (kf, pose) in self.keyframes[first..].iter_mut().zip(&poses) {
            kf.camera_from_world = *pose;
        }
        for (&p, &slot) in &point_slot {
            self.map[p].position = points[slot];
        }
        let limit = 2.0 * BundleConfig::default().huber_px;
        for kf in &mut self.keyframes[first..] {
            for (f, p) in kf.point_of.iter_mut().enumerate() {
                let Some(index) = *p else { continue };
                let (x, y) = kf.features.points[f];
                let good = project(
                    &self.intrinsics,
                    &kf.camera_from_world,
                    &self.map[index].position,
                )
                .is_some_and(|(u, v, _)| (u - f64::from(x)).hypot(v - f64::from(y)) <= limit);
                if !good {
                    *p = None;
                }
            }
        }
        if let Some(last) = self.keyframes.last() {
            self.camera_from_world = last.camera_from_world;
        }
    }

    /// Gauss-Newton information of the reprojection errors of `inliers` (1 px), inverted, in
    /// uw-core's `[δt_world, δθ_world]` convention for `world_from_camera`.
    fn covariance(&self, pose: &Isometry3<f64>, inliers: &[(usize, usize)]) -> Matrix6<f64> {
        let world_from_camera = pose.inverse();
        let mut information = Matrix6::zeros();
        const H: f64 = 1e-6;
        for &(p, _) in inliers {
            let point = self.map[p].position;
            let base = project(&self.intrinsics, pose, &point);
            let Some((u0, v0, _)) = base else { continue };
            let mut jac = nalgebra::Matrix2x6::zeros();
            for axis in 0..6 {
                let mut delta = Vector3::zeros();
                delta[axis % 3] = H;
                let perturbed = if axis < 3 {
                    Isometry3::from_parts(
                        Translation3::from(world_from_camera.translation.vector + delta),
                        world_from_camera.rotation,
                    )
                } else {
                    Isometry3::from_parts(
                        world_from_camera.translation,
                        UnitQuaternion::from_scaled_axis(delta) * world_from_camera.rotation,
                    )
                };
                if let Some((u, v, _)) = project(&self.intrinsics, &perturbed.inverse(), &point) {
                    jac[(0, axis)] = (u - u0) / H;
                    jac[(1, axis)] = (v - v0) / H;
                }
            }
            information += jac.transpose() * jac;
        }
        information
            .try_inverse()
            .map_or_else(|| Matrix6::identity() * 1e6, |c| (c + c.transpose()) / 2.0)
    }

    fn observe(
        &mut self,
        inliers: &[(usize, usize)],
        features: &Features,
        detections: &[Detection],
    ) {
        for &(p, k) in inliers {
            let point = &mut self.map[p];
            point.last_seen = self.frame_index;
            point.observations += 1;
            if let Some(d) = Self::class_at(detections, features.points[k]) {
                let c = usize::from(d.class_id.0);
                if point.class_votes.len() <= c {
                    point.class_votes.resize(c + 1, 0);
                }
                point.class_votes[c] += 1;
                point.priority = point.priority.max(d.cleaning_priority);
            }
        }
    }

    fn frame_result(
        &self,
        stamp: Timestamp,
        state: TrackingState,
        inliers: &[(usize, usize)],
        is_keyframe: bool,
    ) -> TrackedFrame {
        TrackedFrame {
            stamp,
            world_from_camera: self.camera_from_world.inverse(),
            covariance: if state == TrackingState::Ok {
                self.covariance(&self.camera_from_world, inliers)
            } else {
                Matrix6::identity() * 1e6
            },
            state,
            inliers: inliers.len(),
            is_keyframe,
        }
    }

    /// Time order, size and buffer length of a frame.
    fn check_frame(&self, frame: &ImageFrame) -> Result<(), SlamError> {
        if let Some(last) = self.last_stamp
            && frame.stamp <= last
        {
            return Err(SlamError::OutOfOrder {
                stamp_s: frame.stamp.as_secs(),
                last_s: last.as_secs(),
            });
        }
        if (frame.width_px, frame.height_px)
            != (self.intrinsics.width_px, self.intrinsics.height_px)
        {
            return Err(SlamError::FrameSize {
                got: (frame.width_px, frame.height_px),
                expected: (self.intrinsics.width_px, self.intrinsics.height_px),
            });
        }
        if frame.data.len()
            != frame.width_px as usize * frame.height_px as usize * frame.format.channels()
        {
            return Err(SlamError::FrameBuffer {
                stamp_s: frame.stamp.as_secs(),
                bytes: frame.data.len(),
                width: frame.width_px,
                height: frame.height_px,
                format: frame.format,
            });
        }
        Ok(())
    }

    fn step(
        &mut self,
        frame: &ImageFrame,
        detections: &[Detection],
    ) -> Result<TrackedFrame, SlamError> {
        self.check_frame(frame)?;
        let (grey, mask) = self.grey_and_mask(frame, detections)?;
        let features = self.extractor.extract(&grey, &mask)?;
        self.last_stamp = Some(frame.stamp);
        self.frame_index += 1;
        if matches!(self.state, State::Initializing { .. }) {
            let initialised = self.try_initialise(&features, frame.stamp, detections)?;
            // Frames between the reference and the initialising one are posed afterwards
            // (a bounded wait: a long initialisation keeps only the latest).
            const MAX_PENDING: usize = 30;
            if initialised {
                self.pose_initialisation_frames()?;
            } else if self.is_initialisation_reference(frame.stamp) {
                self.pending_initialisation.clear();
            } else {
                if self.pending_initialisation.len() == MAX_PENDING {
                    self.pending_initialisation.remove(0);
                }
                self.pending_initialisation
                    .push((features.clone(), frame.stamp));
            }
            let state = if initialised {
                TrackingState::Ok
            } else {
                TrackingState::Initializing
            };
            let inliers: Vec<(usize, usize)> = self
                .keyframes
                .last()
                .map(|k| {
                    k.point_of
                        .iter()
                        .enumerate()
                        .filter_map(|(i, p)| p.map(|p| (p, i)))
                        .collect()
                })
                .unwrap_or_default();
            return Ok(self.frame_result(frame.stamp, state, &inliers, initialised));
        }
        let tracked = match self.state {
            State::Lost => self.relocalise(&features)?,
            // A failed projection search (a jerk the motion model missed) gets a global match
            // on the same frame before it counts as lost.
            _ => match self.track_frame(&features)? {
                Some(t) => Some(t),
                None => self.relocalise(&features)?,
            },
        };
        let Some((pose, inliers)) = tracked else {
            self.state = State::Lost;
            self.velocity = Isometry3::identity();
            return Ok(self.frame_result(frame.stamp, TrackingState::Lost, &[], false));
        };
        let was_lost = matches!(self.state, State::Lost);
        self.velocity = if was_lost {
            Isometry3::identity()
        } else {
            pose * self.camera_from_world.inverse()
        };
        self.camera_from_world = pose;
        self.state = State::Tracking;
        self.observe(&inliers, &features, detections);
        self.frames_since_keyframe += 1;
        let reference = self
            .keyframes
            .last()
            .map_or(0, |k| k.point_of.iter().filter(|p| p.is_some()).count());
        let is_keyframe = self.frames_since_keyframe >= self.config.keyframe_interval
            || (inliers.len() as f64) < self.config.keyframe_tracked_ratio * reference as f64;
        if is_keyframe {
            self.make_keyframe(frame.stamp, &features, pose, &inliers, detections)?;
        }
        Ok(self.frame_result(frame.stamp, TrackingState::Ok, &inliers, is_keyframe))
    }
}

impl Tracker for MonoTracker {
    fn track(
        &mut self,
        frame: &ImageFrame,
        detections: &[Detection],
    ) -> Result<TrackedFrame, StageError> {
        self.step(frame, detections).map_err(|e| {
            let kind = match e {
                SlamError::OutOfOrder { .. }
                | SlamError::FrameSize { .. }
                | SlamError::FrameBuffer { .. } => StageErrorKind::InvalidInput,
                _ => StageErrorKind::Fatal,
            };
            StageError::new("slam", kind, e)
        })
    }

    fn observe_gravity(&mut self, down_in_camera: UnitVector3<f64>) {
        self.down_in_camera = Some(down_in_camera);
    }

    fn intrinsics(&self) -> &CameraIntrinsics {
        &self.intrinsics
    }

    fn map_points(&self) -> Vec<SemanticMapPoint> {
        self.map
            .iter()
            .filter(|p| p.alive)
            .map(|p| {
                let class = p
                    .class_votes
                    .iter()
                    .enumerate()
                    .max_by_key(|(_, v)| **v)
                    .filter(|(_, v)| **v > 0)
                    .map(|(c, _)| ClassId(c as u16));
                SemanticMapPoint {
                    point_in_world: p.position,
                    class_id: class,
                    cleaning_priority: p.priority,
                    observations: p.observations,
                }
            })
            .collect()
    }

    fn map_origin_stamp(&self) -> Option<Timestamp> {
        // The first keyframe is the map frame and stays fixed in bundle adjustment.
        self.keyframes.first().map(|k| k.stamp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
