//! Burned-in overlays (a date and time stamp, a logo, a crosshair) found from the images
//! themselves and kept free of features.
//!
//! An overlay does not move with the scene: its features match with zero displacement and say
//! "no motion", which corrupts initialisation and tracking. A pixel is *still* when it lies on
//! an edge (the overlay's strokes) and its grey value stays within `still_grey_levels` from one
//! frame to the next while the camera moves: while most edges change (a camera at rest, with
//! only a car or a fish moving, keeps most of them, and teaches nothing). A pixel still for `still_frames`
//! frames in a row is overlay; a block with enough such pixels is masked, with its
//! neighbours (features are found a few pixels off the strokes). The scene's own edges move
//! whenever the camera does, so they never stay still for long; flat regions (water, sky) are
//! not edges and are never masked.

use serde::{Deserialize, Serialize};

/// Settings of the overlay mask (`[slam.static_mask]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StaticMaskConfig {
    /// Find and mask overlays.
    pub enabled: bool,
    /// Side of a mask block, pixels.
    pub block_px: usize,
    /// A pixel is an edge when its central-difference gradient (|dx| + |dy|) is at least this,
    /// grey levels.
    pub min_edge: u16,
    /// Largest frame-to-frame change of a still pixel, grey levels.
    pub still_grey_levels: u8,
    /// The camera moved when at most this share of the edge pixels stayed still; otherwise
    /// (a camera at rest) the frame teaches nothing.
    pub max_still_edge_share: f64,
    /// Frames in a row (of a moving scene) a pixel must stay still to be overlay.
    pub still_frames: u8,
    /// Share of a block's pixels that must be overlay for the block to be masked.
    pub block_fraction: f64,
}

impl Default for StaticMaskConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            block_px: 8,
            min_edge: 40,
            still_grey_levels: 2,
            max_still_edge_share: 0.25,
            // Measured on KITTI 07 (a car, 10 Hz): with 3 frames and 8 % of a block, distant
            // scene near the focus of expansion stayed still long enough to be masked on 20
            // frames (APE 0.232 -> 0.250 m); 6 frames and 30 % mask nothing there.
            still_frames: 6,
            block_fraction: 0.15,
        }
    }
}

/// The overlay detector's state across frames.
#[derive(Debug, Clone, Default)]
pub struct StaticMask {
    width: usize,
    height: usize,
    previous: Vec<u8>,
    /// Frames in a row each pixel has been a still edge.
    still: Vec<u8>,
    /// The current block mask, row-major, `true` = overlay.
    blocks: Vec<bool>,
    blocks_wide: usize,
}

impl StaticMask {
    /// Takes the next grey frame (`width` x `height`, row-major) and updates the mask. A
    /// frame of another size starts over.
    pub fn observe(&mut self, config: &StaticMaskConfig, grey: &[u8], width: usize, height: usize) {
        let block = config.block_px.max(1);
        if (width, height) != (self.width, self.height) || self.previous.len() != grey.len() {
            *self = Self {
                width,
                height,
                previous: grey.to_vec(),
                still: vec![0; grey.len()],
                blocks: vec![false; width.div_ceil(block) * height.div_ceil(block)],
                blocks_wide: width.div_ceil(block),
            };
            return;
        }
        // A pixel starts counting on an edge and keeps counting while it stays still on at
        // least a faint one (an overlay stroke's contrast varies with the scene behind it).
        let mut still_edge = vec![false; grey.len()];
        let (mut edges, mut still_edges) = (0usize, 0usize);
        for y in 1..height.saturating_sub(1) {
            for x in 1..width.saturating_sub(1) {
                let i = y * width + x;
                let dx = grey[i + 1].abs_diff(grey[i - 1]);
                let dy = grey[i + width].abs_diff(grey[i - width]);
                let gradient = u16::from(dx) + u16::from(dy);
                let edge = gradient >= config.min_edge;
                let still = grey[i].abs_diff(self.previous[i]) <= config.still_grey_levels;
                edges += usize::from(edge);
                still_edges += usize::from(edge && still);
                let counting = self.still[i] > 0 && gradient >= config.min_edge / 4;
                still_edge[i] = still && (edge || counting);
            }
        }
        let camera_moved =
            edges > 0 && (still_edges as f64) <= config.max_still_edge_share * edges as f64;
        if camera_moved {
            for (count, still) in self.still.iter_mut().zip(&still_edge) {
                *count = if *still { count.saturating_add(1) } else { 0 };
            }
            self.update_blocks(config);
        }
        self.previous.copy_from_slice(grey);
    }

