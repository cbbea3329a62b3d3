//! The geometry around a YOLOv8 network: letterboxing as ultralytics does it, decoding the
//! `[1, 4 + nc, N]` output (centre x, centre y, width, height, then one score per class; no
//! objectness), class-aware non-maximum suppression, and mapping boxes back to the original
//! image. Pixel resampling is not here: it belongs to the preprocessing that feeds the network.

use std::ops::Range;

use serde::{Deserialize, Serialize};
use uw_core::{BoundingBox, ClassId, Detection};

/// How an image of `src` size sits inside the network input: scaled by `scale`, then padded
/// by `pad_left`/`pad_top` (grey 114) to `dst`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Letterbox {
    /// Resize factor from the source image to the network input.
    pub scale: f64,
    /// Width after resizing, pixels.
    pub resized_w: u32,
    /// Height after resizing, pixels.
    pub resized_h: u32,
    /// Padding on the left, pixels.
    pub pad_left: u32,
    /// Padding on top, pixels.
    pub pad_top: u32,
    /// Padding on the right, pixels.
    pub pad_right: u32,
    /// Padding at the bottom, pixels.
    pub pad_bottom: u32,
}

impl Letterbox {
    /// Ultralytics' `LetterBox(auto=False, center=True)`: `r = min(dst_h / h, dst_w / w)`,
    /// resized size `round(w r) x round(h r)`, padding split as `round(d - 0.1)` before and
    /// `round(d + 0.1)` after, with Python's round-half-to-even.
    pub fn new(src_w: u32, src_h: u32, dst_w: u32, dst_h: u32) -> Letterbox {
        Self::shrunk(src_w, src_h, dst_w, dst_h, 1.0)
    }

    /// As [`Letterbox::new`], with the image scaled to `shrink` (at most 1) of the size that
    /// fills `dst` and the rest padded: the smaller passes of test-time augmentation.
    pub fn shrunk(src_w: u32, src_h: u32, dst_w: u32, dst_h: u32, shrink: f64) -> Letterbox {
        let fit = (f64::from(dst_h) / f64::from(src_h)).min(f64::from(dst_w) / f64::from(src_w));
        let r = fit * shrink.clamp(f64::MIN_POSITIVE, 1.0);
        let resized_w = (f64::from(src_w) * r).round_ties_even() as u32;
        let resized_h = (f64::from(src_h) * r).round_ties_even() as u32;
        let dw = f64::from(dst_w.saturating_sub(resized_w)) / 2.0;
        let dh = f64::from(dst_h.saturating_sub(resized_h)) / 2.0;
        Letterbox {
            scale: r,
            resized_w,
            resized_h,
            pad_left: (dw - 0.1).round_ties_even().max(0.0) as u32,
            pad_right: (dw + 0.1).round_ties_even().max(0.0) as u32,
            pad_top: (dh - 0.1).round_ties_even().max(0.0) as u32,
            pad_bottom: (dh + 0.1).round_ties_even().max(0.0) as u32,
        }
    }

    /// A box in network-input pixels back in original-image pixels, clipped to the image.
    pub fn to_original(&self, b: &BoundingBox, src_w: u32, src_h: u32) -> BoundingBox {
        let (px, py, s) = (
            f64::from(self.pad_left),
            f64::from(self.pad_top),
            self.scale,
        );
        let map = |v: f32, pad: f64| ((f64::from(v) - pad) / s) as f32;
        BoundingBox {
            x_min: map(b.x_min, px),
            y_min: map(b.y_min, py),
            x_max: map(b.x_max, px),
            y_max: map(b.y_max, py),
        }
        .clipped(src_w as f32, src_h as f32)
    }
}

/// A scored box in network-input pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Box in network-input pixels.
    pub bbox: BoundingBox,
    /// Best class.
    pub class_id: ClassId,
    /// Its score.
    pub score: f32,
}

/// Candidates with a class score of at least `conf` from a `[4 + nc, n]` row-major output.
pub fn decode(output: &[f32], classes: usize, n: usize, conf: f32) -> Vec<Candidate> {
    decode_anchors(output, classes, n, conf, 0..n)
}

