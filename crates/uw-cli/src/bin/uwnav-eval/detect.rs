//! `cargo xtask eval detect` (`uwnav-eval eval detect`): a YOLOv8 ONNX model on a Trash-ICRA19
//! split (the paper's Table 1), with COCO files pycocotools can re-score.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{Value, json};
use uw_detect::dataset::{self, ReadOptions, Severity, Split};
use uw_detect::metrics::{self, Prediction};
use uw_detect::{Backend, DetectorConfig, Enhancement, StepTimes, YoloDetector, coco, yolo};

#[derive(clap::Args, Debug, Clone)]
pub struct DetectArgs {
    /// Dataset root (Trash-ICRA19 release layout or YOLO images/ + labels/); default:
    /// ../shared/datasets/trash_ICRA19, else the sample in fixtures/.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// train, val, test, seq-holdout or seq-train.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// ONNX model; default: the committed model (models/), else the fixture model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Evaluate several models on the same split and print them as one table (the paper's
    /// Table 1); each model's files go to <out>/<model name>/.
    #[arg(long, num_args = 2.., value_name = "MODEL")]
    pub compare: Vec<PathBuf>,
    /// With --compare: 95 % intervals from this many draws of the split's video sequences with
    /// replacement, and each model's paired difference from the first (0: none).
    #[arg(long, default_value_t = 1000)]
    pub bootstrap: usize,
    /// Any reader problem (corrupt image, bad label) fails the run.
    #[arg(long)]
    pub strict: bool,
    /// Minimum score kept (0.001 for mAP, as ultralytics and COCO evaluations use).
    #[arg(long, default_value_t = 0.001)]
    pub conf: f32,
    #[arg(long, default_value_t = 0.7)]
    pub iou: f32,
    /// Inference threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Underwater enhancement (colour compensation + CLAHE) before the network; use only with
    /// a model trained on enhanced images.
    #[arg(long)]
    pub enhance: bool,
    /// Test-time augmentation (three passes: full size, 0.83 mirrored, 0.67; one NMS): more
    /// accurate, a third of the speed.
    #[arg(long)]
    pub tta: bool,
    /// Inference engine: onnxruntime, or tract (needs a build with `--features tract`).
    #[arg(long, value_enum, default_value = "onnxruntime")]
    pub backend: BackendArg,
    /// Evaluate the first N images only.
    #[arg(long)]
    pub limit: Option<usize>,
}

