//! Frame-to-frame feature tracking by pyramidal Lucas-Kanade optical flow (OpenCV's
//! `calcOpticalFlowPyrLK`), checked forwards and backwards.
//!
//! Descriptor matching alone fails on repetitive texture (pool tiles, sand ripples, rubble):
//! every tile corner has a twin a few pixels on, and the ratio test rejects most true matches
//! while wrong ones survive. Flow follows each point to its own nearest image minimum, found
//! coarse to fine over an image pyramid: the right one whenever the motion between frames is
//! under half the texture's period or coarser structure (walls, objects, shading) guides the
//! pyramid's top levels. A point whose backward flow does not return to where it started is
//! dropped. Each followed point becomes a feature of the new frame, described where it
//! lies ([`crate::features::Extractor::extract_with`]), so keyframes, the map and loop closure
//! keep their descriptors.

use opencv::core::{self, Mat, Point2f, Size, TermCriteria, Vector};
use opencv::prelude::*;
use opencv::{imgproc, video};

/// Side of the window each point is tracked with, pixels.
const WINDOW_PX: i32 = 21;
/// Pyramid levels above the image: motion up to about `WINDOW_PX / 2 · 2^levels` pixels.
const PYRAMID_LEVELS: i32 = 4;
/// A point whose backward flow lands farther than this from its start is dropped, pixels.
const MAX_ROUND_TRIP_PX: f32 = 0.5;
/// Iterations and step size the flow's refinement stops at.
const FLOW_ITERATIONS: i32 = 30;
const FLOW_EPS: f64 = 0.01;

/// Where each of `points` (pixels in `previous`) is in `next`, or `None` where flow lost it or
/// its round trip did not come back. `guesses`, one per point, are where the motion model puts
/// each in `next`: flow starts its search there. On repetitive texture a turn of 70 px between
/// frames is more than a tile period at every pyramid level, and flow started at the old pixel
/// settles on a tile next to the right one.
pub(crate) fn track(
    previous: &Mat,
    next: &Mat,
    points: &[(f32, f32)],
    guesses: Option<&[(f32, f32)]>,
) -> opencv::Result<Vec<Option<(f32, f32)>>> {
    if points.is_empty() {
        return Ok(Vec::new());
    }
    let start: Vector<Point2f> = points.iter().map(|&(x, y)| Point2f::new(x, y)).collect();
    let guess: Option<Vector<Point2f>> =
        guesses.map(|g| g.iter().map(|&(x, y)| Point2f::new(x, y)).collect());
    let forward = lucas_kanade(previous, next, &start, guess.as_ref())?;
    let ahead: Vector<Point2f> = forward.iter().map(|(p, _)| *p).collect();
    // The way back starts at the old pixels: a point that returns there was followed.
    let back_guess = guess.is_some().then_some(&start);
    let backward = lucas_kanade(next, previous, &ahead, back_guess)?;
    let (w, h) = (next.cols() as f32, next.rows() as f32);
    Ok(start
        .iter()
        .zip(forward)
        .zip(backward)
        .map(|((from, (to, ok)), (back, ok_back))| {
            let round_trip = (back.x - from.x).hypot(back.y - from.y);
            let inside = (0.0..w).contains(&to.x) && (0.0..h).contains(&to.y);
            (ok && ok_back && inside && round_trip <= MAX_ROUND_TRIP_PX).then_some((to.x, to.y))
        })
        .collect())
}

/// Images are shrunk by this factor before phase correlation: the whole-image shift needs
/// coarse structure only, and tile-sized texture then blurs away.
const SHIFT_SCALE: f64 = 0.25;
/// A phase-correlation peak below this response (of 1 for a pure shift) is no shift.
const MIN_SHIFT_RESPONSE: f64 = 0.03;
/// Frames whose shrunk grey levels vary less than this (standard deviation) have no
/// structure to correlate: blank water, a covered lens.
const MIN_SHIFT_CONTRAST: f64 = 2.0;

