//! Contrast enhancement of the grey image before features are extracted: CLAHE (OpenCV's
//! contrast-limited adaptive histogram equalisation), which lifts the low contrast of turbid
//! water so FAST finds corners there. Measured on and off before it is a default
//! (`docs/results.md`, issues #21 and #26).

use opencv::core::{Mat, Ptr, Size};
use opencv::imgproc::{self, CLAHE};
use opencv::prelude::*;

use crate::SlamError;

/// Largest CLAHE grid side accepted: finer tiles equalise noise, not structure.
const MAX_TILES: u32 = 64;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
/// Whether and how the grey image is equalised before extraction.
pub struct ContrastConfig {
    /// CLAHE before extraction.
    pub clahe: bool,
    /// CLAHE's clip limit (OpenCV's: histogram bins clipped at this multiple of the mean).
    pub clip_limit: f64,
    /// Tiles per side of the CLAHE grid.
    pub tiles: u32,
}

impl Default for ContrastConfig {
    fn default() -> Self {
        Self {
            clahe: false,
            clip_limit: 2.0,
            tiles: 8,
        }
    }
}

/// The configured enhancement, ready to apply.
pub(crate) struct Contrast(Option<Ptr<CLAHE>>);

impl std::fmt::Debug for Contrast {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("Contrast").field(&self.0.is_some()).finish()
    }
}

impl Contrast {
    /// The enhancement `config` asks for; a clip limit that is not positive and finite, or a
    /// grid outside 1..=[`MAX_TILES`], is refused by name.
    pub(crate) fn new(config: &ContrastConfig) -> Result<Self, SlamError> {
        if !config.clahe {
            return Ok(Self(None));
        }
        if !(config.clip_limit.is_finite() && config.clip_limit > 0.0) {
            return Err(SlamError::Setting {
                setting: "contrast.clip_limit",
                value: config.clip_limit.to_string(),
                expected: "a positive finite number",
            });
        }
        if !(1..=MAX_TILES).contains(&config.tiles) {
            return Err(SlamError::Setting {
                setting: "contrast.tiles",
                value: config.tiles.to_string(),
                expected: "1 to 64",
            });
        }
        // Casts: at most MAX_TILES.
        let side = config.tiles as i32;
        Ok(Self(Some(imgproc::create_clahe(
            config.clip_limit,
            Size::new(side, side),
        )?)))
    }

    /// `grey` enhanced, or unchanged when no enhancement is configured.
    pub(crate) fn apply(&mut self, grey: Mat) -> Result<Mat, SlamError> {
        let Some(clahe) = &mut self.0 else {
            return Ok(grey);
        };
        let mut out = Mat::default();
        clahe.apply(&grey, &mut out)?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use opencv::core::{self, Scalar};

    use super::*;

    type TestResult = Result<(), Box<dyn std::error::Error>>;

    /// Standard deviation of an 8-bit image.
    fn spread(image: &Mat) -> Result<f64, opencv::Error> {
        let (mut mean, mut sd) = (Mat::default(), Mat::default());
        core::mean_std_dev(image, &mut mean, &mut sd, &core::no_array())?;
        Ok(*sd.at::<f64>(0)?)
    }

    #[test]
    fn clahe_spreads_a_low_contrast_image_and_off_leaves_it_alone() -> TestResult {
        // A faint texture, grey levels 120 to 128 (turbid water): CLAHE stretches each tile's
        // few levels up to its clip limit.
        let mut image = Mat::new_rows_cols_with_default(64, 128, core::CV_8UC1, Scalar::all(0.0))?;
        for row in 0..64 {
            for col in 0..128 {
                *image.at_2d_mut::<u8>(row, col)? = 120 + ((row * 7 + col * 13) % 9) as u8;
            }
        }
        let before = spread(&image)?;
        let same = Contrast::new(&ContrastConfig::default())?.apply(image.try_clone()?)?;
        assert_eq!(spread(&same)?, before);
        let on = ContrastConfig {
            clahe: true,
            ..ContrastConfig::default()
        };
        let spread_out = spread(&Contrast::new(&on)?.apply(image)?)?;
        assert!(spread_out > 1.5 * before, "{before} -> {spread_out}");
        Ok(())
    }

    #[test]
    fn a_nonsense_setting_is_refused_by_name() {
        for bad in [
            ContrastConfig {
                clahe: true,
                clip_limit: f64::NAN,
                ..ContrastConfig::default()
            },
            ContrastConfig {
                clahe: true,
                tiles: 0,
                ..ContrastConfig::default()
            },
        ] {
            let message = Contrast::new(&bad).map(|_| ()).map_err(|e| e.to_string());
            assert!(
                matches!(&message, Err(m) if m.contains("contrast.")),
                "{message:?}"
            );
        }
    }
}