impl DetectArgs {
    /// What `eval detect` does with no flags (the clap defaults, so they are stated once).
    pub fn defaults() -> Self {
        #[derive(clap::Parser)]
        struct Only {
            #[command(flatten)]
            args: DetectArgs,
        }
        <Only as clap::Parser>::parse_from(["detect"]).args
    }
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendArg {
    Onnxruntime,
    Tract,
}

/// The better of the committed trained models (see `models/README.md` and `docs/results.md`).
pub const DEFAULT_MODEL: &str = "models/yolov8n-trash-320.onnx";

/// The INT8 model of Table 1 (`cargo xtask quantize`, issue #27) and the float model it was
/// quantised from; `models/README.md` says why that one.
pub const INT8_MODEL: &str = "models/yolov8n-trash-320-seq-mix-e60-int8.onnx";
pub const INT8_SOURCE: &str = "models/yolov8n-trash-320-seq-mix-e60.onnx";

/// The inference threads of Table 1's INT8 rows: a small vehicle computer's two cores, and one.
pub const INT8_THREADS: [usize; 2] = [2, 1];

/// The committed trained model when it is there, else the plumbing fixture.
pub fn default_model(root: &Path) -> PathBuf {
    let trained = root.join(DEFAULT_MODEL);
    if trained.is_file() {
        trained
    } else {
        root.join("fixtures/models/tiny-yolov8-3c.onnx")
    }
}

pub fn default_data(root: &Path) -> Result<(PathBuf, &'static str)> {
    Ok(
        match uw_core::data::shared_dataset("trash_ICRA19").map_err(anyhow::Error::msg)? {
            Some(dir) => (dir, "shared/datasets/trash_ICRA19"),
            None => (
                root.join("fixtures/trash_icra19_sample"),
                "fixtures/trash_icra19_sample (16 test images)",
            ),
        },
    )
}

pub struct DetectResult {
    pub json: Value,
    pub data: String,
    /// The images scored and every prediction kept, for comparisons across models.
    pub images: Vec<dataset::ImageRecord>,
    pub predictions: Vec<Prediction>,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}

fn round(v: f64, digits: i32) -> f64 {
    let s = 10f64.powi(digits);
    (v * s).round() / s
}

pub fn evaluate(root: &Path, args: &DetectArgs, out: &Path) -> Result<DetectResult> {
    let (data_root, data_label) = match &args.data {
        Some(d) => (d.clone(), "--data"),
        None => default_data(root)?,
    };
    let split = Split::parse(&args.split).with_context(|| {
        format!(
            "unknown split {:?}: train, val, test, seq-holdout or seq-train",
            args.split
        )
    })?;
    let model_path = args.model.clone().unwrap_or_else(|| default_model(root));
    let options = ReadOptions {
        strict: args.strict,
        ..ReadOptions::trash_icra19()
    };
    let mut set = dataset::read(&data_root, split, &options)
        .with_context(|| format!("reading {}", data_root.display()))?;
    for p in &set.problems {
        eprintln!("{p}");
    }
    if let Some(n) = args.limit {
        set.images.truncate(n);
    }
    if set.images.is_empty() {
        bail!(
            "{}: no usable image in split {}",
            data_root.display(),
            args.split
        );
    }
    let config = DetectorConfig {
        backend: match args.backend {
            BackendArg::Onnxruntime => Backend::OnnxRuntime,
            BackendArg::Tract => Backend::Tract,
        },
        conf: args.conf,
        iou: args.iou,
        threads: args.threads,
        enhancement: if args.enhance {
            Enhancement::underwater()
        } else {
            Enhancement::default()
        },
        tta: args.tta,
        ..DetectorConfig::default()
    };
    let mut detector = YoloDetector::load(&model_path, config)?;
    let class_names = uw_core::Detector::class_names(&detector).to_vec();
    if class_names.len() != set.class_names.len() {
        bail!(
            "{} has {} classes ({:?}), the data {} ({:?})",
            model_path.display(),
            class_names.len(),
            class_names,
            set.class_names.len(),
            set.class_names
        );
    }

    // Warm-up: the first runs allocate and tune; they are not timed.
    let first = yolo::read_bgr(&set.images[0].path)?;
    for _ in 0..3 {
        detector.detect_bgr(&first)?;
    }
    let bar = ProgressBar::new(set.images.len() as u64).with_style(
        ProgressStyle::with_template("detect {bar:40} {pos}/{len} {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut predictions: Vec<Prediction> = Vec::new();
    let mut times: Vec<StepTimes> = Vec::with_capacity(set.images.len());
    let started = std::time::Instant::now();
    let mut skipped = Vec::new();
    let mut kept_images = Vec::with_capacity(set.images.len());
    for image in set.images {
        bar.inc(1);
        // The reader already decoded every image; a failure here (file changed since) costs
        // this image only.
        let bgr = match yolo::read_bgr(&image.path) {
            Ok(m) => m,
            Err(e) => {
                bar.println(format!("skipped: {e}"));
                skipped.push(image.path.clone());
                continue;
            }
        };
        let detections = detector.detect_bgr(&bgr)?;
        times.push(detector.last_times());
        predictions.extend(detections.iter().map(|d| Prediction {
            image_id: image.id,
            class_id: d.class_id,
            bbox: d.bbox,
            score: d.score,
        }));
        kept_images.push(image);
    }
    bar.finish_and_clear();
    let wall_s = started.elapsed().as_secs_f64();
    let images = kept_images;

    let nc = class_names.len();
    let coco_ap = metrics::coco(&images, &predictions, nc);
    let summary = uw_detect::coco_summary::coco_summary(&images, &predictions, nc);
    let ultra = metrics::ultralytics(&images, &predictions, nc);
    let pr = metrics::precision_recall(&images, &predictions, nc, 0.25, 0.5);
    coco::write(
        &out.join("ground_truth.coco.json"),
        &coco::ground_truth(&images, &class_names),
    )?;
    coco::write(
        &out.join("predictions.coco.json"),
        &coco::results(&predictions),
    )?;
    let curves: Vec<(&str, Vec<(f64, f64)>)> = class_names
        .iter()
        .zip(&coco_ap.pr_curve_50)
        .map(|(name, curve)| {
            let points = curve
                .iter()
                .enumerate()
                .map(|(k, &p)| (k as f64 / 100.0, p))
                .collect();
            (name.as_str(), points)
        })
        .collect();
    uw_traj::plot::curves(
        &out.join("pr_curve.png"),
        &format!(
            "precision-recall at IoU 0.5 (COCO-style), {}",
            model_path
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
        ),
        "recall",
        "precision",
        &curves,
    )?;

    let total: Vec<f64> = times
        .iter()
        .map(|t| t.preprocess_ms + t.inference_ms + t.postprocess_ms)
        .collect();
    let latency = median(total);
    let per_class: serde_json::Map<String, Value> = class_names
        .iter()
        .enumerate()
        .map(|(c, name)| {
            let (a, u, p) = (&coco_ap.per_class[c], &ultra.per_class[c], &pr[c]);
            (
                name.clone(),
                json!({
                    "ap50": a.ap50, "ap50_95": a.ap50_95,
                    "ap50_ultralytics": u.ap50, "ap50_95_ultralytics": u.ap50_95,
                    "ground_truth": a.ground_truth,
                    "precision_at_0.25": round(p.precision, 4), "recall_at_0.25": round(p.recall, 4),
                }),
            )
        })
        .collect();
    let (input_w, input_h) = detector.input_size();
    let errors = set
        .problems
        .iter()
        .filter(|p| p.severity == Severity::Error)
        .count();
    let json = json!({
        "model": model_path,
        "backend": detector.backend().name(),
        "imgsz": [input_h, input_w],
        "params": detector.parameter_count(),
        "data": data_root,
        "split": args.split,
        "class_names": class_names,
        "images": images.len(),
        "excluded_images": set.excluded.iter().chain(&skipped).collect::<Vec<_>>(),
        "problems": { "errors": errors, "warnings": set.problems.len() - errors },
        "ground_truth_boxes": images.iter().map(|i| i.boxes.len()).sum::<usize>(),
        "predictions": predictions.len(),
        "conf": args.conf,
        "iou": args.iou,
        "enhancement": detector.config().enhancement,
        "tta": detector.config().tta,
        "map50": coco_ap.map50,
        "map50_95": coco_ap.map50_95,
        "coco_summary": summary,
        "map50_ultralytics": ultra.map50,
        "map50_95_ultralytics": ultra.map50_95,
        "per_class": per_class,
        "latency_ms_median": round(latency, 3),
        "latency_ms_median_steps": {
            "preprocess": round(median(times.iter().map(|t| t.preprocess_ms).collect()), 3),
            "inference": round(median(times.iter().map(|t| t.inference_ms).collect()), 3),
            "postprocess": round(median(times.iter().map(|t| t.postprocess_ms).collect()), 3),
        },
        "fps": round(1000.0 / latency, 2),
        "throughput_fps_with_decode": round(images.len() as f64 / wall_s, 2),
        "threads": match args.threads { 0 => std::thread::available_parallelism().map_or(1, usize::from), n => n },
        "timed_images": times.len(),
    });
    let data = format!(
        "{data_label} ({}), split {}: {} images, {} boxes",
        data_root.display(),
        args.split,
        images.len(),
        json["ground_truth_boxes"]
    );
    Ok(DetectResult {
        json,
        data,
        images,
        predictions,
    })
}

pub const BOOTSTRAP_HEADER: [&str; 5] = [
    "model",
    "mAP@0.5, 95 % interval",
    "mAP@0.5:0.95, 95 % interval",
    "mAP@0.5 minus the first model's, 95 % interval",
    "draws where mAP@0.5 beats the first",
];

/// The sequence bootstrap of models scored on the same split (`metrics::sequence_bootstrap`):
/// table rows and their JSON. Intervals are the 2.5 and 97.5 percentiles of the draws.
pub fn bootstrap(results: &[DetectResult], resamples: usize) -> (Vec<Vec<String>>, Value) {
    let Some(first) = results.first() else {
        return (Vec::new(), Value::Null);
    };
    let classes = first.json["class_names"].as_array().map_or(0, Vec::len);
    let methods: Vec<&[Prediction]> = results.iter().map(|r| r.predictions.as_slice()).collect();
    let draws = metrics::sequence_bootstrap(&first.images, &methods, classes, resamples, 0);
    let interval = |mut v: Vec<f64>| -> [f64; 2] {
        v.sort_by(f64::total_cmp);
        let at = |q: f64| {
            v.get((q * (v.len() as f64 - 1.0)).round() as usize)
                .copied()
        };
        [at(0.025).unwrap_or(f64::NAN), at(0.975).unwrap_or(f64::NAN)]
    };
    let pct = |[a, b]: [f64; 2]| format!("{:.1} - {:.1}", 100.0 * a, 100.0 * b);
    let mut rows = Vec::new();
    let mut json = Vec::new();
    for (k, r) in results.iter().enumerate() {
        let map50 = interval(draws.iter().map(|d| d[k].0).collect());
        let map50_95 = interval(draws.iter().map(|d| d[k].1).collect());
        let diff = interval(draws.iter().map(|d| d[k].0 - d[0].0).collect());
        let wins = draws.iter().filter(|d| d[k].0 > d[0].0).count();
        let share = wins as f64 / resamples.max(1) as f64;
        let first_row = k == 0;
        rows.push(vec![
            model_name(&r.json),
            pct(map50),
            pct(map50_95),
            if first_row { "-".into() } else { pct(diff) },
            if first_row {
                "-".into()
            } else {
                format!("{:.1} %", 100.0 * share)
            },
        ]);
        json.push(json!({
            "model": r.json["model"],
            "map50_interval": map50,
            "map50_95_interval": map50_95,
            "map50_minus_first_interval": diff,
            "share_of_draws_beating_first": share,
        }));
    }
    let sequences = first
        .images
        .iter()
        .map(|i| i.sequence.as_str())
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    let value = json!({
        "resamples": resamples,
        "seed": 0,
        "sequences": sequences,
        "unit": "video sequence, drawn with replacement",
        "models": json,
    });
    (rows, value)
}

pub const HEADER: [&str; 8] = [
    "model",
    "mAP@0.5 (COCO)",
    "mAP@0.5:0.95 (COCO)",
    "mAP@0.5 (ultralytics)",
    "mAP@0.5:0.95 (ultralytics)",
    "FPS",
    "params",
    "backend, input",
];

/// The model's file name, from a result's `model` path.
fn model_name(json: &Value) -> String {
    json["model"]
        .as_str()
        .and_then(|p| Path::new(p).file_name())
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
}

pub fn row(json: &Value) -> Vec<String> {
    let pct = |k: &str| format!("{:.1}", json[k].as_f64().unwrap_or(f64::NAN) * 100.0);
    vec![
        model_name(json),
        pct("map50"),
        pct("map50_95"),
        pct("map50_ultralytics"),
        pct("map50_95_ultralytics"),
        format!("{:.1}", json["fps"].as_f64().unwrap_or(f64::NAN)),
        json["params"].to_string(),
        format!(
            "{} CPU {} threads, {}x{}",
            json["backend"].as_str().unwrap_or(""),
            json["threads"],
            json["imgsz"][1],
            json["imgsz"][0]
        ),
    ]
}

/// The twelve `COCOeval.summarize()` figures of a report, in percent, as one row (`-` where
/// COCOeval defines none, -1).
pub fn summary_row(json: &Value) -> Vec<String> {
    uw_detect::coco_summary::CocoSummary::FIELDS
        .iter()
        .map(|key| match json["coco_summary"][key].as_f64() {
            Some(v) if v >= 0.0 => format!("{:.1}", 100.0 * v),
            _ => "-".into(),
        })
        .collect()
}

/// The summary's column names, pycocotools' own.
pub const SUMMARY_HEADER: [&str; 12] = [
    "AP", "AP50", "AP75", "AP_S", "AP_M", "AP_L", "AR1", "AR10", "AR100", "AR_S", "AR_M", "AR_L",
];

pub fn per_class_rows(json: &Value) -> Vec<Vec<String>> {
    let names = json["class_names"].as_array().into_iter().flatten();
    names
        .filter_map(Value::as_str)
        .map(|name| {
            let v = &json["per_class"][name];
            let pct = |k: &str| {
                v[k].as_f64()
                    .map_or_else(|| "-".into(), |x| format!("{:.1}", x * 100.0))
            };
            vec![
                name.to_string(),
                v["ground_truth"].to_string(),
                pct("ap50"),
                pct("ap50_95"),
                pct("ap50_ultralytics"),
                pct("precision_at_0.25"),
                pct("recall_at_0.25"),
            ]
        })
        .collect()
}

pub const CLASS_HEADER: [&str; 7] = [
    "class",
    "boxes",
    "AP@0.5 (COCO)",
    "AP@0.5:0.95 (COCO)",
    "AP@0.5 (ultralytics)",
    "precision @0.25",
    "recall @0.25",
];