/// As [`decode`], over the output columns (anchors) in `anchors` only.
pub fn decode_anchors(
    output: &[f32],
    classes: usize,
    n: usize,
    conf: f32,
    anchors: Range<usize>,
) -> Vec<Candidate> {
    let mut out = Vec::new();
    if output.len() < (4 + classes) * n {
        return out;
    }
    for i in anchors.start..anchors.end.min(n) {
        let (mut best, mut class) = (f32::NEG_INFINITY, 0usize);
        for c in 0..classes {
            let s = output[(4 + c) * n + i];
            if s > best {
                best = s;
                class = c;
            }
        }
        if best.is_nan() || best < conf {
            continue;
        }
        let (cx, cy, w, h) = (
            output[i],
            output[n + i],
            output[2 * n + i],
            output[3 * n + i],
        );
        if !(cx.is_finite() && cy.is_finite() && w >= 0.0 && h >= 0.0) {
            continue;
        }
        let bbox = BoundingBox {
            x_min: cx - w / 2.0,
            y_min: cy - h / 2.0,
            x_max: cx + w / 2.0,
            y_max: cy + h / 2.0,
        };
        // `class` < classes, which a model's class count keeps within u16.
        out.push(Candidate {
            bbox,
            class_id: ClassId(class as u16),
            score: best,
        });
    }
    out
}

/// Greedy class-aware NMS: highest score first, a candidate is dropped when it overlaps a kept
/// one of its class by more than `iou`; at most `max_det` kept.
pub fn nms(mut candidates: Vec<Candidate>, iou: f32, max_det: usize) -> Vec<Candidate> {
    candidates.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Candidate> = Vec::new();
    for c in candidates {
        if kept.len() >= max_det {
            break;
        }
        if kept
            .iter()
            .all(|k| k.class_id != c.class_id || k.bbox.iou(&c.bbox) <= iou)
        {
            kept.push(c);
        }
    }
    kept
}

/// Final detections in original pixels, with each class's cleaning priority (0 for classes
/// beyond the table).
pub fn to_detections(
    kept: &[Candidate],
    letterbox: &Letterbox,
    src_w: u32,
    src_h: u32,
    priorities: &[f32],
) -> Vec<Detection> {
    kept.iter()
        .map(|c| {
            let bbox = letterbox.to_original(&c.bbox, src_w, src_h);
            detection(&Candidate { bbox, ..*c }, priorities)
        })
        .collect()
}

/// A candidate already in original pixels as a detection with its class's cleaning priority.
pub fn detection(c: &Candidate, priorities: &[f32]) -> Detection {
    Detection {
        bbox: c.bbox,
        class_id: c.class_id,
        score: c.score,
        cleaning_priority: priorities
            .get(usize::from(c.class_id.0))
            .copied()
            .unwrap_or(0.0),
    }
}

/// A box in network-input pixels mirrored left to right in an input `input_w` wide.
pub fn mirrored(b: &BoundingBox, input_w: u32) -> BoundingBox {
    let w = input_w as f32;
    BoundingBox {
        x_min: w - b.x_max,
        x_max: w - b.x_min,
        ..*b
    }
}

