//! [`MonoTracker`]: monocular keyframe SLAM against a local map, the state machine that runs
//! the stages of the other modules on each frame (ORB-SLAM3's Tracking thread, all in one
//! thread here):
//!
//! - `State::Initializing`: `crate::initialisation` builds the first map from two views
//!   (or a stereo pair); frames that waited for it are posed afterwards.
//! - `State::Tracking`: `crate::tracking` poses each frame against the local map; a
//!   keyframe (`crate::local_mapping`) is made when the view has moved on, followed by local
//!   bundle adjustment and loop detection ([`crate::loop_closure`]).
//! - `State::Lost`: relocalisation against the whole map until it succeeds.
//!
//! Poses inside the tracker are `camera_from_map`: the map frame is the first keyframe's
//! camera, with the monocular scale of the initialisation. uw-pipeline ties it to the world.

use std::collections::VecDeque;
use std::sync::Arc;

use nalgebra::{Isometry3, Matrix6, Point2, UnitVector3};
use opencv::core::{self, Mat, MatTraitConst, MatTraitConstManual};
use opencv::imgproc;
use uw_core::{
    CameraIntrinsics, Detection, ImageFrame, SemanticMapPoint, StageError, StageErrorKind,
    StampedMapPose, Timestamp, TrackedFrame, Tracker, TrackingState,
};

use crate::SlamError;
use crate::config::SlamConfig;
use crate::features::{Extractor, Features, Followed};
use crate::flow;
use crate::initialisation::{InitReference, InitialisationAttempts, MAX_PENDING_FRAMES};
use crate::loop_closure::{GraphEdge, LoopClosure};
use crate::map::{Map, project};
use crate::tracking::{Repair, UNKNOWN_COVARIANCE};
use crate::vocabulary::{BowVector, Vocabulary};

/// What a point optical flow follows stands for.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Source {
    /// A map point (while tracking) or a reference feature (while initialising), by index.
    Point(usize),
    /// A feature of the newest keyframe that has no map point yet.
    KeyframeFeature(usize),
}

/// Where the tracker is in its life; every frame goes through [`MonoTracker`]'s `step`, which
/// runs the stage this state calls for and moves to the next state.
#[derive(Debug)]
pub(crate) enum State {
    /// No map yet: waiting for a reference view, then for a second view far enough from it.
    Initializing { reference: Option<InitReference> },
    /// The last frame was posed against the map.
    Tracking,
    /// The last frame could not be posed: the next one is relocalised against the whole map.
    Lost,
}

