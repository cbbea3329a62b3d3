//! The twelve figures of `pycocotools.COCOeval.summarize()` for boxes: AP over IoU 0.50:0.95,
//! at 0.50 and 0.75, and for small, medium and large objects; AR at 1, 10 and 100 detections
//! per image, and for the three sizes.
//!
//! Computed as COCOeval computes them (`evaluateImg`, `accumulate`, `summarize`), so the
//! figures equal pycocotools' on the same files (`tests/coco_reference.rs`):
//! - sizes by box area in pixels²: small below 32², medium 32² to 96², large above 96² (both
//!   bounds inclusive, as COCOeval's ranges); "all" is 0 to 1e10.
//! - per image and class, the detections best first (a stable sort) and at most 100; each is
//!   matched, at each IoU threshold, to the free ground truth of highest IoU, preferring ground
//!   truth of the size range over ground truth outside it (which is "ignored"). A detection
//!   matched to ignored ground truth, or unmatched and outside the size range, is ignored:
//!   neither true nor false positive.
//! - for "at most k detections" the first k of each image's list count (not a new matching).
//! - per class, size and k: precision at the 101 recall points (the envelope, filled until the
//!   first recall not reached) and the final recall; classes without ground truth of the size
//!   are left out of the means.
//!
//! [`crate::metrics::coco`] is the same matching for area "all" and 100 detections, kept apart
//! because the sequence bootstrap calls it thousands of times.

use serde::{Deserialize, Serialize};
use uw_core::ClassId;

use crate::dataset::ImageRecord;
use crate::metrics::{
    Prediction, by_image, class_count, iou, iou_thresholds, recall_thresholds, xywh,
};

/// COCOeval's area ranges, pixels²: all, small, medium, large.
const AREA_RANGES: [(f64, f64); 4] = [
    (0.0, 1e10),
    (0.0, 32.0 * 32.0),
    (32.0 * 32.0, 96.0 * 96.0),
    (96.0 * 96.0, 1e10),
];
/// COCOeval's detections per image for recall; the last is also AP's.
const MAX_DETECTIONS: [usize; 3] = [1, 10, 100];
/// Index of IoU 0.75 among [`iou_thresholds`].
const IOU_75: usize = 5;
/// COCOeval's bound on the IoU a match may need (an IoU of 1 must still match).
const IOU_CEILING: f64 = 1.0 - 1e-10;

/// `COCOeval.summarize()`'s `stats`, by name, in its order. A figure COCOeval cannot define
/// (no ground truth of that size anywhere) is -1, as pycocotools prints it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CocoSummary {
    /// AP, IoU 0.50:0.95, all sizes, 100 detections.
    pub ap: f64,
    /// AP at IoU 0.50.
    pub ap50: f64,
    /// AP at IoU 0.75.
    pub ap75: f64,
    /// AP, small objects (area below 32²).
    pub ap_small: f64,
    /// AP, medium objects (32² to 96²).
    pub ap_medium: f64,
    /// AP, large objects (above 96²).
    pub ap_large: f64,
    /// AR with 1 detection per image.
    pub ar1: f64,
    /// AR with 10 detections per image.
    pub ar10: f64,
    /// AR with 100 detections per image.
    pub ar100: f64,
    /// AR, small objects, 100 detections.
    pub ar_small: f64,
    /// AR, medium objects.
    pub ar_medium: f64,
    /// AR, large objects.
    pub ar_large: f64,
}

impl CocoSummary {
    /// The fields' names (as serialized), in pycocotools' order.
    pub const FIELDS: [&'static str; 12] = [
        "ap",
        "ap50",
        "ap75",
        "ap_small",
        "ap_medium",
        "ap_large",
        "ar1",
        "ar10",
        "ar100",
        "ar_small",
        "ar_medium",
        "ar_large",
    ];

