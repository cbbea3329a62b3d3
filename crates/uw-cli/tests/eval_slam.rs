//! `uwnav-eval eval slam` as a user runs it, on sequences where SLAM cannot work.

use std::path::{Path, PathBuf};
use std::process::Command;

use opencv::core::{Mat, Scalar, Vector};
use opencv::imgcodecs;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("uwnav-eval-slam-{name}-{}", std::process::id()))
}

/// A KITTI-layout folder of `frames` featureless grey images (nothing to match) with times
/// and poses.
fn blank_kitti(dir: &Path, frames: usize) -> TestResult {
    std::fs::create_dir_all(dir.join("image_0"))?;
    let grey = Mat::new_rows_cols_with_default(120, 160, opencv::core::CV_8UC1, Scalar::all(90.0))?;
    let mut times = String::new();
    let mut poses = String::new();
    for i in 0..frames {
        let path = dir.join("image_0").join(format!("{i:06}.png"));
        imgcodecs::imwrite(&path, &grey, &Vector::new())?;
        times.push_str(&format!("{}\n", i as f64));
        poses.push_str(&format!("1 0 0 0 0 1 0 0 0 0 1 {}\n", 0.1 * i as f64));
    }
    std::fs::write(dir.join("times.txt"), times)?;
    std::fs::write(dir.join("poses.txt"), poses)?;
    std::fs::write(dir.join("calib.txt"), "P0: 100 0 80 0 0 100 60 0 0 0 1 0\n")?;
    Ok(())
}

#[test]
fn a_sequence_that_never_initialises_says_why_and_still_writes_slam_json() -> TestResult {
    let dir = temp("blank");
    let out = dir.join("out");
    blank_kitti(&dir, 12)?;
    let run = Command::new(env!("CARGO_BIN_EXE_uwnav-eval"))
        .args(["eval", "slam", "--kitti"])
        .arg(&dir)
        .arg("--out")
        .arg(&out)
        .output()?;
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success(),
        "exit 0 on a sequence that never initialised"
    );
    assert!(
        stderr.contains("never initialised on 12 frames: at most 0 matches with the reference (an initialisation needs 100)"),
        "{stderr}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("slam.json"))?)?;
    assert_eq!(json["frames"], 12);
    assert_eq!(json["tracked_frames"], 0);
    assert_eq!(json["initialising_frames"], 12);
    let states = json["states"].as_array().ok_or("no per-frame states")?;
    assert_eq!(states.len(), 12);
    assert!(states.iter().all(|s| s == "initialising"));
    assert!(
        json["failure"]
            .as_str()
            .is_some_and(|f| f.starts_with("never initialised"))
    );
    std::fs::remove_dir_all(dir)?;
    Ok(())
}

#[test]
fn a_simulated_run_writes_its_ground_truth_beside_the_estimate() -> TestResult {
    let out = temp("reference");
    let run = Command::new(env!("CARGO_BIN_EXE_uwnav-eval"))
        .args(["eval", "slam", "--sim", "1", "--duration", "3", "--out"])
        .arg(&out)
        .output()?;
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let reference = uw_traj::read_tum(&out.join("slam_reference.tum"))?;
    let estimate = uw_traj::read_tum(&out.join("slam_frames.tum"))?;
    // 3 s at 10 Hz: frames 0..=30, every one with ground truth; the estimate's stamps are a
    // subset of the reference's (the pair evo would be given).
    assert_eq!(reference.poses.len(), 31);
    assert!(!estimate.poses.is_empty());
    for pose in &estimate.poses {
        assert!(
            reference
                .poses
                .iter()
                .any(|r| (r.stamp.as_secs() - pose.stamp.as_secs()).abs() < 1e-6),
            "estimate stamp {} has no reference",
            pose.stamp.as_secs()
        );
    }
    std::fs::remove_dir_all(out)?;
    Ok(())
}
