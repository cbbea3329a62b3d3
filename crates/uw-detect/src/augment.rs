//! The paper's training augmentation, label-consistent and seedable: colour cast toward
//! R:G:B = 0.2:0.6:0.2, Gaussian noise, motion blur, occlusion blocks (covered boxes are marked
//! occluded), greyscale, crop, horizontal flip, rotation and CLAHE.
//!
//! Images are 8-bit BGR `Mat`s, as everywhere in this crate. Pixel-wise steps work on the bytes;
//! OpenCV does what it does clearly better (the rotation's affine warp, the motion-blur
//! convolution, CLAHE). Every geometric step moves the boxes with the pixels, clips them to the
//! image and drops a box whose visible part falls under `min_visible` of its area before the
//! step; so every output box lies inside the image with positive area.

use opencv::core::{self, Mat, Point, Point2f, Rect, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use uw_core::{BoundingBox, ClassId};

use crate::enhance::Enhancement;

/// One labelled object, in pixels of the current image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LabelledBox {
    /// What it is.
    pub class_id: ClassId,
    /// Where, pixels.
    pub bbox: BoundingBox,
    /// Partly hidden: the VOC `truncated` flag, or covered by an occlusion block here. The
    /// occlusion-aware CIoU loss of the improved network reads it.
    pub occluded: bool,
}

/// Probabilities and ranges of each step; the defaults are the paper's recipe at moderate
/// strength. [`AugmentConfig::identity`] turns everything off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    /// Probability of a blue-green colour cast.
    pub colour_cast_p: f64,
    /// Strength range of the cast: 0 none, 1 the full 0.2:0.6:0.2 ratio.
    pub colour_cast_strength: (f64, f64),
    /// Probability of Gaussian noise.
    pub noise_p: f64,
    /// Standard deviation range, grey levels.
    pub noise_sigma: (f64, f64),
    /// Probability of motion blur.
    pub motion_blur_p: f64,
    /// Kernel length range, pixels (random angle).
    pub motion_blur_len: (u32, u32),
    /// Probability of occluding blocks.
    pub occlusion_p: f64,
    /// Number of blocks, range.
    pub occlusion_blocks: (u32, u32),
    /// Block side as a fraction of the shorter image side.
    pub occlusion_size: (f64, f64),
    /// A box counts as occluded once this fraction of it is covered.
    pub occluded_fraction: f64,
    /// Probability of turning the image grey.
    pub greyscale_p: f64,
    /// Probability of a random crop.
    pub crop_p: f64,
    /// Side of the crop window as a fraction of the image side.
    pub crop_scale: (f64, f64),
    /// Probability of a horizontal flip.
    pub flip_p: f64,
    /// Probability of a rotation.
    pub rotate_p: f64,
    /// Largest rotation either way, degrees.
    pub rotate_max_deg: f64,
    /// Probability of CLAHE.
    pub clahe_p: f64,
    /// A box survives a geometric step when at least this fraction of it stays visible.
    pub min_visible: f64,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            colour_cast_p: 0.5,
            colour_cast_strength: (0.2, 0.8),
            noise_p: 0.3,
            noise_sigma: (3.0, 12.0),
            motion_blur_p: 0.2,
            motion_blur_len: (3, 9),
            occlusion_p: 0.3,
            occlusion_blocks: (1, 3),
            occlusion_size: (0.05, 0.2),
            occluded_fraction: 0.2,
            greyscale_p: 0.1,
            crop_p: 0.3,
            crop_scale: (0.7, 1.0),
            flip_p: 0.5,
            rotate_p: 0.3,
            rotate_max_deg: 10.0,
            clahe_p: 0.2,
            min_visible: 0.3,
        }
    }
}

impl AugmentConfig {
    /// Every step off: the output equals the input.
    pub fn identity() -> Self {
        Self {
            colour_cast_p: 0.0,
            noise_p: 0.0,
            motion_blur_p: 0.0,
            occlusion_p: 0.0,
            greyscale_p: 0.0,
            crop_p: 0.0,
            flip_p: 0.0,
            rotate_p: 0.0,
            clahe_p: 0.0,
            ..Self::default()
        }
    }
}

