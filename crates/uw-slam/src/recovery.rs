//! What tracking does when a frame is lost (ORB-SLAM3's relocalisation path, for a camera that
//! logs at a low rate over repetitive texture): the lost frame is tried again from the state
//! before the loss, under each [`Retry`] in turn (optical flow switched on, other predictions
//! of the motion), and while lost, later frames are followed by flow from the last frame
//! tracked before the loss, seeded by the whole image's shift ([`crate::flow::image_shift`]).
//! A loss that none of this ends starts a new map, joined to the old one where it lost track
//! ([`MapLink`]; ORB-SLAM3's atlas without its merge).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use opencv::core::Mat;
use uw_core::{CameraIntrinsics, Detection, Timestamp, TrackedFrame, TrackingState};

use crate::SlamError;
use crate::features::Features;
use crate::flow;
use crate::initialisation::{InitReference, MAX_PENDING_FRAMES};
use crate::tracker::{Links, MonoTracker, State};

/// The last frame tracked before a loss, kept to follow later frames from by flow.
#[derive(Debug)]
pub(crate) struct LastTracked {
    grey: Mat,
    features: Features,
    motion: MotionState,
    stamp: Option<Timestamp>,
}

/// How many tracked steps [`MonoTracker::remember_step`] keeps: their median is the step a map
/// started after a loss takes as its scale. Twenty spans a turn, where a few steps are short.
pub(crate) const STEPS_KEPT: usize = 20;

/// A loss lasts at least this many frames before a new map starts, however long the gap.
const NEW_MAP_MIN_LOST_FRAMES: usize = 2;

/// A map with this many keyframes has held: a new map lost before it has so many failed.
pub(crate) const ESTABLISHED_KEYFRAMES: usize = 5;

/// After this many failed new maps in a row, a loss starts no more until tracking holds a map
/// again: a view that no map can hold would otherwise start one every few frames, each adding
/// keyframes and points (ORB-SLAM3 resets such young maps).
const MAX_FAILED_NEW_MAPS: usize = 3;

/// Where a map started after a loss joins the old one, ORB-SLAM3's atlas without its merge:
/// its reference frame at the old map's last tracked pose, turned as the whole image has
/// turned since then, and its scale from the old map's steps.
#[derive(Debug, Clone)]
pub(crate) struct MapLink {
    /// The old map's last tracked pose turned by the image's shift since: the new map's
    /// reference frame is put there.
    pub(crate) camera_from_map: Isometry3<f64>,
    /// The median length of the old map's last tracked frame-to-frame steps, map units.
    pub(crate) step: f64,
    /// The reference frame's index.
    pub(crate) frame: usize,
}

impl MapLink {
    /// The scale of a two-view start from the reference to frame `frame` whose motion's
    /// translation is `baseline` long: the old map's step per frame, since a low-rate camera's
    /// gaps need not be motion.
    pub(crate) fn scale(&self, frame: usize, baseline: f64) -> f64 {
        let frames = frame.saturating_sub(self.frame).max(1) as f64;
        self.step * frames / baseline.max(f64::EPSILON)
    }
}

/// Optical flow switched on by a lost frame, for a while
/// ([`SlamConfig::flow_recovery_frames`]): a countdown over the frames tracked with it.
///
/// [`SlamConfig::flow_recovery_frames`]: crate::SlamConfig::flow_recovery_frames
#[derive(Debug, Default)]
pub(crate) struct FlowRecovery {
    /// Tracked frames until flow is switched off; `None` where flow is off or on for good.
    frames_left: Option<usize>,
    /// Times a loss has switched flow on: each lasts twice as long as the one before.
    times_on: u32,
    /// Frames (index from 0) at which it was switched off.
    pub(crate) switched_off_at: Vec<usize>,
}

/// One more try at a frame tracking lost ([`MonoTracker::retries`]).
struct Retry {
    /// Follow the last frame's features by optical flow from now on.
    switch_flow_on: bool,
    /// The predicted motion, `camera_new_from_camera_old`.
    motion: Isometry3<f64>,
}

/// The part of [`MonoTracker`] that a lost frame resets, kept to track the frame again.
#[derive(Debug)]
pub(crate) struct MotionState {
    velocity: Isometry3<f64>,
    velocity_interval_s: Option<f64>,
    previous_tracks: Vec<(usize, usize)>,
    keyframe_chains: Vec<(usize, usize)>,
}

