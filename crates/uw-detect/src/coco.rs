//! COCO JSON files: ground truth and results, written so that pycocotools can recompute our
//! COCO-style figures, and read so that any detector's COCO output can be scored here. Boxes are
//! `[x, y, w, h]` in pixels. We write category ids as class ids plus one (COCO's are 1-based);
//! reading, class `k` is the `k`-th category in id order, whatever its id.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde_json::{Value, json};
use uw_core::{BoundingBox, ClassId};

use crate::DetectError;
use crate::dataset::{GtBox, ImageRecord};
use crate::metrics::Prediction;

/// A COCO ground-truth file as read: the images with their boxes, and the category names in
/// class order.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// One record per COCO image, its `id` the file's image id.
    pub images: Vec<ImageRecord>,
    /// Category names, class `k` at index `k`.
    pub class_names: Vec<String>,
    /// COCO category id of each class, to map a results file onto the same classes.
    pub category_ids: Vec<u64>,
}

#[derive(Deserialize)]
struct GtFile {
    images: Vec<GtImage>,
    annotations: Vec<GtAnnotation>,
    categories: Vec<Category>,
}

#[derive(Deserialize)]
struct GtImage {
    id: u64,
    #[serde(default)]
    file_name: String,
    width: u32,
    height: u32,
}

#[derive(Deserialize)]
struct GtAnnotation {
    id: u64,
    image_id: u64,
    category_id: u64,
    bbox: [f64; 4],
    #[serde(default)]
    iscrowd: u8,
}

#[derive(Deserialize)]
struct Category {
    id: u64,
    name: String,
}

