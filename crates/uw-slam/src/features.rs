//! ORB features spread over the image, and Hamming matching.
//!
//! OpenCV's ORB finds corners over an 8-level pyramid; like ORB-SLAM we then keep the strongest
//! ones per cell of a grid, so texture-rich corners of the image do not take every feature and
//! the pose stays well conditioned. Matching is our own brute-force Hamming search over 256-bit
//! descriptors (four `u64` popcounts per pair), because tracking needs it restricted to a
//! window around a projected map point, which OpenCV's matchers do not offer without building a
//! mask matrix per query.

use opencv::core::{KeyPoint, Mat, Ptr, Vector};
use opencv::features2d::{ORB, ORB_ScoreType};
use opencv::prelude::*;

/// A 256-bit ORB descriptor.
pub type Descriptor = [u64; 4];

/// Hamming distance of two descriptors, bits.
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    a.iter().zip(b).map(|(x, y)| (x ^ y).count_ones()).sum()
}

/// An 8-bit grey OpenCV image of a frame (RGB converted); the buffer length must match.
pub fn grey_image(frame: &uw_core::ImageFrame) -> opencv::Result<Mat> {
    let (w, h) = (frame.width_px as i32, frame.height_px as i32);
    match frame.format {
        uw_core::PixelFormat::Gray8 => Mat::new_rows_cols_with_data(h, w, &frame.data)?.try_clone(),
        uw_core::PixelFormat::Rgb8 => {
            let rgb = Mat::new_rows_cols_with_data(h, w * 3, &frame.data)?;
            let rgb = rgb.reshape(3, h)?;
            let mut grey = Mat::default();
            opencv::imgproc::cvt_color(&rgb, &mut grey, opencv::imgproc::COLOR_RGB2GRAY, 0)?;
            Ok(grey)
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
/// How ORB features are extracted.
pub struct FeatureConfig {
    /// Features kept per image.
    pub features: usize,
    /// Levels of the image pyramid.
    pub pyramid_levels: i32,
    /// Scale between pyramid levels.
    pub scale_factor: f32,
    /// FAST threshold.
    pub fast_threshold: i32,
    /// Grid cells across and down; each keeps at most its share of `features`.
    pub grid: (usize, usize),
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            features: 2000,
            pyramid_levels: 8,
            scale_factor: 1.2,
            fast_threshold: 12,
            grid: (16, 6),
        }
    }
}

/// Keypoints of one image with their descriptors.
#[derive(Debug, Clone, Default)]
pub struct Features {
    /// Keypoint positions, pixels.
    pub points: Vec<(f32, f32)>,
    /// Pyramid level of each keypoint.
    pub octaves: Vec<i32>,
    /// Keypoint orientation, degrees (OpenCV's convention).
    pub angles: Vec<f32>,
    /// 256-bit ORB descriptors.
    pub descriptors: Vec<Descriptor>,
}

impl Features {
    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The keypoints at `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> Features {
        Features {
            points: indices.iter().map(|&k| self.points[k]).collect(),
            octaves: indices.iter().map(|&k| self.octaves[k]).collect(),
            angles: indices.iter().map(|&k| self.angles[k]).collect(),
            descriptors: indices.iter().map(|&k| self.descriptors[k]).collect(),
        }
    }
}

#[derive(Debug)]
/// ORB on OpenCV, thinned to an even spread over a grid of cells.
pub struct Extractor {
    config: FeatureConfig,
    orb: Ptr<ORB>,
}

impl Extractor {
    /// An extractor with `config`.
    pub fn new(config: FeatureConfig) -> opencv::Result<Self> {
        // Detect several times the target, then thin per cell.
        let orb = ORB::create(
            i32::try_from(config.features * 3).unwrap_or(i32::MAX),
            config.scale_factor,
            config.pyramid_levels,
            31,
            0,
            2,
            ORB_ScoreType::HARRIS_SCORE,
            PATCH_SIZE_PX as i32,
            config.fast_threshold,
        )?;
        Ok(Self { config, orb })
    }

    /// Features of an 8-bit grey image; `mask` (same size, 0 = excluded) keeps features off
    /// dynamic objects.
    pub fn extract(&mut self, grey: &Mat, mask: &Mat) -> opencv::Result<Features> {
        Ok(self.extract_with(grey, mask, &[])?.0)
    }

    /// [`Extractor::extract`], plus a feature at each of `followed` (points followed into this
    /// image, e.g. by optical flow) outside the mask, described where it lies with the scale
    /// and orientation it had. Returns, for each followed point, the index of its feature
    /// (`None` when masked, or too near the border to describe).
    pub fn extract_with(
        &mut self,
        grey: &Mat,
        mask: &Mat,
        followed: &[Followed],
    ) -> opencv::Result<(Features, Vec<Option<usize>>)> {
        let mut detected = Vector::<KeyPoint>::new();
        self.orb.detect(grey, &mut detected, mask)?;
        let mut detected = detected.to_vec();
        let (w, h) = (grey.cols().max(1) as f32, grey.rows().max(1) as f32);
        // A followed point with a detected corner at its pixel becomes that corner (class id:
        // the followed index), so each corner is held once and at the detector's position;
        // the others are added where flow put them. Detected keypoints carry class id -1:
        // description drops keypoints too near the border, and the ids say which survived.
        let corners = Occupancy::of(detected.iter().map(|kp| (kp.pt().x, kp.pt().y)), w, h);
        let mut kept = Vector::<KeyPoint>::new();
        let mut claimed = vec![false; detected.len()];
        for (i, f) in followed.iter().enumerate() {
            let (x, y) = f.at;
            let inside =
                mask.empty() || mask.at_2d::<u8>(y as i32, x as i32).is_ok_and(|m| *m != 0);
            if !inside {
                continue;
            }
            let id = i32::try_from(i).unwrap_or(i32::MAX);
            match corners.nearest(f.at, |j| !claimed[j]) {
                Some(j) => {
                    claimed[j] = true;
                    detected[j].set_class_id(id);
                    kept.push(detected[j].clone());
                }
                None => {
                    let size = PATCH_SIZE_PX * self.config.scale_factor.powi(f.octave);
                    kept.push(KeyPoint::new_coords(
                        x, y, size, f.angle, 0.0, f.octave, id,
                    )?);
                }
            }
        }
        let budget = self.config.features.saturating_sub(kept.len());
        let (gx, gy) = self.config.grid;
        let cells = (gx * gy).max(1);
        let mut buckets: Vec<Vec<KeyPoint>> = vec![Vec::new(); cells];
        for (kp, _) in detected.into_iter().zip(claimed).filter(|(_, c)| !c) {
            let p = kp.pt();
            let cx = ((p.x / w * gx as f32) as usize).min(gx - 1);
            let cy = ((p.y / h * gy as f32) as usize).min(gy - 1);
            buckets[cy * gx + cx].push(kp);
        }
        // Each cell its share; cells with fewer leave their share to the strongest rest.
        let share = budget.div_ceil(cells);
        let mut rest = Vec::new();
        let mut fresh = 0;
        for bucket in &mut buckets {
            bucket.sort_by(|a, b| b.response().total_cmp(&a.response()));
            for (i, kp) in bucket.drain(..).enumerate() {
                if i < share {
                    kept.push(kp);
                    fresh += 1;
                } else {
                    rest.push(kp);
                }
            }
        }
        rest.sort_by(|a, b| b.response().total_cmp(&a.response()));
        for kp in rest.into_iter().take(budget.saturating_sub(fresh)) {
            kept.push(kp);
        }
        let mut descriptors = Mat::default();
        self.orb.compute(grey, &mut kept, &mut descriptors)?;
        let mut features = Features::default();
        let mut feature_of = vec![None; followed.len()];
        for (i, kp) in kept.iter().enumerate() {
            if let Some(slot) = usize::try_from(kp.class_id())
                .ok()
                .and_then(|f| feature_of.get_mut(f))
            {
                *slot = Some(i);
            }
            let row = descriptors.at_row::<u8>(i as i32)?;
            let mut d = [0u64; 4];
            for (k, chunk) in row.chunks_exact(8).take(4).enumerate() {
                d[k] = u64::from_le_bytes([
                    chunk[0], chunk[1], chunk[2], chunk[3], chunk[4], chunk[5], chunk[6], chunk[7],
                ]);
            }
            let p = kp.pt();
            features.points.push((p.x, p.y));
            features.octaves.push(kp.octave());
            features.angles.push(kp.angle());
            features.descriptors.push(d);
        }
        Ok((features, feature_of))
    }
}

/// A detected corner this close to a followed point is the same corner: it is dropped, so a
/// frame holds each corner once, pixels.
const SAME_CORNER_PX: f32 = 3.0;

/// Points bucketed in cells of [`SAME_CORNER_PX`], to find the nearest to a pixel.
struct Occupancy {
    columns: usize,
    rows: usize,
    cells: Vec<Vec<(usize, (f32, f32))>>,
}

impl Occupancy {
    fn of(points: impl Iterator<Item = (f32, f32)>, w: f32, h: f32) -> Self {
        let columns = (w / SAME_CORNER_PX) as usize + 1;
        let rows = (h / SAME_CORNER_PX) as usize + 1;
        let mut grid = Self {
            columns,
            rows,
            cells: vec![Vec::new(); columns * rows],
        };
        for (i, p) in points.enumerate() {
            if let Some((cx, cy)) = grid.cell(p) {
                grid.cells[cy * columns + cx].push((i, p));
            }
        }
        grid
    }

    fn cell(&self, (x, y): (f32, f32)) -> Option<(usize, usize)> {
        let (cx, cy) = ((x / SAME_CORNER_PX).floor(), (y / SAME_CORNER_PX).floor());
        (cx >= 0.0 && cy >= 0.0 && (cx as usize) < self.columns && (cy as usize) < self.rows)
            .then_some((cx as usize, cy as usize))
    }

    /// The nearest point within [`SAME_CORNER_PX`] of `p` that `free` allows.
    fn nearest(&self, p: (f32, f32), free: impl Fn(usize) -> bool) -> Option<usize> {
        let (cx, cy) = self.cell(p)?;
        let mut best: Option<(usize, f32)> = None;
        for y in cy.saturating_sub(1)..=(cy + 1).min(self.rows - 1) {
            for x in cx.saturating_sub(1)..=(cx + 1).min(self.columns - 1) {
                for &(i, q) in &self.cells[y * self.columns + x] {
                    let d = (q.0 - p.0).hypot(q.1 - p.1);
                    if d <= SAME_CORNER_PX && free(i) && best.is_none_or(|(_, b)| d < b) {
                        best = Some((i, d));
                    }
                }
            }
        }
        best.map(|(i, _)| i)
    }
}

/// ORB's patch (and keypoint size) at the finest pyramid level, pixels.
const PATCH_SIZE_PX: f32 = 31.0;

/// A feature followed into a new image: where it is now, and the pyramid level and
/// orientation it was detected with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Followed {
    /// Where it is now, pixels.
    pub at: (f32, f32),
    /// Pyramid level it was detected at.
    pub octave: i32,
    /// Orientation it was detected with, degrees.
    pub angle: f32,
}

impl Followed {
    /// Feature `k` of `features`, now at `at`.
    pub fn of(features: &Features, k: usize, at: (f32, f32)) -> Self {
        Self {
            at,
            octave: features.octaves[k],
            angle: features.angles.get(k).copied().unwrap_or(0.0),
        }
    }
}

/// Lowe's ratio for matches searched over a whole frame or map (initialisation, keyframe
/// triangulation, relocalisation, loop verification, stereo rows): the best descriptor must be
/// clearly closer than the second.
pub const MATCH_RATIO: f32 = 0.8;

/// The looser ratio of a guided search, whose candidates are already confined to a small
/// window around the predicted projection.
pub const GUIDED_MATCH_RATIO: f32 = 0.9;

/// The best match of `query` among `candidates` (indices into `train`) when it is below
/// `max_distance` and clearly better than the second best (`ratio`).
pub fn best_match(
    query: &Descriptor,
    train: &[Descriptor],
    candidates: impl Iterator<Item = usize>,
    max_distance: u32,
    ratio: f32,
) -> Option<(usize, u32)> {
    let (mut best, mut second, mut index) = (u32::MAX, u32::MAX, None);
    for j in candidates {
        let d = hamming(query, &train[j]);
        if d < best {
            second = best;
            best = d;
            index = Some(j);
        } else if d < second {
            second = d;
        }
    }
    let index = index?;
    (best <= max_distance && (second == u32::MAX || (best as f32) < ratio * second as f32))
        .then_some((index, best))
}

/// Mutual best matches between two feature sets, with the ratio test: `(i in a, j in b)`.
pub fn match_mutual(
    a: &[Descriptor],
    b: &[Descriptor],
    max_distance: u32,
    ratio: f32,
) -> Vec<(usize, usize)> {
    let forward: Vec<Option<(usize, u32)>> = a
        .iter()
        .map(|d| best_match(d, b, 0..b.len(), max_distance, ratio))
        .collect();
    let backward: Vec<Option<usize>> = b
        .iter()
        .map(|d| best_match(d, a, 0..a.len(), max_distance, 1.0).map(|m| m.0))
        .collect();
    forward
        .iter()
        .enumerate()
        .filter_map(|(i, m)| {
            let (j, _) = (*m)?;
            (backward[j] == Some(i)).then_some((i, j))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// White squares on black: corners ORB finds at known pixels.
    fn squares() -> opencv::Result<Mat> {
        use opencv::core::{CV_8UC1, Rect, Scalar};
        let mut image = Mat::new_rows_cols_with_default(240, 320, CV_8UC1, Scalar::all(20.0))?;
        for i in 0..6 {
            for j in 0..4 {
                let rect = Rect::new(40 + 40 * i, 40 + 45 * j, 18, 22);
                opencv::imgproc::rectangle(
                    &mut image,
                    rect,
                    Scalar::all(230.0),
                    opencv::imgproc::FILLED,
                    opencv::imgproc::LINE_8,
                    0,
                )?;
            }
        }
        Ok(image)
    }

    #[test]
    fn a_followed_point_at_a_detected_corner_becomes_that_corner() -> opencv::Result<()> {
        let image = squares()?;
        let config = FeatureConfig {
            features: 60,
            ..FeatureConfig::default()
        };
        let mut extractor = Extractor::new(config)?;
        let detected = extractor.extract(&image, &Mat::default())?;
        assert!(detected.len() >= 20, "{} corners", detected.len());
        // Flow puts each of 20 detected corners 1.5 px off; a point far from any corner stays
        // where flow put it.
        let mut followed: Vec<Followed> = (0..20)
            .map(|k| {
                let (x, y) = detected.points[k];
                Followed::of(&detected, k, (x + 1.5, y - 0.5))
            })
            .collect();
        followed.push(Followed::of(&detected, 0, (69.0, 73.5)));
        let (features, feature_of) = extractor.extract_with(&image, &Mat::default(), &followed)?;
        assert!(
            features.len() <= 60,
            "{} features, budget 60",
            features.len()
        );
        for (k, of) in feature_of.iter().take(20).enumerate() {
            assert!(of.is_some(), "followed {k} was not described");
            let Some(of) = *of else { continue };
            let (x, y) = features.points[of];
            let (cx, cy) = detected.points[k];
            assert!(
                (x - cx).hypot(y - cy) <= SAME_CORNER_PX,
                "followed {k} at ({x}, {y})"
            );
            assert!(
                (x - cx - 1.5).hypot(y - cy + 0.5) > 0.1,
                "followed {k} kept flow's pixel"
            );
        }
        let lone = feature_of[20].map(|k| features.points[k]);
        assert_eq!(lone, Some((69.0, 73.5)));
        // Each detected corner is held once: no feature within a pixel of another's twin.
        let twins = features
            .points
            .iter()
            .enumerate()
            .flat_map(|(i, a)| features.points[i + 1..].iter().map(move |b| (a, b)))
            .filter(|(a, b)| (a.0 - b.0).hypot(a.1 - b.1) < 0.01)
            .count();
        let detected_twins = detected
            .points
            .iter()
            .enumerate()
            .flat_map(|(i, a)| detected.points[i + 1..].iter().map(move |b| (a, b)))
            .filter(|(a, b)| (a.0 - b.0).hypot(a.1 - b.1) < 0.01)
            .count();
        assert!(
            twins <= detected_twins,
            "{twins} twins, detection alone {detected_twins}"
        );
        Ok(())
    }

    #[test]
    fn hamming_counts_bits() {
        assert_eq!(hamming(&[0; 4], &[u64::MAX; 4]), 256);
        assert_eq!(hamming(&[0b1011, 0, 0, 1], &[0, 0, 0, 0]), 4);
    }

    #[test]
    fn mutual_matching_pairs_identical_descriptors_and_rejects_ambiguity() {
        let a = [[1, 2, 3, 4], [0xff00, 0, 0, 0], [u64::MAX, 0, 0, 0]];
        let b = [[u64::MAX, 0, 0, 0], [1, 2, 3, 4]];
        assert_eq!(match_mutual(&a, &b, 64, 0.8), vec![(0, 1), (2, 0)]);
        // Two equally good candidates fail the ratio test.
        let twins = [[7, 0, 0, 0], [7, 0, 0, 0]];
        assert_eq!(best_match(&[7, 0, 0, 0], &twins, 0..2, 64, 0.8), None);
    }
}
