//! `YoloDetector` on ONNX Runtime against ultralytics itself. `fixtures/models/make_fixture_model.py`
//! exported a small YOLOv8 (3 classes, 256x320 input) and stored, for two sample images, the raw
//! network output on ultralytics' own letterboxed input and ultralytics' final predictions
//! (`predict`, conf 0.001, IoU 0.7). Matching the raw output checks our decode, letterbox and
//! tensor layout; matching the predictions checks decode, NMS and the map back to pixels.
//!
//! Needs `ORT_DYLIB_PATH` (set by `cargo xtask test`); without it the tests say so and pass,
//! except in CI (`UWNAV_REQUIRE_SHARED=1`), where its absence fails.

#![cfg(not(feature = "tract"))]

use std::path::{Path, PathBuf};

use opencv::prelude::*;
use uw_detect::{DetectError, DetectorConfig, YoloDetector, yolo};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures")
}

/// False (with a message) where ONNX Runtime is not configured and that is allowed.
fn runtime_available() -> bool {
    if std::env::var_os("ORT_DYLIB_PATH").is_some() {
        return true;
    }
    assert!(
        std::env::var("UWNAV_REQUIRE_SHARED").as_deref() != Ok("1"),
        "ORT_DYLIB_PATH is not set; run the tests through `cargo xtask test`"
    );
    eprintln!("skipped: ORT_DYLIB_PATH is not set (run `cargo xtask test`)");
    false
}

fn reference() -> Result<serde_json::Value, Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(fixtures().join("models/reference.json"))?;
    Ok(serde_json::from_str(&text)?)
}

fn load(config: DetectorConfig) -> Result<YoloDetector, DetectError> {
    YoloDetector::load(&fixtures().join("models/tiny-yolov8-3c.onnx"), config)
}

fn sample(name: &str) -> PathBuf {
    fixtures()
        .join("trash_icra19_sample/dataset/test")
        .join(name)
}

/// The sample's JPEG images, in name order.
fn sample_images() -> std::io::Result<Vec<PathBuf>> {
    let mut images = Vec::new();
    for entry in std::fs::read_dir(sample(""))? {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "jpg") {
            images.push(path);
        }
    }
    images.sort();
    Ok(images)
}

#[test]
fn metadata_shape_and_parameters() -> TestResult {
    if !runtime_available() {
        return Ok(());
    }
    let reference = reference()?;
    let detector = load(DetectorConfig::default())?;
    assert_eq!(
        uw_core::Detector::class_names(&detector),
        ["plastic", "bio", "rov"]
    );
    assert_eq!(detector.input_size(), (320, 256));
    assert_eq!(
        Some(detector.parameter_count()),
        reference["initializer_params"].as_u64()
    );
    Ok(())
}

/// ONNX Runtime's kernels differ by instruction set (AVX2, AVX-512, ...), and so do the last
/// bits of its sums: the fixture was made on another CPU. A box coordinate (up to 320 px)
/// may move by a few hundredths of a pixel; a class score (0 to 1) by far less.
const BOX_TOLERANCE_PX: f32 = 0.05;
const SCORE_TOLERANCE: f32 = 1e-3;

#[test]
fn raw_output_matches_onnxruntime_on_ultralytics_input() -> TestResult {
    if !runtime_available() {
        return Ok(());
    }
    let reference = reference()?;
    let mut detector = load(DetectorConfig::evaluation())?;
    for (name, expected) in reference["images"].as_object().into_iter().flatten() {
        let stem = name.trim_end_matches(".jpg");
        let bytes = std::fs::read(fixtures().join(format!("models/{stem}.raw.f32")))?;
        let want: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let (input, _) = detector.preprocess(&yolo::read_bgr(&sample(name))?)?;
        let (got, n) = detector.infer(&input)?;
        assert_eq!(
            expected["raw_shape"],
            serde_json::json!([1, 7, n]),
            "{name}"
        );
        assert_eq!(got.len(), want.len());
        // Row r of the [1, 7, n] output: 0-3 box (pixels of the 320 input), 4-6 class scores.
        for (row, what, tolerance) in [
            (0..4, "box", BOX_TOLERANCE_PX),
            (4..7, "score", SCORE_TOLERANCE),
        ] {
            let max_diff = row
                .flat_map(|r| r * n..(r + 1) * n)
                .map(|i| (got[i] - want[i]).abs())
                .fold(0f32, f32::max);
            eprintln!("{name}: max |raw {what} diff| {max_diff:e}");
            assert!(
                max_diff <= tolerance,
                "{name}: max |raw {what} diff| {max_diff}"
            );
        }
    }
    Ok(())
}