impl MonoTracker {
    /// After a loss that relocalisation has not ended for [`SlamConfig::new_map_after_lost_s`]
    /// (and [`NEW_MAP_MIN_LOST_FRAMES`] frames), this frame, if it has the features to start
    /// from, becomes the reference of a new map, as ORB-SLAM3 starts a new map in its atlas;
    /// the new map continues the old one's frame and scale through a [`MapLink`]. The old map
    /// stays: relocalisation can still find it. `grey` is the frame's image, for the turn since
    /// the last tracked frame (none: no turn).
    ///
    /// [`SlamConfig::new_map_after_lost_s`]: crate::SlamConfig::new_map_after_lost_s
    pub(crate) fn start_new_map_after_loss(
        &mut self,
        grey: Option<&Mat>,
        features: &Features,
        stamp: Timestamp,
        state: TrackingState,
    ) -> Result<(), SlamError> {
        let newest_map_keyframes = self
            .map
            .keyframes
            .len()
            .saturating_sub(self.map_origin_keyframe);
        if state != TrackingState::Lost {
            self.lost_streak.clear();
            if newest_map_keyframes >= ESTABLISHED_KEYFRAMES {
                self.failed_new_maps = 0;
            }
            return Ok(());
        }
        let Some(after_s) = self.config.new_map_after_lost_s else {
            return Ok(());
        };
        if self.failed_new_maps >= MAX_FAILED_NEW_MAPS {
            return Ok(());
        }
        let lost_for_s = self.last_tracked_stamp.map_or(0.0, |t| stamp - t);
        // A frame with too few features to initialise from (a blank or blinded view) is no
        // reference: the loss goes on, and relocalisation keeps trying the old map.
        if self.lost_streak.len() + 1 < NEW_MAP_MIN_LOST_FRAMES
            || lost_for_s < after_s
            || features.len() < self.config.init_min_matches
        {
            if self.lost_streak.len() == MAX_PENDING_FRAMES {
                self.lost_streak.remove(0);
            }
            self.lost_streak.push((features.clone(), stamp));
            return Ok(());
        }
        let mut steps: Vec<f64> = self.recent_steps.iter().copied().collect();
        steps.sort_by(f64::total_cmp);
        let Some(&step) = steps.get(steps.len() / 2) else {
            return Ok(());
        };
        let frame = self.frame_index.saturating_sub(1);
        if !self.new_maps_at.is_empty() && newest_map_keyframes < ESTABLISHED_KEYFRAMES {
            self.failed_new_maps += 1;
        }
        // A loss in a turn (the SUBVO pool's first: the view moves 135-166 px over its 7-13 s
        // gaps) would otherwise start the new map facing where the old one last looked.
        let turn = match grey {
            Some(grey) => self.turn_since_last_tracked(grey)?,
            None => Isometry3::identity(),
        };
        self.map_link = Some(MapLink {
            camera_from_map: turn * self.camera_from_map,
            step,
            frame,
        });
        self.new_maps_at.push(frame);
        self.last_tracked = None;
        // The frames lost before this one wait, as those after it do, to be posed once the
        // new map exists.
        self.pending_initialisation = std::mem::take(&mut self.lost_streak);
        self.state = State::Initializing {
            reference: Some(InitReference::at(features, stamp, self.down_in_camera)),
        };
        Ok(())
    }

    /// The rotation (`camera_new_from_camera_old`) from the last frame tracked before the loss
    /// to `grey` that the whole image's shift implies (phase correlation); none without such
    /// a frame or a clear shift.
    fn turn_since_last_tracked(&self, grey: &Mat) -> Result<Isometry3<f64>, SlamError> {
        let Some(last) = &self.last_tracked else {
            return Ok(Isometry3::identity());
        };
        Ok(
            flow::image_shift(&last.grey, grey)?.map_or_else(Isometry3::identity, |shift| {
                rotation_for_shift(&self.intrinsics, shift)
            }),
        )
    }

    /// Keeps the length of the frame-to-frame step just tracked (the motion model's).
    pub(crate) fn remember_step(&mut self) {
        if self.recent_steps.len() == STEPS_KEPT {
            self.recent_steps.pop_front();
        }
        self.recent_steps
            .push_back(self.velocity.translation.vector.norm());
    }

