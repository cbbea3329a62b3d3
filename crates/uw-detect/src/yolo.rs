//! [`YoloDetector`]: runs an ultralytics-exported YOLOv8 detection model through `ort`.
//!
//! The pipeline per image is ultralytics' own: optional [`Enhancement`], letterbox with
//! `cv2.resize(INTER_LINEAR)` and grey-114 padding, BGR to RGB, `/255`, NCHW `f32`; then the
//! `[1, 4 + nc, N]` output is decoded, filtered by class-aware NMS and mapped back to the
//! original pixels ([`crate::postprocess`]).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use opencv::core::{self, Mat, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;
use ort::environment::{Environment, EnvironmentBuilder};
use ort::session::Session;
use ort::value::TensorRef;
use serde::{Deserialize, Serialize};
use uw_core::{Detection, ImageFrame, PixelFormat, StageError, StageErrorKind};

use crate::DetectError;
use crate::enhance::Enhancement;
use crate::postprocess::{self, Letterbox};

/// Which inference engine runs the model. One per process: ONNX Runtime's API table is global.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// ONNX Runtime loaded at run time from `ORT_DYLIB_PATH` (`cargo xtask provision`).
    #[default]
    OnnxRuntime,
    /// The pure-Rust tract engine behind `ort`'s API (feature `tract`).
    Tract,
}

impl Backend {
    /// The backend's name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Backend::OnnxRuntime => "onnxruntime",
            Backend::Tract => "tract",
        }
    }
}

/// Everything that decides what a [`YoloDetector`] outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    /// The inference engine.
    pub backend: Backend,
    /// Minimum class score kept: 0.25 for prediction, 0.001 for mAP evaluation.
    pub conf: f32,
    /// NMS IoU threshold.
    pub iou: f32,
    /// Most detections kept per image.
    pub max_det: usize,
    /// Intra-op threads; 0 means one per available core.
    pub threads: usize,
    /// One class name per line, used when the model carries no `names` metadata.
    pub names_file: Option<PathBuf>,
    /// Cleaning priority per class name; a class not listed gets 0.
    pub priorities: Vec<(String, f32)>,
    /// Enhancement before inference (off by default).
    pub enhancement: Enhancement,
    /// Test-time augmentation: three passes per image (full size; 0.83 of it, mirrored; 0.67
    /// of it), merged by one NMS. Ultralytics' `augment=True` scheme: the full pass drops its
    /// coarsest anchors and the smallest pass its finest, where the other passes see those
    /// object sizes at a better scale. Three times the inference.
    pub tta: bool,
}

/// The passes of [`DetectorConfig::tta`]: image scale and whether the input is mirrored.
const TTA_PASSES: [(f64, bool); 3] = [(1.0, false), (0.83, true), (0.67, false)];

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            backend: Backend::default(),
            conf: 0.25,
            iou: 0.7,
            max_det: 300,
            threads: 0,
            names_file: None,
            priorities: vec![
                ("plastic".into(), 1.0),
                ("bio".into(), 0.0),
                ("rov".into(), 0.0),
            ],
            enhancement: Enhancement::default(),
            tta: false,
        }
    }
}

impl DetectorConfig {
    /// The settings mAP is measured with: every candidate down to 0.001.
    pub fn evaluation() -> Self {
        Self {
            conf: 0.001,
            ..Self::default()
        }
    }

    /// The thresholds are fractions: a NaN or one outside 0..=1 is refused by name (a score
    /// threshold of 2 would silently keep nothing, NaN everything or nothing).
    pub fn validate(&self) -> Result<(), DetectError> {
        for (name, value) in [("conf", self.conf), ("iou", self.iou)] {
            if !(0.0..=1.0).contains(&value) {
                return Err(DetectError::Config {
                    name,
                    value: value.to_string(),
                    expected: "a fraction from 0 to 1",
                });
            }
        }
        Ok(())
    }
}

/// Most pixels an image file may have: 100 million (a 10000 x 10000 colour image decodes to
/// 300 MB). A larger one is refused by name before it is decoded.
pub const MAX_IMAGE_PIXELS: u64 = 100_000_000;

