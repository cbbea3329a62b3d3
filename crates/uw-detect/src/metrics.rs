//! Average precision, two ways (see the crate docs). Boxes are compared in `f64` as
//! pycocotools does, and every ordering is made stable so results do not depend on input order
//! beyond the documented tie rules.

use std::collections::{BTreeMap, HashMap};

use serde::{Deserialize, Serialize};
use uw_core::{BoundingBox, ClassId};

use crate::dataset::ImageRecord;

/// One detection of one image, in original-image pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// The image, [`ImageRecord::id`](crate::dataset::ImageRecord::id).
    pub image_id: u64,
    /// Predicted class.
    pub class_id: ClassId,
    /// Box in original-image pixels.
    pub bbox: BoundingBox,
    /// Confidence in [0, 1].
    pub score: f32,
}

/// Per-class figures of one method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassAp {
    /// The class.
    pub class_id: ClassId,
    /// Ground-truth boxes of the class.
    pub ground_truth: usize,
    /// `None` where the method defines no value (COCO: no ground truth).
    pub ap50: Option<f64>,
    /// AP averaged over IoU 0.50:0.05:0.95.
    pub ap50_95: Option<f64>,
}

impl ClassAp {
    /// A class no image contains: both methods define no AP for it.
    fn without_ground_truth(class_id: ClassId) -> Self {
        Self {
            class_id,
            ground_truth: 0,
            ap50: None,
            ap50_95: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
/// Average precision of one method on one set of images.
pub struct ApReport {
    /// Mean AP at IoU 0.5 over the classes with ground truth.
    pub map50: f64,
    /// Mean AP over IoU 0.50:0.05:0.95.
    pub map50_95: f64,
    /// Per class.
    pub per_class: Vec<ClassAp>,
    /// Precision at recall 0, 0.01, ..., 1 (IoU 0.5), per class: the PR curve.
    pub pr_curve_50: Vec<Vec<f64>>,
}

/// `[x, y, w, h]` in `f64` exactly as the COCO files carry it.
pub(crate) fn xywh(b: &BoundingBox) -> (f64, f64, f64, f64) {
    (
        f64::from(b.x_min),
        f64::from(b.y_min),
        f64::from(b.width()),
        f64::from(b.height()),
    )
}

/// IoU as pycocotools computes it from `[x, y, w, h]`.
pub(crate) fn iou(a: &BoundingBox, b: &BoundingBox) -> f64 {
    let ((ax0, ay0, aw, ah), (bx0, by0, bw, bh)) = (xywh(a), xywh(b));
    let (ax1, ay1, bx1, by1) = (ax0 + aw, ay0 + ah, bx0 + bw, by0 + bh);
    let w = (ax1.min(bx1) - ax0.max(bx0)).max(0.0);
    let h = (ay1.min(by1) - ay0.max(by0)).max(0.0);
    let inter = w * h;
    let union = (ax1 - ax0) * (ay1 - ay0) + (bx1 - bx0) * (by1 - by0) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// IoU thresholds 0.50, 0.55, ..., 0.95, computed as NumPy's `linspace` does.
pub(crate) fn iou_thresholds() -> [f64; 10] {
    std::array::from_fn(|k| 0.5 + k as f64 * (0.45 / 9.0))
}

/// Recall thresholds 0, 0.01, ..., 1, as `linspace(0, 1, 101)`.
pub(crate) fn recall_thresholds() -> [f64; 101] {
    std::array::from_fn(|k| k as f64 * 0.01)
}

pub(crate) fn class_count(
    images: &[ImageRecord],
    predictions: &[Prediction],
    classes: usize,
) -> usize {
    let seen = images
        .iter()
        .flat_map(|i| &i.boxes)
        .map(|b| usize::from(b.class_id.0) + 1)
        .chain(predictions.iter().map(|p| usize::from(p.class_id.0) + 1));
    seen.max().unwrap_or(0).max(classes)
}

/// Predictions by image id and class.
pub(crate) type ByImageClass<'a> = HashMap<(u64, ClassId), Vec<&'a Prediction>>;

/// The images in ascending id order (as COCOeval iterates them), and the predictions by image
/// and class.
pub(crate) fn by_image<'a>(
    images: &'a [ImageRecord],
    predictions: &'a [Prediction],
) -> (Vec<&'a ImageRecord>, ByImageClass<'a>) {
    let mut order: Vec<&ImageRecord> = images.iter().collect();
    order.sort_by_key(|i| i.id);
    let mut by_image_class = ByImageClass::new();
    for p in predictions {
        by_image_class
            .entry((p.image_id, p.class_id))
            .or_default()
            .push(p);
    }
    (order, by_image_class)
}

/// COCO-style AP, as `pycocotools.COCOeval` with `iouType="bbox"`, area "all", maxDets 100.
pub fn coco(images: &[ImageRecord], predictions: &[Prediction], classes: usize) -> ApReport {
    let matched = Matched::new(
        images,
        predictions,
        class_count(images, predictions, classes),
    );
    matched.pooled(0..matched.images.len())
}

/// COCO mAP@0.5 and mAP@0.5:0.95 of several methods on the same images, recomputed on
/// `resamples` sets of video sequences drawn with replacement (as many as there are; every
/// image of a drawn sequence counts, once per draw). Frames of one sequence are not independent,
/// so the sequence is the unit of the bootstrap. Each draw scores every method on the same
/// sequences, so differences between methods are paired. Returns `[resample][method]`.
pub fn sequence_bootstrap(
    images: &[ImageRecord],
    methods: &[&[Prediction]],
    classes: usize,
    resamples: usize,
    seed: u64,
) -> Vec<Vec<(f64, f64)>> {
    use rand::{Rng, SeedableRng};

    let nc = methods
        .iter()
        .map(|p| class_count(images, p, classes))
        .max()
        .unwrap_or(classes);
    let matched: Vec<Matched> = methods
        .iter()
        .map(|p| Matched::new(images, p, nc))
        .collect();
    let Some(first) = matched.first() else {
        return vec![Vec::new(); resamples];
    };
    // Image positions (id order) of each sequence, sequences in name order.
    let mut by_sequence: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, sequence) in first.sequences.iter().enumerate() {
        by_sequence.entry(sequence).or_default().push(i);
    }
    let sequences: Vec<Vec<usize>> = by_sequence.into_values().collect();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..resamples)
        .map(|_| {
            let pool: Vec<usize> = (0..sequences.len())
                .flat_map(|_| {
                    sequences[rng.random_range(0..sequences.len())]
                        .iter()
                        .copied()
                })
                .collect();
            matched
                .iter()
                .map(|m| {
                    let r = m.pooled(pool.iter().copied());
                    (r.map50, r.map50_95)
                })
                .collect()
        })
        .collect()
}

/// One image's ground-truth count for a class and its detections of that class as
/// (score, matched at each IoU threshold), best first.
type ClassMatches = (usize, Vec<(f32, [bool; 10])>);

/// Every image's detections matched to its ground truth at the ten IoU thresholds, per class:
/// the part of COCOeval that does not depend on which images are pooled, done once so that
/// pools of resampled images are cheap.
struct Matched {
    classes: usize,
    /// Per image in ascending id order (as COCOeval iterates them), per class.
    images: Vec<Vec<ClassMatches>>,
    /// The images' sequences, in the same order.
    sequences: Vec<String>,
}

impl Matched {
    fn new(images: &[ImageRecord], predictions: &[Prediction], nc: usize) -> Self {
        let thresholds = iou_thresholds();
        let (order, by_image_class) = by_image(images, predictions);
        let per_image = order
            .iter()
            .map(|image| {
                (0..nc)
                    .map(|c| {
                        let class = ClassId(c as u16);
                        let gts: Vec<&BoundingBox> = image
                            .boxes
                            .iter()
                            .filter(|b| b.class_id == class)
                            .map(|b| &b.bbox)
                            .collect();
                        let mut dts: Vec<&Prediction> = by_image_class
                            .get(&(image.id, class))
                            .cloned()
                            .unwrap_or_default();
                        // Stable sort by descending score, then at most 100.
                        dts.sort_by(|a, b| b.score.total_cmp(&a.score));
                        dts.truncate(100);
                        let ious: Vec<Vec<f64>> = dts
                            .iter()
                            .map(|d| gts.iter().map(|g| iou(&d.bbox, g)).collect())
                            .collect();
                        let mut matched_per_dt = vec![[false; 10]; dts.len()];
                        for (t, &thr) in thresholds.iter().enumerate() {
                            let mut gt_taken = vec![false; gts.len()];
                            for (d, row) in ious.iter().enumerate() {
                                let mut best = thr.min(1.0 - 1e-10);
                                let mut m = None;
                                for (g, &v) in row.iter().enumerate() {
                                    if gt_taken[g] || v < best {
                                        continue;
                                    }
                                    best = v;
                                    m = Some(g);
                                }
                                if let Some(g) = m {
                                    gt_taken[g] = true;
                                    matched_per_dt[d][t] = true;
                                }
                            }
                        }
                        let scored = dts.iter().zip(matched_per_dt).map(|(d, m)| (d.score, m));
                        (gts.len(), scored.collect())
                    })
                    .collect()
            })
            .collect();
        Self {
            classes: nc,
            images: per_image,
            sequences: order.iter().map(|i| i.sequence.clone()).collect(),
        }
    }