    /// A frame through tracking (or relocalisation while lost), then through the recovery of
    /// a lost frame: its features and what came of it.
    pub(crate) fn track_or_recover(
        &mut self,
        grey: &Mat,
        mask: &Mat,
        (mut features, links): (Features, Links),
        stamp: Timestamp,
        (motion, interval_s): (&Isometry3<f64>, Option<f64>),
        detections: &[Detection],
    ) -> Result<(Features, TrackedFrame), SlamError> {
        let before_loss = matches!(self.state, State::Tracking).then(|| self.motion_state());
        let was_lost = matches!(self.state, State::Lost);
        let mut result = self.step_tracking(
            &features,
            &links.points,
            &links.chains,
            stamp,
            (motion, interval_s),
            detections,
        )?;
        if let Some(before) = before_loss.filter(|_| result.state == TrackingState::Lost) {
            // Tracked again under each retry in turn, from the state before the loss,
            // until one holds the frame.
            self.restore_motion_state(&before);
            let retries = self.retries(interval_s, grey)?;
            if retries.is_empty() {
                self.reset_motion_on_loss();
            }
            for retry in retries {
                self.restore_motion_state(&before);
                if retry.switch_flow_on && !self.flow_on {
                    self.switch_flow_on_for_recovery();
                }
                let (refollowed, links) = self.features_of(grey, mask, &retry.motion)?;
                features = refollowed;
                result = self.step_tracking(
                    &features,
                    &links.points,
                    &links.chains,
                    stamp,
                    (&retry.motion, interval_s),
                    detections,
                )?;
                if result.state != TrackingState::Lost {
                    break;
                }
            }
            if result.state == TrackingState::Lost
                && let Some(grey) = &self.previous_grey
            {
                self.last_tracked = Some(LastTracked {
                    grey: grey.clone(),
                    features: self.previous_features.clone(),
                    motion: before,
                    stamp: self.last_tracked_stamp,
                });
            }
        }
        if was_lost
            && result.state == TrackingState::Lost
            && let Some(relocalised) = self.relocalise_by_flow(grey, mask, stamp, detections)?
        {
            (features, result) = relocalised;
        }
        if result.state == TrackingState::Ok {
            self.last_tracked = None;
            self.last_tracked_stamp = Some(stamp);
            self.count_down_flow_recovery();
        }
        Ok((features, result))
    }

    /// Flow on after a lost frame, for [`SlamConfig::flow_recovery_frames`] tracked frames
    /// times two for each earlier time.
    ///
    /// [`SlamConfig::flow_recovery_frames`]: crate::SlamConfig::flow_recovery_frames
    fn switch_flow_on_for_recovery(&mut self) {
        self.keep_flow_on();
        let recovery = &mut self.flow_recovery;
        let frames = self.config.flow_recovery_frames;
        recovery.frames_left =
            (frames > 0).then(|| frames.saturating_mul(2_usize.saturating_pow(recovery.times_on)));
        recovery.times_on = recovery.times_on.saturating_add(1);
    }

    /// Flow switched on by a loss is switched off once its tracked frames are done.
    fn count_down_flow_recovery(&mut self) {
        let Some(left) = self.flow_recovery.frames_left.as_mut() else {
            return;
        };
        *left = left.saturating_sub(1);
        if *left == 0 {
            self.flow_on = false;
            self.flow_recovery.frames_left = None;
            let frame = self.frame_index.saturating_sub(1);
            self.flow_recovery.switched_off_at.push(frame);
        }
    }

    /// Flow on for good (the initialisation's fallback): no countdown any more.
    pub(crate) fn keep_flow_on(&mut self) {
        self.flow_on = true;
        self.flow_since_frame
            .get_or_insert(self.frame_index.saturating_sub(1));
        self.flow_recovery.frames_left = None;
    }

    /// A lost frame followed by flow from the last tracked one, from where the whole image's
    /// shift puts its points: on repetitive texture, where relocalisation by descriptors finds
    /// the wrong tiles. `None` (still lost, the last tracked frame kept) where it fails.
    fn relocalise_by_flow(
        &mut self,
        grey: &Mat,
        mask: &Mat,
        stamp: Timestamp,
        detections: &[Detection],
    ) -> Result<Option<(Features, TrackedFrame)>, SlamError> {
        if !self.flow_on {
            return Ok(None);
        }
        let Some(last) = self.last_tracked.take() else {
            return Ok(None);
        };
        let motion = flow::image_shift(&last.grey, grey)?
            .map_or_else(Isometry3::identity, |shift| {
                rotation_for_shift(&self.intrinsics, shift)
            });
        self.restore_motion_state(&last.motion);
        self.previous_grey = Some(last.grey.clone());
        self.previous_features = last.features.clone();
        let (features, links) = self.features_of(grey, mask, &motion)?;
        let interval_s = last.stamp.map(|s| stamp - s);
        let result = self.step_tracking(
            &features,
            &links.points,
            &links.chains,
            stamp,
            (&motion, interval_s),
            detections,
        )?;
        if result.state == TrackingState::Ok {
            return Ok(Some((features, result)));
        }
        self.last_tracked = Some(last);
        Ok(None)
    }