/// Wall time of the three steps of one image, in milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StepTimes {
    /// Decode, enhancement, letterbox and tensor layout, ms.
    pub preprocess_ms: f64,
    /// The network, ms.
    pub inference_ms: f64,
    /// Decoding, NMS and the map back to pixels, ms.
    pub postprocess_ms: f64,
}

/// A YOLOv8-layout ONNX model ready to run.
#[derive(Debug)]
pub struct YoloDetector {
    session: Session,
    input_name: String,
    /// Network input, width then height.
    input_w: u32,
    input_h: u32,
    class_names: Vec<String>,
    priorities: Vec<f32>,
    config: DetectorConfig,
    params: u64,
    model: PathBuf,
    last_times: StepTimes,
}

static BACKEND: OnceLock<Result<(Backend, Environment), String>> = OnceLock::new();

/// Makes `backend` the process's engine on first use; later calls must ask for the same one.
fn init_backend(backend: Backend) -> Result<&'static Environment, DetectError> {
    let chosen = BACKEND.get_or_init(|| {
        let builder = load_backend(backend)?;
        let env = builder
            .with_name("uwnav")
            .build()
            .map_err(|e| format!("cannot start {}: {e}", backend.name()))?;
        Ok((backend, env))
    });
    match chosen {
        Ok((b, env)) if *b == backend => Ok(env),
        Ok((b, _)) => Err(DetectError::Backend(format!(
            "this process already runs {}; {} cannot be loaded beside it",
            b.name(),
            backend.name()
        ))),
        Err(reason) => Err(DetectError::Backend(reason.clone())),
    }
}

fn load_backend(backend: Backend) -> Result<EnvironmentBuilder, String> {
    match backend {
        Backend::OnnxRuntime => load_onnxruntime(),
        Backend::Tract => load_tract(),
    }
}

#[cfg(not(feature = "tract"))]
fn load_onnxruntime() -> Result<EnvironmentBuilder, String> {
    const HINT: &str = "run `cargo xtask provision`, then set ORT_DYLIB_PATH to the \
        libonnxruntime.so it prints (cargo xtask eval/test set it themselves)";
    let path = std::env::var_os("ORT_DYLIB_PATH")
        .filter(|p| !p.is_empty())
        .ok_or_else(|| format!("ONNX Runtime library not configured: {HINT}"))?;
    if !Path::new(&path).is_file() {
        return Err(format!(
            "ORT_DYLIB_PATH={} is not a file: {HINT}",
            Path::new(&path).display()
        ));
    }
    // Loading explicitly turns a bad library into an error here instead of a panic inside
    // `ort` on first use.
    ort::init_from(&path).map_err(|e| {
        format!(
            "cannot load ONNX Runtime from {}: {e}",
            Path::new(&path).display()
        )
    })
}

#[cfg(feature = "tract")]
fn load_onnxruntime() -> Result<EnvironmentBuilder, String> {
    Err(
        "this build has the `tract` feature, which replaces ONNX Runtime; \
         choose backend = \"tract\" or build without the feature"
            .into(),
    )
}

#[cfg(feature = "tract")]
fn load_tract() -> Result<EnvironmentBuilder, String> {
    ort::set_api(ort_tract::api());
    Ok(ort::init())
}

#[cfg(not(feature = "tract"))]
fn load_tract() -> Result<EnvironmentBuilder, String> {
    Err("the tract backend needs uw-detect's `tract` feature".into())
}

