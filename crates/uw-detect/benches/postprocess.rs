//! Targets: decode + NMS of 8,400 candidates under 1 ms; AP over 1,000 images under 50 ms, one
//! core. Also the letterbox (OpenCV resize + pad + NCHW float conversion) of a Trash-ICRA19
//! sized frame (480x360) to the two network sizes we use.
#![allow(
    missing_docs,
    reason = "criterion_group! defines an undocumented public function"
)]

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use opencv::prelude::*;
use rand::{Rng, SeedableRng};
use uw_core::{BoundingBox, ClassId};
use uw_detect::dataset::{GtBox, ImageRecord};
use uw_detect::metrics::{Prediction, coco, ultralytics};
use uw_detect::postprocess::{decode, nms};
use uw_detect::yolo::letterbox_tensor;

fn bench(c: &mut Criterion) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    // A YOLOv8 640 output: 8,400 anchors, 3 classes; scores mostly low as a trained net gives.
    let n = 8400;
    let mut output = vec![0.0f32; 7 * n];
    for i in 0..n {
        output[i] = rng.random_range(0.0..640.0);
        output[n + i] = rng.random_range(0.0..640.0);
        output[2 * n + i] = rng.random_range(5.0..200.0);
        output[3 * n + i] = rng.random_range(5.0..200.0);
        for k in 0..3 {
            output[(4 + k) * n + i] = rng.random::<f32>().powi(6);
        }
    }
    let pixels: Vec<u8> = (0..480 * 360 * 3).map(|_| rng.random()).collect();
    if let Ok(frame) = opencv::core::Mat::new_rows_cols_with_data(360, 480 * 3, &pixels)
        .and_then(|m| m.reshape(3, 360)?.try_clone())
    {
        for size in [320u32, 640] {
            c.bench_function(&format!("letterbox_480x360_to_{size}"), |b| {
                b.iter(|| black_box(letterbox_tensor(&frame, size, size).map(|t| t.0.len()).ok()))
            });
        }
    }
    c.bench_function("decode_nms_8400_conf_0.25", |b| {
        b.iter(|| black_box(nms(decode(&output, 3, n, 0.25), 0.7, 300)))
    });
    c.bench_function("decode_nms_8400_conf_0.001", |b| {
        b.iter(|| black_box(nms(decode(&output, 3, n, 0.001), 0.7, 300)))
    });

    let mut images = Vec::new();
    let mut predictions = Vec::new();
    for id in 0..1000u64 {
        let mut boxes = Vec::new();
        for _ in 0..rng.random_range(0..4) {
            let (x, y) = (
                rng.random_range(0.0..400.0f32),
                rng.random_range(0.0..300.0f32),
            );
            let bbox = BoundingBox {
                x_min: x,
                y_min: y,
                x_max: x + 60.0,
                y_max: y + 50.0,
            };
            let class_id = ClassId(rng.random_range(0..3));
            boxes.push(GtBox {
                class_id,
                bbox,
                truncated: false,
                difficult: false,
            });
            predictions.push(Prediction {
                image_id: id,
                class_id,
                bbox: BoundingBox {
                    x_min: x + 3.0,
                    ..bbox
                },
                score: rng.random(),
            });
        }
        for _ in 0..5 {
            let (x, y) = (
                rng.random_range(0.0..400.0f32),
                rng.random_range(0.0..300.0f32),
            );
            predictions.push(Prediction {
                image_id: id,
                class_id: ClassId(rng.random_range(0..3)),
                bbox: BoundingBox {
                    x_min: x,
                    y_min: y,
                    x_max: x + 40.0,
                    y_max: y + 40.0,
                },
                score: rng.random::<f32>() * 0.5,
            });
        }
        images.push(ImageRecord {
            id,
            path: PathBuf::new(),
            sequence: String::new(),
            width: 480,
            height: 360,
            boxes,
            overlays: Vec::new(),
            materials: Vec::new(),
        });
    }
    c.bench_function("coco_ap_1000_images", |b| {
        b.iter(|| black_box(coco(&images, &predictions, 3).map50))
    });
    c.bench_function("ultralytics_ap_1000_images", |b| {
        b.iter(|| black_box(ultralytics(&images, &predictions, 3).map50))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
