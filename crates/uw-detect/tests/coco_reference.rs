//! COCO-style AP against pycocotools on a fixed fixture. `fixtures/coco/make_fixture.py` made
//! the ground truth, the predictions and pycocotools' figures once (it says how to rerun it);
//! here we read the same files and must agree to 0.002 (in practice to rounding).

use std::path::PathBuf;

use proptest::prelude::*;
use uw_core::BoundingBox;
use uw_detect::coco as coco_json;
use uw_detect::coco_summary::{CocoSummary, coco_summary};
use uw_detect::dataset::ImageRecord;
use uw_detect::metrics::{Prediction, coco, precision_recall, sequence_bootstrap, ultralytics};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn fixture_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/coco")
        .join(name)
}

fn fixture(name: &str) -> Result<serde_json::Value, Box<dyn std::error::Error>> {
    Ok(serde_json::from_str(&std::fs::read_to_string(
        fixture_path(name),
    )?)?)
}

/// The fixture through the crate's own COCO readers.
fn load() -> Result<(Vec<ImageRecord>, Vec<Prediction>), Box<dyn std::error::Error>> {
    let truth = coco_json::read_ground_truth(&fixture_path("ground_truth.json"))?;
    let predictions = coco_json::read_results(&fixture_path("predictions.json"), &truth)?;
    Ok((truth.images, predictions))
}

#[test]
fn all_twelve_coco_figures_match_pycocotools() -> TestResult {
    let (images, predictions) = load()?;
    let reference = fixture("pycocotools.json")?;
    let ours = coco_summary(&images, &predictions, 3);
    for ((name, value), key) in ours.named().into_iter().zip(CocoSummary::FIELDS) {
        let expected = reference["stats"][key].as_f64().ok_or(key)?;
        eprintln!("{name:>9}: ours {value:.6}, pycocotools {expected:.6}");
        assert!(
            (value - expected).abs() <= 1e-9,
            "{name}: ours {value}, pycocotools {expected}"
        );
    }
    // The summary's area-"all" figures are the bootstrap path's, computed apart.
    let fast = coco(&images, &predictions, 3);
    assert!((ours.ap - fast.map50_95).abs() <= 1e-12);
    assert!((ours.ap50 - fast.map50).abs() <= 1e-12);
    Ok(())
}

#[test]
fn coco_style_ap_matches_pycocotools() -> TestResult {
    let (images, predictions) = load()?;
    let reference = fixture("pycocotools.json")?;
    let ours = coco(&images, &predictions, 3);
    let close = |a: f64, b: &serde_json::Value, what: &str| -> TestResult {
        let b = b.as_f64().ok_or("reference value")?;
        assert!((a - b).abs() <= 0.002, "{what}: ours {a}, pycocotools {b}");
        Ok(())
    };
    eprintln!(
        "COCO-style mAP@0.5 {:.6} (pycocotools {}), mAP@0.5:0.95 {:.6} (pycocotools {})",
        ours.map50, reference["map50"], ours.map50_95, reference["map50_95"]
    );
    close(ours.map50, &reference["map50"], "mAP@0.5")?;
    close(ours.map50_95, &reference["map50_95"], "mAP@0.5:0.95")?;
    for c in &ours.per_class {
        let r = &reference["per_class"][(c.class_id.0 + 1).to_string()];
        close(c.ap50.ok_or("ap50")?, &r["ap50"], "class AP50")?;
        close(c.ap50_95.ok_or("ap50_95")?, &r["ap50_95"], "class AP50:95")?;
    }
    let u = ultralytics(&images, &predictions, 3);
    eprintln!(
        "ultralytics-style mAP@0.5 {:.6}, mAP@0.5:0.95 {:.6}",
        u.map50, u.map50_95
    );
    // Matching by IoU and trapezoid integration of the envelope score higher than COCO's
    // score-ordered matching and step sum on the same detections.
    assert!(
        u.map50 > ours.map50 && u.map50 < ours.map50 + 0.1,
        "{} vs {}",
        u.map50,
        ours.map50
    );
    Ok(())
}

/// Every ground-truth box predicted exactly.
fn perfect(images: &[ImageRecord]) -> Vec<Prediction> {
    images
        .iter()
        .flat_map(|i| {
            i.boxes.iter().map(move |b| Prediction {
                image_id: i.id,
                class_id: b.class_id,
                bbox: b.bbox,
                score: 0.9,
            })
        })
        .collect()
}