fn model_error(path: &Path, reason: impl std::fmt::Display) -> DetectError {
    DetectError::Model {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

impl YoloDetector {
    /// Loads an ultralytics YOLOv8 ONNX export; a bad setting, a missing file or a model of
    /// another shape is an error naming it.
    pub fn load(model: &Path, config: DetectorConfig) -> Result<Self, DetectError> {
        config.validate()?;
        let env = init_backend(config.backend)?;
        let bytes = std::fs::read(model).map_err(|source| DetectError::Io {
            path: model.to_path_buf(),
            source,
        })?;
        let info = crate::onnx_info::read(&bytes).map_err(|e| model_error(model, e))?;
        let threads = match config.threads {
            0 => std::thread::available_parallelism().map_or(1, usize::from),
            n => n,
        };
        let mut builder = Session::builder(env).map_err(|e| model_error(model, e))?;
        // tract runs on one thread and does not implement the option.
        if config.backend == Backend::OnnxRuntime {
            builder = builder
                .with_intra_threads(threads)
                .map_err(|e| model_error(model, e))?;
        }
        let session = builder
            .commit_from_memory(&bytes)
            .map_err(|e| model_error(model, e))?;
        let input = session
            .inputs()
            .first()
            .ok_or_else(|| model_error(model, "the model has no input"))?;
        let input_name = input.name().to_string();
        let dims: Vec<i64> = input
            .dtype()
            .tensor_shape()
            .map(|s| s.iter().copied().collect())
            .unwrap_or_default();
        let (input_h, input_w) = input_size(&dims, info.metadata("imgsz")).ok_or_else(|| {
            model_error(
                model,
                format!("input {input_name} is {dims:?}, expected [1, 3, H, W]"),
            )
        })?;
        let class_names = match info.metadata("names") {
            Some(names) => parse_names(names).map_err(|e| model_error(model, e))?,
            None => read_names_file(model, config.names_file.as_deref())?,
        };
        let priorities = class_names
            .iter()
            .map(|name| {
                config
                    .priorities
                    .iter()
                    .find(|(n, _)| n == name)
                    .map_or(0.0, |(_, p)| *p)
            })
            .collect();
        Ok(Self {
            session,
            input_name,
            input_w,
            input_h,
            class_names,
            priorities,
            config,
            params: info.params,
            model: model.to_path_buf(),
            last_times: StepTimes::default(),
        })
    }

    /// The settings it runs with.
    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// Parameters stored in the model's initializers.
    pub fn parameter_count(&self) -> u64 {
        self.params
    }

    /// Network input size, width then height.
    pub fn input_size(&self) -> (u32, u32) {
        (self.input_w, self.input_h)
    }

    /// The inference engine in use.
    pub fn backend(&self) -> Backend {
        self.config.backend
    }

    /// Timings of the last image detected.
    pub fn last_times(&self) -> StepTimes {
        self.last_times
    }

    /// Enhancement and letterbox of an 8-bit BGR image: the network input (NCHW, RGB, [0, 1])
    /// and the geometry to map boxes back.
    pub fn preprocess(&self, bgr: &Mat) -> Result<(Vec<f32>, Letterbox), DetectError> {
        let enhanced = self.enhanced(bgr)?;
        letterbox_tensor(enhanced.as_ref().unwrap_or(bgr), self.input_w, self.input_h)
    }

    /// The enhanced image, or `None` where the enhancement is the identity.
    fn enhanced(&self, bgr: &Mat) -> Result<Option<Mat>, DetectError> {
        if self.config.enhancement.is_identity() {
            Ok(None)
        } else {
            Ok(Some(self.config.enhancement.apply(bgr)?))
        }
    }

    /// Runs the network on a prepared input and returns its raw `[4 + nc, N]` output.
    pub fn infer(&mut self, input: &[f32]) -> Result<(Vec<f32>, usize), DetectError> {
        let shape = [1usize, 3, self.input_h as usize, self.input_w as usize];
        let tensor =
            TensorRef::from_array_view((shape, input)).map_err(|e| model_error(&self.model, e))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])
            .map_err(|e| model_error(&self.model, e))?;
        let (out_shape, data) = outputs[0]
            .try_extract_tensor::<f32>()
            .map_err(|e| model_error(&self.model, e))?;
        let nc = self.class_names.len();
        let n = match out_shape[..] {
            [1, rows, n] if rows == (4 + nc) as i64 && n >= 0 => n as usize,
            _ => {
                return Err(model_error(
                    &self.model,
                    format!(
                        "output is {:?}, expected [1, {}, N] for {nc} classes",
                        &out_shape[..],
                        4 + nc
                    ),
                ));
            }
        };
        Ok((data.to_vec(), n))
    }

    /// Detections in an 8-bit BGR image, in its pixels.
    pub fn detect_bgr(&mut self, bgr: &Mat) -> Result<Vec<Detection>, DetectError> {
        if self.config.tta {
            return self.detect_augmented(bgr);
        }
        let t0 = Instant::now();
        let (input, letterbox) = self.preprocess(bgr)?;
        let t1 = Instant::now();
        let (raw, n) = self.infer(&input)?;
        let t2 = Instant::now();
        let nc = self.class_names.len();
        let kept = postprocess::nms(
            postprocess::decode(&raw, nc, n, self.config.conf),
            self.config.iou,
            self.config.max_det,
        );
        let (w, h) = (bgr.cols() as u32, bgr.rows() as u32);
        let detections = postprocess::to_detections(&kept, &letterbox, w, h, &self.priorities);
        self.last_times = StepTimes {
            preprocess_ms: ms(t0, t1),
            inference_ms: ms(t1, t2),
            postprocess_ms: ms(t2, Instant::now()),
        };
        Ok(detections)
    }

    /// [`DetectorConfig::tta`]: every pass's candidates mapped to original pixels, then one
    /// class-aware NMS over all of them.
    fn detect_augmented(&mut self, bgr: &Mat) -> Result<Vec<Detection>, DetectError> {
        let mut times = StepTimes::default();
        let t = Instant::now();
        let enhanced = self.enhanced(bgr)?;
        let image = enhanced.as_ref().unwrap_or(bgr);
        times.preprocess_ms += ms(t, Instant::now());
        let mut candidates = Vec::new();
        for (pass, &(shrink, mirror)) in TTA_PASSES.iter().enumerate() {
            let found = self.pass_candidates(image, shrink, mirror, Some(pass), &mut times)?;
            candidates.extend(found);
        }
        let t = Instant::now();
        let detections = self.finish(candidates);
        times.postprocess_ms += ms(t, Instant::now());
        self.last_times = times;
        Ok(detections)
    }

    /// One pass of test-time augmentation alone, every anchor kept: the image at `shrink` of
    /// the size that fills the input, mirrored if asked, boxes in original pixels.
    pub fn detect_pass(
        &mut self,
        bgr: &Mat,
        shrink: f64,
        mirror: bool,
    ) -> Result<Vec<Detection>, DetectError> {
        let mut times = StepTimes::default();
        let enhanced = self.enhanced(bgr)?;
        let image = enhanced.as_ref().unwrap_or(bgr);
        let candidates = self.pass_candidates(image, shrink, mirror, None, &mut times)?;
        self.last_times = times;
        Ok(self.finish(candidates))
    }

    /// Candidates of one pass in original pixels; `tta_pass` trims the anchors as that pass of
    /// [`TTA_PASSES`] does.
    fn pass_candidates(
        &mut self,
        image: &Mat,
        shrink: f64,
        mirror: bool,
        tta_pass: Option<usize>,
        times: &mut StepTimes,
    ) -> Result<Vec<postprocess::Candidate>, DetectError> {
        let t0 = Instant::now();
        let (w, h) = (image.cols() as u32, image.rows() as u32);
        let (in_w, in_h) = (self.input_w, self.input_h);
        let letterbox = Letterbox::shrunk(w, h, in_w, in_h, shrink);
        let mut input = letterbox_tensor_with(image, &letterbox)?;
        if mirror {
            mirror_planes(&mut input, in_w as usize);
        }
        let t1 = Instant::now();
        let (raw, n) = self.infer(&input)?;
        let t2 = Instant::now();
        let anchors = tta_pass.map_or(0..n, |pass| tta_anchors(pass, n, in_w, in_h));
        let nc = self.class_names.len();
        let candidates = postprocess::decode_anchors(&raw, nc, n, self.config.conf, anchors)
            .into_iter()
            .map(|mut c| {
                if mirror {
                    c.bbox = postprocess::mirrored(&c.bbox, in_w);
                }
                c.bbox = letterbox.to_original(&c.bbox, w, h);
                c
            })
            .collect();
        times.preprocess_ms += ms(t0, t1);
        times.inference_ms += ms(t1, t2);
        times.postprocess_ms += ms(t2, Instant::now());
        Ok(candidates)
    }

    /// NMS over candidates in original pixels, as detections.
    fn finish(&self, candidates: Vec<postprocess::Candidate>) -> Vec<Detection> {
        postprocess::nms(candidates, self.config.iou, self.config.max_det)
            .iter()
            .map(|c| postprocess::detection(c, &self.priorities))
            .collect()
    }
}

