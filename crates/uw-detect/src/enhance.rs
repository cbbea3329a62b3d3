//! Underwater image enhancement on OpenCV, switchable per step. The same [`Enhancement`] value
//! must be used when a training set is exported (`uwnav-eval enhance`) and at inference time,
//! which is why it is part of [`crate::DetectorConfig`] and written next to a model.
//!
//! - Colour compensation: water absorbs red first, then blue, leaving a blue-green cast. The red
//!   (and optionally blue) channel is lifted towards the green one where green is strong and the
//!   channel weak, `I_c' = I_c + alpha (mean_G - mean_c)(1 - I_c) I_G` on [0, 1] values (Ancuti
//!   et al., "Color Balance and Fusion for Underwater Image Enhancement", TIP 2018), followed by
//!   grey-world white balance.
//! - CLAHE on the L channel of CIE Lab, so contrast rises without shifting hue.

use opencv::core::{self, Mat, Scalar, Size, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

/// Which enhancement steps run, in this order: colour compensation, then CLAHE.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Enhancement {
    /// Red (and optionally blue) channel compensation from green (Ancuti et al. 2018).
    pub colour_compensation: bool,
    /// Strength `alpha` of the red (and blue) compensation; Ancuti et al. use 1.
    pub compensation_alpha: f64,
    /// Also compensate blue (for green water; deep blue water should leave it off).
    pub compensate_blue: bool,
    /// Contrast-limited adaptive histogram equalisation on the lightness channel.
    pub clahe: bool,
    /// OpenCV's `clipLimit`.
    pub clahe_clip_limit: f64,
    /// Tiles per side of the CLAHE grid.
    pub clahe_tiles: u32,
}

impl Default for Enhancement {
    /// Everything off: a model trained on raw images must see raw images.
    fn default() -> Self {
        Self {
            colour_compensation: false,
            compensation_alpha: 1.0,
            compensate_blue: false,
            clahe: false,
            clahe_clip_limit: 2.0,
            clahe_tiles: 8,
        }
    }
}

impl Enhancement {
    /// Both steps on, with the defaults above.
    pub fn underwater() -> Self {
        Self {
            colour_compensation: true,
            clahe: true,
            ..Self::default()
        }
    }

    /// Whether no step runs.
    pub fn is_identity(&self) -> bool {
        !self.colour_compensation && !self.clahe
    }

    /// Enhances an 8-bit BGR image; returns a new image of the same size and type.
    pub fn apply(&self, bgr: &Mat) -> opencv::Result<Mat> {
        let mut image = bgr.try_clone()?;
        if self.colour_compensation {
            image = self.compensate(&image)?;
        }
        if self.clahe {
            image = self.clahe_on_lightness(&image)?;
        }
        Ok(image)
    }

    fn compensate(&self, bgr: &Mat) -> opencv::Result<Mat> {
        let mut unit = Mat::default();
        bgr.convert_to(&mut unit, core::CV_32FC3, 1.0 / 255.0, 0.0)?;
        let mut channels = Vector::<Mat>::new();
        core::split(&unit, &mut channels)?;
        let (mut blue, green, mut red) = (channels.get(0)?, channels.get(1)?, channels.get(2)?);
        let mean_g = core::mean_def(&green)?[0];
        red = self.lift(&red, &green, mean_g)?;
        if self.compensate_blue {
            blue = self.lift(&blue, &green, mean_g)?;
        }
        // Grey world: scale each channel so its mean equals the mean of the three means.
        let means = [core::mean_def(&blue)?[0], mean_g, core::mean_def(&red)?[0]];
        let grey = means.iter().sum::<f64>() / 3.0;
        let mut balanced = Vector::<Mat>::new();
        for (channel, mean) in [blue, green, red].iter().zip(means) {
            let mut scaled = Mat::default();
            let gain = if mean > 1e-6 { grey / mean } else { 1.0 };
            channel.convert_to(&mut scaled, core::CV_32F, gain, 0.0)?;
            balanced.push(scaled);
        }
        let mut merged = Mat::default();
        core::merge(&balanced, &mut merged)?;
        let mut out = Mat::default();
        // convert_to saturates, so values above 1 clip at 255.
        merged.convert_to(&mut out, core::CV_8UC3, 255.0, 0.0)?;
        Ok(out)
    }