#[derive(Debug)]
/// The monocular (and stereo-initialised) keyframe tracker: see the crate docs.
pub struct MonoTracker {
    pub(crate) config: SlamConfig,
    pub(crate) intrinsics: CameraIntrinsics,
    pub(crate) extractor: Extractor,
    pub(crate) contrast: crate::contrast::Contrast,
    pub(crate) state: State,
    pub(crate) map: Map,
    /// The latest frame's pose.
    pub(crate) camera_from_map: Isometry3<f64>,
    /// The constant-velocity model: the last frame-to-frame motion, `camera_from_map` of the
    /// newest frame times `map_from_camera` of the one before.
    pub(crate) velocity: Isometry3<f64>,
    pub(crate) frame_index: usize,
    pub(crate) frames_since_keyframe: usize,
    pub(crate) last_stamp: Option<Timestamp>,
    /// Shared with loop verification's thread (`loop_verification.rs`).
    pub(crate) vocabulary: Option<Arc<Vocabulary>>,
    /// Every accepted loop edge, kept for later pose-graph optimisations.
    pub(crate) loop_edges: Vec<GraphEdge>,
    pub(crate) loop_closures: Vec<LoopClosure>,
    /// A verified loop whose pose graph is being optimised (`loop_correction.rs`).
    pub(crate) pending_correction: Option<crate::loop_correction::PendingCorrection>,
    /// The newest keyframe's bundle adjustment and upkeep, finished at the next frame
    /// (`local_bundle.rs`).
    pub(crate) pending_local_mapping: Option<crate::local_bundle::PendingLocalMapping>,
    /// A keyframe's loop candidates being verified (`loop_verification.rs`).
    pub(crate) pending_verification: Option<crate::loop_verification::PendingVerification>,
    /// Verified loops refused (see [`Self::refused_loops`]).
    pub(crate) refused_loops: usize,
    /// After refusals, the keyframe from which loops are looked for again, and the wait that
    /// set it (0 after a closure; `loop_closure.rs`).
    pub(crate) loops_paused_until: Option<usize>,
    pub(crate) refusal_wait: usize,
    /// The latest loop candidates and how long each has been one; loop verifications run.
    pub(crate) candidate_streaks: crate::loop_closure::CandidateStreaks,
    pub(crate) loop_verifications: usize,
    /// Frames of the initialisation's attempts (references given up included), or lost before
    /// a new map's reference, waiting for a map to be posed in.
    pub(crate) pending_initialisation: Vec<(Features, Timestamp)>,
    /// Frames reported `Initializing`, posed once the map existed.
    pub(crate) late_poses: Vec<StampedMapPose>,
    /// The latest gravity hint, for the next frame.
    pub(crate) down_in_camera: Option<UnitVector3<f64>>,
    /// The previous frame's grey image, for optical flow.
    pub(crate) previous_grey: Option<Mat>,
    /// Burned-in overlays found so far (`static_mask.rs`).
    pub(crate) static_mask: crate::static_mask::StaticMask,
    /// The previous frame's features and, of those it tracked, `(map point, feature)`
    /// (empty unless it was tracked).
    pub(crate) previous_features: Features,
    pub(crate) previous_tracks: Vec<(usize, usize)>,
    /// Features of the newest keyframe without a map point, followed by optical flow:
    /// `(keyframe feature, previous frame's feature)`; the next keyframe triangulates them.
    pub(crate) keyframe_chains: Vec<(usize, usize)>,
    /// Seconds between the two frames the motion model was measured on.
    pub(crate) velocity_interval_s: Option<f64>,
    /// How far the monocular initialisation got.
    pub(crate) initialisation_attempts: InitialisationAttempts,
    /// The latest frame's pose inliers `(map point, feature)` and the pairs it triangulated
    /// (`matches.rs`).
    pub(crate) last_inliers: Vec<(usize, usize)>,
    pub(crate) last_triangulated: Vec<crate::matches::AcceptedMatch>,
    /// Whether features are followed by optical flow (`flow.rs`): as configured, since
    /// descriptor matches that no motion explains ([`SlamConfig::flow_fallback_attempts`]), or
    /// for a while after a lost frame ([`SlamConfig::flow_recovery_frames`]).
    pub(crate) flow_on: bool,
    /// The frame (index from 0) from which flow was first on.
    pub(crate) flow_since_frame: Option<usize>,
    /// Flow switched on by a lost frame, for a while (`recovery.rs`).
    pub(crate) flow_recovery: crate::recovery::FlowRecovery,
    /// The last frame tracked before the current loss, and the stamp of the latest tracked.
    pub(crate) last_tracked: Option<crate::recovery::LastTracked>,
    pub(crate) last_tracked_stamp: Option<Timestamp>,
    /// Where the map being initialised after a loss joins the old one (`recovery.rs`).
    pub(crate) map_link: Option<crate::recovery::MapLink>,
    /// The lengths of the latest tracked frame-to-frame steps, map units, oldest first (at
    /// most [`crate::recovery::STEPS_KEPT`]).
    pub(crate) recent_steps: VecDeque<f64>,
    /// The features of the frames lost in a row (the newest [`MAX_PENDING_FRAMES`]): posed in
    /// the new map if one starts.
    ///
    /// [`MAX_PENDING_FRAMES`]: crate::initialisation::MAX_PENDING_FRAMES
    pub(crate) lost_streak: Vec<(Features, Timestamp)>,
    /// The first keyframe of the newest map (0 unless a map was started after a loss).
    pub(crate) map_origin_keyframe: usize,
    /// New maps in a row lost before they made [`crate::recovery::ESTABLISHED_KEYFRAMES`]
    /// keyframes.
    pub(crate) failed_new_maps: usize,
    /// Frames (index from 0) that started a new map after a loss.
    pub(crate) new_maps_at: Vec<usize>,
}

