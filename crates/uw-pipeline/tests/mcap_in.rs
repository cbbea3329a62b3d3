//! `uwnav run --mcap`: what a user meets with a bag that is not what the configuration expects.
//! (A whole bag written by `rosbags` is run against its EuRoC folder in `interop/tests`.)

use std::path::PathBuf;

use uw_core::{CameraIntrinsics, Timestamp};
use uw_pipeline::PipelineError;
use uw_pipeline::mcap_in::{BagInputConfig, BagSequence};
use uw_pipeline::recorded::Recorded;
use uw_ros::{BagWriter, RosError, convert, msg};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn bag_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("uwnav-{name}-{}.mcap", std::process::id()))
}

const INTRINSICS: CameraIntrinsics = CameraIntrinsics {
    fx: 40.0,
    fy: 40.0,
    cx: 4.0,
    cy: 2.0,
    width_px: 8,
    height_px: 4,
};

/// Three camera frames in `encoding` with their info, and `imu` IMU messages.
fn write(name: &str, encoding: &str, imu: usize) -> Result<PathBuf, RosError> {
    let path = bag_path(name);
    let mut bag = BagWriter::create(&path)?;
    let config = BagInputConfig::default();
    for i in 0..3u32 {
        let stamp = Timestamp::from_nanos(i64::from(i) * 100_000_000);
        let t = convert::nanos_from_stamp(stamp) as u64;
        let bytes_per_pixel = if encoding == "mono16" { 2 } else { 1 };
        let image = msg::Image {
            header: convert::header(stamp, convert::CAMERA),
            height: 4,
            width: 8,
            encoding: encoding.into(),
            is_bigendian: 0,
            step: 8 * bytes_per_pixel,
            data: vec![100; 32 * bytes_per_pixel as usize],
        };
        bag.write(&config.image_topic, t, &image)?;
        bag.write(
            &config.camera_info_topic,
            t,
            &convert::camera_info(stamp, &INTRINSICS),
        )?;
    }
    // IMU stamps go back once (message 2 before message 1).
    for i in 0..imu {
        let ns = match i {
            1 => 20_000_000,
            2 => 10_000_000,
            i => i as i64 * 10_000_000,
        };
        let stamp = Timestamp::from_nanos(ns);
        let sample = msg::Imu {
            header: convert::header(stamp, convert::BASE_LINK),
            linear_acceleration: msg::Vector3 {
                x: 0.0,
                y: 0.0,
                z: 9.81,
            },
            ..msg::Imu::default()
        };
        bag.write(&config.imu_topic, ns as u64, &sample)?;
    }
    bag.finish()?;
    Ok(path)
}

#[test]
fn a_missing_topic_is_named_with_what_the_bag_has() -> TestResult {
    let path = write("no-imu", "mono8", 0)?;
    let err = BagSequence::open(&path, &BagInputConfig::default()).err();
    let text = err.map(|e| e.to_string()).unwrap_or_default();
    assert!(text.contains("no IMU topic \"/imu/data\""), "{text}");
    assert!(
        text.contains("/camera/image_raw (sensor_msgs/msg/Image, 3)"),
        "{text}"
    );
    std::fs::remove_file(&path)?;
    Ok(())
}

#[test]
fn notes_say_what_was_missing_late_or_unreadable() -> TestResult {
    let path = write("notes", "mono8", 6)?;
    let seq = BagSequence::open(&path, &BagInputConfig::default())?;
    assert_eq!(seq.frame_stamps().len(), 3);
    assert_eq!(seq.intrinsics(), INTRINSICS);
    assert_eq!(seq.frame(1)?.data, vec![100; 32]);
    // Merged by header stamp.
    let stamps: Vec<f64> = seq
        .measurements()
        .iter()
        .map(|m| m.stamp().as_secs())
        .collect();
    assert!(stamps.windows(2).all(|w| w[0] <= w[1]), "{stamps:?}");
    let notes: Vec<String> = seq.notes().into_iter().map(|(_, text)| text).collect();
    for expected in [
        "/imu/data: 1 messages stamped before the one before them",
        "no depth topic \"/depth\"",
        "no DVL topic \"/dvl/twist\"",
        "/tf_static has no base_link -> \"camera\"",
    ] {
        assert!(
            notes.iter().any(|n| n.contains(expected)),
            "{expected}: {notes:?}"
        );
    }
    std::fs::remove_file(&path)?;
    Ok(())
}

#[test]
fn a_16_bit_image_is_refused_by_its_encoding() -> TestResult {
    let path = write("mono16", "mono16", 3)?;
    let seq = BagSequence::open(&path, &BagInputConfig::default())?;
    let err = seq.frame(0).err().unwrap_or_default();
    assert!(err.contains("encoding \"mono16\" is not read"), "{err}");
    std::fs::remove_file(&path)?;
    Ok(())
}

#[test]
fn a_file_that_is_not_a_bag_is_refused_by_name() -> TestResult {
    let path = bag_path("not-a-bag");
    std::fs::write(&path, b"# timestamp tx ty tz qx qy qz qw\n")?;
    let err = BagSequence::open(&path, &BagInputConfig::default()).err();
    assert!(
        matches!(&err, Some(PipelineError::Output { path: p, reason }) if *p == path && reason.contains("not an MCAP file")),
        "{err:?}"
    );
    std::fs::remove_file(&path)?;
    Ok(())
}