fn uniform(rng: &mut impl Rng, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// Augments one labelled image. Deterministic for a given `rng` state.
pub fn augment(
    image: &Mat,
    boxes: &[LabelledBox],
    config: &AugmentConfig,
    rng: &mut impl Rng,
) -> opencv::Result<(Mat, Vec<LabelledBox>)> {
    let mut image = image.try_clone()?;
    let mut boxes = clip_all(boxes, &image, config.min_visible, None);
    if rng.random_bool(config.crop_p.clamp(0.0, 1.0)) {
        (image, boxes) = crop(&image, &boxes, config, rng)?;
    }
    if rng.random_bool(config.flip_p.clamp(0.0, 1.0)) {
        (image, boxes) = flip(&image, &boxes)?;
    }
    if rng.random_bool(config.rotate_p.clamp(0.0, 1.0)) {
        let deg = rng.random_range(-1.0..=1.0) * config.rotate_max_deg;
        (image, boxes) = rotate(&image, &boxes, deg, config.min_visible)?;
    }
    if rng.random_bool(config.colour_cast_p.clamp(0.0, 1.0)) {
        colour_cast(&mut image, uniform(rng, config.colour_cast_strength))?;
    }
    if rng.random_bool(config.greyscale_p.clamp(0.0, 1.0)) {
        image = greyscale(&image)?;
    }
    if rng.random_bool(config.motion_blur_p.clamp(0.0, 1.0)) {
        let (lo, hi) = config.motion_blur_len;
        let len = if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            lo
        };
        image = motion_blur(&image, len, rng.random_range(0.0..180.0))?;
    }
    if rng.random_bool(config.occlusion_p.clamp(0.0, 1.0)) {
        occlude(&mut image, &mut boxes, config, rng)?;
    }
    if rng.random_bool(config.noise_p.clamp(0.0, 1.0)) {
        gaussian_noise(&mut image, uniform(rng, config.noise_sigma), rng)?;
    }
    if rng.random_bool(config.clahe_p.clamp(0.0, 1.0)) {
        image = Enhancement {
            clahe: true,
            ..Enhancement::default()
        }
        .apply(&image)?;
    }
    Ok((image, boxes))
}

/// Boxes clipped to the image; with `before` (areas before the step), those left with less than
/// `min_visible` of it, or with no area, are dropped.
fn clip_all(
    boxes: &[LabelledBox],
    image: &Mat,
    min_visible: f64,
    before: Option<&[f64]>,
) -> Vec<LabelledBox> {
    let (w, h) = (image.cols() as f32, image.rows() as f32);
    boxes
        .iter()
        .enumerate()
        .filter_map(|(i, b)| {
            let clipped = b.bbox.clipped(w, h);
            let area = f64::from(clipped.width() * clipped.height());
            let full = before.map_or(area, |a| a[i]);
            (clipped.width() > 0.0
                && clipped.height() > 0.0
                && full > 0.0
                && area >= min_visible * full)
                .then_some(LabelledBox {
                    bbox: clipped,
                    ..*b
                })
        })
        .collect()
}

fn areas(boxes: &[LabelledBox]) -> Vec<f64> {
    boxes
        .iter()
        .map(|b| f64::from(b.bbox.width() * b.bbox.height()))
        .collect()
}

fn crop(
    image: &Mat,
    boxes: &[LabelledBox],
    config: &AugmentConfig,
    rng: &mut impl Rng,
) -> opencv::Result<(Mat, Vec<LabelledBox>)> {
    let (w, h) = (image.cols(), image.rows());
    let scale = uniform(rng, config.crop_scale).clamp(0.05, 1.0);
    let (cw, ch) = (
        ((f64::from(w) * scale).round() as i32).clamp(1, w),
        ((f64::from(h) * scale).round() as i32).clamp(1, h),
    );
    let (x0, y0) = (rng.random_range(0..=w - cw), rng.random_range(0..=h - ch));
    let cropped = Mat::roi(image, Rect::new(x0, y0, cw, ch))?.try_clone()?;
    let before = areas(boxes);
    let (dx, dy) = (x0 as f32, y0 as f32);
    let moved: Vec<LabelledBox> = boxes
        .iter()
        .map(|b| LabelledBox {
            bbox: BoundingBox {
                x_min: b.bbox.x_min - dx,
                y_min: b.bbox.y_min - dy,
                x_max: b.bbox.x_max - dx,
                y_max: b.bbox.y_max - dy,
            },
            ..*b
        })
        .collect();
    let kept = clip_all(&moved, &cropped, config.min_visible, Some(&before));
    Ok((cropped, kept))
}

