//! Reading Trash-ICRA19 (and plain YOLO) datasets.
//!
//! Rules, in the order a file is read:
//! - Image files (`.jpg`, `.jpeg`, `.png`) are fully decoded; one that does not decode is an
//!   error problem and is skipped.
//! - The darknet label (`<stem>.txt`, rows `class cx cy w h`, normalised) is required; an image
//!   without one is a warning and is skipped. An empty file means no objects. A row that is not
//!   five numbers, a coordinate outside [0, 1] or an unknown class id is an error naming the
//!   file and line: the image is left out of the metrics and listed in
//!   [`Dataset::excluded`].
//! - The VOC file (`<stem>.xml`) is optional (a warning when absent). Its objects named like a
//!   class give `truncated` and `difficult` to the darknet box of that class they overlap most;
//!   objects named by a material (`wood`, `metal`, `rubber`, `unknown`, ...) are debris the
//!   darknet labels do not contain, kept in [`ImageRecord::materials`]; `timestamp` objects are
//!   video overlays, kept apart, never a class.
//! - Files that pair with no image (a stray `name(1).xml`) are listed as warnings.
//!
//! With `strict`, the first problem of either kind is returned as an error instead.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use uw_core::{BoundingBox, ClassId};

use crate::DetectError;

/// The class names of Trash-ICRA19, indexed by class id.
pub const TRASH_ICRA19_CLASSES: [&str; 3] = ["plastic", "bio", "rov"];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
/// How bad a [`Problem`] is.
pub enum Severity {
    /// The file is read, with the problem noted.
    Warning,
    /// The file (or the box) is left out.
    Error,
}

/// Something wrong with one file, and where.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Problem {
    /// How bad.
    pub severity: Severity,
    /// The file.
    pub path: PathBuf,
    /// 1-based line, for text files.
    pub line: Option<usize>,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let kind = match self.severity {
            Severity::Warning => "warning",
            Severity::Error => "error",
        };
        match self.line {
            Some(line) => write!(
                f,
                "{kind}: {}:{line}: {}",
                self.path.display(),
                self.message
            ),
            None => write!(f, "{kind}: {}: {}", self.path.display(), self.message),
        }
    }
}

/// One ground-truth object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtBox {
    /// What it is.
    pub class_id: ClassId,
    /// Pixels of the original image.
    pub bbox: BoundingBox,
    /// The VOC `truncated` flag (partly outside or hidden).
    pub truncated: bool,
    /// The VOC `difficult` flag.
    pub difficult: bool,
}

/// One image and its objects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageRecord {
    /// Position in the sorted file list, stable across runs.
    pub id: u64,
    /// The image file.
    pub path: PathBuf,
    /// The video sequence: the file name before `_frame`.
    pub sequence: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Its labelled objects.
    pub boxes: Vec<GtBox>,
    /// `timestamp` overlay boxes from the VOC file.
    pub overlays: Vec<BoundingBox>,
    /// VOC objects named by a material, not by a class: debris outside the three classes.
    pub materials: Vec<(String, BoundingBox)>,
}

/// Which images to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// The released training split.
    Train,
    /// The released validation split, where there is one.
    Val,
    /// The released test split (shares sequences with train).
    Test,
    /// A sequence-disjoint holdout carved from `train`: the sequences whose name hashes into the
    /// lowest `percent` of 100 buckets.
    SeqHoldout {
        /// Share of the sequences held out, percent.
        percent: u8,
    },
    /// The rest of `train` after [`Split::SeqHoldout`], for training.
    SeqTrain {
        /// Share of the sequences held out, percent.
        percent: u8,
    },
}

impl Split {
    /// `train`, `val`, `test`, `seq-holdout` (20 %) or `seq-train`.
    pub fn parse(name: &str) -> Option<Split> {
        Some(match name {
            "train" => Split::Train,
            "val" => Split::Val,
            "test" => Split::Test,
            "seq-holdout" => Split::SeqHoldout { percent: 20 },
            "seq-train" => Split::SeqTrain { percent: 20 },
            _ => return None,
        })
    }