fn ms(a: Instant, b: Instant) -> f64 {
    (b - a).as_secs_f64() * 1e3
}

/// The output columns a test-time pass keeps. A YOLOv8 head lists its anchors finest level
/// first (strides 8, 16, 32): the full-size pass drops the stride-32 level, the smallest pass
/// the stride-8 one. An output of another layout keeps every column.
fn tta_anchors(pass: usize, n: usize, in_w: u32, in_h: u32) -> std::ops::Range<usize> {
    let level = |stride: u32| (in_w / stride) as usize * (in_h / stride) as usize;
    let (fine, coarse) = (level(8), level(32));
    if n != fine + level(16) + coarse {
        return 0..n;
    }
    match pass {
        0 => 0..n - coarse,
        p if p + 1 == TTA_PASSES.len() => fine..n,
        _ => 0..n,
    }
}

/// Mirrors each row of an NCHW tensor left to right.
fn mirror_planes(tensor: &mut [f32], width: usize) {
    for row in tensor.chunks_exact_mut(width) {
        row.reverse();
    }
}

impl uw_core::Detector for YoloDetector {
    fn detect(&mut self, frame: &ImageFrame) -> Result<Vec<Detection>, StageError> {
        let bgr = frame_to_bgr(frame)
            .map_err(|e| StageError::new("detect", StageErrorKind::InvalidInput, e))?;
        self.detect_bgr(&bgr)
            .map_err(|e| StageError::new("detect", StageErrorKind::Fatal, e))
    }

