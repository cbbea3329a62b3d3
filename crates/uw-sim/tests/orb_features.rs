//! Rendered frames are usable by a feature-based SLAM: OpenCV's ORB finds features in every
//! preset, and the turbid preset has visibly less contrast.

use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use uw_sim::{Preset, SimConfig, Simulation};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn gray(frame: &uw_core::ImageFrame) -> Result<Mat, opencv::Error> {
    let rgb = Mat::new_rows_cols_with_data(
        frame.height_px as i32,
        frame.width_px as i32 * 3,
        &frame.data,
    )?;
    let rgb = rgb.reshape(3, frame.height_px as i32)?;
    let mut out = Mat::default();
    opencv::imgproc::cvt_color(&rgb, &mut out, opencv::imgproc::COLOR_RGB2GRAY, 0)?;
    Ok(out)
}

fn orb_count(image: &Mat) -> Result<usize, opencv::Error> {
    let mut orb = opencv::features2d::ORB::create_def()?;
    let mut keypoints = Vector::new();
    orb.detect(image, &mut keypoints, &Mat::default())?;
    Ok(keypoints.len())
}

fn contrast(image: &Mat) -> Result<f64, opencv::Error> {
    let (mut mean, mut std) = (Mat::default(), Mat::default());
    opencv::core::mean_std_dev(image, &mut mean, &mut std, &Mat::default())?;
    Ok(*std.at::<f64>(0)?)
}

#[test]
fn orb_finds_features_in_every_preset_and_turbidity_lowers_contrast() -> TestResult {
    let mut figures = Vec::new();
    for preset in [Preset::Calm, Preset::Current, Preset::Turbid] {
        let mut config = SimConfig::preset(preset, 1);
        config.duration_s = 20.0;
        let sim = Simulation::new(config)?;
        let (mut counts, mut contrasts) = (Vec::new(), Vec::new());
        for frame in [20, 100, 180] {
            let image = gray(&sim.render(frame)?.image)?;
            counts.push(orb_count(&image)?);
            contrasts.push(contrast(&image)?);
        }
        eprintln!("{preset:?}: ORB features {counts:?}, grey contrast (std) {contrasts:.1?}");
        figures.push((preset, counts, contrasts));
    }
    let (calm, current, turbid) = (&figures[0], &figures[1], &figures[2]);
    // ORB's default cap is 500 features.
    assert!(calm.1.iter().all(|&n| n >= 300), "calm: {:?}", calm.1);
    assert!(
        current.1.iter().all(|&n| n >= 100),
        "current: {:?}",
        current.1
    );
    assert!(turbid.1.iter().all(|&n| n >= 100), "turbid: {:?}", turbid.1);
    for (c, t) in calm.2.iter().zip(&turbid.2) {
        assert!(
            t < &(0.8 * c),
            "turbid contrast {t} not clearly below calm {c}"
        );
    }
    Ok(())
}
