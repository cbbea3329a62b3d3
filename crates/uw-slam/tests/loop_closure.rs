//! Loop closure on a rendered lawn-mower survey that comes back over its start: the loop is
//! detected and closed, and the keyframe trajectory ends closer to the truth than the same run
//! without loop closure.

use uw_core::StampedMapPose;
use uw_sim::{Preset, SimConfig, Simulation};
use uw_slam::{MonoTracker, SlamConfig};
use uw_traj::{Alignment, Trajectory};

mod common;

type TestResult = Result<(), Box<dyn std::error::Error>>;

struct Outcome {
    tracked: usize,
    frames: usize,
    closures: Vec<uw_slam::loop_closure::LoopClosure>,
    keyframe_ape_m: f64,
    length_m: f64,
}

fn ape(
    reference: &Trajectory,
    keyframes: &[StampedMapPose],
) -> Result<(f64, f64), Box<dyn std::error::Error>> {
    let estimate = Trajectory {
        poses: keyframes
            .iter()
            .map(StampedMapPose::as_trajectory_pose)
            .collect(),
    };
    let report = common::report(reference, &estimate, Alignment::Sim3)?;
    Ok((report.ape.rmse, report.length_m))
}

fn survey(sim: &Simulation, loop_closure: bool) -> Result<Outcome, Box<dyn std::error::Error>> {
    let mut config = SlamConfig::default();
    config.loop_closure.enabled = loop_closure;
    let mut tracker = MonoTracker::new(*sim.intrinsics(), config)?;
    // Gravity from the accelerometer, as `eval slam` gives it.
    let feed = common::Feed {
        gravity: true,
        ..Default::default()
    };
    let run = common::track(sim, &mut tracker, feed)?;
    let (keyframe_ape_m, length_m) = ape(&run.reference, &tracker.keyframe_poses())?;
    Ok(Outcome {
        tracked: run.ok_frames(),
        frames: sim.frame_count(),
        closures: tracker.loop_closures().to_vec(),
        keyframe_ape_m,
        length_m,
    })
}

#[test]
fn lawn_mower_revisit_closes_the_loop_and_lowers_ape() -> TestResult {
    // Two 8 m lanes 4 m apart and back to the start (24 m), then along the first lane again.
    let mut config = SimConfig::preset(Preset::Calm, 5);
    config.area_m = [10.0, 6.0];
    config.duration_s = 62.0;
    let sim = Simulation::new(config)?;
    let with = survey(&sim, true)?;
    let without = survey(&sim, false)?;
    for c in &with.closures {
        eprintln!(
            "loop closed: keyframe {} at {:.1} s with keyframe {} at {:.1} s, score {:.3}, {} inliers, scale {:.3}, moved {:.3}, {} points fused",
            c.keyframe,
            c.stamp.as_secs(),
            c.matched_keyframe,
            c.matched_stamp.as_secs(),
            c.score,
            c.inliers,
            c.scale,
            c.correction,
            c.fused_points
        );
    }
    eprintln!(
        "lawn-mower {:.1} m: keyframe APE {:.3} m with loop closure, {:.3} m without; tracked {}/{} and {}/{}",
        with.length_m,
        with.keyframe_ape_m,
        without.keyframe_ape_m,
        with.tracked,
        with.frames,
        without.tracked,
        without.frames
    );
    assert!(!with.closures.is_empty(), "no loop closed");
    assert!(without.closures.is_empty());
    assert!(with.tracked as f64 >= 0.95 * with.frames as f64);
    assert!(
        with.keyframe_ape_m < without.keyframe_ape_m,
        "APE {} with loop closure, {} without",
        with.keyframe_ape_m,
        without.keyframe_ape_m
    );
    Ok(())
}