    /// AP over the images at `pool` (positions in id order; repeats count again).
    fn pooled(&self, pool: impl Iterator<Item = usize> + Clone) -> ApReport {
        let recall_thr = recall_thresholds();
        let mut per_class = Vec::with_capacity(self.classes);
        let mut curves = Vec::with_capacity(self.classes);
        let (mut sum50, mut n50, mut sum_all, mut n_all) = (0.0, 0usize, 0.0, 0usize);
        for c in 0..self.classes {
            let class = ClassId(c as u16);
            let n_gt: usize = pool.clone().map(|i| self.images[i][c].0).sum();
            // Concatenated image by image, as COCOeval does before its stable sort.
            let mut scored: Vec<(f32, [bool; 10])> = pool
                .clone()
                .flat_map(|i| self.images[i][c].1.iter().copied())
                .collect();
            if n_gt == 0 {
                per_class.push(ClassAp::without_ground_truth(class));
                curves.push(vec![0.0; 101]);
                continue;
            }
            scored.sort_by(|a, b| b.0.total_cmp(&a.0));
            let mut ap_t = [0.0f64; 10];
            let mut curve50 = Vec::new();
            for (t, ap) in ap_t.iter_mut().enumerate() {
                let (mut tp, mut fp) = (0.0f64, 0.0f64);
                let mut rc = Vec::with_capacity(scored.len());
                let mut pr = Vec::with_capacity(scored.len());
                for (_, m) in &scored {
                    if m[t] {
                        tp += 1.0
                    } else {
                        fp += 1.0
                    }
                    rc.push(tp / n_gt as f64);
                    pr.push(tp / (tp + fp + f64::EPSILON));
                }
                for i in (1..pr.len()).rev() {
                    pr[i - 1] = pr[i - 1].max(pr[i]);
                }
                let q: Vec<f64> = recall_thr
                    .iter()
                    .map(|&r| {
                        let i = rc.partition_point(|&x| x < r);
                        pr.get(i).copied().unwrap_or(0.0)
                    })
                    .collect();
                // COCOeval stops filling at the first recall it cannot reach: all later stay 0.
                *ap = q.iter().sum::<f64>() / 101.0;
                if t == 0 {
                    curve50 = q;
                }
            }
            sum50 += ap_t[0] * 101.0;
            n50 += 101;
            sum_all += ap_t.iter().sum::<f64>() * 101.0;
            n_all += 1010;
            per_class.push(ClassAp {
                class_id: class,
                ground_truth: n_gt,
                ap50: Some(ap_t[0]),
                ap50_95: Some(ap_t.iter().sum::<f64>() / 10.0),
            });
            curves.push(curve50);
        }
        ApReport {
            map50: if n50 > 0 { sum50 / n50 as f64 } else { 0.0 },
            map50_95: if n_all > 0 {
                sum_all / n_all as f64
            } else {
                0.0
            },
            per_class,
            pr_curve_50: curves,
        }
    }
}

/// Precision and recall of one class at a score threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PrecisionRecall {
    /// The class.
    pub class_id: ClassId,
    /// Predictions matched to a ground-truth box.
    pub true_positives: usize,
    /// Predictions matched to none.
    pub false_positives: usize,
    /// Ground-truth boxes of the class.
    pub ground_truth: usize,
    /// `TP / (TP + FP)`.
    pub precision: f64,
    /// `TP / ground truth`.
    pub recall: f64,
}