    /// How a frame that tracking has just lost is tried again, in order (with the motion
    /// model as before the loss):
    /// - with optical flow switched on, where it is off ([`SlamConfig::flow_fallback_on_loss`]),
    ///   from the frame before: descriptors lost the frame, flow may follow it;
    /// - with other predictions of the motion ([`SlamConfig::retry_motion_hypotheses`]): where
    ///   this interval is not the model's, the model over its own interval (one step); the
    ///   rotation that moves the image as a whole as phase correlation finds; no motion. A
    ///   low-rate camera's long gap need not be motion (the vehicle slowed or stopped), and a
    ///   turn the model missed moves the whole view.
    fn retries(&self, interval_s: Option<f64>, grey: &Mat) -> Result<Vec<Retry>, SlamError> {
        let flow = self.config.flow_fallback_on_loss && !self.flow_on;
        let model = self.predicted_motion(interval_s);
        let mut motions = Vec::new();
        if flow {
            motions.push(model);
        }
        if self.config.retry_motion_hypotheses {
            if self.motion_is_stretched(interval_s) {
                motions.push(self.velocity);
            }
            if let Some(previous) = &self.previous_grey
                && let Some(shift) = flow::image_shift(previous, grey)?
            {
                motions.push(rotation_for_shift(&self.intrinsics, shift));
            }
            motions.push(Isometry3::identity());
        }
        Ok(motions
            .into_iter()
            .map(|motion| Retry {
                switch_flow_on: flow,
                motion,
            })
            .collect())
    }

    /// What a lost frame resets: the state, the motion model and the points followed.
    pub(crate) fn motion_state(&self) -> MotionState {
        MotionState {
            velocity: self.velocity,
            velocity_interval_s: self.velocity_interval_s,
            previous_tracks: self.previous_tracks.clone(),
            keyframe_chains: self.keyframe_chains.clone(),
        }
    }

    /// A lost frame: no motion model, nothing followed.
    pub(crate) fn reset_motion_on_loss(&mut self) {
        self.state = State::Lost;
        self.velocity = Isometry3::identity();
        self.velocity_interval_s = None;
        self.previous_tracks.clear();
        self.keyframe_chains.clear();
    }

    fn restore_motion_state(&mut self, before: &MotionState) {
        self.state = State::Tracking;
        self.velocity = before.velocity;
        self.velocity_interval_s = before.velocity_interval_s;
        self.previous_tracks.clone_from(&before.previous_tracks);
        self.keyframe_chains.clone_from(&before.keyframe_chains);
    }
}

/// The rotation (`camera_new_from_camera_old`) that moves the image centre by `(dx, dy)`
/// pixels: a turn about the camera's y axis for `dx`, about its x axis for `dy`.
fn rotation_for_shift(intrinsics: &CameraIntrinsics, (dx, dy): (f64, f64)) -> Isometry3<f64> {
    let yaw = (dx / intrinsics.fx).atan();
    let pitch = -(dy / intrinsics.fy).atan();
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw),
    )
}

#[cfg(test)]
mod tests {
    use nalgebra::Point2;

    use super::*;
    use crate::test_scene::{Scene, TestResult, camera_at, stamp, tracker};

    /// One frame through the state machine as `MonoTracker::step` drives it, without images.
    fn frame(t: &mut MonoTracker, s: f64, features: &Features) -> Result<TrackingState, SlamError> {
        t.frame_index += 1;
        let stamp = stamp(s)?;
        let state = if matches!(t.state, State::Initializing { .. }) {
            t.step_initialising(features, &[], stamp, &[])?.state
        } else {
            let motion = t.predicted_motion(None);
            let state = t
                .step_tracking(features, &[], &[], stamp, (&motion, None), &[])?
                .state;
            if state == TrackingState::Ok {
                // As `track_or_recover` keeps it.
                t.last_tracked_stamp = Some(stamp);
            }
            t.start_new_map_after_loss(None, features, stamp, state)?;
            state
        };
        Ok(state)
    }