    fn update_blocks(&mut self, config: &StaticMaskConfig) {
        let block = config.block_px.max(1);
        let (bw, bh) = (self.blocks_wide, self.height.div_ceil(block));
        let mut overlay = vec![false; bw * bh];
        for (by, row) in overlay.chunks_mut(bw).enumerate() {
            for (bx, cell) in row.iter_mut().enumerate() {
                let (x0, y0) = (bx * block, by * block);
                let (x1, y1) = ((x0 + block).min(self.width), (y0 + block).min(self.height));
                let count = (y0..y1)
                    .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                    .filter(|&(x, y)| self.still[y * self.width + x] >= config.still_frames)
                    .count();
                *cell = count as f64 >= config.block_fraction * ((x1 - x0) * (y1 - y0)) as f64;
            }
        }
        // With the neighbouring blocks: a feature's patch reaches past the stroke it sits on.
        for by in 0..bh {
            for bx in 0..bw {
                self.blocks[by * bw + bx] = (by.saturating_sub(1)..(by + 2).min(bh))
                    .any(|y| (bx.saturating_sub(1)..(bx + 2).min(bw)).any(|x| overlay[y * bw + x]));
            }
        }
    }

    /// Whether pixel (`x`, `y`) lies in a masked block.
    pub fn masks(&self, config: &StaticMaskConfig, x: usize, y: usize) -> bool {
        let block = config.block_px.max(1);
        self.blocks_wide > 0
            && self
                .blocks
                .get((y / block) * self.blocks_wide + x / block)
                .copied()
                .unwrap_or(false)
    }

    /// The masked blocks as pixel rectangles `(x, y, width, height)`.
    pub fn rectangles(&self, config: &StaticMaskConfig) -> Vec<(usize, usize, usize, usize)> {
        let block = config.block_px.max(1);
        self.blocks
            .iter()
            .enumerate()
            .filter(|(_, m)| **m)
            .map(|(i, _)| {
                let (x, y) = (
                    (i % self.blocks_wide) * block,
                    (i / self.blocks_wide) * block,
                );
                (x, y, block.min(self.width - x), block.min(self.height - y))
            })
            .collect()
    }

