//! [`MonoTracker`]: monocular keyframe SLAM against a local map, the state machine that runs
//! the stages of the other modules on each frame (ORB-SLAM3's Tracking thread, all in one
//! thread here):
//!
//! - [`State::Initializing`]: [`crate::initialisation`] builds the first map from two views
//!   (or a stereo pair); frames that waited for it are posed afterwards.
//! - [`State::Tracking`]: [`crate::tracking`] poses each frame against the local map; a
//!   keyframe ([`crate::local_mapping`]) is made when the view has moved on, followed by local
//!   bundle adjustment and loop detection ([`crate::loop_closure`]).
//! - [`State::Lost`]: relocalisation against the whole map until it succeeds.
//!
//! Poses inside the tracker are `camera_from_map`: the map frame is the first keyframe's
//! camera, with the monocular scale of the initialisation. uw-pipeline ties it to the world.

use nalgebra::{Isometry3, Matrix6, UnitVector3};
use opencv::core::{self, Mat};
use opencv::imgproc;
use uw_core::{
    CameraIntrinsics, Detection, ImageFrame, SemanticMapPoint, StageError, StageErrorKind,
    StampedMapPose, Timestamp, TrackedFrame, Tracker, TrackingState,
};

use crate::SlamError;
use crate::config::SlamConfig;
use crate::features::{Extractor, Features};
use crate::initialisation::{InitReference, MAX_PENDING_FRAMES};
use crate::loop_closure::{GraphEdge, LoopClosure};
use crate::map::Map;
use crate::tracking::UNKNOWN_COVARIANCE;
use crate::vocabulary::{BowVector, Vocabulary};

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
pub struct MonoTracker {
    pub(crate) config: SlamConfig,
    pub(crate) intrinsics: CameraIntrinsics,
    pub(crate) extractor: Extractor,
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
    pub(crate) vocabulary: Option<Vocabulary>,
    /// Every accepted loop edge, kept for later pose-graph optimisations.
    pub(crate) loop_edges: Vec<GraphEdge>,
    pub(crate) loop_closures: Vec<LoopClosure>,
    /// Frames after the initialisation reference, waiting for a map to be posed in.
    pub(crate) pending_initialisation: Vec<(Features, Timestamp)>,
    /// Frames reported `Initializing`, posed once the map existed.
    pub(crate) late_poses: Vec<StampedMapPose>,
    /// The latest gravity hint, for the next frame.
    pub(crate) down_in_camera: Option<UnitVector3<f64>>,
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
            map: Map::default(),
            camera_from_map: Isometry3::identity(),
            velocity: Isometry3::identity(),
            frame_index: 0,
            frames_since_keyframe: 0,
            last_stamp: None,
        })
    }

    pub fn keyframe_count(&self) -> usize {
        self.map.keyframes.len()
    }

    pub fn map_point_count(&self) -> usize {
        self.map.alive_points()
    }

    /// The loops closed so far, in order.
    pub fn loop_closures(&self) -> &[LoopClosure] {
        &self.loop_closures
    }

    /// Poses of frames that [`Tracker::track`] reported `Initializing`, found once the
    /// monocular initialisation succeeded: the reference frame (the map origin, identity) and
    /// each frame between it and the initialising one that PnP places in the first map.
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
        let (grey, mask) = self.grey_and_mask(frame, detections)?;
        let features = self.extractor.extract(&grey, &mask)?;
        self.last_stamp = Some(frame.stamp);
        self.frame_index += 1;
        match self.state {
            State::Initializing { .. } => {
                self.step_initialising(&features, frame.stamp, detections)
            }
            State::Tracking | State::Lost => self.step_tracking(&features, frame.stamp, detections),
        }
    }

    /// `Initializing`: tries the two-view start; frames between the reference and the
    /// initialising one wait (a bounded number) to be posed once the map exists.
    fn step_initialising(
        &mut self,
        features: &Features,
        stamp: Timestamp,
        detections: &[Detection],
    ) -> Result<TrackedFrame, SlamError> {
        let initialised = self.try_initialise(features, stamp, detections)?;
        if initialised {
            self.pose_initialisation_frames()?;
        } else if self.is_initialisation_reference(stamp) {
            self.pending_initialisation.clear();
        } else {
            if self.pending_initialisation.len() == MAX_PENDING_FRAMES {
                self.pending_initialisation.remove(0);
            }
            self.pending_initialisation.push((features.clone(), stamp));
        }
        let state = if initialised {
            TrackingState::Ok
        } else {
            TrackingState::Initializing
        };
        let inliers: Vec<(usize, usize)> = self
            .map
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
        Ok(self.frame_result(stamp, state, &inliers, initialised))
    }

    /// `Tracking` or `Lost`: poses the frame (tracking, else relocalisation), updates the
    /// motion model and makes a keyframe when the view has moved on.
    fn step_tracking(
        &mut self,
        features: &Features,
        stamp: Timestamp,
        detections: &[Detection],
    ) -> Result<TrackedFrame, SlamError> {
        let tracked = match self.state {
            State::Lost => self.relocalise(features)?,
            // A failed projection search (a jerk the motion model missed) gets a global match
            // on the same frame before it counts as lost.
            _ => match self.track_frame(features)? {
                Some(t) => Some(t),
                None => self.relocalise(features)?,
            },
        };
        let Some((pose, inliers)) = tracked else {
            self.state = State::Lost;
            self.velocity = Isometry3::identity();
            return Ok(self.frame_result(stamp, TrackingState::Lost, &[], false));
        };
        let was_lost = matches!(self.state, State::Lost);
        self.velocity = if was_lost {
            Isometry3::identity()
        } else {
            pose * self.camera_from_map.inverse()
        };
        self.camera_from_map = pose;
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
            self.make_keyframe(stamp, features, pose, &inliers, detections)?;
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

    fn map_origin_stamp(&self) -> Option<Timestamp> {
        // The first keyframe is the map frame and stays fixed in bundle adjustment.
        self.map.keyframes.first().map(|k| k.stamp)
    }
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
                t.step_initialising(features, stamp(s)?, &[])?
            } else {
                t.step_tracking(features, stamp(s)?, &[])?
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