#[derive(Deserialize)]
struct ResultEntry {
    image_id: u64,
    category_id: u64,
    bbox: [f64; 4],
    score: f64,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, DetectError> {
    let text = std::fs::read_to_string(path).map_err(|source| DetectError::Io {
        path: path.into(),
        source,
    })?;
    // serde_json names the line and column of what does not fit.
    serde_json::from_str(&text).map_err(|e| DetectError::Json {
        path: path.into(),
        reason: e.to_string(),
    })
}

fn invalid(path: &Path, reason: String) -> DetectError {
    DetectError::Json {
        path: path.to_path_buf(),
        reason,
    }
}

/// `[x, y, w, h]` as a box, refused (naming `what`) when not finite or of negative size.
fn xywh_box(path: &Path, what: &str, [x, y, w, h]: [f64; 4]) -> Result<BoundingBox, DetectError> {
    let bad = || {
        invalid(
            path,
            format!("{what}: bbox [{x}, {y}, {w}, {h}] is not a box"),
        )
    };
    if !(w >= 0.0 && h >= 0.0) {
        return Err(bad());
    }
    BoundingBox::new(x as f32, y as f32, (x + w) as f32, (y + h) as f32).map_err(|_| bad())
}

/// Reads a COCO ground-truth file (`images`, `annotations`, `categories`). An annotation of an
/// unknown image or category, a box that is not one, or a crowd region (`iscrowd` 1, which
/// these metrics do not model) is an error naming the annotation.
pub fn read_ground_truth(path: &Path) -> Result<GroundTruth, DetectError> {
    let file: GtFile = read_json(path)?;
    let mut categories = file.categories;
    categories.sort_by_key(|c| c.id);
    let class_of = class_table(path, categories.iter().map(|c| c.id))?;
    let mut index_of = HashMap::new();
    let mut images = Vec::with_capacity(file.images.len());
    for image in file.images {
        if index_of.insert(image.id, images.len()).is_some() {
            return Err(invalid(
                path,
                format!("image id {} appears twice", image.id),
            ));
        }
        images.push(ImageRecord {
            id: image.id,
            path: PathBuf::from(image.file_name),
            sequence: String::new(),
            width: image.width,
            height: image.height,
            boxes: Vec::new(),
            overlays: Vec::new(),
            materials: Vec::new(),
        });
    }
    for a in file.annotations {
        let what = format!("annotation {}", a.id);
        if a.iscrowd != 0 {
            return Err(invalid(
                path,
                format!("{what}: crowd regions are not supported"),
            ));
        }
        let image = *index_of
            .get(&a.image_id)
            .ok_or_else(|| invalid(path, format!("{what}: no image {}", a.image_id)))?;
        let class_id = lookup(path, &what, &class_of, a.category_id)?;
        images[image].boxes.push(GtBox {
            class_id,
            bbox: xywh_box(path, &what, a.bbox)?,
            truncated: false,
            difficult: false,
        });
    }
    Ok(GroundTruth {
        images,
        class_names: categories.iter().map(|c| c.name.clone()).collect(),
        category_ids: categories.iter().map(|c| c.id).collect(),
    })
}

/// Reads a COCO results file (a list of `image_id`, `category_id`, `bbox`, `score`) against
/// the ground truth it is scored on: an unknown image or category, a bad box or a score that
/// is not finite is an error naming the entry (0-based).
pub fn read_results(path: &Path, truth: &GroundTruth) -> Result<Vec<Prediction>, DetectError> {
    let entries: Vec<ResultEntry> = read_json(path)?;
    let class_of = class_table(path, truth.category_ids.iter().copied())?;
    let images: std::collections::HashSet<u64> = truth.images.iter().map(|i| i.id).collect();
    entries
        .into_iter()
        .enumerate()
        .map(|(k, e)| {
            let what = format!("result {k}");
            if !images.contains(&e.image_id) {
                return Err(invalid(
                    path,
                    format!("{what}: no image {} in the ground truth", e.image_id),
                ));
            }
            if !e.score.is_finite() {
                return Err(invalid(path, format!("{what}: score {}", e.score)));
            }
            Ok(Prediction {
                image_id: e.image_id,
                class_id: lookup(path, &what, &class_of, e.category_id)?,
                bbox: xywh_box(path, &what, e.bbox)?,
                score: e.score as f32,
            })
        })
        .collect()
}

fn class_table(
    path: &Path,
    ids: impl Iterator<Item = u64>,
) -> Result<HashMap<u64, ClassId>, DetectError> {
    let mut table = HashMap::new();
    for (k, id) in ids.enumerate() {
        let class =
            u16::try_from(k).map_err(|_| invalid(path, "more than 65,536 categories".into()))?;
        if table.insert(id, ClassId(class)).is_some() {
            return Err(invalid(path, format!("category id {id} appears twice")));
        }
    }
    Ok(table)
}

fn lookup(
    path: &Path,
    what: &str,
    class_of: &HashMap<u64, ClassId>,
    category_id: u64,
) -> Result<ClassId, DetectError> {
    class_of
        .get(&category_id)
        .copied()
        .ok_or_else(|| invalid(path, format!("{what}: unknown category {category_id}")))
}

/// The COCO ground-truth JSON of `images`, category `k + 1` named `class_names[k]`.
pub fn ground_truth(images: &[ImageRecord], class_names: &[String]) -> Value {
    let mut annotations = Vec::new();
    for image in images {
        for b in &image.boxes {
            let (w, h) = (f64::from(b.bbox.width()), f64::from(b.bbox.height()));
            annotations.push(json!({
                "id": annotations.len() + 1,
                "image_id": image.id,
                "category_id": b.class_id.0 + 1,
                "bbox": [f64::from(b.bbox.x_min), f64::from(b.bbox.y_min), w, h],
                "area": w * h,
                "iscrowd": 0,
            }));
        }
    }
    json!({
        "images": images.iter().map(|i| json!({
            "id": i.id,
            "file_name": i.path.file_name().map(|n| n.to_string_lossy().into_owned()),
            "width": i.width,
            "height": i.height,
        })).collect::<Vec<_>>(),
        "annotations": annotations,
        "categories": class_names.iter().enumerate().map(|(k, n)| json!({ "id": k + 1, "name": n })).collect::<Vec<_>>(),
    })
}

/// The COCO results JSON of `predictions`.
pub fn results(predictions: &[Prediction]) -> Value {
    Value::Array(
        predictions
            .iter()
            .map(|p| {
                json!({
                    "image_id": p.image_id,
                    "category_id": p.class_id.0 + 1,
                    "bbox": [f64::from(p.bbox.x_min), f64::from(p.bbox.y_min), f64::from(p.bbox.width()), f64::from(p.bbox.height())],
                    "score": f64::from(p.score),
                })
            })
            .collect(),
    )
}

/// Writes a COCO JSON value.
pub fn write(path: &Path, value: &Value) -> Result<(), DetectError> {
    let text = serde_json::to_string(value).map_err(|e| DetectError::Json {
        path: path.into(),
        reason: e.to_string(),
    })?;
    std::fs::write(path, text).map_err(|source| DetectError::Io {
        path: path.into(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    type TestResult = Result<(), Box<dyn std::error::Error>>;

    const CATEGORIES: &str = r#""categories": [{"id": 5, "name": "b"}, {"id": 2, "name": "a"}]"#;

    fn write(dir: &Path, name: &str, text: &str) -> Result<PathBuf, std::io::Error> {
        let path = dir.join(name);
        std::fs::write(&path, text)?;
        Ok(path)
    }

    fn scratch(tag: &str) -> Result<PathBuf, std::io::Error> {
        let dir = std::env::temp_dir().join(format!("uw-detect-coco-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        Ok(dir)
    }

    #[test]
    fn written_files_read_back_with_classes_in_category_order() -> TestResult {
        let dir = scratch("roundtrip")?;
        let truth_text = format!(
            r#"{{"images": [{{"id": 3, "file_name": "x.jpg", "width": 8, "height": 6}}],
            "annotations": [{{"id": 1, "image_id": 3, "category_id": 5, "bbox": [1, 2, 3, 4]}}],
            {CATEGORIES}}}"#
        );
        let truth = read_ground_truth(&write(&dir, "t.json", &truth_text)?)?;
        // Category 2 comes first in id order: class 0 is "a", category 5 is class 1.
        assert_eq!(truth.class_names, ["a", "b"]);
        assert_eq!(truth.images[0].boxes[0].class_id, ClassId(1));
        assert_eq!(
            truth.images[0].boxes[0].bbox,
            BoundingBox::new(1.0, 2.0, 4.0, 6.0)?
        );
        let results = write(
            &dir,
            "r.json",
            r#"[{"image_id": 3, "category_id": 2, "bbox": [0, 0, 1, 1], "score": 0.5}]"#,
        )?;
        let predictions = read_results(&results, &truth)?;
        assert_eq!(predictions[0].class_id, ClassId(0));
        // What we write, we read: the same boxes and scores.
        let again = write(&dir, "r2.json", &self::results(&predictions).to_string())?;
        let mut renumbered = truth.clone();
        renumbered.category_ids = vec![1, 2];
        assert_eq!(read_results(&again, &renumbered)?, predictions);
        std::fs::remove_dir_all(&dir)?;
        Ok(())
    }

    #[test]
    fn bad_entries_are_named() -> TestResult {
        let dir = scratch("bad")?;
        let truth = |annotation: &str| {
            format!(
                r#"{{"images": [{{"id": 3, "width": 8, "height": 6}}],
                "annotations": [{annotation}], {CATEGORIES}}}"#
            )
        };
        for (annotation, expected) in [
            (
                r#"{"id": 9, "image_id": 4, "category_id": 5, "bbox": [1, 2, 3, 4]}"#,
                "annotation 9: no image 4",
            ),
            (
                r#"{"id": 9, "image_id": 3, "category_id": 1, "bbox": [1, 2, 3, 4]}"#,
                "annotation 9: unknown category 1",
            ),
            (
                r#"{"id": 9, "image_id": 3, "category_id": 5, "bbox": [1, 2, -3, 4]}"#,
                "annotation 9: bbox",
            ),
            (
                r#"{"id": 9, "image_id": 3, "category_id": 5, "bbox": [1, 2, 3, 4], "iscrowd": 1}"#,
                "annotation 9: crowd",
            ),
            (
                r#"{"id": 9, "image_id": 3, "category_id": 5, "bbox": [1, 2, 3]}"#,
                "line 2",
            ),
        ] {
            let path = write(&dir, "t.json", &truth(annotation))?;
            let err = read_ground_truth(&path)
                .err()
                .ok_or("accepted")?
                .to_string();
            assert!(err.contains(expected) && err.contains("t.json"), "{err}");
        }
        let good = read_ground_truth(&write(
            &dir,
            "t.json",
            &truth(r#"{"id": 9, "image_id": 3, "category_id": 5, "bbox": [1, 2, 3, 4]}"#),
        )?)?;
        for (result, expected) in [
            (
                r#"[{"image_id": 1, "category_id": 5, "bbox": [1, 2, 3, 4], "score": 0.5}]"#,
                "result 0: no image 1",
            ),
            (
                r#"[{"image_id": 3, "category_id": 5, "bbox": [1, 2, 3, 4], "score": 0.5}, {"image_id": 3, "category_id": 7, "bbox": [1, 2, 3, 4], "score": 0.5}]"#,
                "result 1: unknown category 7",
            ),
        ] {
            let path = write(&dir, "r.json", result)?;
            let err = read_results(&path, &good)
                .err()
                .ok_or("accepted")?
                .to_string();
            assert!(err.contains(expected), "{err}");
        }
        std::fs::remove_dir_all(&dir)?;
        Ok(())
    }
}