/// Per class: predictions scoring at least `conf`, matched greedily in score order to the
/// unmatched ground truth of their image and class with the highest IoU of at least `iou`.
pub fn precision_recall(
    images: &[ImageRecord],
    predictions: &[Prediction],
    classes: usize,
    conf: f32,
    iou_threshold: f64,
) -> Vec<PrecisionRecall> {
    let nc = class_count(images, predictions, classes);
    let mut by_image: HashMap<u64, Vec<&Prediction>> = HashMap::new();
    for p in predictions.iter().filter(|p| p.score >= conf) {
        by_image.entry(p.image_id).or_default().push(p);
    }
    let (mut tp, mut fp, mut n_gt) = (vec![0usize; nc], vec![0usize; nc], vec![0usize; nc]);
    for image in images {
        for b in &image.boxes {
            n_gt[usize::from(b.class_id.0)] += 1;
        }
        let mut preds = by_image.remove(&image.id).unwrap_or_default();
        preds.sort_by(|a, b| b.score.total_cmp(&a.score));
        let mut taken = vec![false; image.boxes.len()];
        for p in preds {
            let best = image
                .boxes
                .iter()
                .enumerate()
                .filter(|(g, b)| !taken[*g] && b.class_id == p.class_id)
                .map(|(g, b)| (g, iou(&p.bbox, &b.bbox)))
                .filter(|(_, v)| *v >= iou_threshold)
                .max_by(|a, b| a.1.total_cmp(&b.1));
            let c = usize::from(p.class_id.0);
            match best {
                Some((g, _)) => {
                    taken[g] = true;
                    tp[c] += 1;
                }
                None => fp[c] += 1,
            }
        }
    }
    let ratio = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
    (0..nc)
        .map(|c| PrecisionRecall {
            class_id: ClassId(c as u16),
            true_positives: tp[c],
            false_positives: fp[c],
            ground_truth: n_gt[c],
            precision: ratio(tp[c], tp[c] + fp[c]),
            recall: ratio(tp[c], n_gt[c]),
        })
        .collect()
}