    fn folder(self) -> &'static str {
        match self {
            Split::Train | Split::SeqHoldout { .. } | Split::SeqTrain { .. } => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

/// Whether a sequence belongs to the holdout: FNV-1a of its name, so the split never changes.
pub fn in_holdout(sequence: &str, percent: u8) -> bool {
    let hash = sequence.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    });
    hash % 100 < u64::from(percent)
}

#[derive(Debug, Clone, Default)]
/// How a dataset is read.
pub struct ReadOptions {
    /// Any problem is an error.
    pub strict: bool,
    /// Decode every image (catches corrupt files; reading is slower).
    pub decode_images: bool,
    /// Class names by id; labels with other ids are problems.
    pub class_names: Vec<String>,
}

impl ReadOptions {
    /// Trash-ICRA19: lenient, decoding every image, classes plastic, bio, rov.
    pub fn trash_icra19() -> Self {
        Self {
            strict: false,
            decode_images: true,
            class_names: TRASH_ICRA19_CLASSES.map(String::from).to_vec(),
        }
    }
}

/// A read split: the usable images, the ones left out, and every problem.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Dataset {
    /// The usable images.
    pub images: Vec<ImageRecord>,
    /// Files left out, each with a problem saying why.
    pub excluded: Vec<PathBuf>,
    /// Every problem found.
    pub problems: Vec<Problem>,
    /// Class names by id.
    pub class_names: Vec<String>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DetectError + '_ {
    move |source| DetectError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Reads a split from a Trash-ICRA19 root (`<root>/dataset/<split>/`) or a YOLO root