/// How far the image as a whole moved from `previous` to `next`, pixels (phase correlation of
/// the shrunk frames, Hann-windowed); `None` where no clear peak says so. A prior for flow
/// where the motion model is lost: a turn or a jump across a gap moves the whole view.
pub(crate) fn image_shift(previous: &Mat, next: &Mat) -> opencv::Result<Option<(f64, f64)>> {
    let shrink = |image: &Mat| -> opencv::Result<Mat> {
        let mut small = Mat::default();
        imgproc::resize(
            image,
            &mut small,
            Size::default(),
            SHIFT_SCALE,
            SHIFT_SCALE,
            imgproc::INTER_AREA,
        )?;
        let mut float = Mat::default();
        small.convert_to(&mut float, core::CV_64F, 1.0, 0.0)?;
        Ok(float)
    };
    let (a, b) = (shrink(previous)?, shrink(next)?);
    for image in [&a, &b] {
        let (mut mean, mut deviation) = (Mat::default(), Mat::default());
        core::mean_std_dev(image, &mut mean, &mut deviation, &core::no_array())?;
        if *deviation.at::<f64>(0)? < MIN_SHIFT_CONTRAST {
            return Ok(None);
        }
    }
    let mut window = Mat::default();
    imgproc::create_hanning_window(&mut window, a.size()?, core::CV_64F)?;
    let mut response = 0.0;
    let shift = imgproc::phase_correlate(&a, &b, &window, Some(&mut response))?;
    Ok((response >= MIN_SHIFT_RESPONSE).then(|| (shift.x / SHIFT_SCALE, shift.y / SHIFT_SCALE)))
}

/// OpenCV's pyramidal Lucas-Kanade from `points` in `from` to `to`, starting at `guess` when
/// given (else at the same pixels).
fn lucas_kanade(
    from: &Mat,
    to: &Mat,
    points: &Vector<Point2f>,
    guess: Option<&Vector<Point2f>>,
) -> opencv::Result<Vec<(Point2f, bool)>> {
    let (mut found, flags) = match guess {
        Some(g) => (g.clone(), video::OPTFLOW_USE_INITIAL_FLOW),
        None => (Vector::<Point2f>::new(), 0),
    };
    let mut status = Vector::<u8>::new();
    let mut error = Vector::<f32>::new();
    video::calc_optical_flow_pyr_lk(
        from,
        to,
        points,
        &mut found,
        &mut status,
        &mut error,
        Size::new(WINDOW_PX, WINDOW_PX),
        PYRAMID_LEVELS,
        TermCriteria::new(
            core::TermCriteria_COUNT + core::TermCriteria_EPS,
            FLOW_ITERATIONS,
            FLOW_EPS,
        )?,
        flags,
        1e-4,
    )?;
    Ok(found
        .iter()
        .zip(status.iter())
        .map(|(p, s)| (p, s != 0))
        .collect())
}

#[cfg(test)]
mod tests {
    use opencv::core::{Point, Scalar};
    use opencv::imgproc;

    use super::*;

    /// A pool floor: bright grout lines every `period` pixels over dark, faintly mottled
    /// tiles, shifted by `(dx, dy)` pixels (sub-pixel by bilinear interpolation).
    fn tiles(period: i32, dx: f64, dy: f64) -> opencv::Result<Mat> {
        let (w, h) = (320, 240);
        let mut floor =
            Mat::new_rows_cols_with_default(h + 64, w + 64, core::CV_8UC1, Scalar::all(60.0))?;
        let mut noise =
            Mat::new_rows_cols_with_default(h + 64, w + 64, core::CV_8UC1, Scalar::all(0.0))?;
        core::set_rng_seed(7)?;
        core::randu(&mut noise, &Scalar::all(0.0), &Scalar::all(40.0))?;
        let mut smooth = Mat::default();
        imgproc::gaussian_blur_def(&noise, &mut smooth, Size::new(9, 9), 3.0)?;
        let mut mottled = Mat::default();
        core::add_def(&floor, &smooth, &mut mottled)?;
        floor = mottled;
        for x in (0..w + 64).step_by(period as usize) {
            imgproc::line(
                &mut floor,
                Point::new(x, 0),
                Point::new(x, h + 63),
                Scalar::all(200.0),
                2,
                imgproc::LINE_8,
                0,
            )?;
        }
        for y in (0..h + 64).step_by(period as usize) {
            imgproc::line(
                &mut floor,
                Point::new(0, y),
                Point::new(w + 63, y),
                Scalar::all(200.0),
                2,
                imgproc::LINE_8,
                0,
            )?;
        }
        let shift = Mat::from_slice_2d(&[[1.0, 0.0, dx - 32.0], [0.0, 1.0, dy - 32.0]])?;
        let mut out = Mat::default();
        imgproc::warp_affine(
            &floor,
            &mut out,
            &shift,
            Size::new(w, h),
            imgproc::INTER_LINEAR,
            core::BORDER_REFLECT,
            Scalar::default(),
        )?;
        Ok(out)
    }

