use std::path::Path;
use std::sync::OnceLock;

use nalgebra::Point2;
use plotters::coord::Shift;
use plotters::prelude::*;
use uw_core::ClassId;

use crate::{GridError, SemanticGrid};

/// A polyline drawn over the grid (a route, a trajectory).
#[derive(Debug, Clone)]
pub struct Overlay {
    /// Legend entry.
    pub label: String,
    /// The polyline, world metres.
    pub points_m: Vec<Point2<f64>>,
    /// Colour, RGB.
    pub rgb: (u8, u8, u8),
}

const PLASTIC: RGBColor = RGBColor(0, 90, 220);
const BIO: RGBColor = RGBColor(0, 160, 60);
const ROV: RGBColor = RGBColor(200, 30, 30);
const OBSTACLE: RGBColor = RGBColor(40, 40, 40);
const BLOCKED: RGBColor = RGBColor(170, 170, 170);
const BIO_SOFT: RGBColor = RGBColor(190, 235, 190);

fn ensure_font() -> Result<(), String> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let path = uw_core::data::find_font()
            .ok_or("no TrueType font found: install fonts-dejavu-core or set UWNAV_FONT")?;
        let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        // plotters wants `&'static` font bytes; one leak per process.
        plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            Box::leak(bytes.into_boxed_slice()),
        )
        .map_err(|_| format!("{}: not a usable font", path.display()))
    })
    .clone()
}

impl SemanticGrid {
    /// Writes a PNG: classes, blocked (inflated) cells, the soft biological zone and an
    /// `err_loc` heat (white = well localised, orange = poorly), with a legend and overlays.
    pub fn render_png(&self, path: &Path, overlays: &[Overlay]) -> Result<(), GridError> {
        let err = |reason: String| GridError::Render {
            path: path.into(),
            reason,
        };
        ensure_font().map_err(err)?;
        let g = *self.geometry();
        let cost = self.cost_map();
        // Integer pixels per cell, so the image is at most ~1000 px on its longer side.
        let scale = (1000 / g.width.max(g.height).max(1)).max(1) as u32;
        let (w, h) = (g.width as u32 * scale, g.height as u32 * scale);
        let legend_w = 240u32;
        write_png(path, (w + legend_w, h.max(260)), |root| {
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let (map_area, legend) = root.split_horizontally(w);
            let cap = self.config().err_loc_max_m.max(1e-9) as f32;
            for row in 0..g.height {
                for col in 0..g.width {
                    let i = g.index(col, row);
                    let colour = match self.class_at(col, row) {
                        Some(ClassId::PLASTIC) => PLASTIC,
                        Some(ClassId::BIO) => BIO,
                        Some(ClassId::ROV) => ROV,
                        _ if cost.blocked[i] && self.observations_at(col, row) > 0 => OBSTACLE,
                        _ if cost.blocked[i] => BLOCKED,
                        _ if cost.bio_weight[i] > 0.0 => BIO_SOFT,
                        _ => {
                            let t = (cost.err_loc_m[i] / cap).clamp(0.0, 1.0);
                            RGBColor(255, (255.0 - 120.0 * t) as u8, (255.0 - 255.0 * t) as u8)
                        }
                    };
                    // Row 0 is the lowest y: draw it at the bottom.
                    let (x0, y0) = (col as u32 * scale, (g.height - 1 - row) as u32 * scale);
                    for dy in 0..scale {
                        for dx in 0..scale {
                            map_area
                                .draw_pixel(((x0 + dx) as i32, (y0 + dy) as i32), &colour)
                                .map_err(|e| e.to_string())?;
                        }
                    }
                }
            }
            let to_px = |p: &Point2<f64>| {
                let x = (p.x - g.origin_m.x) / g.resolution_m * f64::from(scale);
                let y = f64::from(h) - (p.y - g.origin_m.y) / g.resolution_m * f64::from(scale);
                (x as i32, y as i32)
            };
            for o in overlays {
                let colour = RGBColor(o.rgb.0, o.rgb.1, o.rgb.2);
                let pts: Vec<(i32, i32)> = o.points_m.iter().map(to_px).collect();
                map_area
                    .draw(&PathElement::new(pts, colour.stroke_width(2)))
                    .map_err(|e| e.to_string())?;
            }
            let mut entries: Vec<(String, RGBColor)> = vec![
                ("plastic (target)".into(), PLASTIC),
                ("biological".into(), BIO),
                ("ROV / equipment".into(), ROV),
                ("obstacle evidence".into(), OBSTACLE),
                ("blocked (inflated)".into(), BLOCKED),
                ("bio soft margin".into(), BIO_SOFT),
                (format!("err_loc {cap:.1} m"), RGBColor(255, 135, 0)),
            ];
            entries.extend(
                overlays
                    .iter()
                    .map(|o| (o.label.clone(), RGBColor(o.rgb.0, o.rgb.1, o.rgb.2))),
            );
            let style = ("sans-serif", 15).into_font().color(&BLACK);
            for (k, (label, colour)) in entries.iter().enumerate() {
                let y = 15 + 26 * k as i32;
                legend
                    .draw(&Rectangle::new([(12, y), (30, y + 16)], colour.filled()))
                    .map_err(|e| e.to_string())?;
                legend
                    .draw(&Text::new(label.as_str(), (38, y), style.clone()))
                    .map_err(|e| e.to_string())?;
            }
            let scale_y = 15 + 26 * entries.len() as i32;
            let text = format!(
                "{} x {} cells of {:.2} m",
                g.width, g.height, g.resolution_m
            );
            legend
                .draw(&Text::new(text, (12, scale_y), style))
                .map_err(|e| e.to_string())?;
            Ok(())
        })
        .map_err(err)
    }
}