    /// The twelve figures with pycocotools' names for them, in its order.
    pub fn named(&self) -> [(&'static str, f64); 12] {
        [
            ("AP", self.ap),
            ("AP50", self.ap50),
            ("AP75", self.ap75),
            ("AP_small", self.ap_small),
            ("AP_medium", self.ap_medium),
            ("AP_large", self.ap_large),
            ("AR1", self.ar1),
            ("AR10", self.ar10),
            ("AR100", self.ar100),
            ("AR_small", self.ar_small),
            ("AR_medium", self.ar_medium),
            ("AR_large", self.ar_large),
        ]
    }
}

/// One image and class in one area range, matched (COCOeval's `evaluateImg` result).
struct Evaluated {
    /// Detections best first (at most 100): score, matched and ignored at each IoU threshold.
    detections: Vec<(f32, [bool; 10], [bool; 10])>,
    /// Ground truth of the range (not ignored).
    ground_truth: usize,
}

/// The twelve `COCOeval.summarize()` figures of `predictions` on `images` (see the module
/// docs); `classes` as for [`crate::metrics::coco`].
pub fn coco_summary(
    images: &[ImageRecord],
    predictions: &[Prediction],
    classes: usize,
) -> CocoSummary {
    let nc = class_count(images, predictions, classes);
    let (order, by_image_class) = by_image(images, predictions);
    // [class][area] -> per image with ground truth or detections.
    let mut evaluated: Vec<[Vec<Evaluated>; 4]> = (0..nc).map(|_| Default::default()).collect();
    for image in order {
        for (c, by_area) in evaluated.iter_mut().enumerate() {
            let class = ClassId(c as u16);
            let truth: Vec<_> = image
                .boxes
                .iter()
                .filter(|b| b.class_id == class)
                .map(|b| &b.bbox)
                .collect();
            let mut found = by_image_class
                .get(&(image.id, class))
                .cloned()
                .unwrap_or_default();
            if truth.is_empty() && found.is_empty() {
                continue;
            }
            found.sort_by(|a, b| b.score.total_cmp(&a.score));
            found.truncate(MAX_DETECTIONS[2]);
            for (a, range) in AREA_RANGES.iter().enumerate() {
                let outside = |area: f64| area < range.0 || area > range.1;
                let area_of = |b| {
                    let (_, _, w, h) = xywh(b);
                    w * h
                };
                // Ground truth of the range first, each group in file order.
                let mut ranked: Vec<(bool, _)> =
                    truth.iter().map(|g| (outside(area_of(g)), *g)).collect();
                ranked.sort_by_key(|(ignored, _)| *ignored);
                by_area[a].push(Evaluated {
                    detections: match_image(&found, &ranked, outside),
                    ground_truth: ranked.iter().filter(|(ignored, _)| !ignored).count(),
                });
            }
        }
    }
    let ap = |a: usize, threshold: Option<usize>| -> f64 {
        let values: Vec<f64> = evaluated
            .iter()
            .filter_map(|by_area| accumulate(&by_area[a], MAX_DETECTIONS[2]))
            .flat_map(|(precision, _)| match threshold {
                Some(t) => precision[t].to_vec(),
                None => precision.iter().flatten().copied().collect(),
            })
            .collect();
        mean_or_undefined(&values)
    };
    let ar = |a: usize, k: usize| -> f64 {
        let values: Vec<f64> = evaluated
            .iter()
            .filter_map(|by_area| accumulate(&by_area[a], k))
            .flat_map(|(_, recall)| recall)
            .collect();
        mean_or_undefined(&values)
    };
    CocoSummary {
        ap: ap(0, None),
        ap50: ap(0, Some(0)),
        ap75: ap(0, Some(IOU_75)),
        ap_small: ap(1, None),
        ap_medium: ap(2, None),
        ap_large: ap(3, None),
        ar1: ar(0, MAX_DETECTIONS[0]),
        ar10: ar(0, MAX_DETECTIONS[1]),
        ar100: ar(0, MAX_DETECTIONS[2]),
        ar_small: ar(1, MAX_DETECTIONS[2]),
        ar_medium: ar(2, MAX_DETECTIONS[2]),
        ar_large: ar(3, MAX_DETECTIONS[2]),
    }
}

/// COCOeval's `evaluateImg` matching of one image's detections of one class (best first) to
/// its ground truth `(ignored, box)`, those of the range first.
fn match_image(
    found: &[&Prediction],
    truth: &[(bool, &uw_core::BoundingBox)],
    outside: impl Fn(f64) -> bool,
) -> Vec<(f32, [bool; 10], [bool; 10])> {
    let mut out: Vec<(f32, [bool; 10], [bool; 10])> = found
        .iter()
        .map(|d| (d.score, [false; 10], [false; 10]))
        .collect();
    for (t, &threshold) in iou_thresholds().iter().enumerate() {
        let mut taken = vec![false; truth.len()];
        for (d, detection) in found.iter().enumerate() {
            let mut best = threshold.min(IOU_CEILING);
            let mut chosen: Option<usize> = None;
            for (g, (ignored, b)) in truth.iter().enumerate() {
                if taken[g] {
                    continue;
                }
                // Matched to ground truth of the range: the ignored rest cannot do better.
                if chosen.is_some_and(|m| !truth[m].0) && *ignored {
                    break;
                }
                let overlap = iou(&detection.bbox, b);
                if overlap < best {
                    continue;
                }
                best = overlap;
                chosen = Some(g);
            }
            match chosen {
                Some(g) => {
                    taken[g] = true;
                    out[d].1[t] = true;
                    out[d].2[t] = truth[g].0;
                }
                None => {
                    let (_, _, w, h) = xywh(&detection.bbox);
                    out[d].2[t] = outside(w * h);
                }
            }
        }
    }
    out
}

/// COCOeval's `accumulate` for one class and area range with at most `k` detections per image:
/// precision at the 101 recall points per IoU threshold, and the final recall per threshold;
/// `None` without ground truth.
fn accumulate(images: &[Evaluated], k: usize) -> Option<([[f64; 101]; 10], [f64; 10])> {
    let ground_truth: usize = images.iter().map(|e| e.ground_truth).sum();
    if ground_truth == 0 {
        return None;
    }
    // Image by image, then a stable sort by score: COCOeval's mergesort of the concatenation.
    let mut scored: Vec<&(f32, [bool; 10], [bool; 10])> = images
        .iter()
        .flat_map(|e| e.detections.iter().take(k))
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let recall_points = recall_thresholds();
    let mut precision = [[0.0; 101]; 10];
    let mut recall = [0.0; 10];
    for t in 0..10 {
        let (mut tp, mut fp) = (0.0f64, 0.0f64);
        let mut rc = Vec::with_capacity(scored.len());
        let mut pr = Vec::with_capacity(scored.len());
        for (_, matched, ignored) in &scored {
            if !ignored[t] {
                if matched[t] {
                    tp += 1.0;
                } else {
                    fp += 1.0;
                }
            }
            rc.push(tp / ground_truth as f64);
            pr.push(tp / (tp + fp + f64::EPSILON));
        }
        recall[t] = rc.last().copied().unwrap_or(0.0);
        for i in (1..pr.len()).rev() {
            pr[i - 1] = pr[i - 1].max(pr[i]);
        }
        for (q, &r) in precision[t].iter_mut().zip(&recall_points) {
            match pr.get(rc.partition_point(|&x| x < r)) {
                Some(&p) => *q = p,
                // COCOeval stops at the first recall not reached: the rest stay 0.
                None => break,
            }
        }
    }
    Some((precision, recall))
}

/// The mean, or COCOeval's -1 when nothing is defined.
fn mean_or_undefined(values: &[f64]) -> f64 {
    if values.is_empty() {
        -1.0
    } else {
        values.iter().sum::<f64>() / values.len() as f64
    }
}