fn flip(image: &Mat, boxes: &[LabelledBox]) -> opencv::Result<(Mat, Vec<LabelledBox>)> {
    let mut out = Mat::default();
    core::flip(image, &mut out, 1)?;
    let w = image.cols() as f32;
    let flipped = boxes
        .iter()
        .map(|b| LabelledBox {
            bbox: BoundingBox {
                x_min: w - b.bbox.x_max,
                x_max: w - b.bbox.x_min,
                ..b.bbox
            },
            ..*b
        })
        .collect();
    Ok((out, flipped))
}

/// Rotation about the centre, same size, grey-114 border; each box becomes the axis-aligned
/// box of its rotated corners.
fn rotate(
    image: &Mat,
    boxes: &[LabelledBox],
    deg: f64,
    min_visible: f64,
) -> opencv::Result<(Mat, Vec<LabelledBox>)> {
    let (w, h) = (image.cols(), image.rows());
    let centre = Point2f::new(w as f32 / 2.0, h as f32 / 2.0);
    let m = imgproc::get_rotation_matrix_2d(centre, deg, 1.0)?;
    let mut out = Mat::default();
    imgproc::warp_affine(
        image,
        &mut out,
        &m,
        Size::new(w, h),
        imgproc::INTER_LINEAR,
        core::BORDER_CONSTANT,
        Scalar::all(114.0),
    )?;
    let a: [f64; 6] = [
        *m.at_2d::<f64>(0, 0)?,
        *m.at_2d::<f64>(0, 1)?,
        *m.at_2d::<f64>(0, 2)?,
        *m.at_2d::<f64>(1, 0)?,
        *m.at_2d::<f64>(1, 1)?,
        *m.at_2d::<f64>(1, 2)?,
    ];
    let moved: Vec<LabelledBox> = boxes
        .iter()
        .map(|b| {
            let corners = [
                (b.bbox.x_min, b.bbox.y_min),
                (b.bbox.x_max, b.bbox.y_min),
                (b.bbox.x_min, b.bbox.y_max),
                (b.bbox.x_max, b.bbox.y_max),
            ];
            let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
            for (x, y) in corners {
                let (x, y) = (f64::from(x), f64::from(y));
                let (u, v) = (a[0] * x + a[1] * y + a[2], a[3] * x + a[4] * y + a[5]);
                (x0, y0, x1, y1) = (x0.min(u), y0.min(v), x1.max(u), y1.max(v));
            }
            LabelledBox {
                bbox: BoundingBox {
                    x_min: x0 as f32,
                    y_min: y0 as f32,
                    x_max: x1 as f32,
                    y_max: y1 as f32,
                },
                ..*b
            }
        })
        .collect();
    // Visibility against the rotated box itself: rotation adds corners, it hides nothing.
    let before = areas(&moved);
    Ok((
        out.clone(),
        clip_all(&moved, &out, min_visible, Some(&before)),
    ))
}

/// Multiplies B, G, R by `1 + s (3 r_c - 1)` with `r = (0.2, 0.6, 0.2)`: at strength 1 a grey
/// pixel takes the ratio 0.2:0.6:0.2 of the paper's underwater cast.
fn colour_cast(image: &mut Mat, strength: f64) -> opencv::Result<()> {
    const RATIO_BGR: [f64; 3] = [0.2, 0.6, 0.2];
    let gains: [f64; 3] = RATIO_BGR.map(|r| 1.0 + strength * (3.0 * r - 1.0));
    for px in image.data_bytes_mut()?.chunks_exact_mut(3) {
        for (v, g) in px.iter_mut().zip(gains) {
            *v = (f64::from(*v) * g).round().clamp(0.0, 255.0) as u8;
        }
    }
    Ok(())
}

