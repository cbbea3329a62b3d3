use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use crate::{ClassId, CoreError};

/// Where a 2-D raster lies in the world's horizontal plane.
///
/// Cell `(col, row)` covers `[origin + col * res, origin + (col + 1) * res)` in x and likewise in
/// y with `row`; cells are stored row-major, index `row * width + col`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridGeometry {
    /// World position of the corner of cell (0, 0).
    pub origin_m: Point2<f64>,
    /// Cell side, metres.
    pub resolution_m: f64,
    /// Cells along x (columns).
    pub width: usize,
    /// Cells along y (rows).
    pub height: usize,
}

impl GridGeometry {
    /// A grid of `width` x `height` cells of `resolution_m` with its lower-left corner at
    /// `origin_m`; a non-finite or non-positive resolution or a non-finite origin is refused.
    pub fn new(
        origin_m: Point2<f64>,
        resolution_m: f64,
        width: usize,
        height: usize,
    ) -> Result<Self, CoreError> {
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(CoreError::OutOfRange {
                what: "grid resolution",
                value: resolution_m,
                expected: "finite and > 0",
            });
        }
        if !(origin_m.x.is_finite() && origin_m.y.is_finite()) {
            return Err(CoreError::NonFinite {
                what: "grid origin",
                value: origin_m.x + origin_m.y,
            });
        }
        Ok(Self {
            origin_m,
            resolution_m,
            width,
            height,
        })
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.width * self.height
    }

    /// Whether the grid has no cells.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The cell containing a world point, `None` outside the grid.
    pub fn cell_of(&self, point_m: &Point2<f64>) -> Option<(usize, usize)> {
        let col = ((point_m.x - self.origin_m.x) / self.resolution_m).floor();
        let row = ((point_m.y - self.origin_m.y) / self.resolution_m).floor();
        let inside =
            col >= 0.0 && row >= 0.0 && col < self.width as f64 && row < self.height as f64;
        // The casts are exact: both values are non-negative integers below the grid size.
        inside.then_some((col as usize, row as usize))
    }

    /// World position of a cell's centre.
    pub fn center_of(&self, col: usize, row: usize) -> Point2<f64> {
        Point2::new(
            self.origin_m.x + (col as f64 + 0.5) * self.resolution_m,
            self.origin_m.y + (row as f64 + 0.5) * self.resolution_m,
        )
    }

    /// Row-major index of cell `(col, row)`.
    pub fn index(&self, col: usize, row: usize) -> usize {
        row * self.width + col
    }
}

/// The eight neighbour offsets `(dcol, drow)` of a cell, counter-clockwise from +x; the index
/// is the heading in multiples of 45 degrees.
pub const NEIGHBOURS_8: [(i64, i64); 8] = [
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
];

/// The planner's view of the world: a raster of what matters for a route.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CostMap {
    /// The cells the layers are indexed by.
    pub geometry: GridGeometry,
    /// Cells the vehicle must not enter (obstacles already inflated by the vehicle radius).
    pub blocked: Vec<bool>,
    /// Biological weight in [0, 1]: 1 at and near living things.
    pub bio_weight: Vec<f32>,
    /// Expected horizontal localisation error in metres where the vehicle would be in this cell.
    pub err_loc_m: Vec<f32>,
    /// Litter density in [0, 1]: debris (targets) per area around the cell, divided by the
    /// map's largest; 0 where none is known. Files written before the layer existed read as 0.
    #[serde(default)]
    pub litter_density: Vec<f32>,
}

impl CostMap {
    /// A map with no obstacle and no cost anywhere.
    pub fn free(geometry: GridGeometry) -> Self {
        let n = geometry.len();
        Self {
            geometry,
            blocked: vec![false; n],
            bio_weight: vec![0.0; n],
            err_loc_m: vec![0.0; n],
            litter_density: vec![0.0; n],
        }
    }

    /// Checks that every layer has one value per cell.
    pub fn validate(&self) -> Result<(), CoreError> {
        let n = self.geometry.len();
        for (what, len) in [
            ("blocked layer", self.blocked.len()),
            ("bio_weight layer", self.bio_weight.len()),
            ("err_loc layer", self.err_loc_m.len()),
            ("litter_density layer", self.litter_density.len()),
        ] {
            if len != n {
                return Err(CoreError::ShapeMismatch {
                    what,
                    expected: n,
                    actual: len,
                });
            }
        }
        Ok(())
    }
}

/// A connected patch of target-class cells: something to collect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Target {
    /// Centre of the target in the world, metres.
    pub position_m: Point2<f64>,
    /// Its majority class.
    pub class_id: ClassId,
    /// Cleaning priority in [0, 1]; higher is collected first.
    pub priority: f32,
    /// Cells it covers.
    pub cells: usize,
}

/// One point of a route, in the world plane, with the heading to hold there.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Waypoint {
    /// Position in the world, metres.
    pub position_m: Point2<f64>,
    /// Yaw from the world x axis, counter-clockwise, radians in (-pi, pi].
    pub heading_rad: f64,
}

/// A planned route from start to goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Route {
    /// The route's points from start to goal.
    pub waypoints: Vec<Waypoint>,
    /// Length along the waypoints, metres.
    pub length_m: f64,
    /// Search nodes expanded to find it, a measure of planning effort.
    pub expanded_nodes: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_lookup_and_centres() -> Result<(), CoreError> {
        let g = GridGeometry::new(Point2::new(-1.0, 2.0), 0.1, 20, 10)?;
        assert_eq!(g.cell_of(&Point2::new(-1.0, 2.0)), Some((0, 0)));
        assert_eq!(g.cell_of(&Point2::new(0.95, 2.95)), Some((19, 9)));
        assert_eq!(g.cell_of(&Point2::new(1.0, 2.5)), None);
        assert_eq!(g.cell_of(&Point2::new(-1.01, 2.5)), None);
        let c = g.center_of(3, 4);
        assert_eq!(g.cell_of(&c), Some((3, 4)));
        assert!(GridGeometry::new(Point2::origin(), 0.0, 1, 1).is_err());
        Ok(())
    }

    #[test]
    fn layer_lengths_checked() -> Result<(), Box<dyn std::error::Error>> {
        let g = GridGeometry::new(Point2::origin(), 0.1, 3, 2)?;
        let mut m = CostMap::free(g);
        m.validate()?;
        let back: CostMap = serde_json::from_str(&serde_json::to_string(&m)?)?;
        assert_eq!(back, m);
        m.err_loc_m.pop();
        assert!(m.validate().is_err());
        Ok(())
    }
}