    /// The camera centre of `camera_from_map`, map frame.
    fn centre(camera_from_map: &Isometry3<f64>) -> Vector3<f64> {
        camera_from_map.inverse().translation.vector
    }

    #[test]
    fn a_new_map_after_a_turn_faces_where_the_view_has_turned() -> TestResult {
        use opencv::core::{self, Rect, Scalar, Size};
        use opencv::imgproc;
        use opencv::prelude::*;

        // A mottled view, then the same view 48 px further left: the camera turned right.
        let mut noise = Mat::new_rows_cols_with_default(480, 720, core::CV_8UC1, Scalar::all(0.0))?;
        core::set_rng_seed(3)?;
        core::randu(&mut noise, &Scalar::all(0.0), &Scalar::all(255.0))?;
        let mut wide = Mat::default();
        imgproc::gaussian_blur_def(&noise, &mut wide, Size::new(15, 15), 4.0)?;
        let before = Mat::roi(&wide, Rect::new(0, 0, 640, 480))?.try_clone()?;
        let after = Mat::roi(&wide, Rect::new(48, 0, 640, 480))?.try_clone()?;
        let mut t = tracker(false)?;
        assert_eq!(t.turn_since_last_tracked(&after)?, Isometry3::identity());
        t.last_tracked = Some(LastTracked {
            grey: before,
            features: Features::default(),
            motion: t.motion_state(),
            stamp: None,
        });
        let turn = t.turn_since_last_tracked(&after)?;
        // A far point at the centre of the view before is 48 px left of it after.
        let ray = t.intrinsics.unproject(&Point2::new(320.0, 240.0), 1.0);
        let seen = t
            .intrinsics
            .project(&(turn.rotation * ray))
            .ok_or("behind the camera")?;
        assert!(
            (seen.x - 272.0).abs() < 3.0 && (seen.y - 240.0).abs() < 3.0,
            "{seen:?}"
        );
        assert_eq!(turn.translation.vector, Vector3::zeros());
        Ok(())
    }

    #[test]
    fn views_no_map_holds_start_a_bounded_number_of_new_maps() -> TestResult {
        let view = |seed: u64, x: f64| {
            Scene::new(400, seed)
                .seen_from(&camera_at(Vector3::new(x, 0.0, 0.0)))
                .0
        };
        let mut t = tracker(false)?;
        frame(&mut t, 0.0, &view(13, 0.0))?;
        for (s, x) in [(1.0, 0.3), (2.0, 0.4), (3.0, 0.5), (4.0, 0.6)] {
            frame(&mut t, s, &view(13, x))?;
        }
        // Each new place is seen long enough for a new map to start and initialise, then left
        // for the next: every new map fails young.
        let mut s = 5.0;
        for place in 20..28 {
            for x in [0.0, 0.05, 0.35] {
                frame(&mut t, s, &view(place, x))?;
                s += 1.0;
            }
        }
        assert_eq!(t.new_maps_at().len(), 1 + MAX_FAILED_NEW_MAPS);
        Ok(())
    }