fn greyscale(image: &Mat) -> opencv::Result<Mat> {
    let (mut grey, mut out) = (Mat::default(), Mat::default());
    imgproc::cvt_color(image, &mut grey, imgproc::COLOR_BGR2GRAY, 0)?;
    imgproc::cvt_color(&grey, &mut out, imgproc::COLOR_GRAY2BGR, 0)?;
    Ok(out)
}

/// Convolution with a normalised line of `len` pixels at `angle_deg`.
fn motion_blur(image: &Mat, len: u32, angle_deg: f64) -> opencv::Result<Mat> {
    let len = len.max(1) as i32 | 1; // odd, so the line is centred
    let mut kernel = Mat::zeros(len, len, core::CV_32F)?.to_mat()?;
    let c = f64::from(len / 2);
    let (dx, dy) = (angle_deg.to_radians().cos(), angle_deg.to_radians().sin());
    let mut taps = 0;
    for k in 0..len {
        let t = f64::from(k) - c;
        let (x, y) = ((c + t * dx).round() as i32, (c + t * dy).round() as i32);
        let cell = kernel.at_2d_mut::<f32>(y.clamp(0, len - 1), x.clamp(0, len - 1))?;
        if *cell == 0.0 {
            taps += 1;
        }
        *cell = 1.0;
    }
    let mut normalised = Mat::default();
    kernel.convert_to(
        &mut normalised,
        core::CV_32F,
        1.0 / f64::from(taps.max(1)),
        0.0,
    )?;
    let mut out = Mat::default();
    imgproc::filter_2d(
        image,
        &mut out,
        -1,
        &normalised,
        Point::new(-1, -1),
        0.0,
        core::BORDER_REFLECT_101,
    )?;
    Ok(out)
}

fn occlude(
    image: &mut Mat,
    boxes: &mut [LabelledBox],
    config: &AugmentConfig,
    rng: &mut impl Rng,
) -> opencv::Result<()> {
    let (w, h) = (image.cols(), image.rows());
    let side = f64::from(w.min(h));
    let (lo, hi) = config.occlusion_blocks;
    let count = if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    };
    let mut blocks = Vec::new();
    for _ in 0..count {
        let s = (uniform(rng, config.occlusion_size) * side)
            .round()
            .max(1.0) as i32;
        let (bw, bh) = (s.min(w), s.min(h));
        let (x, y) = (rng.random_range(0..=w - bw), rng.random_range(0..=h - bh));
        let colour = Scalar::new(
            f64::from(rng.random::<u8>()),
            f64::from(rng.random::<u8>()),
            f64::from(rng.random::<u8>()),
            0.0,
        );
        let rect = Rect::new(x, y, bw, bh);
        imgproc::rectangle(image, rect, colour, imgproc::FILLED, imgproc::LINE_8, 0)?;
        blocks.push(rect);
    }
    for b in boxes.iter_mut() {
        let area = f64::from(b.bbox.width() * b.bbox.height());
        // Blocks may overlap each other; the sum over-counts, which only errs toward
        // "occluded", the safe side for an occlusion-aware loss.
        let covered: f64 = blocks
            .iter()
            .map(|r| {
                let ix = (b.bbox.x_max.min((r.x + r.width) as f32) - b.bbox.x_min.max(r.x as f32))
                    .max(0.0);
                let iy = (b.bbox.y_max.min((r.y + r.height) as f32) - b.bbox.y_min.max(r.y as f32))
                    .max(0.0);
                f64::from(ix * iy)
            })
            .sum();
        if area > 0.0 && covered / area >= config.occluded_fraction {
            b.occluded = true;
        }
    }
    Ok(())
}