#[test]
fn perfect_predictions_score_one_and_none_score_zero() -> TestResult {
    let (images, _) = load()?;
    let perfect = perfect(&images);
    let c = coco(&images, &perfect, 3);
    assert!(
        (c.map50 - 1.0).abs() < 1e-9 && (c.map50_95 - 1.0).abs() < 1e-9,
        "{c:?}"
    );
    // Ultralytics' integration drops half of the last recall step: a perfect detector scores
    // 0.995, as ultralytics itself reports.
    let u = ultralytics(&images, &perfect, 3);
    assert!(
        (u.map50 - 0.995).abs() < 1e-9 && (u.map50_95 - 0.995).abs() < 1e-9,
        "{u:?}"
    );
    let none = coco(&images, &[], 3);
    assert_eq!((none.map50, none.map50_95), (0.0, 0.0));
    Ok(())
}

#[test]
fn precision_recall_counts_matches_above_the_threshold() -> TestResult {
    let (images, _) = load()?;
    let image = &images[0];
    let gt = &image.boxes[0];
    let shifted = |dx: f32, score: f32| Prediction {
        image_id: image.id,
        class_id: gt.class_id,
        bbox: BoundingBox {
            x_min: gt.bbox.x_min + dx,
            x_max: gt.bbox.x_max + dx,
            ..gt.bbox
        },
        score,
    };
    // A hit, a duplicate of it (a false positive), a miss far away, one below the threshold.
    let far = 1e4;
    let predictions = [
        shifted(0.0, 0.9),
        shifted(0.5, 0.8),
        shifted(far, 0.7),
        shifted(0.0, 0.1),
    ];
    let pr = precision_recall(&images, &predictions, 3, 0.25, 0.5);
    let c = &pr[usize::from(gt.class_id.0)];
    let n_gt = images
        .iter()
        .flat_map(|i| &i.boxes)
        .filter(|b| b.class_id == gt.class_id)
        .count();
    assert_eq!(
        (c.true_positives, c.false_positives, c.ground_truth),
        (1, 2, n_gt)
    );
    assert!((c.precision - 1.0 / 3.0).abs() < 1e-12);
    assert!((c.recall - 1.0 / n_gt as f64).abs() < 1e-12);
    Ok(())
}

#[test]
fn sequence_bootstrap_is_paired_and_repeatable() -> TestResult {
    let (mut images, predictions) = load()?;
    for image in &mut images {
        image.sequence = format!("seq{}", image.id % 7);
    }
    let perfect = perfect(&images);
    let methods: [&[Prediction]; 4] = [&predictions, &predictions, &perfect, &[]];
    let runs = sequence_bootstrap(&images, &methods, 3, 40, 7);
    assert_eq!(runs.len(), 40);
    assert_eq!(runs, sequence_bootstrap(&images, &methods, 3, 40, 7));
    assert_ne!(runs, sequence_bootstrap(&images, &methods, 3, 40, 8));
    for r in &runs {
        assert_eq!(
            r[0], r[1],
            "the same predictions score the same on every draw"
        );
        assert!((r[2].0 - 1.0).abs() < 1e-9 && (r[2].1 - 1.0).abs() < 1e-9);
        assert_eq!(r[3], (0.0, 0.0));
    }
    let full = coco(&images, &predictions, 3).map50;
    let mut draws: Vec<f64> = runs.iter().map(|r| r[0].0).collect();
    draws.sort_by(f64::total_cmp);
    assert!(draws[0] < draws[39], "draws of sequences differ");
    assert!(
        draws[1] <= full && full <= draws[38],
        "{full} outside {draws:?}"
    );
    Ok(())
}

proptest! {
    #[test]
    fn metrics_do_not_depend_on_prediction_order(seed in any::<u64>()) {
        let (images, mut predictions) = load().map_err(|e| TestCaseError::fail(e.to_string()))?;
        let (a, b) = (coco(&images, &predictions, 3), ultralytics(&images, &predictions, 3));
        let mut state = seed;
        for i in (1..predictions.len()).rev() {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            predictions.swap(i, (state >> 33) as usize % (i + 1));
        }
        let (a2, b2) = (coco(&images, &predictions, 3), ultralytics(&images, &predictions, 3));
        // The fixture's scores are distinct, so no tie rule is involved.
        prop_assert_eq!(a, a2);
        prop_assert_eq!(b, b2);
    }
}