    #[test]
    fn flow_follows_a_tile_floor_that_repeats_every_few_pixels() -> opencv::Result<()> {
        // A third of a tile: every corner has look-alikes a tile away, which defeat a
        // descriptor match over the frame, but flow descends to the nearest, right, one.
        let (dx, dy) = (5.4, -3.3);
        let (before, after) = (tiles(16, 0.0, 0.0)?, tiles(16, dx, dy)?);
        let corners: Vec<(f32, f32)> = (2..18)
            .flat_map(|i| (2..13).map(move |j| (16.0 * i as f32 + 1.0, 16.0 * j as f32 + 1.0)))
            .collect();
        let found = track(&before, &after, &corners, None)?;
        let right = corners
            .iter()
            .zip(&found)
            .filter(|(c, f)| {
                f.is_some_and(|(x, y)| (x - c.0 - dx as f32).hypot(y - c.1 - dy as f32) < 0.3)
            })
            .count();
        let kept = found.iter().filter(|f| f.is_some()).count();
        // Most are followed, and what flow keeps is right (the round trip drops the rest).
        assert!(
            right * 4 >= corners.len() * 3,
            "{right} of {} followed",
            corners.len()
        );
        assert_eq!(kept, right, "{} kept, {right} right", kept);
        Ok(())
    }

    #[test]
    fn flow_started_at_a_prediction_follows_a_turn_of_several_tiles() -> opencv::Result<()> {
        // Two and a half tiles between frames, as in a turn at one frame a second: from the
        // old pixels flow settles on the wrong tiles, from a prediction 3 px off the right ones.
        let (dx, dy) = (40.4, -2.2);
        let (before, after) = (tiles(16, 0.0, 0.0)?, tiles(16, dx, dy)?);
        let corners: Vec<(f32, f32)> = (4..15)
            .flat_map(|i| (2..13).map(move |j| (16.0 * i as f32 + 1.0, 16.0 * j as f32 + 1.0)))
            .collect();
        let right = |found: &[Option<(f32, f32)>]| {
            corners
                .iter()
                .zip(found)
                .filter(|(c, f)| {
                    f.is_some_and(|(x, y)| (x - c.0 - dx as f32).hypot(y - c.1 - dy as f32) < 0.3)
                })
                .count()
        };
        let guesses: Vec<(f32, f32)> = corners
            .iter()
            .map(|&(x, y)| (x + dx as f32 - 3.0, y + dy as f32 + 2.0))
            .collect();
        let guided = right(&track(&before, &after, &corners, Some(&guesses))?);
        let unguided = right(&track(&before, &after, &corners, None)?);
        assert!(
            guided * 4 >= corners.len() * 3,
            "{guided} of {} followed",
            corners.len()
        );
        assert!(
            unguided * 4 < corners.len(),
            "{unguided} followed without a prediction"
        );
        Ok(())
    }

    #[test]
    fn phase_correlation_finds_the_shift_of_the_whole_view() -> opencv::Result<()> {
        // Two and a half tiles: the shrunk frames keep the mottling and lose the grout, so
        // the peak is the true shift, not a tile period off; a flat frame has no clear peak.
        let (dx, dy) = (30.0, -12.0);
        let (before, after) = (tiles(16, 0.0, 0.0)?, tiles(16, dx, dy)?);
        let found = image_shift(&before, &after)?;
        let (x, y) = found.unwrap_or((f64::NAN, f64::NAN));
        assert!((x - dx).hypot(y - dy) < 2.0, "shift ({x}, {y})");
        let flat = Mat::new_rows_cols_with_default(240, 320, core::CV_8UC1, Scalar::all(90.0))?;
        assert_eq!(image_shift(&flat, &flat)?, None);
        Ok(())
    }

    #[test]
    fn points_flow_loses_are_none() -> opencv::Result<()> {
        let flat = Mat::new_rows_cols_with_default(240, 320, core::CV_8UC1, Scalar::all(90.0))?;
        let textured = tiles(16, 0.0, 0.0)?;
        // A textureless image gives flow nothing to follow; a point outside the image neither.
        let lost = track(&textured, &flat, &[(100.0, 100.0), (400.0, 100.0)], None)?;
        assert!(lost.iter().all(Option::is_none), "{lost:?}");
        assert!(track(&textured, &flat, &[], None)?.is_empty());
        Ok(())
    }
}
