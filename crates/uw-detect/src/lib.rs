#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! Perception: finds plastic, biological matter and ROVs in underwater images.
//!
//! - [`yolo`]: [`YoloDetector`], an `ort`-backed [`uw_core::Detector`] for ultralytics YOLOv8
//!   exports (ONNX Runtime loaded at run time by default; tract behind the `tract` feature).
//! - [`enhance`]: underwater colour compensation and CLAHE on OpenCV, switchable per step.
//! - [`augment`]: the paper's training augmentation, label-consistent and seedable.
//! - [`dataset`]: the Trash-ICRA19 release layout (and a plain YOLO `images/` + `labels/`
//!   layout), with every problem reported by file and line and the reading carried on, and a
//!   deterministic sequence-disjoint holdout split.
//! - [`metrics`]: average precision computed two ways, labelled: COCO-style (as pycocotools:
//!   101 recall thresholds on the precision envelope, greedy matching in score order, at most 100
//!   detections per image and class) and ultralytics-style (matching by IoU, 101-point
//!   interpolation integrated with the trapezoid rule, the way most YOLO papers report mAP), and a
//!   bootstrap over video sequences for intervals and paired differences between models.
//! - [`coco_summary`]: all twelve figures of pycocotools' `COCOeval.summarize()` (AP, AP50,
//!   AP75, AP by object size, AR at 1/10/100 detections and by size).
//! - [`coco`]: COCO ground-truth and results JSON, so pycocotools can recompute our figures.
//! - [`postprocess`]: ultralytics' letterbox geometry, decoding of `[1, 4 + nc, N]` outputs,
//!   class-aware NMS and the map back to image pixels with cleaning priorities. The detector's
//!   optional test-time augmentation (full, 0.83 mirrored, 0.67; one NMS) is built on it.
//!
//!
//! Features: `yolo` needs `onnx` (default), `enhance` and `augment` need `opencv` (part of
//! `onnx`); the other modules build with neither.
//!
//! Dependencies: `ort` (ONNX Runtime's API; `load-dynamic`, so no library is linked at build
//! time), `opencv` (resize exactly as ultralytics' cv2 does, JPEG decoding as `cv2.imread`,
//! CLAHE and colour conversions), `prost` (reads the ONNX initializers for the parameter count, and the metadata),
//! `image` (the dataset reader's decode check, so a corrupt file is caught), `roxmltree` (the VOC
//! XML annotations), `serde`/`serde_json` (configuration and COCO files), `rand`/`rand_distr` (seeded
//! augmentation and bootstrap draws), `thiserror`;
//! optionally `ort-tract` (the pure-Rust engine).

#[cfg(feature = "opencv")]
pub mod augment;
pub mod coco;
pub mod coco_summary;
pub mod dataset;
#[cfg(feature = "opencv")]
pub mod enhance;
pub mod metrics;
pub mod onnx_info;
pub mod postprocess;
#[cfg(feature = "onnx")]
pub mod yolo;

#[cfg(feature = "opencv")]
pub use enhance::Enhancement;
#[cfg(feature = "onnx")]
pub use yolo::{Backend, DetectorConfig, StepTimes, YoloDetector};

use std::path::PathBuf;

/// Errors of the detection crate.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// A dataset root in neither known layout.
    #[error("{path}: no dataset layout found (expected dataset/<split>/ or images/ + labels/)")]
    Layout {
        /// The root given.
        path: PathBuf,
    },
    /// With `strict`, the first problem found.
    #[error("{0}")]
    Strict(dataset::Problem),
    /// A JSON file (COCO, configuration) that does not parse or does not fit.
    #[error("{path}: {reason}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What is wrong, with line and column where serde_json gives them.
        reason: String,
    },
    /// The inference engine failed (ONNX Runtime missing, a session error).
    #[error("inference backend: {0}")]
    Backend(String),
    /// A model that is missing, not ONNX, or not a detector of the expected shape.
    #[error("model {path}: {reason}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// An image that cannot be used (undecodable, empty, too large).
    #[error("{path}: {reason}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A setting outside its range, named with its value.
    #[error("detector setting {name} = {value}: {expected}")]
    Config {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: String,
        /// The range it must lie in.
        expected: &'static str,
    },
    /// OpenCV failed on an image.
    #[cfg(feature = "opencv")]
    #[error("opencv: {0}")]
    OpenCv(#[from] opencv::Error),
}
