//! PNG plots: trajectories seen from above, and error over time.
//!
//! Labels need a TrueType font. plotters' pure-Rust text path (`ab_glyph`) takes the font as
//! bytes, so we read one at run time: `$UWNAV_FONT` if set, else DejaVu Sans from Debian's
//! `fonts-dejavu-core` (provisioned by `cargo xtask test`). That keeps the crate free of
//! fontconfig/freetype system libraries.

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::{TrajError, Trajectory};

/// Registers the font with plotters once per process.
pub fn ensure_font() -> Result<(), String> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let path = uw_core::data::find_font().ok_or_else(|| {
            "no TrueType font found: install fonts-dejavu-core or set UWNAV_FONT".to_string()
        })?;
        let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        // plotters keeps registered fonts for the whole process; leaking the bytes once is the
        // price of its `&'static` API.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{}: not a usable TrueType font", path.display()))
    })
    .clone()
}

/// One curve on a plot.
#[derive(Debug, Clone)]
pub struct Series<'a> {
    /// Legend entry.
    pub label: &'a str,
    /// The trajectory, already aligned.
    pub trajectory: &'a Trajectory,
}

const COLOURS: [RGBColor; 6] = [
    BLACK,
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
];

fn plot_error(path: &Path) -> impl Fn(String) -> TrajError + '_ {
    move |reason| TrajError::Plot {
        path: path.to_path_buf(),
        reason,
    }
}

/// The two axes with the largest spread of the first series, so a KITTI (x-z) and a
/// EuRoC/underwater (x-y) run both show their ground track.
fn top_view_axes(trajectory: &Trajectory) -> (usize, usize) {
    let spread: [f64; 3] = std::array::from_fn(|axis| {
        let range = padded_range(trajectory.isometries().map(|p| p.translation.vector[axis]));
        range.end - range.start
    });
    let dropped = (0..3)
        .min_by(|&a, &b| spread[a].total_cmp(&spread[b]))
        .unwrap_or(2);
    let kept: Vec<usize> = (0..3).filter(|a| *a != dropped).collect();
    (kept[0], kept[1])
}

fn padded_range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let pad = ((hi - lo) * 0.05).max(1e-3);
    (lo - pad)..(hi + pad)
}

/// Top view of a reference and estimates (already aligned), equal axis scale.
pub fn trajectories_top_view(
    path: &Path,
    title: &str,
    series: &[Series<'_>],
) -> Result<(), TrajError> {
    let first = series
        .first()
        .ok_or_else(|| plot_error(path)("nothing to plot".into()))?;
    let (a, b) = top_view_axes(first.trajectory);
    let all = || series.iter().flat_map(|s| s.trajectory.isometries());
    let mut xr = padded_range(all().map(|p| p.translation.vector[a]));
    let mut yr = padded_range(all().map(|p| p.translation.vector[b]));
    // Equal scale: widen the narrower range to the plot's 4:3 pixel aspect.
    let (w, h) = (xr.end - xr.start, yr.end - yr.start);
    if w / h > 4.0 / 3.0 {
        let extra = (w * 0.75 - h) / 2.0;
        yr = (yr.start - extra)..(yr.end + extra);
    } else {
        let extra = (h * 4.0 / 3.0 - w) / 2.0;
        xr = (xr.start - extra)..(xr.end + extra);
    }
    let axis = ["x", "y", "z"];
    let lines = series
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let points: Vec<(f64, f64)> = s
                .trajectory
                .isometries()
                .map(|p| (p.translation.vector[a], p.translation.vector[b]))
                .collect();
            (s.label, points, COLOURS[k % COLOURS.len()])
        })
        .collect();
    let labels = (format!("{} [m]", axis[a]), format!("{} [m]", axis[b]));
    line_plot(path, (1000, 750), title, (xr, yr), labels, lines)
}

/// Error against time (seconds from the first stamp), one curve per labelled series.
pub fn error_over_time(
    path: &Path,
    title: &str,
    y_label: &str,
    series: &[(&str, Vec<(f64, f64)>)],
) -> Result<(), TrajError> {
    curves(path, title, "time [s]", y_label, series)
}