    /// `c + alpha (mean_g - mean_c)(1 - c) g`.
    fn lift(&self, channel: &Mat, green: &Mat, mean_g: f64) -> opencv::Result<Mat> {
        let mean_c = core::mean_def(channel)?[0];
        let mut one_minus = Mat::default();
        core::subtract_def(&Scalar::all(1.0), channel, &mut one_minus)?;
        let mut product = Mat::default();
        core::multiply(
            &one_minus,
            green,
            &mut product,
            self.compensation_alpha * (mean_g - mean_c),
            -1,
        )?;
        let mut out = Mat::default();
        core::add_def(channel, &product, &mut out)?;
        Ok(out)
    }

    fn clahe_on_lightness(&self, bgr: &Mat) -> opencv::Result<Mat> {
        let mut lab = Mat::default();
        imgproc::cvt_color(bgr, &mut lab, imgproc::COLOR_BGR2Lab, 0)?;
        let mut channels = Vector::<Mat>::new();
        core::split(&lab, &mut channels)?;
        let tiles = i32::try_from(self.clahe_tiles.max(1)).unwrap_or(8);
        let mut clahe = imgproc::create_clahe(self.clahe_clip_limit, Size::new(tiles, tiles))?;
        let mut lightness = Mat::default();
        clahe.apply(&channels.get(0)?, &mut lightness)?;
        channels.set(0, lightness)?;
        let mut merged = Mat::default();
        core::merge(&channels, &mut merged)?;
        let mut out = Mat::default();
        imgproc::cvt_color(&merged, &mut out, imgproc::COLOR_Lab2BGR, 0)?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type TestResult = Result<(), Box<dyn std::error::Error>>;

    /// A dim, low-contrast, blue-green cast image: weak red, strong green, a fine texture.
    fn cast_image() -> opencv::Result<Mat> {
        let (w, h) = (64, 48);
        let mut data = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                let v = ((x * 7 + y * 13) % 31) as u8;
                data.extend_from_slice(&[90 + v, 120 + v, 20 + v / 2]); // B, G, R
            }
        }
        let flat = Mat::new_rows_cols_with_data(h as i32, (w * 3) as i32, &data)?;
        flat.reshape(3, h as i32)?.try_clone()
    }

    fn channel_means(bgr: &Mat) -> opencv::Result<[f64; 3]> {
        let m = core::mean_def(bgr)?;
        Ok([m[0], m[1], m[2]])
    }

    #[test]
    fn identity_leaves_pixels_alone() -> TestResult {
        let image = cast_image()?;
        let out = Enhancement::default().apply(&image)?;
        assert_eq!(out.data_bytes()?, image.data_bytes()?);
        Ok(())
    }

    #[test]
    fn compensation_removes_the_cast() -> TestResult {
        let image = cast_image()?;
        let [b0, g0, r0] = channel_means(&image)?;
        let out = Enhancement {
            colour_compensation: true,
            ..Enhancement::default()
        }
        .apply(&image)?;
        let [b, g, r] = channel_means(&out)?;
        // Before: red far below green. After grey world: the three means within a few levels.
        assert!(g0 - r0 > 80.0, "{b0} {g0} {r0}");
        assert!((r - g).abs() < 3.0 && (b - g).abs() < 3.0, "{b} {g} {r}");
        assert_eq!((out.cols(), out.rows(), out.typ()), (64, 48, core::CV_8UC3));
        Ok(())
    }

    #[test]
    fn clahe_raises_contrast_and_keeps_size() -> TestResult {
        let image = cast_image()?;
        let out = Enhancement {
            clahe: true,
            clahe_clip_limit: 4.0,
            ..Enhancement::default()
        }
        .apply(&image)?;
        let spread = |m: &Mat| -> opencv::Result<f64> {
            let mut grey = Mat::default();
            imgproc::cvt_color(m, &mut grey, imgproc::COLOR_BGR2GRAY, 0)?;
            let (mut mean, mut std) = (Mat::default(), Mat::default());
            core::mean_std_dev(&grey, &mut mean, &mut std, &core::no_array())?;
            Ok(*std.at::<f64>(0)?)
        };
        assert!(spread(&out)? > spread(&image)?);
        assert_eq!((out.cols(), out.rows()), (64, 48));
        Ok(())
    }
}
