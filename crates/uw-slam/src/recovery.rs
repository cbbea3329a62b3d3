//! What tracking does when a frame is lost (ORB-SLAM3's relocalisation path, for a camera that
//! logs at a low rate over repetitive texture): the lost frame is tried again from the state
//! before the loss, under each [`Retry`] in turn (optical flow switched on, other predictions
//! of the motion), and while lost, later frames are followed by flow from the last frame
//! tracked before the loss, seeded by the whole image's shift ([`crate::flow::image_shift`]).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use opencv::core::Mat;
use uw_core::{CameraIntrinsics, Detection, Timestamp, TrackedFrame, TrackingState};

use crate::SlamError;
use crate::features::Features;
use crate::flow;
use crate::tracker::{Links, MonoTracker, State};

/// The last frame tracked before a loss, kept to follow later frames from by flow.
#[derive(Debug)]
pub(crate) struct LastTracked {
    grey: Mat,
    features: Features,
    motion: MotionState,
    stamp: Option<Timestamp>,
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
                    self.flow_on = true;
                    self.flow_since_frame = Some(self.frame_index.saturating_sub(1));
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
        }
        Ok((features, result))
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