#[test]
fn final_detections_match_ultralytics_predict() -> TestResult {
    if !runtime_available() {
        return Ok(());
    }
    let reference = reference()?;
    let mut detector = load(DetectorConfig::evaluation())?;
    for (name, expected) in reference["images"].as_object().into_iter().flatten() {
        let image = yolo::read_bgr(&sample(name))?;
        let got = detector.detect_bgr(&image)?;
        let want_conf: Vec<f64> = serde_json::from_value(expected["conf"].clone())?;
        let want_cls: Vec<u16> = serde_json::from_value(expected["cls"].clone())?;
        let want_xyxy: Vec<[f64; 4]> = serde_json::from_value(expected["xyxy"].clone())?;
        assert_eq!(got.len(), want_conf.len(), "{name}: detection count");
        // Near the max_det cut, scores a few ulps apart may swap; the head of the list must agree
        // exactly in class and closely in box and score.
        for (i, d) in got.iter().take(100).enumerate() {
            assert_eq!(d.class_id.0, want_cls[i], "{name} #{i}");
            assert!(
                (f64::from(d.score) - want_conf[i]).abs() < 1e-4,
                "{name} #{i}"
            );
            let b = [d.bbox.x_min, d.bbox.y_min, d.bbox.x_max, d.bbox.y_max];
            for (g, w) in b.iter().zip(want_xyxy[i]) {
                assert!(
                    (f64::from(*g) - w).abs() < 0.05,
                    "{name} #{i}: {b:?} vs {:?}",
                    want_xyxy[i]
                );
            }
            let priority = if d.class_id.0 == 0 { 1.0 } else { 0.0 };
            assert_eq!(d.cleaning_priority, priority);
        }
    }
    Ok(())
}

#[test]
fn detector_trait_on_an_rgb_frame_equals_the_bgr_path() -> TestResult {
    if !runtime_available() {
        return Ok(());
    }
    let mut detector = load(DetectorConfig::default())?;
    let name = "bio0015_frame0000087.jpg";
    let bgr = yolo::read_bgr(&sample(name))?;
    let direct = detector.detect_bgr(&bgr)?;
    let mut rgb = opencv::core::Mat::default();
    opencv::imgproc::cvt_color(&bgr, &mut rgb, opencv::imgproc::COLOR_BGR2RGB, 0)?;
    let frame = uw_core::ImageFrame::new(
        uw_core::Timestamp::from_nanos(0),
        "cam0",
        rgb.cols() as u32,
        rgb.rows() as u32,
        uw_core::PixelFormat::Rgb8,
        rgb.data_bytes()?.to_vec(),
    )?;
    let via_trait = uw_core::Detector::detect(&mut detector, &frame)?;
    assert!(!direct.is_empty());
    assert_eq!(direct, via_trait);
    Ok(())
}

#[test]
fn bad_model_files_are_named() -> TestResult {
    if !runtime_available() {
        return Ok(());
    }
    let missing = fixtures().join("models/no-such-model.onnx");
    let err = YoloDetector::load(&missing, DetectorConfig::default())
        .err()
        .ok_or("a missing model loaded")?;
    assert!(
        matches!(err, DetectError::Io { ref path, .. } if path == &missing),
        "{err}"
    );

    let not_onnx = fixtures().join("models/reference.json");
    let err = YoloDetector::load(&not_onnx, DetectorConfig::default())
        .err()
        .ok_or("a JSON file loaded as a model")?;
    assert!(
        err.to_string()
            .starts_with(&format!("model {}:", not_onnx.display())),
        "{err}"
    );
    Ok(())
}

