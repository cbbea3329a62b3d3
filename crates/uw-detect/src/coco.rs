//! COCO JSON files: ground truth and results, so that pycocotools can recompute our COCO-style
//! figures. Category ids are class ids plus one (COCO's are 1-based); boxes are `[x, y, w, h]`.

use std::path::Path;

use serde_json::{Value, json};

use crate::DetectError;
use crate::dataset::ImageRecord;
use crate::metrics::Prediction;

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
