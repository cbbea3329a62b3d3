//! Shared by the data-driven tests: tracking a rendered mission, and uw-traj's error of a
//! trajectory against the truth.

use std::ops::Range;

use uw_core::{ImuGravity, StampedPose, Tracker, TrackingState};
use uw_sim::Simulation;
use uw_slam::MonoTracker;
use uw_traj::{Alignment, Association, EvalConfig, TrajError, TrajReport, Trajectory};

/// The report of `estimate` against `reference`, poses matched by stamp (within 10 ms).
pub fn report(
    reference: &Trajectory,
    estimate: &Trajectory,
    alignment: Alignment,
) -> Result<TrajReport, TrajError> {
    let config = EvalConfig {
        alignment,
        association: Some(Association {
            max_diff_s: 0.01,
            offset_s: 0.0,
        }),
        ..EvalConfig::default()
    };
    Ok(uw_traj::evaluate(reference, estimate, &config)?.0)
}

/// What tracking a run gave: the true camera poses, the tracked ones, the state per frame.
pub struct Tracked {
    pub reference: Trajectory,
    pub estimate: Trajectory,
    pub states: Vec<TrackingState>,
}

impl Tracked {
    pub fn ok_frames(&self) -> usize {
        self.states
            .iter()
            .filter(|s| **s == TrackingState::Ok)
            .count()
    }
}

/// How [`track`] feeds the tracker.
#[derive(Default)]
pub struct Feed {
    /// The first frame (a stereo start has already used frame 0).
    pub from: usize,
    /// Gate features with the simulator's boxes.
    pub gated: bool,
    /// Give the tracker gravity from the simulated accelerometer.
    pub gravity: bool,
    /// Frames blacked out.
    pub blank: Option<Range<usize>>,
    /// Stop before this frame.
    pub until: Option<usize>,
}

/// Tracks the frames of `sim` as `feed` says.
pub fn track(
    sim: &Simulation,
    tracker: &mut MonoTracker,
    feed: Feed,
) -> Result<Tracked, Box<dyn std::error::Error>> {
    let mut run = Tracked {
        reference: Trajectory::default(),
        estimate: Trajectory::default(),
        states: Vec::new(),
    };
    let gravity = feed
        .gravity
        .then(|| ImuGravity::from_measurements(sim.measurements()));
    let camera_from_body = sim.body_from_camera().rotation.inverse();
    let until = feed.until.unwrap_or(usize::MAX).min(sim.frame_count());
    for i in feed.from..until {
        let mut frame = sim.render(i)?;
        let boxes = if feed.gated {
            sim.truth_boxes(&frame)
        } else {
            Vec::new()
        };
        if feed.blank.as_ref().is_some_and(|b| b.contains(&i)) {
            frame.image.data.iter_mut().for_each(|v| *v = 0);
        }
        if let Some(down_in_body) = gravity
            .as_ref()
            .and_then(|g| g.down_in_body(frame.image.stamp))
        {
            tracker.observe_gravity(camera_from_body * down_in_body);
        }
        let out = tracker.track(&frame.image, &boxes)?;
        run.states.push(out.state);
        if let Some(gt) = sim.frame_ground_truth(i) {
            run.reference.poses.push(StampedPose {
                stamp: gt.stamp,
                world_from_body: gt.world_from_body * sim.body_from_camera(),
            });
        }
        if out.state == TrackingState::Ok {
            run.estimate.poses.push(StampedPose {
                stamp: out.stamp,
                world_from_body: out.map_from_camera,
            });
        }
    }
    // The mission has ended: a loop correction still being optimised goes into the map.
    tracker.finish();
    Ok(run)
}