/// NumPy's `interp` for a non-decreasing `xp` (with repeats: the last of equal `xp` wins).
fn interp(x: f64, xp: &[f64], fp: &[f64]) -> f64 {
    let j = xp.partition_point(|&v| v <= x);
    if j == 0 {
        return fp[0];
    }
    if j == xp.len() {
        return fp[fp.len() - 1];
    }
    let (x0, x1) = (xp[j - 1], xp[j]);
    fp[j - 1] + (fp[j] - fp[j - 1]) * (x - x0) / (x1 - x0)
}

/// Ultralytics-style AP: predictions matched per image by IoU (highest IoU per prediction, then
/// one prediction per ground truth, the most confident), precision envelope sampled at 101
/// recall points by linear interpolation and integrated with the trapezoid rule; classes
/// without ground truth are left out of the mean.
pub fn ultralytics(images: &[ImageRecord], predictions: &[Prediction], classes: usize) -> ApReport {
    let nc = class_count(images, predictions, classes);
    let thresholds = iou_thresholds();
    // (class, score, correct per threshold) of every prediction.
    let mut all: Vec<(ClassId, f32, [bool; 10])> = Vec::new();
    let mut by_image: HashMap<u64, Vec<&Prediction>> = HashMap::new();
    for p in predictions {
        by_image.entry(p.image_id).or_default().push(p);
    }
    for image in images {
        let mut preds: Vec<&Prediction> = by_image.remove(&image.id).unwrap_or_default();
        preds.sort_by(|a, b| b.score.total_cmp(&a.score));
        let mut correct = vec![[false; 10]; preds.len()];
        for (t, &thr) in thresholds.iter().enumerate() {
            // Candidate (gt, pred, iou) pairs of the same class above the threshold.
            let mut pairs: Vec<(usize, usize, f64)> = Vec::new();
            for (g, gt) in image.boxes.iter().enumerate() {
                for (p, pred) in preds.iter().enumerate() {
                    let v = if gt.class_id == pred.class_id {
                        iou(&gt.bbox, &pred.bbox)
                    } else {
                        0.0
                    };
                    if v >= thr && v > 0.0 {
                        pairs.push((g, p, v));
                    }
                }
            }
            // Best IoU per prediction, then per ground truth the lowest-index (most confident)
            // prediction among those.
            pairs.sort_by(|a, b| b.2.total_cmp(&a.2));
            let mut by_pred: Vec<(usize, usize, f64)> = Vec::new();
            let mut pred_seen = vec![false; preds.len()];
            for m in pairs {
                if !pred_seen[m.1] {
                    pred_seen[m.1] = true;
                    by_pred.push(m);
                }
            }
            by_pred.sort_by_key(|m| m.1);
            let mut gt_seen = vec![false; image.boxes.len()];
            for (g, p, _) in by_pred {
                if !gt_seen[g] {
                    gt_seen[g] = true;
                    correct[p][t] = true;
                }
            }
        }
        all.extend(
            preds
                .iter()
                .zip(correct)
                .map(|(p, c)| (p.class_id, p.score, c)),
        );
    }
    all.sort_by(|a, b| b.1.total_cmp(&a.1));
    let x: Vec<f64> = recall_thresholds().to_vec();
    let mut per_class = Vec::with_capacity(nc);
    let mut curves = Vec::with_capacity(nc);
    let (mut sum50, mut sum_all, mut counted) = (0.0, 0.0, 0usize);
    for c in 0..nc {
        let class = ClassId(c as u16);
        let n_l = images
            .iter()
            .flat_map(|i| &i.boxes)
            .filter(|b| b.class_id == class)
            .count();
        if n_l == 0 {
            per_class.push(ClassAp::without_ground_truth(class));
            curves.push(vec![0.0; 101]);
            continue;
        }
        let preds: Vec<&(ClassId, f32, [bool; 10])> = all.iter().filter(|p| p.0 == class).collect();
        let mut ap_t = [0.0f64; 10];
        let mut curve50 = vec![0.0; 101];
        if !preds.is_empty() {
            for (t, ap) in ap_t.iter_mut().enumerate() {
                let (mut tp, mut fp) = (0.0f64, 0.0f64);
                let mut mrec = vec![0.0];
                let mut mpre = vec![1.0];
                for p in &preds {
                    if p.2[t] {
                        tp += 1.0
                    } else {
                        fp += 1.0
                    }
                    mrec.push(tp / (n_l as f64 + 1e-16));
                    mpre.push(tp / (tp + fp));
                }
                mrec.push(1.0);
                mpre.push(0.0);
                for i in (0..mpre.len() - 1).rev() {
                    mpre[i] = mpre[i].max(mpre[i + 1]);
                }
                let y: Vec<f64> = x.iter().map(|&r| interp(r, &mrec, &mpre)).collect();
                *ap = x
                    .windows(2)
                    .zip(y.windows(2))
                    .map(|(xs, ys)| (xs[1] - xs[0]) * (ys[0] + ys[1]) / 2.0)
                    .sum();
                if t == 0 {
                    curve50 = y;
                }
            }
        }
        sum50 += ap_t[0];
        sum_all += ap_t.iter().sum::<f64>() / 10.0;
        counted += 1;
        per_class.push(ClassAp {
            class_id: class,
            ground_truth: n_l,
            ap50: Some(ap_t[0]),
            ap50_95: Some(ap_t.iter().sum::<f64>() / 10.0),
        });
        curves.push(curve50);
    }
    let n = counted.max(1) as f64;
    ApReport {
        map50: sum50 / n,
        map50_95: sum_all / n,
        per_class,
        pr_curve_50: curves,
    }
}
