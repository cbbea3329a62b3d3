//! Perception: finds plastic, biological matter and ROVs in underwater images.
//!
//! Status: the data and measurement half is here; the detector is not yet.
//! - [`dataset`]: the Trash-ICRA19 release layout (and a plain YOLO `images/` + `labels/`
//!   layout), with every problem reported by file and line and the reading carried on, and a
//!   deterministic sequence-disjoint holdout split.
//! - [`metrics`]: average precision computed two ways, labelled: COCO-style (as pycocotools:
//!   101 recall thresholds on the precision envelope, greedy matching in score order, at most 100
//!   detections per image and class) and ultralytics-style (matching by IoU, 101-point
//!   interpolation integrated with the trapezoid rule, the way most YOLO papers report mAP).
//! - [`coco`]: COCO ground-truth and results JSON, so pycocotools can recompute our figures.
//! - [`postprocess`]: ultralytics' letterbox geometry, decoding of `[1, 4 + nc, N]` outputs,
//!   class-aware NMS and the map back to image pixels with cleaning priorities.
//!
//! `YoloDetector` (an `ort`-backed [`uw_core::Detector`]) and the underwater enhancement are
//! still to come; nothing here pretends to detect.
//!
//! Dependencies: `image` (JPEG decoding, so a corrupt file is caught), `roxmltree` (the VOC XML
//! annotations), `serde`/`serde_json` (COCO files), `thiserror`.

pub mod coco;
pub mod dataset;
pub mod metrics;
pub mod postprocess;

use std::path::PathBuf;

/// Errors of the detection crate.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: no dataset layout found (expected dataset/<split>/ or images/ + labels/)")]
    Layout { path: PathBuf },
    /// With `strict`, the first problem found.
    #[error("{0}")]
    Strict(dataset::Problem),
    #[error("{path}: {reason}")]
    Json { path: PathBuf, reason: String },
}