    /// Share of the image masked.
    pub fn masked_fraction(&self) -> f64 {
        self.blocks.iter().filter(|m| **m).count() as f64 / self.blocks.len().max(1) as f64
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The stamp's columns and rows: inside ORB's 31 px border, where features are found.
    const STAMP_X: std::ops::Range<usize> = 40..120;
    const STAMP_Y: std::ops::Range<usize> = 40..56;

    /// A moving random texture (shifted `t` pixels) with a static white "stamp" of strokes,
    /// as a camera's date overlay.
    pub(crate) fn frame(t: usize, width: usize, height: usize) -> Vec<u8> {
        let texture = |x: usize, y: usize| -> u8 {
            // Blocks of 4 px of any grey level, so the scene has edges that move.
            ((x.wrapping_mul(73_856_093) ^ y.wrapping_mul(19_349_663)) % 251) as u8
        };
        let mut image = vec![0u8; width * height];
        for y in 0..height {
            for x in 0..width {
                image[y * width + x] = texture((x + 5 * t) / 4, (y + 2 * t) / 4);
                let in_stamp = STAMP_X.contains(&x) && STAMP_Y.contains(&y);
                // Glyph-like strokes: vertical bars 2 px wide every 6 px, and two rows.
                if in_stamp && (x % 6 < 2 || y == 42 || y == 53) {
                    image[y * width + x] = 255;
                }
            }
        }
        image
    }

    #[test]
    fn a_static_stamp_over_a_moving_scene_is_masked_and_nothing_else() {
        let config = StaticMaskConfig::default();
        let (w, h) = (200, 160);
        let mut mask = StaticMask::default();
        for t in 0..8 {
            mask.observe(&config, &frame(t, w, h), w, h);
        }
        // Every stamp pixel is masked...
        for y in STAMP_Y {
            for x in STAMP_X {
                assert!(mask.masks(&config, x, y), "({x}, {y}) not masked");
            }
        }
        // ...and nothing of the moving scene beyond the blocks bordering the stamp.
        let near = |x: usize, y: usize| (32..128).contains(&x) && (32..64).contains(&y);
        for (x, y, _, _) in mask.rectangles(&config) {
            assert!(near(x, y), "block at ({x}, {y}) masked");
        }
    }

    #[test]
    fn a_camera_at_rest_or_a_plain_scene_teaches_nothing() {
        let config = StaticMaskConfig::default();
        let (w, h) = (200, 160);
        let mut mask = StaticMask::default();
        for _ in 0..6 {
            mask.observe(&config, &frame(0, w, h), w, h);
        }
        assert_eq!(mask.masked_fraction(), 0.0);
        // A flat scene with a moving gradient: no edges, no mask.
        let mut mask = StaticMask::default();
        for t in 0..6 {
            let flat: Vec<u8> = (0..w * h).map(|i| ((i % w + t * 5) / 4) as u8).collect();
            mask.observe(&config, &flat, w, h);
        }
        assert_eq!(mask.masked_fraction(), 0.0);
    }

    #[test]
    fn features_stay_off_the_stamp_only_when_masking_is_on() -> Result<(), crate::SlamError> {
        use opencv::core::{self, Mat, Scalar};
        use opencv::prelude::*;

        let config = StaticMaskConfig::default();
        let (w, h) = (200usize, 160usize);
        let mut mask = StaticMask::default();
        for t in 0..8 {
            mask.observe(&config, &frame(t, w, h), w, h);
        }
        let last = frame(8, w, h);
        let grey = Mat::new_rows_cols_with_data(h as i32, w as i32, &last)?.try_clone()?;
        let mut extractor = crate::features::Extractor::new(crate::features::FeatureConfig {
            features: 500,
            ..crate::features::FeatureConfig::default()
        })?;
        let on_stamp = |features: &crate::features::Features| {
            features
                .points
                .iter()
                .filter(|(x, y)| (38.0..122.0).contains(x) && (38.0..58.0).contains(y))
                .count()
        };
        let everything = Mat::default();
        let off = extractor.extract(&grey, &everything)?;
        let mut keep =
            Mat::new_rows_cols_with_default(h as i32, w as i32, core::CV_8UC1, Scalar::all(255.0))?;
        for (x, y, bw, bh) in mask.rectangles(&config) {
            opencv::imgproc::rectangle(
                &mut keep,
                core::Rect::new(x as i32, y as i32, bw as i32, bh as i32),
                Scalar::all(0.0),
                opencv::imgproc::FILLED,
                opencv::imgproc::LINE_8,
                0,
            )?;
        }
        let on = extractor.extract(&grey, &keep)?;
        assert!(
            on_stamp(&off) >= 10,
            "{} features on the stamp unmasked",
            on_stamp(&off)
        );
        assert_eq!(on_stamp(&on), 0);
        assert!(
            on.len() * 2 > off.len(),
            "{} of {} features kept",
            on.len(),
            off.len()
        );
        Ok(())
    }
}
