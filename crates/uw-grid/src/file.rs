//! `grid.json`: a [`SemanticGrid`] saved whole, with a format version (files from before the
//! version was written read as version 1; newer versions are refused by name).

use std::path::Path;

use serde::{Deserialize, Serialize};

use uw_core::GridGeometry;

use crate::grid::{GridError, MAX_CELLS, SemanticGrid};

/// The format of `grid.json` that [`SemanticGrid::save`] writes. Raise it when a saved field
/// changes meaning or a new one is required; [`SemanticGrid::load`] refuses newer files.
pub const GRID_FORMAT_VERSION: u32 = 1;

/// What `grid.json` holds: the version, then the grid's fields.
#[derive(Serialize)]
struct GridFileOut<'a> {
    format_version: u32,
    #[serde(flatten)]
    grid: &'a SemanticGrid,
}

/// Only the version of a grid file (the rest is read once it is known).
#[derive(Deserialize)]
struct GridFileVersion {
    format_version: Option<u32>,
}

impl SemanticGrid {
    /// Saves the grid as JSON, with [`GRID_FORMAT_VERSION`] as `format_version`.
    pub fn save(&self, path: &Path) -> Result<(), GridError> {
        let file = GridFileOut {
            format_version: GRID_FORMAT_VERSION,
            grid: self,
        };
        let text = serde_json::to_string(&file).map_err(|source| GridError::Json {
            path: path.into(),
            source,
        })?;
        std::fs::write(path, text).map_err(|source| GridError::Io {
            path: path.into(),
            source,
        })
    }

    /// Loads a grid saved by [`SemanticGrid::save`] (any format version up to
    /// [`GRID_FORMAT_VERSION`]; files from before versions were written are version 1),
    /// checking that every layer fits the size.
    pub fn load(path: &Path) -> Result<Self, GridError> {
        let text = std::fs::read_to_string(path).map_err(|source| GridError::Io {
            path: path.into(),
            source,
        })?;
        let version: GridFileVersion =
            serde_json::from_str(&text).map_err(|source| GridError::Json {
                path: path.into(),
                source,
            })?;
        let found = version.format_version.unwrap_or(1);
        if found > GRID_FORMAT_VERSION {
            return Err(GridError::Version {
                path: path.into(),
                found,
                supported: GRID_FORMAT_VERSION,
            });
        }
        let grid: SemanticGrid = serde_json::from_str(&text).map_err(|source| GridError::Json {
            path: path.into(),
            source,
        })?;
        let g = grid.geometry;
        let corrupt = |reason: String| GridError::Corrupt {
            path: path.into(),
            reason,
        };
        GridGeometry::new(g.origin_m, g.resolution_m, g.width, g.height)
            .map_err(|e| corrupt(e.to_string()))?;
        let n = g
            .width
            .checked_mul(g.height)
            .filter(|&n| n <= MAX_CELLS)
            .ok_or_else(|| {
                corrupt(format!(
                    "{} x {} cells; at most {MAX_CELLS} are allowed",
                    g.width, g.height
                ))
            })?;
        if (grid.config.resolution_m - g.resolution_m).abs() > 1e-12 * g.resolution_m {
            return Err(corrupt(format!(
                "config resolution_m {} differs from the geometry's {}",
                grid.config.resolution_m, g.resolution_m
            )));
        }
        let (w_m, h_m) = (grid.config.width_m, grid.config.height_m);
        let covers = |cells: usize, metres: f64| {
            let span = cells as f64 * g.resolution_m;
            span >= metres * (1.0 - 1e-9) && span < metres + g.resolution_m * (1.0 + 1e-9)
        };
        if !(covers(g.width, w_m) && covers(g.height, h_m)) {
            return Err(corrupt(format!(
                "{} x {} cells at resolution_m {} do not make the configured {w_m} x {h_m} m",
                g.width, g.height, g.resolution_m
            )));
        }
        let k = usize::from(grid.config.num_classes);
        let sizes = [
            grid.obstacle_hits.len() == n,
            grid.class_counts.len() == n * k,
            grid.priority.len() == n,
            grid.observations.len() == n,
            grid.err_loc_m.len() == n,
        ];
        if sizes.contains(&false) {
            return Err(corrupt(format!("{n} cells expected")));
        }
        Ok(grid)
    }
}

#[cfg(test)]
mod tests {
    use uw_core::ClassId;

    use super::*;
    use crate::grid::tests::{grid, point};

    #[test]
    fn save_load_round_trip_and_corruption() -> Result<(), Box<dyn std::error::Error>> {
        let mut g = grid()?;
        g.integrate_points(&[point(1.0, 1.0, -3.0, Some(ClassId::ROV))])?;
        let path = std::env::temp_dir().join(format!("uw-grid-{}.json", std::process::id()));
        g.save(&path)?;
        assert_eq!(SemanticGrid::load(&path)?, g);
        let saved = std::fs::read_to_string(&path)?;
        assert!(
            saved.starts_with("{\"format_version\":1,"),
            "{}",
            &saved[..40]
        );
        // A file from before versions were written reads as version 1.
        std::fs::write(&path, saved.replacen("\"format_version\":1,", "", 1))?;
        assert_eq!(SemanticGrid::load(&path)?, g);
        // A newer format is refused by name.
        std::fs::write(
            &path,
            saved.replacen("\"format_version\":1,", "\"format_version\":7,", 1),
        )?;
        let newer = SemanticGrid::load(&path)
            .map(|_| ())
            .map_err(|e| e.to_string());
        assert!(
            newer.as_ref().is_err_and(|m| m.contains("format version 7")
                && m.contains("up to 1")
                && m.contains(&path.display().to_string())),
            "{newer:?}"
        );
        std::fs::write(&path, "{\"broken\": ")?;
        let e = SemanticGrid::load(&path)
            .map(|_| ())
            .map_err(|e| e.to_string());
        assert!(
            e.as_ref()
                .is_err_and(|m| m.contains(&path.display().to_string())),
            "{e:?}"
        );
        std::fs::remove_file(&path)?;
        Ok(())
    }
}