/// (`<root>/images/<split>/` with `<root>/labels/<split>/`).
pub fn read(root: &Path, split: Split, options: &ReadOptions) -> Result<Dataset, DetectError> {
    let trash = root.join("dataset").join(split.folder());
    let (images_dir, labels_dir) = if trash.is_dir() {
        (trash.clone(), trash)
    } else if root.join("images").join(split.folder()).is_dir() {
        (
            root.join("images").join(split.folder()),
            root.join("labels").join(split.folder()),
        )
    } else {
        return Err(DetectError::Layout {
            path: root.to_path_buf(),
        });
    };
    let mut files: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for dir in [&images_dir, &labels_dir] {
        for entry in std::fs::read_dir(dir).map_err(io(dir))? {
            let path = entry.map_err(io(dir))?.path();
            let (Some(stem), Some(ext)) = (
                path.file_stem().and_then(|s| s.to_str()),
                path.extension().and_then(|s| s.to_str()),
            ) else {
                continue;
            };
            files
                .entry(stem.to_string())
                .or_default()
                .insert(ext.to_ascii_lowercase());
        }
    }
    let mut data = Dataset {
        class_names: options.class_names.clone(),
        ..Dataset::default()
    };
    let push = |data: &mut Dataset, p: Problem| -> Result<(), DetectError> {
        if options.strict {
            return Err(DetectError::Strict(p));
        }
        data.problems.push(p);
        Ok(())
    };
    for (stem, exts) in &files {
        let image_ext = ["jpg", "jpeg", "png"]
            .into_iter()
            .find(|e| exts.contains(*e));
        let sequence = stem.split("_frame").next().unwrap_or(stem).to_string();
        let keep = match split {
            Split::SeqHoldout { percent } => in_holdout(&sequence, percent),
            Split::SeqTrain { percent } => !in_holdout(&sequence, percent),
            _ => true,
        };
        let Some(image_ext) = image_ext else {
            for ext in exts {
                let path = labels_dir.join(format!("{stem}.{ext}"));
                push(
                    &mut data,
                    Problem {
                        severity: Severity::Warning,
                        path,
                        line: None,
                        message: "no image pairs with this file".into(),
                    },
                )?;
            }
            continue;
        };
        if !keep {
            continue;
        }
        let image_path = images_dir.join(format!("{stem}.{image_ext}"));
        let (width, height) = match image_size(&image_path, options.decode_images) {
            Ok(size) => size,
            Err(message) => {
                push(
                    &mut data,
                    Problem {
                        severity: Severity::Error,
                        path: image_path.clone(),
                        line: None,
                        message,
                    },
                )?;
                data.excluded.push(image_path);
                continue;
            }
        };
        let label_path = labels_dir.join(format!("{stem}.txt"));
        if !exts.contains("txt") {
            push(
                &mut data,
                Problem {
                    severity: Severity::Warning,
                    path: label_path,
                    line: None,
                    message: "no label file; image skipped".into(),
                },
            )?;
            data.excluded.push(image_path);
            continue;
        }
        let text = std::fs::read_to_string(&label_path).map_err(io(&label_path))?;
        let mut boxes = Vec::new();
        let mut bad = false;
        for (i, row) in text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
        {
            match parse_row(row, options.class_names.len(), width, height) {
                // A box without area matches nothing (IoU 0) and would count as a missed
                // object: it is dropped with a warning, the image's other boxes kept.
                Ok(b) if !(b.bbox.width() > 0.0 && b.bbox.height() > 0.0) => push(
                    &mut data,
                    Problem {
                        severity: Severity::Warning,
                        path: label_path.clone(),
                        line: Some(i + 1),
                        message: format!(
                            "box has no area ({} x {} px in the {width} x {height} image): dropped",
                            b.bbox.width(),
                            b.bbox.height()
                        ),
                    },
                )?,
                Ok(b) => boxes.push(b),
                Err(message) => {
                    bad = true;
                    push(
                        &mut data,
                        Problem {
                            severity: Severity::Error,
                            path: label_path.clone(),
                            line: Some(i + 1),
                            message,
                        },
                    )?;
                }
            }
        }
        if bad {
            data.excluded.push(image_path);
            continue;
        }
        let (mut overlays, mut materials) = (Vec::new(), Vec::new());
        let xml_path = labels_dir.join(format!("{stem}.xml"));
        if exts.contains("xml") {
            match voc_objects(&xml_path) {
                Ok(objects) => {
                    (overlays, materials) = attach_voc(&mut boxes, objects, &options.class_names)
                }
                Err(message) => push(
                    &mut data,
                    Problem {
                        severity: Severity::Warning,
                        path: xml_path,
                        line: None,
                        message,
                    },
                )?,
            }
        } else if trash_layout(root) {
            push(
                &mut data,
                Problem {
                    severity: Severity::Warning,
                    path: xml_path,
                    line: None,
                    message: "no VOC xml: truncation flags and materials unknown".into(),
                },
            )?;
        }
        data.images.push(ImageRecord {
            id: data.images.len() as u64,
            path: image_path,
            sequence,
            width,
            height,
            boxes,
            overlays,
            materials,
        });
    }
    Ok(data)
}

fn trash_layout(root: &Path) -> bool {
    root.join("dataset").is_dir()
}

fn image_size(path: &Path, decode: bool) -> Result<(u32, u32), String> {
    if decode {
        let img = image::open(path)
            .map_err(|e| format!("image does not decode: {}", e.to_string().trim()))?;
        Ok((img.width(), img.height()))
    } else {
        image::image_dimensions(path).map_err(|e| format!("image header unreadable: {e}"))
    }
}