/// What optical flow followed into a frame's features ([`MonoTracker::features_of`]).
#[derive(Debug, Clone, Default)]
pub(crate) struct Links {
    /// `(map point, feature)`.
    pub(crate) points: Vec<(usize, usize)>,
    /// `(newest keyframe's feature, feature)`.
    pub(crate) chains: Vec<(usize, usize)>,
}

impl MonoTracker {
    /// A tracker for frames of `intrinsics`; a configuration out of range is refused.
    pub fn new(intrinsics: CameraIntrinsics, config: SlamConfig) -> Result<Self, SlamError> {
        let vocabulary = match (&config.loop_closure.vocabulary, config.loop_closure.enabled) {
            (_, false) => None,
            (None, true) => Some(Arc::new(Vocabulary::embedded()?)),
            (Some(path), true) => Some(Arc::new(Vocabulary::load(path)?)),
        };
        Ok(Self {
            extractor: Extractor::new(config.features.clone())?,
            contrast: crate::contrast::Contrast::new(&config.contrast)?,
            vocabulary,
            loop_edges: Vec::new(),
            loop_closures: Vec::new(),
            pending_correction: None,
            pending_local_mapping: None,
            pending_verification: None,
            refused_loops: 0,
            loops_paused_until: None,
            refusal_wait: 0,
            candidate_streaks: crate::loop_closure::CandidateStreaks::default(),
            loop_verifications: 0,
            pending_initialisation: Vec::new(),
            late_poses: Vec::new(),
            down_in_camera: None,
            previous_grey: None,
            static_mask: crate::static_mask::StaticMask::default(),
            previous_features: Features::default(),
            previous_tracks: Vec::new(),
            keyframe_chains: Vec::new(),
            velocity_interval_s: None,
            initialisation_attempts: InitialisationAttempts::default(),
            last_inliers: Vec::new(),
            last_triangulated: Vec::new(),
            flow_on: config.optical_flow,
            flow_since_frame: config.optical_flow.then_some(0),
            flow_recovery: crate::recovery::FlowRecovery::default(),
            last_tracked: None,
            last_tracked_stamp: None,
            map_link: None,
            recent_steps: VecDeque::new(),
            lost_streak: Vec::new(),
            map_origin_keyframe: 0,
            failed_new_maps: 0,
            new_maps_at: Vec::new(),
            config,
            intrinsics,
            state: State::Initializing { reference: None },
            map: Map::default(),
            camera_from_map: Isometry3::identity(),
            velocity: Isometry3::identity(),
            frame_index: 0,
            frames_since_keyframe: 0,
            last_stamp: None,
        })
    }

    /// Frames (index from 0) from which a new map was started after a loss
    /// ([`SlamConfig::new_map_after_lost_s`]), each joined to the one before where that one
    /// lost track.
    pub fn new_maps_at(&self) -> &[usize] {
        &self.new_maps_at
    }

    /// Keyframes in the map.
    pub fn keyframe_count(&self) -> usize {
        self.map.keyframes.len()
    }

    /// Keyframes in the map that are not culled (what [`SlamConfig::max_live_keyframes`]
    /// bounds).
    pub fn live_keyframe_count(&self) -> usize {
        self.map.keyframes.iter().filter(|k| !k.culled).count()
    }

