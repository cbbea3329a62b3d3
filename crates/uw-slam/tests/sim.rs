//! uw-slam on rendered uw-sim missions: tracking rate and accuracy on the calm preset, and
//! recovery by relocalisation after the camera goes blank for a second.

use uw_core::{Tracker, TrackingState};
use uw_sim::{Preset, SimConfig, Simulation};
use uw_slam::{MonoTracker, SlamConfig};
use uw_traj::Alignment;

mod common;

type TestResult = Result<(), Box<dyn std::error::Error>>;

struct Run {
    states: Vec<TrackingState>,
    ok_frames: usize,
    ape_rmse_m: f64,
    length_m: f64,
}

fn run(
    seconds: f64,
    blank: Option<std::ops::Range<usize>>,
) -> Result<Run, Box<dyn std::error::Error>> {
    let mut config = SimConfig::preset(Preset::Calm, 3);
    config.duration_s = seconds;
    let sim = Simulation::new(config)?;
    let mut tracker = MonoTracker::new(*sim.intrinsics(), SlamConfig::default())?;
    let run = common::track(
        &sim,
        &mut tracker,
        common::Feed {
            blank,
            ..Default::default()
        },
    )?;
    let report = common::report(&run.reference, &run.estimate, Alignment::Sim3)?;
    Ok(Run {
        ok_frames: run.ok_frames(),
        states: run.states,
        ape_rmse_m: report.ape.rmse,
        length_m: report.length_m,
    })
}

#[test]
fn calm_mission_is_tracked_accurately() -> TestResult {
    let r = run(60.0, None)?;
    let ok = r.ok_frames;
    let rate = ok as f64 / r.states.len() as f64;
    eprintln!(
        "calm 60 s: {ok}/{} frames tracked, APE {:.3} m over {:.1} m",
        r.states.len(),
        r.ape_rmse_m,
        r.length_m
    );
    assert!(rate >= 0.98, "tracked {rate}");
    assert!(
        r.ape_rmse_m <= 0.01 * r.length_m,
        "APE {} m over {} m",
        r.ape_rmse_m,
        r.length_m
    );
    Ok(())
}

#[test]
fn blank_second_is_recovered_by_relocalisation() -> TestResult {
    let blank = 150..160; // 1 s at 10 Hz
    let r = run(25.0, Some(blank.clone()))?;
    assert!(
        r.states[blank.clone()]
            .iter()
            .all(|s| *s == TrackingState::Lost),
        "{:?}",
        &r.states[blank.clone()]
    );
    let after = &r.states[blank.end..];
    let recovered = after
        .iter()
        .position(|s| *s == TrackingState::Ok)
        .ok_or("never relocalised")?;
    let ok_after = after.iter().filter(|s| **s == TrackingState::Ok).count();
    eprintln!(
        "blank frames 150-159: relocalised {recovered} frames after, {ok_after}/{} ok since; APE {:.3} m",
        after.len(),
        r.ape_rmse_m
    );
    assert!(recovered <= 2, "relocalised only after {recovered} frames");
    assert!(ok_after as f64 >= 0.95 * after.len() as f64);
    assert!(
        r.ape_rmse_m <= 0.01 * r.length_m,
        "APE {} m over {} m",
        r.ape_rmse_m,
        r.length_m
    );
    Ok(())
}

/// Current preset, seed 2: a straight start over flat seabed, where a homography's two
/// solutions triangulate nearly as many points each (355 and 321) and the essential matrix
/// picks the false one. Gravity from the accelerometer picks the level plane.
#[test]
fn gravity_resolves_a_planar_start() -> TestResult {
    let mut config = SimConfig::preset(Preset::Current, 2);
    config.duration_s = 60.0;
    let sim = Simulation::new(config)?;
    let mut ape = Vec::new();
    for gravity in [true, false] {
        let mut tracker = MonoTracker::new(*sim.intrinsics(), SlamConfig::default())?;
        let feed = common::Feed {
            gravity,
            until: Some(100),
            ..Default::default()
        };
        let run = common::track(&sim, &mut tracker, feed)?;
        let report = common::report(&run.reference, &run.estimate, Alignment::Sim3)?;
        eprintln!(
            "current seed 2, 10 s, gravity {gravity}: {}/100 tracked, APE {:.3} m over {:.1} m",
            run.ok_frames(),
            report.ape.rmse,
            report.length_m
        );
        ape.push(report.ape.rmse / report.length_m);
    }
    assert!(
        ape[0] <= 0.01,
        "APE {:.2} % of the path with gravity",
        100.0 * ape[0]
    );
    // Without gravity this start still goes wrong (the limitation the hint removes); if that
    // is fixed, this bound is what to update.
    assert!(ape[1] > 0.05, "APE {:.2} % without gravity", 100.0 * ape[1]);
    Ok(())
}

/// Local bundle adjustment on its own thread, finished at the next frame, leaves the map and
/// every frame but the keyframes' own to the bit as adjusting at the keyframe does: a result
/// applied a frame late, or read before it lands, fails here.
#[test]
fn local_mapping_on_a_thread_changes_only_the_keyframe_frames_poses() -> TestResult {
    let mut config = SimConfig::preset(Preset::Current, 1);
    config.duration_s = 20.0;
    let sim = Simulation::new(config)?;
    let mut runs = Vec::new();
    for on_thread in [true, false] {
        let config = SlamConfig {
            local_mapping_thread: on_thread,
            ..SlamConfig::default()
        };
        let mut tracker = MonoTracker::new(*sim.intrinsics(), config)?;
        let run = common::track(&sim, &mut tracker, common::Feed::default())?;
        runs.push((run, tracker.keyframe_poses(), tracker.map_points()));
    }
    let [
        (threaded, threaded_keyframes, threaded_map),
        (inline, inline_keyframes, inline_map),
    ] = <[_; 2]>::try_from(runs).map_err(|_| "two runs")?;
    assert_eq!(threaded.states, inline.states);
    assert_eq!(threaded_keyframes, inline_keyframes);
    assert!(threaded_map == inline_map, "the maps differ");
    let keyframe_stamps: Vec<_> = inline_keyframes.iter().map(|k| k.stamp).collect();
    let (mut same, mut moved) = (0, 0);
    for (a, b) in threaded.estimate.poses.iter().zip(&inline.estimate.poses) {
        assert_eq!(a.stamp, b.stamp);
        if keyframe_stamps.contains(&a.stamp) {
            moved += usize::from(a.world_from_body != b.world_from_body);
        } else {
            assert_eq!(
                a.world_from_body, b.world_from_body,
                "frame at {:?}",
                a.stamp
            );
            same += 1;
        }
    }
    eprintln!(
        "current seed 1, 20 s: {} keyframes, {moved} keyframe frames report tracking's pose, \
         {same} other frames identical",
        keyframe_stamps.len()
    );
    // The thread ran: the keyframe frames report tracking's pose, not the adjusted one.
    assert!(moved > keyframe_stamps.len() / 2, "{moved} moved");
    Ok(())
}
