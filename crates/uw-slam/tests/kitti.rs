//! Monocular tracking on the 160 real KITTI 07 frames in `../shared`: every frame posed (the
//! few the initialisation waits for once its map exists, the rest online), none lost, and the
//! Sim(3)-aligned APE against the ground truth (uw-traj, as evo computes it).

use uw_core::{StampedPose, Tracker, TrackingState};
use uw_slam::kitti::KittiSequence;
use uw_slam::{MonoTracker, SlamConfig};
use uw_traj::{Alignment, EvalConfig, Trajectory};

type TestResult = Result<(), Box<dyn std::error::Error>>;

#[test]
fn kitti_07_monocular() -> TestResult {
    let Some(dir) = uw_core::data::shared_dataset("kitti_odometry_07")? else {
        return Ok(());
    };
    let sequence = KittiSequence::open(&dir)?;
    let mut tracker = MonoTracker::new(sequence.intrinsics, SlamConfig::default())?;
    let mut estimate = Trajectory::default();
    let mut states = Vec::new();
    let mut late = 0;
    let started = std::time::Instant::now();
    for i in 0..sequence.images.len() {
        let frame = sequence.frame(i)?;
        let out = tracker.track(&frame, &[])?;
        states.push(out.state);
        if std::env::var_os("UWNAV_SLAM_DEBUG").is_some() {
            let t = out.map_from_camera.translation.vector;
            eprintln!(
                "{i} {:?} inliers {} kf {} t {:.3} {:.3} {:.3}",
                out.state, out.inliers, out.is_keyframe, t.x, t.y, t.z
            );
        }
        if out.state == TrackingState::Ok {
            estimate.poses.push(StampedPose {
                stamp: out.stamp,
                world_from_body: out.map_from_camera,
            });
        }
        for pose in tracker.take_late_poses() {
            late += 1;
            estimate.poses.push(pose.as_trajectory_pose());
        }
    }
    estimate.poses.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
    let seconds = started.elapsed().as_secs_f64();
    let reference = uw_traj::read_kitti(&dir.join("poses.txt"), Some(&dir.join("times.txt")))?;
    let config = EvalConfig {
        alignment: Alignment::Sim3,
        ..EvalConfig::default()
    };
    let (report, _) = uw_traj::evaluate(&reference, &estimate, &config)?;
    let initialising = states
        .iter()
        .take_while(|s| **s == TrackingState::Initializing)
        .count();
    let lost = states.iter().filter(|s| **s == TrackingState::Lost).count();
    eprintln!(
        "KITTI 07: {} frames, {initialising} initialising ({late} posed after it), {lost} lost, {} posed; {} keyframes, {} map points; \
         Sim(3) APE rmse {:.3} m over {:.1} m; {:.1} frames/s",
        states.len(),
        estimate.len(),
        tracker.keyframe_count(),
        tracker.map_point_count(),
        report.ape.rmse,
        report.length_m,
        states.len() as f64 / seconds
    );
    assert_eq!(lost, 0, "frames lost");
    assert!(initialising <= 5, "{initialising} frames to initialise");
    assert_eq!(
        late, initialising,
        "every initialising frame posed afterwards"
    );
    assert_eq!(estimate.len(), states.len(), "every frame posed");
    assert!(report.ape.rmse <= 0.5, "APE rmse {} m", report.ape.rmse);
    Ok(())
}

#[test]
fn frames_are_paired_with_times_by_their_number_and_gaps_are_listed() -> TestResult {
    let Some(dir) = uw_core::data::shared_dataset("kitti_odometry_07")? else {
        return Ok(());
    };
    let copy = std::env::temp_dir().join(format!("uw-slam-kitti-gap-{}", std::process::id()));
    std::fs::create_dir_all(copy.join("image_0"))?;
    for file in ["calib.txt", "times.txt"] {
        std::fs::copy(dir.join(file), copy.join(file))?;
    }
    // Frame 3 of 0-5 is missing: frames 4 and 5 keep their own times.
    for i in [0, 1, 2, 4, 5] {
        let name = format!("image_0/{i:06}.png");
        std::fs::copy(dir.join(&name), copy.join(&name))?;
    }
    let full = KittiSequence::open(&dir)?;
    let gap = KittiSequence::open(&copy)?;
    assert_eq!(gap.images.len(), 5);
    assert_eq!(gap.missing_frames, vec![3]);
    assert_eq!(gap.stamps[3], full.stamps[4]);
    assert_eq!(gap.stamps[4], full.stamps[5]);
    // A frame whose number has no line in times.txt is refused by name.
    std::fs::copy(
        dir.join("image_0/000000.png"),
        copy.join("image_0/999999.png"),
    )?;
    let message = KittiSequence::open(&copy).map_or_else(|e| e.to_string(), |_| String::new());
    assert!(
        message.contains("999999.png") && message.contains("no time"),
        "{message}"
    );
    std::fs::remove_dir_all(copy)?;
    Ok(())
}