    /// The first frame (index from 0) whose features were followed by optical flow: 0 when
    /// configured, later when descriptor matching could not initialise
    /// ([`SlamConfig::flow_fallback_attempts`]) or lost a frame
    /// ([`SlamConfig::flow_fallback_on_loss`]); `None` if flow was never on.
    pub fn optical_flow_since(&self) -> Option<usize> {
        self.flow_since_frame
    }

    /// Frames (index from 0) at which flow switched on by a loss was switched off again
    /// ([`SlamConfig::flow_recovery_frames`]).
    pub fn optical_flow_off_at(&self) -> &[usize] {
        &self.flow_recovery.switched_off_at
    }

    /// Points in the map.
    pub fn map_point_count(&self) -> usize {
        self.map.alive_points()
    }

    /// How far the monocular initialisation attempts got: why a tracker that never
    /// initialised did not.
    pub fn initialisation_attempts(&self) -> InitialisationAttempts {
        self.initialisation_attempts
    }

    /// The settings it runs with.
    pub fn config(&self) -> &SlamConfig {
        &self.config
    }

    /// The loops closed so far, in order.
    pub fn loop_closures(&self) -> &[LoopClosure] {
        &self.loop_closures
    }

    /// Verified loops refused: their correction, or their pose graph's, implausibly large for
    /// the path travelled ([`crate::loop_closure::LoopConfig::max_correction_per_path`]), or a
    /// pose graph that diverged.
    pub fn refused_loops(&self) -> usize {
        self.refused_loops
    }

    /// Loop candidates verified geometrically so far, closed or not (see
    /// [`crate::loop_closure::LoopConfig::consistent_keyframes`]).
    pub fn loop_verifications(&self) -> usize {
        self.loop_verifications
    }

    /// Poses of frames that [`Tracker::track`] reported `Initializing`, found once the
    /// monocular initialisation succeeded: the reference frame (the map origin, identity) and
    /// each frame of the attempts before (up to 30, earlier references included) that
    /// relocalisation, or a window search around the origin, places in the map.
    /// Drained by the call; a trajectory export merges them by stamp.
    pub fn take_late_poses(&mut self) -> Vec<StampedMapPose> {
        std::mem::take(&mut self.late_poses)
    }

    pub(crate) fn bow_of(&self, features: &Features) -> BowVector {
        self.vocabulary
            .as_ref()
            .map(|v| v.transform(&features.descriptors))
            .unwrap_or_default()
    }

    /// Keyframes' stamps and poses (after bundle adjustment and loop correction).
    pub fn keyframe_poses(&self) -> Vec<StampedMapPose> {
        self.map
            .keyframes
            .iter()
            .map(|k| StampedMapPose {
                stamp: k.stamp,
                map_from_camera: k.camera_from_map.inverse(),
            })
            .collect()
    }

    pub(crate) fn grey_and_mask(
        &mut self,
        frame: &ImageFrame,
        detections: &[Detection],
    ) -> Result<(Mat, Mat), SlamError> {
        let (w, h) = (frame.width_px as i32, frame.height_px as i32);
        let grey = self.contrast.apply(crate::features::grey_image(frame)?)?;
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

    /// Updates the overlay detector with `grey` and clears its blocks from `mask`.
    fn mask_overlays(&mut self, grey: &Mat, mask: &mut Mat) -> Result<(), SlamError> {
        let config = &self.config.static_mask;
        if !config.enabled {
            return Ok(());
        }
        let (w, h) = (grey.cols() as usize, grey.rows() as usize);
        self.static_mask.observe(config, grey.data_bytes()?, w, h);
        for (x, y, bw, bh) in self.static_mask.rectangles(config) {
            imgproc::rectangle(
                mask,
                core::Rect::new(x as i32, y as i32, bw as i32, bh as i32),
                core::Scalar::all(0.0),
                imgproc::FILLED,
                imgproc::LINE_8,
                0,
            )?;
        }
        Ok(())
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
            map_from_camera: self.camera_from_map.inverse(),
            covariance: if state == TrackingState::Ok {
                self.covariance(&self.camera_from_map, inliers)
            } else {
                Matrix6::identity() * UNKNOWN_COVARIANCE
            },
            state,
            inliers: inliers.len(),
            is_keyframe,
        }
    }