    fn class_names(&self) -> &[String] {
        &self.class_names
    }
}

/// Reads an image file as 8-bit BGR, as `cv2.imread` does.
pub fn read_bgr(path: &Path) -> Result<Mat, DetectError> {
    let bytes = std::fs::read(path).map_err(|source| DetectError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |reason: String| DetectError::Image {
        path: path.to_path_buf(),
        reason,
    };
    if bytes.is_empty() {
        return Err(bad("an empty file".into()));
    }
    // The header says the size (PNG, JPEG) before anything is decoded.
    if let Ok((w, h)) = image::ImageReader::new(std::io::Cursor::new(&bytes))
        .with_guessed_format()
        .map_err(|e| bad(e.to_string()))?
        .into_dimensions()
        && u64::from(w) * u64::from(h) > MAX_IMAGE_PIXELS
    {
        return Err(bad(format!(
            "{w} x {h} pixels; at most {MAX_IMAGE_PIXELS} are decoded"
        )));
    }
    // OpenCV's own message for a broken file is an assertion text: say what it means.
    let image = opencv::imgcodecs::imdecode(
        &core::Vector::<u8>::from_slice(&bytes),
        opencv::imgcodecs::IMREAD_COLOR,
    )
    .map_err(|_| bad("not a decodable image".into()))?;
    if image.empty() {
        return Err(DetectError::Image {
            path: path.to_path_buf(),
            reason: "not a decodable image".into(),
        });
    }
    Ok(image)
}

/// An [`ImageFrame`] as an owned 8-bit BGR `Mat`.
pub fn frame_to_bgr(frame: &ImageFrame) -> Result<Mat, DetectError> {
    let (w, h) = (frame.width_px as i32, frame.height_px as i32);
    let (channels, code) = match frame.format {
        PixelFormat::Rgb8 => (3, imgproc::COLOR_RGB2BGR),
        PixelFormat::Gray8 => (1, imgproc::COLOR_GRAY2BGR),
    };
    let flat = Mat::new_rows_cols_with_data(h, w * channels, &frame.data)?;
    let shaped = flat.reshape(channels, h)?;
    let mut bgr = Mat::default();
    imgproc::cvt_color(&shaped, &mut bgr, code, 0)?;
    Ok(bgr)
}

/// Ultralytics' `LetterBox(auto=False)` then `[..., ::-1].transpose(2, 0, 1) / 255`.
pub fn letterbox_tensor(
    bgr: &Mat,
    dst_w: u32,
    dst_h: u32,
) -> Result<(Vec<f32>, Letterbox), DetectError> {
    let lb = Letterbox::new(bgr.cols() as u32, bgr.rows() as u32, dst_w, dst_h);
    Ok((letterbox_tensor_with(bgr, &lb)?, lb))
}

/// The network input of `bgr` placed as `lb` says.
pub fn letterbox_tensor_with(bgr: &Mat, lb: &Letterbox) -> Result<Vec<f32>, DetectError> {
    let (src_w, src_h) = (bgr.cols() as u32, bgr.rows() as u32);
    let mut resized = Mat::default();
    let resized_ref = if (lb.resized_w, lb.resized_h) == (src_w, src_h) {
        bgr
    } else {
        imgproc::resize(
            bgr,
            &mut resized,
            Size::new(lb.resized_w as i32, lb.resized_h as i32),
            0.0,
            0.0,
            imgproc::INTER_LINEAR,
        )?;
        &resized
    };
    let mut padded = Mat::default();
    core::copy_make_border(
        resized_ref,
        &mut padded,
        lb.pad_top as i32,
        lb.pad_bottom as i32,
        lb.pad_left as i32,
        lb.pad_right as i32,
        core::BORDER_CONSTANT,
        Scalar::all(114.0),
    )?;
    let (w, h) = (padded.cols() as usize, padded.rows() as usize);
    let bytes = padded.data_bytes()?;
    let plane = w * h;
    let mut tensor = vec![0f32; 3 * plane];
    for (i, px) in bytes.chunks_exact(3).enumerate() {
        // BGR in, RGB planes out.
        tensor[i] = f32::from(px[2]) / 255.0;
        tensor[plane + i] = f32::from(px[1]) / 255.0;
        tensor[2 * plane + i] = f32::from(px[0]) / 255.0;
    }
    Ok(tensor)
}

/// `(height, width)` from a `[1, 3, H, W]` input, falling back to the `imgsz` metadata
/// (`"[640, 640]"`) for dynamic dimensions.
fn input_size(dims: &[i64], imgsz: Option<&str>) -> Option<(u32, u32)> {
    let [_, 3, h, w] = *dims else { return None };
    if h > 0 && w > 0 {
        return Some((u32::try_from(h).ok()?, u32::try_from(w).ok()?));
    }
    let values: Vec<u32> = imgsz?
        .trim_matches(|c| c == '[' || c == ']')
        .split(',')
        .map(|v| v.trim().parse().ok())
        .collect::<Option<_>>()?;
    match values[..] {
        [s] => Some((s, s)),
        [h, w] => Some((h, w)),
        _ => None,
    }
}

/// Ultralytics' `names` metadata, a Python dict literal: `{0: 'plastic', 1: 'bio'}`.
fn parse_names(text: &str) -> Result<Vec<String>, String> {
    let body = text.trim().trim_start_matches('{').trim_end_matches('}');
    let mut names: Vec<(usize, String)> = Vec::new();
    for entry in body.split(',').filter(|e| !e.trim().is_empty()) {
        let (key, value) = entry
            .split_once(':')
            .ok_or_else(|| format!("names metadata entry {entry:?} is not `id: 'name'`"))?;
        let id = key
            .trim()
            .parse()
            .map_err(|_| format!("names metadata key {key:?} is not a class id"))?;
        let name = value
            .trim()
            .trim_matches(|c| c == '\'' || c == '"')
            .to_string();
        names.push((id, name));
    }
    names.sort();
    if names.iter().enumerate().any(|(i, (id, _))| i != *id) || names.is_empty() {
        return Err(format!(
            "names metadata {text:?} does not number classes 0..n"
        ));
    }
    Ok(names.into_iter().map(|(_, n)| n).collect())
}

fn read_names_file(model: &Path, file: Option<&Path>) -> Result<Vec<String>, DetectError> {
    let file = file.ok_or_else(|| {
        model_error(
            model,
            "the model has no `names` metadata and no names file was given",
        )
    })?;
    let text = std::fs::read_to_string(file).map_err(|source| DetectError::Io {
        path: file.to_path_buf(),
        source,
    })?;
    let names: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(String::from)
        .collect();
    if names.is_empty() {
        return Err(model_error(file, "names file lists no class"));
    }
    Ok(names)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_must_be_fractions() {
        for conf in [f32::NAN, 2.0, -0.1] {
            let config = DetectorConfig {
                conf,
                ..DetectorConfig::default()
            };
            assert!(matches!(
                config.validate(),
                Err(DetectError::Config { name: "conf", .. })
            ));
        }
        assert!(DetectorConfig::default().validate().is_ok());
    }

    #[test]
    fn empty_and_undecodable_image_files_are_named() -> Result<(), Box<dyn std::error::Error>> {
        let dir = std::env::temp_dir().join(format!("uw-detect-read-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        for (name, bytes, says) in [
            ("empty.jpg", &b""[..], "empty file"),
            ("text.jpg", &b"not an image"[..], "not a decodable image"),
        ] {
            let path = dir.join(name);
            std::fs::write(&path, bytes)?;
            let message = read_bgr(&path).map_or_else(|e| e.to_string(), |_| String::new());
            assert!(
                message.contains(name) && message.contains(says),
                "{message}"
            );
        }
        std::fs::remove_dir_all(dir)?;
        Ok(())
    }

    #[test]
    fn names_metadata_parses_in_id_order() {
        assert_eq!(
            parse_names("{1: 'bio', 0: 'plastic', 2: \"rov\"}"),
            Ok(vec!["plastic".to_string(), "bio".into(), "rov".into()])
        );
        assert!(parse_names("{0: 'a', 2: 'c'}").is_err());
        assert!(parse_names("plastic").is_err());
    }

    #[test]
    fn input_size_from_shape_or_metadata() {
        assert_eq!(input_size(&[1, 3, 256, 320], None), Some((256, 320)));
        assert_eq!(
            input_size(&[1, 3, -1, -1], Some("[480, 640]")),
            Some((480, 640))
        );
        assert_eq!(input_size(&[1, 3, -1, -1], Some("640")), Some((640, 640)));
        assert_eq!(input_size(&[1, 3, -1, -1], None), None);
        assert_eq!(input_size(&[1, 640, 640], None), None);
    }

    #[test]
    fn tta_passes_trim_the_levels_another_pass_sees_better() {
        // 320 x 320: 40x40 + 20x20 + 10x10 anchors.
        assert_eq!(tta_anchors(0, 2100, 320, 320), 0..2000);
        assert_eq!(tta_anchors(1, 2100, 320, 320), 0..2100);
        assert_eq!(tta_anchors(2, 2100, 320, 320), 1600..2100);
        // 256 high, 320 wide: 32x40 + 16x20 + 8x10.
        assert_eq!(tta_anchors(2, 1680, 320, 256), 1280..1680);
        // Another head layout is left whole.
        assert_eq!(tta_anchors(0, 2000, 320, 320), 0..2000);
    }

    #[test]
    fn mirroring_reverses_each_row_of_each_plane() {
        let mut t: Vec<f32> = (0..12).map(|v| v as f32).collect();
        mirror_planes(&mut t, 3);
        assert_eq!(t, [2., 1., 0., 5., 4., 3., 8., 7., 6., 11., 10., 9.]);
    }
}