fn parse_row(row: &str, classes: usize, width: u32, height: u32) -> Result<GtBox, String> {
    let fields: Vec<&str> = row.split_whitespace().collect();
    if fields.len() != 5 {
        return Err(format!(
            "expected 5 fields (class cx cy w h), got {}",
            fields.len()
        ));
    }
    let class: usize = fields[0]
        .parse()
        .map_err(|_| format!("class '{}' is not an integer", fields[0]))?;
    if class >= classes {
        return Err(format!("unknown class id {class} (classes: {classes})"));
    }
    let mut v = [0.0f64; 4];
    for (k, f) in fields[1..].iter().enumerate() {
        let x: f64 = f.parse().map_err(|_| format!("'{f}' is not a number"))?;
        if !(0.0..=1.0).contains(&x) {
            return Err(format!("coordinate {x} outside [0, 1]"));
        }
        v[k] = x;
    }
    let (w, h) = (f64::from(width), f64::from(height));
    let bbox = BoundingBox::new(
        (((v[0] - v[2] / 2.0) * w).max(0.0)) as f32,
        (((v[1] - v[3] / 2.0) * h).max(0.0)) as f32,
        (((v[0] + v[2] / 2.0) * w).min(w)) as f32,
        (((v[1] + v[3] / 2.0) * h).min(h)) as f32,
    )
    .map_err(|e| e.to_string())?;
    // `class` < number of classes, which fits u16.
    Ok(GtBox {
        class_id: ClassId(class as u16),
        bbox,
        truncated: false,
        difficult: false,
    })
}

struct VocObject {
    name: String,
    bbox: BoundingBox,
    truncated: bool,
    difficult: bool,
}

fn voc_objects(path: &Path) -> Result<Vec<VocObject>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    let doc = roxmltree::Document::parse(&text).map_err(|e| format!("XML: {e}"))?;
    let child = |n: roxmltree::Node<'_, '_>, tag: &str| {
        n.children()
            .find(|c| c.has_tag_name(tag))
            .and_then(|c| c.text())
            .map(str::trim)
            .map(String::from)
    };
    let mut out = Vec::new();
    for object in doc.descendants().filter(|n| n.has_tag_name("object")) {
        let name = child(object, "name").ok_or("object without <name>")?;
        let bndbox = object
            .children()
            .find(|c| c.has_tag_name("bndbox"))
            .ok_or("object without <bndbox>")?;
        let coord = |tag: &str| -> Result<f32, String> {
            child(bndbox, tag)
                .ok_or(format!("bndbox without <{tag}>"))?
                .parse()
                .map_err(|_| format!("<{tag}> is not a number"))
        };
        let bbox = BoundingBox::new(
            coord("xmin")?,
            coord("ymin")?,
            coord("xmax")?,
            coord("ymax")?,
        )
        .map_err(|e| e.to_string())?;
        let flag = |tag: &str| child(object, tag).is_some_and(|v| v == "1");
        out.push(VocObject {
            name,
            bbox,
            truncated: flag("truncated"),
            difficult: flag("difficult"),
        });
    }
    Ok(out)
}

/// Adds the VOC flags to the darknet boxes; returns the overlay and material boxes.
fn attach_voc(
    boxes: &mut [GtBox],
    objects: Vec<VocObject>,
    class_names: &[String],
) -> (Vec<BoundingBox>, Vec<(String, BoundingBox)>) {
    let best = |boxes: &mut [GtBox], o: &VocObject, class: Option<usize>| -> Option<usize> {
        boxes
            .iter()
            .enumerate()
            .filter(|(_, b)| class.is_none_or(|c| usize::from(b.class_id.0) == c))
            .map(|(i, b)| (i, b.bbox.iou(&o.bbox)))
            .filter(|(_, iou)| *iou > 0.3)
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    };
    let (mut overlays, mut materials) = (Vec::new(), Vec::new());
    for o in objects {
        if o.name == "timestamp" {
            overlays.push(o.bbox);
        } else if let Some(class) = class_names.iter().position(|c| *c == o.name) {
            if let Some(i) = best(boxes, &o, Some(class)) {
                boxes[i].truncated = o.truncated;
                boxes[i].difficult = o.difficult;
            }
        } else {
            materials.push((o.name, o.bbox));
        }
    }
    (overlays, materials)
}