    /// Time order, size and buffer length of a frame.
    pub(crate) fn check_frame(&self, frame: &ImageFrame) -> Result<(), SlamError> {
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

    /// One frame through the state machine: checked, features extracted (off the boxes of
    /// moving classes), then initialisation or tracking as the state says.
    fn step(
        &mut self,
        frame: &ImageFrame,
        detections: &[Detection],
    ) -> Result<TrackedFrame, SlamError> {
        self.check_frame(frame)?;
        let (grey, mut mask) = self.grey_and_mask(frame, detections)?;
        self.mask_overlays(&grey, &mut mask)?;
        let interval_s = self.last_stamp.map(|last| frame.stamp - last);
        // The last keyframe's upkeep finishes here, before anything reads the map: before
        // optical flow projects map points, else after extraction, which it overlaps.
        if self.flow_on {
            self.settle_local_mapping()?;
        }
        let (mut features, mut links) =
            self.features_of(&grey, &mask, &self.predicted_motion(interval_s))?;
        self.settle_local_mapping()?;
        let mut motion = self.predicted_motion(interval_s);
        if self.config.gap_motion_hypotheses
            && matches!(self.state, State::Tracking)
            && self.motion_is_stretched(interval_s)
        {
            (features, links, motion) =
                self.likeliest_gap_motion(&grey, &mask, (features, links), motion)?;
        }
        self.last_stamp = Some(frame.stamp);
        self.frame_index += 1;
        self.map
            .forget_stale(self.frame_index, self.config.local_map_frames);
        self.last_inliers.clear();
        self.last_triangulated.clear();
        let result = match self.state {
            State::Initializing { .. } => {
                self.step_initialising(&features, &links.points, frame.stamp, detections)
            }
            State::Tracking | State::Lost => {
                let tracked = self.track_or_recover(
                    &grey,
                    &mask,
                    (features, links),
                    frame.stamp,
                    (&motion, interval_s),
                    detections,
                )?;
                features = tracked.0;
                self.start_new_map_after_loss(
                    Some(&grey),
                    &features,
                    frame.stamp,
                    tracked.1.state,
                )?;
                Ok(tracked.1)
            }
        };
        self.previous_grey = Some(grey);
        self.previous_features = features;
        result
    }

    /// Features of `grey` outside `mask`, with those optical flow followed from the last frame
    /// (when on, starting where `motion` puts them): `(map point, feature)` links and
    /// `(keyframe feature, feature)` chains.
    pub(crate) fn features_of(
        &mut self,
        grey: &Mat,
        mask: &Mat,
        motion: &Isometry3<f64>,
    ) -> Result<(Features, Links), SlamError> {
        let (followed, sources) = self.follow(grey, motion)?;
        let (features, feature_of) = self.extractor.extract_with(grey, mask, &followed)?;
        let (mut links, mut chains) = (Vec::new(), Vec::new());
        for (source, k) in sources.into_iter().zip(feature_of) {
            match (source, k) {
                (Source::Point(p), Some(k)) => links.push((p, k)),
                (Source::KeyframeFeature(i), Some(k)) => chains.push((i, k)),
                (_, None) => {}
            }
        }
        Ok((
            features,
            Links {
                points: links,
                chains,
            },
        ))
    }

    /// Where optical flow finds, in `grey`, what the last frame had: the initialisation
    /// reference's features while initialising, the tracked features while tracking. Returns
    /// them as features to describe here, with their sources (reference feature or map point).
    /// While tracking, flow starts where the motion model over `interval_s` puts each point:
    /// its projection for a map point, the predicted rotation's for a keyframe feature.
    fn follow(
        &mut self,
        grey: &Mat,
        motion: &Isometry3<f64>,
    ) -> Result<(Vec<Followed>, Vec<Source>), SlamError> {
        let (true, Some(previous)) = (self.flow_on, &self.previous_grey) else {
            return Ok((Vec::new(), Vec::new()));
        };
        let (mut followed, mut sources) = (Vec::new(), Vec::new());
        match &mut self.state {
            State::Initializing {
                reference: Some(reference),
            } => {
                let alive: Vec<usize> = (0..reference.tracked.len())
                    .filter(|&i| reference.tracked[i].is_some())
                    .collect();
                let from: Vec<(f32, f32)> =
                    alive.iter().filter_map(|&i| reference.tracked[i]).collect();
                for (i, at) in alive
                    .into_iter()
                    .zip(flow::track(previous, grey, &from, None)?)
                {
                    reference.tracked[i] = at;
                    if let Some(at) = at {
                        followed.push(Followed::of(&reference.features, i, at));
                        sources.push(Source::Point(i));
                    }
                }
            }
            State::Tracking => {
                let tracked = self
                    .previous_tracks
                    .iter()
                    .map(|&(p, k)| (Source::Point(p), k));
                let chained = self
                    .keyframe_chains
                    .iter()
                    .map(|&(i, k)| (Source::KeyframeFeature(i), k));
                let all: Vec<(Source, usize)> = tracked.chain(chained).collect();
                let from: Vec<(f32, f32)> = all
                    .iter()
                    .map(|&(_, k)| self.previous_features.points[k])
                    .collect();
                let predicted = motion * self.camera_from_map;
                let guesses: Vec<(f32, f32)> = all
                    .iter()
                    .zip(&from)
                    .map(|(&(source, _), &pixel)| {
                        let projected = match source {
                            Source::Point(p) => {
                                project(&self.intrinsics, &predicted, &self.map.points[p].position)
                            }
                            Source::KeyframeFeature(_) => None,
                        };
                        projected
                            .map(|q| (q.x as f32, q.y as f32))
                            .unwrap_or_else(|| rotated(&self.intrinsics, motion, pixel))
                    })
                    .collect();
                let to = flow::track(previous, grey, &from, Some(&guesses))?;
                for (&(source, k), at) in all.iter().zip(to) {
                    let alive = match source {
                        Source::Point(p) => self.map.points[p].alive,
                        Source::KeyframeFeature(_) => true,
                    };
                    if let Some(at) = at
                        && alive
                    {
                        followed.push(Followed::of(&self.previous_features, k, at));
                        sources.push(source);
                    }
                }
            }
            State::Initializing { reference: None } | State::Lost => {}
        }
        Ok((followed, sources))
    }

    /// `Initializing`: tries the two-view start; the frames since the first attempt (references
    /// given up included) wait, a bounded number, to be posed once the map exists.
    pub(crate) fn step_initialising(
        &mut self,
        features: &Features,
        followed: &[(usize, usize)],
        stamp: Timestamp,
        detections: &[Detection],
    ) -> Result<TrackedFrame, SlamError> {
        let reference_before = match &self.state {
            State::Initializing { reference: Some(r) } => Some((r.features.clone(), r.stamp)),
            _ => None,
        };
        let initialised = self.try_initialise(features, followed, stamp, detections)?;
        if initialised {
            // The frame that initialises is tracked: a loss after it is timed from here.
            self.last_tracked_stamp = Some(stamp);
            self.pose_initialisation_frames()?;
        } else {
            // A reference given up for a newer one waits to be posed like any other frame.
            let replaced =
                reference_before.filter(|(_, before)| !self.is_initialisation_reference(*before));
            let waiting =
                (!self.is_initialisation_reference(stamp)).then(|| (features.clone(), stamp));
            for frame in replaced.into_iter().chain(waiting) {
                if self.pending_initialisation.len() == MAX_PENDING_FRAMES {
                    self.pending_initialisation.remove(0);
                }
                self.pending_initialisation.push(frame);
            }
        }
        let state = if initialised {
            TrackingState::Ok
        } else {
            TrackingState::Initializing
        };
        let inliers = self.newest_keyframe_points();
        if initialised {
            self.remember_tracks(&inliers);
            self.chain_from_newest_keyframe();
        }
        Ok(self.frame_result(stamp, state, &inliers, initialised))
    }

    /// Starts the flow chains at the newest keyframe's features that have no map point (this
    /// frame is that keyframe).
    pub(crate) fn chain_from_newest_keyframe(&mut self) {
        self.keyframe_chains = self.map.keyframes.last().map_or_else(Vec::new, |kf| {
            (0..kf.point_of.len())
                .filter(|&k| kf.point_of[k].is_none())
                .map(|k| (k, k))
                .collect()
        });
    }

    /// The newest keyframe's `(map point, feature)` pairs.
    pub(crate) fn newest_keyframe_points(&self) -> Vec<(usize, usize)> {
        self.map.keyframes.last().map_or_else(Vec::new, |k| {
            k.point_of
                .iter()
                .enumerate()
                .filter_map(|(i, p)| p.map(|p| (p, i)))
                .collect()
        })
    }

    /// The `(map point, feature)` pairs this frame tracked, for optical flow into the next.
    pub(crate) fn remember_tracks(&mut self, inliers: &[(usize, usize)]) {
        self.previous_tracks = inliers.to_vec();
    }

    /// `Tracking` or `Lost`: poses the frame (tracking, else relocalisation), updates the
    /// motion model and makes a keyframe when the view has moved on.
    pub(crate) fn step_tracking(
        &mut self,
        features: &Features,
        followed: &[(usize, usize)],
        chains: &[(usize, usize)],
        stamp: Timestamp,
        (motion, interval_s): (&Isometry3<f64>, Option<f64>),
        detections: &[Detection],
    ) -> Result<TrackedFrame, SlamError> {
        let tracked = match self.state {
            State::Lost => self.relocalise(features)?,
            // A failed projection search (a jerk the motion model missed) gets a global match
            // on the same frame before it counts as lost, and then the search again with a
            // PnP fit that ran away from its consensus repaired. Repaired first, the frames
            // that relocalisation placed (against the best keyframes of the whole map, not
            // the recent points) go to the local map instead, and a long survey drifts two to
            // three times as far (docs/results.md, soak, sessions 30-31).
            _ => match self.track_frame(features, followed, motion, Repair::Never)? {
                Some(t) => Some(t),
                None => match self.relocalise(features)? {
                    Some(t) => Some(t),
                    None => self.track_frame(features, followed, motion, Repair::RunAway)?,
                },
            },
        };
        let Some((pose, inliers)) = tracked else {
            self.reset_motion_on_loss();
            return Ok(self.frame_result(stamp, TrackingState::Lost, &[], false));
        };
        let was_lost = matches!(self.state, State::Lost);
        (self.velocity, self.velocity_interval_s) = if was_lost {
            (Isometry3::identity(), None)
        } else {
            (pose * self.camera_from_map.inverse(), interval_s)
        };
        self.remember_tracks(&inliers);
        self.last_inliers.clone_from(&inliers);
        self.camera_from_map = pose;
        if !was_lost {
            self.remember_step();
        }
        self.state = State::Tracking;
        self.observe(&inliers, features, detections);
        self.frames_since_keyframe += 1;
        let reference = self
            .map
            .keyframes
            .last()
            .map_or(0, |k| k.point_of.iter().filter(|p| p.is_some()).count());
        let is_keyframe = self.frames_since_keyframe >= self.config.keyframe_interval
            || (inliers.len() as f64) < self.config.keyframe_tracked_ratio * reference as f64;
        if is_keyframe {
            let chains = self.flow_on.then_some(chains);
            // Flow's tracks and chains from it are set when its upkeep finishes.
            self.make_keyframe(stamp, features, pose, &inliers, chains, detections)?;
        } else {
            self.keyframe_chains = chains.to_vec();
        }
        Ok(self.frame_result(stamp, TrackingState::Ok, &inliers, is_keyframe))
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
        self.map.semantic_points()
    }

    fn finish(&mut self) {
        // An error at the end has no frame to report it on: the keyframe's loop is dropped.
        let _ = self.settle_local_mapping();
        let _ = self.settle_loop_verification();
        self.finish_loop_correction();
    }

    fn maps_started_after_loss(&self) -> usize {
        self.new_maps_at.len()
    }

    fn map_origin_stamp(&self) -> Option<Timestamp> {
        // The first keyframe is the map frame and stays fixed in bundle adjustment.
        self.map.keyframes.first().map(|k| k.stamp)
    }
}

/// Where `pixel` moves under the rotation of `motion` alone (`camera_new_from_camera_old`):
/// the prediction for a point of unknown depth, right for far points and for turns.
fn rotated(
    intrinsics: &CameraIntrinsics,
    motion: &Isometry3<f64>,
    (x, y): (f32, f32),
) -> (f32, f32) {
    let ray = intrinsics.unproject(&Point2::new(f64::from(x), f64::from(y)), 1.0);
    intrinsics
        .project(&(motion.rotation * ray))
        .map_or((x, y), |q| (q.x as f32, q.y as f32))
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::test_scene::{Scene, TestResult, camera_at, stamp, tracker};

    #[test]
    fn the_state_machine_initialises_tracks_loses_and_relocalises() -> TestResult {
        let scene = Scene::new(400, 13);
        let mut t = tracker(false)?;
        let state_at = |t: &mut MonoTracker,
                        s: f64,
                        features: &Features|
         -> Result<TrackingState, SlamError> {
            let initialising = matches!(t.state, State::Initializing { .. });
            let frame = if initialising {
                t.step_initialising(features, &[], stamp(s)?, &[])?
            } else {
                let motion = t.predicted_motion(None);
                t.step_tracking(features, &[], &[], stamp(s)?, (&motion, None), &[])?
            };
            Ok(frame.state)
        };
        let view = |x: f64| scene.seen_from(&camera_at(Vector3::new(x, 0.0, 0.0))).0;
        assert_eq!(
            state_at(&mut t, 0.0, &view(0.0))?,
            TrackingState::Initializing
        );
        // Too little parallax yet: still initialising, and this frame waits to be posed.
        assert_eq!(
            state_at(&mut t, 1.0, &view(0.002))?,
            TrackingState::Initializing
        );
        assert_eq!(state_at(&mut t, 2.0, &view(0.3))?, TrackingState::Ok);
        let late = t.take_late_poses();
        assert_eq!(late.len(), 2, "the reference and the frame that waited");
        for x in [0.35, 0.4, 0.45] {
            assert_eq!(state_at(&mut t, 10.0 * x, &view(x))?, TrackingState::Ok);
        }
        assert!(matches!(t.state, State::Tracking));
        // Somewhere the map has never been: lost, and the motion model is reset.
        let (strange, _) = Scene::new(400, 14).seen_from(&Isometry3::identity());
        assert_eq!(state_at(&mut t, 5.0, &strange)?, TrackingState::Lost);
        assert!(matches!(t.state, State::Lost));
        assert_eq!(t.velocity, Isometry3::identity());
        // Back over the map: relocalised.
        assert_eq!(state_at(&mut t, 6.0, &view(0.4))?, TrackingState::Ok);
        assert!(matches!(t.state, State::Tracking));
        Ok(())
    }
}