#[test]
fn corrupt_image_is_an_error_naming_the_file() -> TestResult {
    let dir = std::env::temp_dir().join(format!("uwnav-corrupt-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("broken.jpg");
    std::fs::write(&path, b"\xff\xd8\xff\xe0 truncated")?;
    let err = yolo::read_bgr(&path).err().ok_or("garbage decoded")?;
    assert_eq!(
        err.to_string(),
        format!("{}: not a decodable image", path.display())
    );
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}

/// Test-time augmentation with a committed Trash-ICRA19 model: a confident object off the
/// image's centre line is found where it is (its class may change at the image's edge) by the
/// mirrored and the shrunk pass alone, so both map their boxes back correctly, and the merged
/// output stays inside the image.
#[test]
fn test_time_passes_find_objects_where_the_plain_pass_does() -> TestResult {
    if !runtime_available() {
        return Ok(());
    }
    let model = fixtures().join("../models/yolov8n-trash-320.onnx");
    let mut detector = YoloDetector::load(&model, DetectorConfig::default())?;
    let mut checked = 0;
    for path in sample_images()? {
        let image = yolo::read_bgr(&path)?;
        let w = image.cols() as f32;
        let plain = detector.detect_pass(&image, 1.0, false)?;
        let Some(best) = plain.first().filter(|d| {
            let centre = (d.bbox.x_min + d.bbox.x_max) / 2.0;
            d.score > 0.6 && (centre - w / 2.0).abs() > 0.15 * w
        }) else {
            continue;
        };
        for (shrink, mirror) in [(1.0, true), (0.83, false), (0.83, true)] {
            let found = detector.detect_pass(&image, shrink, mirror)?;
            assert!(
                found.iter().any(|d| d.bbox.iou(&best.bbox) > 0.6),
                "{}: pass ({shrink}, mirrored {mirror}) misses {best:?} in {:?}",
                path.display(),
                &found[..found.len().min(3)]
            );
        }
        checked += 1;
    }
    assert!(
        checked >= 3,
        "only {checked} sample images have a confident off-centre object"
    );
    let tta = DetectorConfig {
        tta: true,
        ..DetectorConfig::default()
    };
    let mut detector = YoloDetector::load(&model, tta)?;
    let image = yolo::read_bgr(&sample("obj0000_frame0000004.jpg"))?;
    let (w, h) = (image.cols() as f32, image.rows() as f32);
    let merged = detector.detect_bgr(&image)?;
    assert!(!merged.is_empty());
    for d in &merged {
        let b = d.bbox;
        assert!(
            b.x_min >= 0.0 && b.y_min >= 0.0 && b.x_max <= w && b.y_max <= h,
            "{b:?}"
        );
    }
    Ok(())
}

/// The committed INT8 model (`cargo xtask quantize`, QDQ) loads as any export does and finds
/// what its float source finds on the sample images: every confident float detection has an
/// INT8 one of the same class on the same object with a close score. Quantising every node
/// (the output's pixel and score channels on one INT8 scale) finds nothing and fails this.
#[test]
fn the_int8_model_finds_what_its_float_source_finds() -> TestResult {
    const CONFIDENT: f32 = 0.5;
    const SAME_OBJECT_IOU: f32 = 0.7;
    const SCORE_TOLERANCE: f32 = 0.1;
    if !runtime_available() {
        return Ok(());
    }
    let models = fixtures().join("../models");
    let load = |name: &str| YoloDetector::load(&models.join(name), DetectorConfig::default());
    let mut float = load("yolov8n-trash-320-seq-mix-e60.onnx")?;
    let mut int8 = load("yolov8n-trash-320-seq-mix-e60-int8.onnx")?;
    assert_eq!(
        uw_core::Detector::class_names(&int8),
        uw_core::Detector::class_names(&float)
    );
    assert_eq!(int8.input_size(), float.input_size());
    assert_eq!(int8.parameter_count(), float.parameter_count());
    let mut compared = 0;
    for path in sample_images()? {
        let image = yolo::read_bgr(&path)?;
        let quantised = int8.detect_bgr(&image)?;
        for d in float
            .detect_bgr(&image)?
            .iter()
            .filter(|d| d.score > CONFIDENT)
        {
            assert!(
                quantised.iter().any(|q| q.class_id == d.class_id
                    && q.bbox.iou(&d.bbox) > SAME_OBJECT_IOU
                    && (q.score - d.score).abs() < SCORE_TOLERANCE),
                "{}: INT8 misses {d:?}; it found {:?}",
                path.display(),
                &quantised[..quantised.len().min(3)]
            );
            compared += 1;
        }
    }
    assert!(
        compared >= 10,
        "only {compared} confident detections to compare"
    );
    Ok(())
}
