//! The pure-Rust tract backend against ONNX Runtime: the raw output of the fixture model on the
//! sample images must equal the one ONNX Runtime gave (`fixtures/models/*.raw.f32`, which
//! `yolo_fixture.rs` checks bit for bit against ONNX Runtime in the default build): class
//! scores within 1e-3, box coordinates (pixels of the 320-wide input) within 0.05 px, since
//! the two engines sum convolutions in different orders.
//! Run with `cargo test -p uw-detect --features tract --test tract_backend` (tract takes about
//! 20 minutes to compile on 2 cores, so the default build leaves it out).
#![cfg(feature = "tract")]

use std::path::{Path, PathBuf};

use uw_detect::{Backend, DetectorConfig, YoloDetector, yolo};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures")
}

#[test]
fn tract_agrees_with_onnxruntime_on_the_fixture_model() -> TestResult {
    let config = DetectorConfig {
        backend: Backend::Tract,
        ..DetectorConfig::evaluation()
    };
    let mut detector = YoloDetector::load(&fixtures().join("models/tiny-yolov8-3c.onnx"), config)?;
    assert_eq!(detector.input_size(), (320, 256));
    for stem in ["obj0000_frame0000004", "bio0015_frame0000087"] {
        let bytes = std::fs::read(fixtures().join(format!("models/{stem}.raw.f32")))?;
        let want: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let image = fixtures().join(format!("trash_icra19_sample/dataset/test/{stem}.jpg"));
        let (input, _) = detector.preprocess(&yolo::read_bgr(&image)?)?;
        let (got, _) = detector.infer(&input)?;
        assert_eq!(got.len(), want.len());
        // Rows 0-3 are box centre and size in input pixels (up to 320), rows 4.. class scores.
        let n = got.len() / 7;
        let diff = |range: std::ops::Range<usize>| {
            got[range.clone()]
                .iter()
                .zip(&want[range])
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max)
        };
        let (boxes, scores) = (diff(0..4 * n), diff(4 * n..7 * n));
        eprintln!("{stem}: tract vs onnxruntime max |diff| boxes {boxes:e} px, scores {scores:e}");
        assert!(scores <= 1e-3, "{stem}: scores differ by {scores}");
        assert!(boxes <= 0.05, "{stem}: boxes differ by {boxes} px");
    }
    Ok(())
}

/// A real export on tract: `UWNAV_TRACT_MODEL=<onnx>` runs it over the Trash-ICRA19 sample and
/// prints the COCO-style mAP, to compare with `cargo xtask eval detect --data
/// fixtures/trash_icra19_sample --model <onnx>` on ONNX Runtime. Skipped without the variable.
#[test]
fn tract_runs_a_real_export_on_the_sample() -> TestResult {
    let Some(model) = std::env::var_os("UWNAV_TRACT_MODEL") else {
        eprintln!("skipped: set UWNAV_TRACT_MODEL to an ultralytics export");
        return Ok(());
    };
    let config = DetectorConfig {
        backend: Backend::Tract,
        ..DetectorConfig::evaluation()
    };
    let mut detector = YoloDetector::load(Path::new(&model), config)?;
    let set = uw_detect::dataset::read(
        &fixtures().join("trash_icra19_sample"),
        uw_detect::dataset::Split::Test,
        &uw_detect::dataset::ReadOptions::trash_icra19(),
    )?;
    let mut predictions = Vec::new();
    let started = std::time::Instant::now();
    for image in &set.images {
        for d in detector.detect_bgr(&yolo::read_bgr(&image.path)?)? {
            predictions.push(uw_detect::metrics::Prediction {
                image_id: image.id,
                class_id: d.class_id,
                bbox: d.bbox,
                score: d.score,
            });
        }
    }
    let per_image_ms = started.elapsed().as_secs_f64() * 1e3 / set.images.len() as f64;
    let ap = uw_detect::metrics::coco(&set.images, &predictions, 3);
    eprintln!(
        "tract, {:?} input {:?}: {} images, mAP@0.5 {:.4}, mAP@0.5:0.95 {:.4}, {per_image_ms:.0} ms/image",
        model,
        detector.input_size(),
        set.images.len(),
        ap.map50,
        ap.map50_95
    );
    assert!(!predictions.is_empty());
    Ok(())
}