fn gaussian_noise(image: &mut Mat, sigma: f64, rng: &mut impl Rng) -> opencv::Result<()> {
    let Ok(normal) = Normal::new(0.0, sigma.max(0.0)) else {
        return Ok(());
    };
    for v in image.data_bytes_mut()? {
        *v = (f64::from(*v) + normal.sample(rng))
            .round()
            .clamp(0.0, 255.0) as u8;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;
    use rand::SeedableRng;

    use super::*;

    fn textured(w: i32, h: i32, seed: u64) -> opencv::Result<Mat> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let data: Vec<u8> = (0..w * h * 3).map(|_| rng.random()).collect();
        Mat::new_rows_cols_with_data(h, w * 3, &data)?
            .reshape(3, h)?
            .try_clone()
    }

    fn labelled(class: u16, x0: f32, y0: f32, x1: f32, y1: f32) -> LabelledBox {
        LabelledBox {
            class_id: ClassId(class),
            bbox: BoundingBox {
                x_min: x0,
                y_min: y0,
                x_max: x1,
                y_max: y1,
            },
            occluded: false,
        }
    }

    #[test]
    fn identity_changes_nothing() -> Result<(), Box<dyn std::error::Error>> {
        let image = textured(64, 48, 1)?;
        let boxes = [labelled(0, 3.0, 4.0, 20.0, 30.0)];
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let (out, out_boxes) = augment(&image, &boxes, &AugmentConfig::identity(), &mut rng)?;
        assert_eq!(out.data_bytes()?, image.data_bytes()?);
        assert_eq!(out_boxes, boxes);
        Ok(())
    }

    #[test]
    fn flip_mirrors_boxes_and_colour_cast_reaches_the_ratio()
    -> Result<(), Box<dyn std::error::Error>> {
        let image = textured(64, 48, 2)?;
        let (_, flipped) = flip(&image, &[labelled(1, 4.0, 5.0, 14.0, 9.0)])?;
        assert_eq!(flipped[0].bbox, BoundingBox::new(50.0, 5.0, 60.0, 9.0)?);
        let grey = vec![100u8; 3];
        let mut px = Mat::new_rows_cols_with_data(1, 3, &grey)?
            .reshape(3, 1)?
            .try_clone()?;
        colour_cast(&mut px, 1.0)?;
        // B, G, R = 100 x 3 x (0.2, 0.6, 0.2).
        assert_eq!(px.data_bytes()?, [60, 180, 60]);
        Ok(())
    }

    #[test]
    fn occlusion_marks_covered_boxes() -> Result<(), Box<dyn std::error::Error>> {
        let mut image = textured(100, 100, 3)?;
        let mut boxes = [
            labelled(0, 0.0, 0.0, 100.0, 100.0),
            labelled(0, 10.0, 10.0, 12.0, 12.0),
        ];
        let config = AugmentConfig {
            occlusion_blocks: (1, 1),
            occlusion_size: (1.0, 1.0),
            ..AugmentConfig::default()
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        occlude(&mut image, &mut boxes, &config, &mut rng)?;
        assert!(boxes.iter().all(|b| b.occluded));
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn boxes_stay_inside_with_positive_area(
            seed in any::<u64>(),
            w in 16i32..200,
            h in 16i32..200,
            raw in prop::collection::vec((0f32..1.0, 0f32..1.0, 0.01f32..1.0, 0.01f32..1.0), 0..6),
        ) {
            let image = textured(w, h, seed).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let boxes: Vec<LabelledBox> = raw
                .iter()
                .map(|&(x, y, bw, bh)| {
                    let (x0, y0) = (x * w as f32, y * h as f32);
                    labelled(0, x0, y0, (x0 + bw * w as f32).min(w as f32), (y0 + bh * h as f32).min(h as f32))
                })
                .collect();
            let config = AugmentConfig {
                crop_p: 0.7,
                rotate_p: 0.7,
                rotate_max_deg: 45.0,
                flip_p: 0.5,
                occlusion_p: 0.5,
                ..AugmentConfig::default()
            };
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            let (out, out_boxes) = augment(&image, &boxes, &config, &mut rng)
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            let (ow, oh) = (out.cols() as f32, out.rows() as f32);
            prop_assert!(out_boxes.len() <= boxes.len());
            for b in &out_boxes {
                prop_assert!(b.bbox.x_min >= 0.0 && b.bbox.y_min >= 0.0, "{:?}", b);
                prop_assert!(b.bbox.x_max <= ow && b.bbox.y_max <= oh, "{:?} in {}x{}", b, ow, oh);
                prop_assert!(b.bbox.width() > 0.0 && b.bbox.height() > 0.0, "{:?}", b);
            }
        }
    }
}