    #[test]
    fn a_long_loss_starts_a_new_map_where_the_old_one_left_off_at_its_scale() -> TestResult {
        let (old_place, new_place) = (Scene::new(400, 13), Scene::new(400, 14));
        let view = |scene: &Scene, x: f64| scene.seen_from(&camera_at(Vector3::new(x, 0.0, 0.0))).0;
        for new_maps in [false, true] {
            let mut t = tracker(false)?;
            if !new_maps {
                t.config.new_map_after_lost_s = None;
            }
            // Initialised over 0.3 m, then steps of 0.1 m a second.
            frame(&mut t, 0.0, &view(&old_place, 0.0))?;
            for (s, x) in [(1.0, 0.3), (2.0, 0.4), (3.0, 0.5), (4.0, 0.6)] {
                assert_eq!(frame(&mut t, s, &view(&old_place, x))?, TrackingState::Ok);
            }
            let map_per_m = (centre(&t.camera_from_map)
                - t.map.keyframes[1]
                    .camera_from_map
                    .inverse()
                    .translation
                    .vector)
                .norm()
                / 0.3;
            let last_tracked = centre(&t.camera_from_map);
            // Then somewhere never mapped, for two frames and 2 s: a new map there.
            assert_eq!(
                frame(&mut t, 5.0, &view(&new_place, 0.7))?,
                TrackingState::Lost
            );
            assert_eq!(
                frame(&mut t, 6.0, &view(&new_place, 0.8))?,
                TrackingState::Lost
            );
            if !new_maps {
                assert!(matches!(t.state, State::Lost));
                assert!(t.new_maps_at().is_empty());
                continue;
            }
            assert!(matches!(
                t.state,
                State::Initializing { reference: Some(_) }
            ));
            assert_eq!(t.new_maps_at(), [6]);
            // Three more steps of 0.1 m give the new map its parallax.
            let mut states = Vec::new();
            for (s, x) in [(7.0, 0.9), (8.0, 1.0), (9.0, 1.1)] {
                states.push(frame(&mut t, s, &view(&new_place, x))?);
            }
            assert_eq!(states.last(), Some(&TrackingState::Ok), "{states:?}");
            // The lost frame before the new map's reference, the reference and the frames
            // that waited are posed once the new map exists.
            let late: Vec<f64> = t
                .take_late_poses()
                .iter()
                .map(|p| p.stamp.as_secs())
                .collect();
            for s in [5.0, 6.0] {
                assert!(late.contains(&s), "{late:?}");
            }
            // The new map's first pose is the old map's last, and its scale the old map's step:
            // 0.3 m on from where the old map last tracked, along x.
            let moved = (centre(&t.camera_from_map) - last_tracked) / map_per_m;
            assert!(
                (moved - Vector3::new(0.3, 0.0, 0.0)).norm() < 0.02,
                "{moved:?}"
            );
            // Its two first keyframes hold the gauge: they stay where they were put.
            let origin = t.map_origin_keyframe;
            assert!(origin > 0);
            assert!(
                (centre(&t.map.keyframes[origin].camera_from_map) - last_tracked).norm() < 1e-9
            );
        }
        Ok(())
    }

    #[test]
    fn flow_switched_on_by_a_loss_goes_off_after_its_frames_twice_as_late_each_time() -> TestResult
    {
        let mut t = tracker(false)?;
        t.config.flow_recovery_frames = 3;
        let mut off_after = Vec::new();
        for _ in 0..3 {
            t.frame_index += 1;
            t.switch_flow_on_for_recovery();
            let mut tracked = 0;
            while t.flow_on {
                t.frame_index += 1;
                t.count_down_flow_recovery();
                tracked += 1;
                assert!(tracked <= 12, "flow never switched off");
            }
            off_after.push(tracked);
        }
        assert_eq!(off_after, [3, 6, 12]);
        assert_eq!(t.optical_flow_since(), Some(0), "the first time is kept");
        assert_eq!(t.optical_flow_off_at(), [3, 10, 23]);
        // Flow the initialisation's fallback switches on stays on, countdown or not.
        t.switch_flow_on_for_recovery();
        t.keep_flow_on();
        for _ in 0..100 {
            t.count_down_flow_recovery();
        }
        assert!(t.flow_on);
        // 0 keeps flow switched on by a loss for good.
        let mut t = tracker(false)?;
        t.config.flow_recovery_frames = 0;
        t.switch_flow_on_for_recovery();
        for _ in 0..100 {
            t.count_down_flow_recovery();
        }
        assert!(t.flow_on);
        Ok(())
    }

    #[test]
    fn the_rotation_for_an_image_shift_moves_the_centre_by_it() {
        let intrinsics = crate::test_scene::intrinsics();
        let centre = Point2::new(intrinsics.cx, intrinsics.cy);
        for shift in [(131.0, 10.0), (-40.0, -25.0), (0.0, 0.0)] {
            let motion = rotation_for_shift(&intrinsics, shift);
            let ray = intrinsics.unproject(&centre, 1.0);
            let moved = intrinsics
                .project(&(motion.rotation * ray))
                .map(|q| (q.x - centre.x, q.y - centre.y));
            let (dx, dy) = moved.unwrap_or((f64::NAN, f64::NAN));
            // Pitch after yaw moves the centre's column by a little: well under a pixel here.
            assert!(
                (dx - shift.0).hypot(dy - shift.1) < 1.0,
                "{shift:?} -> ({dx}, {dy})"
            );
            assert_eq!(motion.translation.vector, Vector3::zeros());
        }
    }
}