/// Default cleaning priorities of Trash-ICRA19: plastic 1, bio 0, rov 0.
pub const TRASH_ICRA19_PRIORITIES: [f32; 3] = [1.0, 0.0, 0.0];

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    #[test]
    fn letterbox_matches_ultralytics_numbers() {
        // 480 x 360 into 640: scale 4/3, 80 px bands top and bottom.
        let l = Letterbox::new(480, 360, 640, 640);
        assert_eq!(
            (
                l.resized_w,
                l.resized_h,
                l.pad_top,
                l.pad_bottom,
                l.pad_left
            ),
            (640, 480, 80, 80, 0)
        );
        let l = Letterbox::new(480, 270, 640, 640);
        assert_eq!((l.resized_h, l.pad_top, l.pad_bottom), (360, 140, 140));
        // An odd remainder: dh = 80.5 gives round(80.4) = 80 above and round(80.6) = 81 below.
        let l = Letterbox::new(401, 300, 640, 640);
        assert_eq!(
            (l.resized_w, l.resized_h, l.pad_top, l.pad_bottom),
            (640, 479, 80, 81)
        );
        // Rectangular network input.
        let l = Letterbox::new(480, 360, 640, 480);
        assert_eq!(
            (l.resized_w, l.resized_h, l.pad_left, l.pad_top),
            (640, 480, 0, 0)
        );
    }

    #[test]
    fn a_shrunk_letterbox_is_centred_and_maps_back() {
        assert_eq!(
            Letterbox::shrunk(480, 360, 640, 640, 1.0),
            Letterbox::new(480, 360, 640, 640)
        );
        let l = Letterbox::shrunk(480, 360, 320, 320, 0.5);
        assert_eq!((l.resized_w, l.resized_h), (160, 120));
        assert_eq!(
            (l.pad_left, l.pad_right, l.pad_top, l.pad_bottom),
            (80, 80, 100, 100)
        );
        // A box placed into the input by hand comes back where it was, through a mirror too.
        let original = BoundingBox {
            x_min: 40.0,
            y_min: 100.0,
            x_max: 120.0,
            y_max: 200.0,
        };
        let s = l.scale as f32;
        let in_input = BoundingBox {
            x_min: 80.0 + 40.0 * s,
            y_min: 100.0 + 100.0 * s,
            x_max: 80.0 + 120.0 * s,
            y_max: 100.0 + 200.0 * s,
        };
        let in_mirrored_input = mirrored(&in_input, 320);
        assert_eq!(in_mirrored_input.x_min, 320.0 - in_input.x_max);
        let close = |a: BoundingBox, b: BoundingBox| {
            let d = [
                a.x_min - b.x_min,
                a.y_min - b.y_min,
                a.x_max - b.x_max,
                a.y_max - b.y_max,
            ];
            d.iter().all(|v| v.abs() < 1e-3)
        };
        assert!(close(mirrored(&in_mirrored_input, 320), in_input));
        assert!(close(l.to_original(&in_input, 480, 360), original));
    }

    fn tensor(boxes: &[(f32, f32, f32, f32, usize, f32)], classes: usize, n: usize) -> Vec<f32> {
        let mut t = vec![0.0; (4 + classes) * n];
        for (i, &(cx, cy, w, h, c, s)) in boxes.iter().enumerate() {
            t[i] = cx;
            t[n + i] = cy;
            t[2 * n + i] = w;
            t[3 * n + i] = h;
            t[(4 + c) * n + i] = s;
        }
        t
    }

    #[test]
    fn decode_and_class_aware_nms() {
        let n = 6;
        let t = tensor(
            &[
                (100.0, 100.0, 50.0, 50.0, 0, 0.9),
                (102.0, 101.0, 50.0, 50.0, 0, 0.8), // duplicate of the first: suppressed
                (102.0, 101.0, 50.0, 50.0, 1, 0.7), // same place, other class: kept
                (300.0, 300.0, 20.0, 20.0, 2, 0.3),
                (400.0, 300.0, 20.0, 20.0, 2, 0.1), // below conf
            ],
            3,
            n,
        );
        let c = decode(&t, 3, n, 0.25);
        assert_eq!(c.len(), 4);
        let tail = decode_anchors(&t, 3, n, 0.25, 2..n);
        assert_eq!(tail[..], c[2..], "a range decodes those columns only");
        let kept = nms(c, 0.7, 300);
        let classes: Vec<u16> = kept.iter().map(|k| k.class_id.0).collect();
        assert_eq!(classes, vec![0, 1, 2]);
        assert_eq!(
            kept[0].bbox,
            BoundingBox {
                x_min: 75.0,
                y_min: 75.0,
                x_max: 125.0,
                y_max: 125.0
            }
        );
        let l = Letterbox::new(480, 360, 640, 640);
        let d = to_detections(&kept, &l, 480, 360, &TRASH_ICRA19_PRIORITIES);
        assert_eq!(
            d[0].bbox,
            BoundingBox {
                x_min: 56.25,
                y_min: 0.0,
                x_max: 93.75,
                y_max: 33.75
            }
        );
        assert_eq!((d[0].cleaning_priority, d[1].cleaning_priority), (1.0, 0.0));
        assert!(
            decode(&t[..10], 3, n, 0.25).is_empty(),
            "a short tensor decodes to nothing"
        );
    }

    proptest! {
        #[test]
        fn mapped_boxes_stay_inside_the_image(
            w in 50u32..2000, h in 50u32..2000,
            b in prop::array::uniform4(-100.0f32..800.0),
        ) {
            let l = Letterbox::new(w, h, 640, 640);
            let bbox = BoundingBox { x_min: b[0].min(b[2]), y_min: b[1].min(b[3]), x_max: b[0].max(b[2]), y_max: b[1].max(b[3]) };
            let m = l.to_original(&bbox, w, h);
            prop_assert!(m.x_min >= 0.0 && m.y_min >= 0.0 && m.x_max <= w as f32 && m.y_max <= h as f32);
            prop_assert!(m.x_min <= m.x_max && m.y_min <= m.y_max);
            prop_assert_eq!(l.resized_w + l.pad_left + l.pad_right, 640);
            prop_assert_eq!(l.resized_h + l.pad_top + l.pad_bottom, 640);
        }
    }
}