/// Draws on an RGB buffer, then writes it as a PNG with `image` (plotters' own file encoder
/// would bring a second, older `image` and `png` into every build). uw-traj has the same few
/// lines: a stage crate depends on no workspace crate but uw-core, which stays free of plotting.
fn write_png(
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

#[cfg(test)]
mod tests {
    use nalgebra::Point3;
    use uw_core::SemanticWorldPoint;

    use super::*;
    use crate::GridConfig;

    #[test]
    fn the_png_shows_a_bio_cell_and_the_overlay() -> Result<(), Box<dyn std::error::Error>> {
        if uw_core::data::find_font().is_none() {
            eprintln!("skipping: no TrueType font (install fonts-dejavu-core or set UWNAV_FONT)");
            return Ok(());
        }
        let mut grid = SemanticGrid::new(GridConfig {
            width_m: 4.0,
            height_m: 2.0,
            ..GridConfig::default()
        })?;
        let fish = SemanticWorldPoint {
            point_in_world: Point3::new(1.05, 1.05, 0.0),
            class_id: Some(ClassId::BIO),
            cleaning_priority: 0.0,
            observations: 1,
        };
        grid.integrate_points(&[fish.clone(), fish.clone(), fish])?;
        let path = std::env::temp_dir().join(format!("uw-grid-render-{}.png", std::process::id()));
        let route = Overlay {
            label: "route".into(),
            points_m: vec![Point2::new(2.5, 0.2), Point2::new(3.8, 1.8)],
            rgb: (250, 0, 250),
        };
        grid.render_png(&path, &[route])?;
        let png = image::open(&path)?.to_rgb8();
        std::fs::remove_file(&path)?;
        // 40 x 20 cells at 25 px each, beside the 240 px legend.
        assert_eq!(png.dimensions(), (1000 + 240, 500));
        let has = |RGBColor(r, g, b): RGBColor| png.pixels().any(|p| p.0 == [r, g, b]);
        assert!(has(BIO), "no biological cell drawn");
        assert!(has(RGBColor(250, 0, 250)), "no overlay drawn");
        Ok(())
    }
}