/// Any labelled curves of `(x, y)` points, y from 0: the plot other crates reuse (the
/// detector's precision-recall curves).
pub fn curves(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(&str, Vec<(f64, f64)>)],
) -> Result<(), TrajError> {
    let all = || series.iter().flat_map(|(_, v)| v.iter().copied());
    let xr = padded_range(all().map(|p| p.0));
    let yr = 0.0..padded_range(all().map(|p| p.1)).end;
    let lines = series
        .iter()
        .enumerate()
        .map(|(k, (label, values))| (*label, values.clone(), COLOURS[(k + 1) % COLOURS.len()]))
        .collect();
    let labels = (x_label.to_string(), y_label.to_string());
    line_plot(path, (1000, 500), title, (xr, yr), labels, lines)
}

/// A legend label, its points and its colour.
type Line<'a> = (&'a str, Vec<(f64, f64)>, RGBColor);

/// Labelled curves on one chart with a legend, written to `path`.
fn line_plot(
    path: &Path,
    size: (u32, u32),
    title: &str,
    (x_range, y_range): (std::ops::Range<f64>, std::ops::Range<f64>),
    (x_label, y_label): (String, String),
    lines: Vec<Line<'_>>,
) -> Result<(), TrajError> {
    let err = plot_error(path);
    ensure_font().map_err(&err)?;
    write_png(path, size, |root| {
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(x_range, y_range)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .draw()
            .map_err(|e| e.to_string())?;
        draw_lines(&mut chart, lines.into_iter())
    })
    .map_err(err)
}

/// Draws on an RGB buffer, then writes it as a PNG with `image` (plotters' own file encoder
/// would bring a second, older `image` and `png` into every build).
pub(crate) fn write_png(
    path: &Path,
    (width, height): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), String>,
) -> Result<(), String> {
    let mut rgb = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        draw(&root)?;
        root.present().map_err(|e| e.to_string())?;
    }
    image::save_buffer_with_format(
        path,
        &rgb,
        width,
        height,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .map_err(|e| e.to_string())
}

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Curves with a legend entry each, and the legend box.
fn draw_lines<'a, 'b, 'l>(
    chart: &mut Chart<'a, 'b>,
    lines: impl Iterator<Item = Line<'l>>,
) -> Result<(), String>
where
    'l: 'a,
    'b: 'a,
{
    for (label, points, colour) in lines {
        chart
            .draw_series(LineSeries::new(points, colour.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()
        .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use nalgebra::Isometry3;
    use uw_core::{StampedPose, Timestamp};

    use super::*;

    type TestResult = Result<(), Box<dyn std::error::Error>>;

    #[test]
    fn plots_are_pngs_of_their_size_with_the_curves_drawn() -> TestResult {
        if uw_core::data::find_font().is_none() {
            eprintln!("skipping: no TrueType font (install fonts-dejavu-core or set UWNAV_FONT)");
            return Ok(());
        }
        let dir = std::env::temp_dir().join(format!("uw-traj-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let trajectory = Trajectory {
            poses: (0..20)
                .map(|i| {
                    let t = f64::from(i);
                    Ok(StampedPose {
                        stamp: Timestamp::new(t)?,
                        world_from_body: Isometry3::translation(t, (t / 3.0).sin(), 0.0),
                    })
                })
                .collect::<Result<_, uw_core::CoreError>>()?,
        };
        let top = dir.join("top.png");
        // The first series is black like the axes; the second's blue is the curve's alone.
        let series = [
            Series {
                label: "reference",
                trajectory: &trajectory,
            },
            Series {
                label: "estimate",
                trajectory: &trajectory,
            },
        ];
        trajectories_top_view(&top, "top", &series)?;
        let over_time = dir.join("curves.png");
        error_over_time(
            &over_time,
            "error",
            "m",
            &[("ape", vec![(0.0, 0.1), (1.0, 0.3)])],
        )?;
        for (path, size) in [(&top, (1000, 750)), (&over_time, (1000, 500))] {
            let png = image::open(path)?.to_rgb8();
            assert_eq!(png.dimensions(), size);
            let RGBColor(r, g, b) = COLOURS[1];
            assert!(
                png.pixels().any(|p| p.0 == [r, g, b]),
                "{}: no pixel of the curve's colour",
                path.display()
            );
        }
        assert!(trajectories_top_view(&top, "none", &[]).is_err());
        std::fs::remove_dir_all(&dir)?;
        Ok(())
    }
}
