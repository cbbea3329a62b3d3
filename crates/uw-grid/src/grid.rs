use std::path::PathBuf;

use crate::distance;
use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};
use uw_core::{
    ClassId, CostMap, GridGeometry, GridMapper, MapObservation, PoseWithCovariance,
    SemanticWorldPoint, StageError, StageErrorKind, Target,
};

/// Errors of the grid crate.
#[derive(Debug, thiserror::Error)]
pub enum GridError {
    /// A setting out of range, named.
    #[error("invalid grid configuration: {0}")]
    Config(String),
    /// A grid file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// A grid file that is not JSON of the grid's shape.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// serde_json's error, with line and column.
        #[source]
        source: serde_json::Error,
    },
    /// A grid file whose contents disagree with themselves (sizes, geometry).
    #[error("{path}: not a valid grid file ({reason})")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What disagrees.
        reason: String,
    },
    /// A grid file written by a newer uwnav, in a format this one does not know.
    #[error(
        "{path}: grid file format version {found}; this uwnav reads versions up to {supported} \
         (files without a version are version 1)"
    )]
    Version {
        /// The file.
        path: PathBuf,
        /// Its `format_version`.
        found: u32,
        /// The newest version this build reads.
        supported: u32,
    },
    /// A NaN or infinite value in an observation, named.
    #[error("non-finite value in observation: {0}")]
    NonFinite(&'static str),
    /// A PNG could not be drawn or written.
    #[error("render {path}: {reason}")]
    Render {
        /// The PNG.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}

impl From<GridError> for StageError {
    fn from(e: GridError) -> Self {
        let kind = match e {
            GridError::NonFinite(_) => StageErrorKind::InvalidInput,
            _ => StageErrorKind::Fatal,
        };
        StageError::new("grid", kind, e)
    }
}

/// Most cells a grid may have: 25 million (500 m x 500 m at 10 cm, about 700 MB of layers). A
/// larger one is refused by name rather than allocated.
pub const MAX_CELLS: usize = 25_000_000;

/// Everything that shapes the grid; the defaults are the paper's 10 cm grid with a 0.3 m
/// vehicle radius.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GridConfig {
    /// Cell side, metres.
    pub resolution_m: f64,
    /// World position of the grid's lower-left corner.
    pub origin_m: [f64; 2],
    /// Extent along x, metres.
    pub width_m: f64,
    /// Extent along y, metres.
    pub height_m: f64,
    /// World z range in which a map point is obstacle evidence; points below it (the seabed)
    /// and above it (the surface) are not.
    pub obstacle_band_m: [f64; 2],
    /// Points in the band that make a cell an obstacle.
    pub min_obstacle_hits: u32,
    /// Obstacles are inflated by this, metres: the vehicle's centre keeps that far away.
    pub vehicle_radius_m: f64,
    /// Cells closer than this to a biological cell are blocked.
    pub bio_clearance_m: f64,
    /// Beyond the clearance, `bio_weight` falls from 1 to 0 over this distance.
    pub bio_soft_margin_m: f64,
    /// Growth of `err_loc` with distance from the nearest fused pose, metres per metre.
    pub err_growth_per_m: f64,
    /// Cap of `err_loc`, metres (also the value of cells never near the trajectory).
    pub err_loc_max_m: f64,
    /// Classes the detector knows (per-class vote counts per cell).
    pub num_classes: u16,
    /// Classes whose cells are blocked (equipment, ROVs).
    pub obstacle_classes: Vec<ClassId>,
    /// Classes given the biological clearance and soft margin.
    pub bio_classes: Vec<ClassId>,
    /// Classes that are targets to collect.
    pub target_classes: Vec<ClassId>,
    /// Detections are placed at the median depth of map points seen inside the box when at
    /// least this many are there, else at the observation's `range_m`.
    pub min_points_in_box: usize,
    /// Biological things move: seabed a frame sees within this range (along the optical axis)
    /// and outside every biological box loses its biological votes. 0 keeps every vote.
    pub bio_clear_range_m: f64,
    /// The cost map's litter density counts the targets within this distance of a cell,
    /// metres (`litter.rs`); 0 leaves the layer empty.
    pub litter_radius_m: f64,
}

impl Default for GridConfig {
    fn default() -> Self {
        Self {
            resolution_m: 0.1,
            origin_m: [0.0, 0.0],
            width_m: 50.0,
            height_m: 50.0,
            obstacle_band_m: [-1e9, 1e9],
            min_obstacle_hits: 3,
            vehicle_radius_m: 0.3,
            bio_clearance_m: 1.0,
            bio_soft_margin_m: 1.0,
            err_growth_per_m: 0.05,
            err_loc_max_m: 2.0,
            num_classes: 3,
            obstacle_classes: vec![ClassId::ROV],
            bio_classes: vec![ClassId::BIO],
            target_classes: vec![ClassId::PLASTIC],
            min_points_in_box: 3,
            bio_clear_range_m: 4.0,
            litter_radius_m: 2.0,
        }
    }
}

impl GridConfig {
    /// Every size and distance finite and in range, and the grid within [`MAX_CELLS`].
    pub fn validate(&self) -> Result<(), GridError> {
        let bad = |what: &str| GridError::Config(what.to_string());
        for (name, v) in [
            ("width_m", self.width_m),
            ("height_m", self.height_m),
            ("resolution_m", self.resolution_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(GridError::Config(format!(
                    "{name} must be finite and > 0, got {v}"
                )));
            }
        }
        let cells =
            (self.width_m / self.resolution_m).ceil() * (self.height_m / self.resolution_m).ceil();
        if cells > MAX_CELLS as f64 {
            return Err(GridError::Config(format!(
                "{} m x {} m at {} m is {cells:.3e} cells; at most {MAX_CELLS} are allowed \
                 (a coarser resolution_m or a smaller area)",
                self.width_m, self.height_m, self.resolution_m
            )));
        }
        for (name, v) in [
            ("vehicle_radius_m", self.vehicle_radius_m),
            ("bio_clearance_m", self.bio_clearance_m),
            ("bio_soft_margin_m", self.bio_soft_margin_m),
            ("err_growth_per_m", self.err_growth_per_m),
            ("err_loc_max_m", self.err_loc_max_m),
            ("bio_clear_range_m", self.bio_clear_range_m),
            ("litter_radius_m", self.litter_radius_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(GridError::Config(format!(
                    "{name} must be finite and >= 0, got {v}"
                )));
            }
        }
        if self.num_classes == 0 {
            return Err(bad("num_classes must be > 0"));
        }
        Ok(())
    }
}

/// The semantic grid; see the crate docs for what each layer means.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SemanticGrid {
    pub(crate) config: GridConfig,
    pub(crate) geometry: GridGeometry,
    pub(crate) obstacle_hits: Vec<u32>,
    /// `num_classes` counts per cell.
    pub(crate) class_counts: Vec<u32>,
    pub(crate) priority: Vec<f32>,
    pub(crate) observations: Vec<u32>,
    pub(crate) err_loc_m: Vec<f32>,
    /// Positions of integrated map points, for placing detections.
    pub(crate) points: Vec<Point3<f64>>,
    /// The latest [`MapObservation::MapSnapshot`]; its evidence is in the layers above and
    /// is taken out again when the next snapshot replaces it.
    #[serde(default)]
    pub(crate) snapshot: Vec<SemanticWorldPoint>,
    /// Observations that fell outside the grid.
    pub out_of_bounds: u64,
}

impl SemanticGrid {
    /// An empty grid of `config`, refused (naming the setting) when `config` is out of range or
    /// larger than [`MAX_CELLS`].
    pub fn new(config: GridConfig) -> Result<Self, GridError> {
        config.validate()?;
        let width = (config.width_m / config.resolution_m).ceil() as usize;
        let height = (config.height_m / config.resolution_m).ceil() as usize;
        let geometry = GridGeometry::new(
            Point2::new(config.origin_m[0], config.origin_m[1]),
            config.resolution_m,
            width,
            height,
        )
        .map_err(|e| GridError::Config(e.to_string()))?;
        let n = geometry.len();
        Ok(Self {
            obstacle_hits: vec![0; n],
            class_counts: vec![0; n * usize::from(config.num_classes)],
            priority: vec![0.0; n],
            observations: vec![0; n],
            err_loc_m: vec![config.err_loc_max_m as f32; n],
            points: Vec::new(),
            snapshot: Vec::new(),
            out_of_bounds: 0,
            geometry,
            config,
        })
    }

    /// The cells: origin, resolution, size.
    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }

    /// The settings the grid was made with.
    pub fn config(&self) -> &GridConfig {
        &self.config
    }

    /// Takes from `config` the settings the cost map reads when it is made (inflation radius,
    /// biological clearance, obstacle evidence, which classes are what), so a saved grid can be
    /// planned on with other ones; only the fields `given` names (those a user wrote) count.
    /// Returns the names of those that changed, and of the others that differ but cannot
    /// apply: the saved layers were built with them.
    pub fn apply_planning_settings(
        &mut self,
        config: &GridConfig,
        given: impl Fn(&str) -> bool,
    ) -> Result<(Vec<&'static str>, Vec<&'static str>), GridError> {
        config.validate()?;
        let c = &mut self.config;
        let mut changed = Vec::new();
        macro_rules! take {
            ($($field:ident),*) => {$(
                if given(stringify!($field)) && c.$field != config.$field {
                    c.$field = config.$field.clone();
                    changed.push(stringify!($field));
                }
            )*};
        }
        take!(
            vehicle_radius_m,
            bio_clearance_m,
            bio_soft_margin_m,
            litter_radius_m,
            min_obstacle_hits,
            obstacle_classes,
            bio_classes,
            target_classes
        );
        let mut fixed = Vec::new();
        macro_rules! differs {
            ($($field:ident),*) => {$(
                if given(stringify!($field)) && c.$field != config.$field {
                    fixed.push(stringify!($field));
                }
            )*};
        }
        differs!(
            resolution_m,
            origin_m,
            width_m,
            height_m,
            obstacle_band_m,
            err_growth_per_m,
            err_loc_max_m,
            num_classes,
            min_points_in_box,
            bio_clear_range_m
        );
        Ok((changed, fixed))
    }

    /// Majority class of a cell, `None` when never labelled.
    pub fn class_at(&self, col: usize, row: usize) -> Option<ClassId> {
        let k = usize::from(self.config.num_classes);
        let i = self.geometry.index(col, row);
        let counts = &self.class_counts[i * k..(i + 1) * k];
        let (best, count) = counts
            .iter()
            .enumerate()
            .max_by_key(|(c, n)| (**n, std::cmp::Reverse(*c)))?;
        // `best` < num_classes, a u16.
        (*count > 0).then_some(ClassId(best as u16))
    }

    /// Cleaning priority of cell `(col, row)`, in [0, 1].
    pub fn priority_at(&self, col: usize, row: usize) -> f32 {
        self.priority[self.geometry.index(col, row)]
    }

    /// Observations integrated into cell `(col, row)`.
    pub fn observations_at(&self, col: usize, row: usize) -> u32 {
        self.observations[self.geometry.index(col, row)]
    }

    /// Localisation error `err_loc` of cell `(col, row)`, metres.
    pub fn err_loc_at(&self, col: usize, row: usize) -> f32 {
        self.err_loc_m[self.geometry.index(col, row)]
    }

    /// Adds evidence that something of `class` (or untyped obstacle evidence when `None`) is at
    /// `point_in_world`.
    fn add_point(
        &mut self,
        point_in_world: &Point3<f64>,
        class: Option<ClassId>,
        priority: f32,
        hit: bool,
    ) {
        match self.geometry.cell_of(&point_in_world.xy()) {
            Some((col, row)) => {
                self.add_to_cell(self.geometry.index(col, row), class, priority, hit)
            }
            None => self.out_of_bounds += 1,
        }
    }

    /// Takes back what [`Self::add_point`] added (the priority, a maximum, stays: it only
    /// matters where the class says target).
    fn remove_point(&mut self, point_in_world: &Point3<f64>, class: Option<ClassId>, hit: bool) {
        let Some((col, row)) = self.geometry.cell_of(&point_in_world.xy()) else {
            return;
        };
        let i = self.geometry.index(col, row);
        self.observations[i] = self.observations[i].saturating_sub(1);
        if hit {
            self.obstacle_hits[i] = self.obstacle_hits[i].saturating_sub(1);
        }
        if let Some(c) = class.filter(|c| c.0 < self.config.num_classes) {
            let j = i * usize::from(self.config.num_classes) + usize::from(c.0);
            self.class_counts[j] = self.class_counts[j].saturating_sub(1);
        }
    }

    /// Replaces the previous map snapshot with `points` (see [`MapObservation::MapSnapshot`]).
    pub fn replace_snapshot(&mut self, points: &[SemanticWorldPoint]) -> Result<(), GridError> {
        if points
            .iter()
            .any(|p| !p.point_in_world.coords.iter().all(|v| v.is_finite()))
        {
            return Err(GridError::NonFinite("map point"));
        }
        for p in std::mem::take(&mut self.snapshot) {
            let hit = self.in_band(p.point_in_world.z);
            self.remove_point(&p.point_in_world, p.class_id, hit);
        }
        for p in points {
            let hit = self.in_band(p.point_in_world.z);
            self.add_point(&p.point_in_world, p.class_id, p.cleaning_priority, hit);
        }
        self.snapshot = points.to_vec();
        Ok(())
    }

    pub(crate) fn add_to_cell(
        &mut self,
        i: usize,
        class: Option<ClassId>,
        priority: f32,
        hit: bool,
    ) {
        self.observations[i] += 1;
        if hit {
            self.obstacle_hits[i] += 1;
        }
        if let Some(c) = class.filter(|c| c.0 < self.config.num_classes) {
            self.class_counts[i * usize::from(self.config.num_classes) + usize::from(c.0)] += 1;
            self.priority[i] = self.priority[i].max(priority);
        }
    }

    pub(crate) fn in_band(&self, z: f64) -> bool {
        (self.config.obstacle_band_m[0]..=self.config.obstacle_band_m[1]).contains(&z)
    }

    /// Integrates labelled map points; each point should be given once (the result does not
    /// depend on order).
    pub fn integrate_points(&mut self, points: &[SemanticWorldPoint]) -> Result<(), GridError> {
        if points
            .iter()
            .any(|p| !p.point_in_world.coords.iter().all(|v| v.is_finite()))
        {
            return Err(GridError::NonFinite("map point"));
        }
        for p in points {
            let hit = self.in_band(p.point_in_world.z);
            self.add_point(&p.point_in_world, p.class_id, p.cleaning_priority, hit);
            self.points.push(p.point_in_world);
        }
        Ok(())
    }

    /// Lowers `err_loc` around a fused pose.
    pub fn integrate_pose(&mut self, pose: &PoseWithCovariance) -> Result<(), GridError> {
        let sigma = pose.horizontal_sigma_m();
        let position = pose.world_from_body.translation.vector;
        if !sigma.is_finite() || !position.iter().all(|v| v.is_finite()) {
            return Err(GridError::NonFinite("pose"));
        }
        let (cap, growth) = (self.config.err_loc_max_m, self.config.err_growth_per_m);
        if sigma >= cap {
            return Ok(());
        }
        let reach_m = if growth > 0.0 {
            (cap - sigma) / growth
        } else {
            f64::INFINITY
        };
        let g = self.geometry;
        let res = g.resolution_m;
        let reach_cells = (reach_m / res).ceil().min((g.width + g.height) as f64) as i64;
        let cx = ((position.x - g.origin_m.x) / res).floor() as i64;
        let cy = ((position.y - g.origin_m.y) / res).floor() as i64;
        let (w, h) = (g.width as i64, g.height as i64);
        for row in (cy - reach_cells).max(0)..(cy + reach_cells + 1).min(h) {
            for col in (cx - reach_cells).max(0)..(cx + reach_cells + 1).min(w) {
                // Casts: both are inside [0, size).
                let centre = g.center_of(col as usize, row as usize);
                let d = ((centre.x - position.x).powi(2) + (centre.y - position.y).powi(2)).sqrt();
                let err = (sigma + growth * d).min(cap) as f32;
                let i = g.index(col as usize, row as usize);
                if err < self.err_loc_m[i] {
                    self.err_loc_m[i] = err;
                }
            }
        }
        Ok(())
    }

    /// The planner's view (see the crate docs).
    pub fn cost_map(&self) -> CostMap {
        let g = self.geometry;
        let mut map = CostMap::free(g);
        map.err_loc_m.clone_from(&self.err_loc_m);
        let res = g.resolution_m;
        let (mut obstacle, mut bio) = (vec![false; g.len()], vec![false; g.len()]);
        for row in 0..g.height {
            for col in 0..g.width {
                let i = g.index(col, row);
                let class = self.class_at(col, row);
                let is_target = class.is_some_and(|c| self.config.target_classes.contains(&c));
                let is_bio = class.is_some_and(|c| self.config.bio_classes.contains(&c));
                let is_obstacle = class.is_some_and(|c| self.config.obstacle_classes.contains(&c))
                    || (!is_target && self.obstacle_hits[i] >= self.config.min_obstacle_hits);
                bio[i] = is_bio;
                obstacle[i] = is_obstacle && !is_bio;
            }
        }
        // Distances by transform, not by stamping discs: the time does not grow with the
        // radius. The 1e-9 cells keep a cell exactly on the radius inside.
        if let Some(d2) = distance::squared_distances(&obstacle, g.width, g.height) {
            let radius_cells = self.config.vehicle_radius_m / res;
            for (blocked, &d2) in map.blocked.iter_mut().zip(&d2) {
                if distance::is_near(d2) && d2.sqrt() <= radius_cells + 1e-9 {
                    *blocked = true;
                }
            }
        }
        if let Some(d2) = distance::squared_distances(&bio, g.width, g.height) {
            let outer_cells = (self.config.bio_clearance_m + self.config.bio_soft_margin_m) / res;
            for (j, &d2) in d2.iter().enumerate() {
                let d_cells = d2.sqrt();
                if !distance::is_near(d2) || d_cells > outer_cells + 1e-9 {
                    continue;
                }
                let d_m = d_cells * res;
                if d_m <= self.config.bio_clearance_m {
                    map.blocked[j] = true;
                    map.bio_weight[j] = 1.0;
                } else {
                    let w = 1.0
                        - (d_m - self.config.bio_clearance_m)
                            / self.config.bio_soft_margin_m.max(1e-9);
                    map.bio_weight[j] = map.bio_weight[j].max(w.clamp(0.0, 1.0) as f32);
                }
            }
        }
        map.litter_density =
            crate::litter::density(&g, &self.targets(), self.config.litter_radius_m);
        map
    }

    /// Connected (8-neighbour) patches of target-class cells, largest priority first.
    pub fn targets(&self) -> Vec<Target> {
        let g = self.geometry;
        let is_target = |col: usize, row: usize| {
            self.class_at(col, row)
                .filter(|c| self.config.target_classes.contains(c))
        };
        let mut seen = vec![false; g.len()];
        let mut targets = Vec::new();
        for row in 0..g.height {
            for col in 0..g.width {
                let Some(class_id) = is_target(col, row) else {
                    continue;
                };
                if seen[g.index(col, row)] {
                    continue;
                }
                let mut stack = vec![(col, row)];
                seen[g.index(col, row)] = true;
                let (mut sum, mut cells, mut priority) =
                    (nalgebra::Vector2::zeros(), 0usize, 0.0f32);
                while let Some((c, r)) = stack.pop() {
                    sum += g.center_of(c, r).coords;
                    cells += 1;
                    priority = priority.max(self.priority_at(c, r));
                    for (dx, dy) in uw_core::NEIGHBOURS_8 {
                        let Some(j) = offset_index(&g, c, r, dx, dy) else {
                            continue;
                        };
                        let (nc, nr) = (j % g.width, j / g.width);
                        if !seen[j] && is_target(nc, nr).is_some() {
                            seen[j] = true;
                            stack.push((nc, nr));
                        }
                    }
                }
                targets.push(Target {
                    position_m: Point2::from(sum / cells as f64),
                    class_id,
                    priority,
                    cells,
                });
            }
        }
        targets.sort_by(|a, b| b.priority.total_cmp(&a.priority));
        targets
    }
}

pub(crate) fn offset_index(
    g: &GridGeometry,
    col: usize,
    row: usize,
    dx: i64,
    dy: i64,
) -> Option<usize> {
    let (c, r) = (col as i64 + dx, row as i64 + dy);
    (c >= 0 && r >= 0 && c < g.width as i64 && r < g.height as i64)
        .then(|| g.index(c as usize, r as usize))
}

impl GridMapper for SemanticGrid {
    fn integrate(&mut self, observation: &MapObservation) -> Result<(), StageError> {
        match observation {
            MapObservation::MapPoints(points) => self.integrate_points(points)?,
            MapObservation::MapSnapshot(points) => self.replace_snapshot(points)?,
            MapObservation::Pose(pose) => self.integrate_pose(pose)?,
            MapObservation::Detections {
                world_from_camera,
                intrinsics,
                detections,
                range_m,
            } => self.integrate_detections(world_from_camera, intrinsics, detections, *range_m)?,
        }
        Ok(())
    }

    fn cost_map(&self) -> CostMap {
        SemanticGrid::cost_map(self)
    }

    fn targets(&self) -> Vec<Target> {
        SemanticGrid::targets(self)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use nalgebra::{Isometry3, Matrix6};
    use proptest::prelude::*;
    use uw_core::Timestamp;

    use super::*;

    pub(crate) fn grid() -> Result<SemanticGrid, GridError> {
        SemanticGrid::new(GridConfig {
            width_m: 10.0,
            height_m: 10.0,
            obstacle_band_m: [-5.0, -1.0],
            ..GridConfig::default()
        })
    }

    pub(crate) fn point(x: f64, y: f64, z: f64, class: Option<ClassId>) -> SemanticWorldPoint {
        SemanticWorldPoint {
            point_in_world: Point3::new(x, y, z),
            class_id: class,
            cleaning_priority: if class == Some(ClassId::PLASTIC) {
                1.0
            } else {
                0.0
            },
            observations: 1,
        }
    }

    pub(crate) fn cell(g: &SemanticGrid, x: f64, y: f64) -> Result<usize, String> {
        let (c, r) = g.geometry().cell_of(&Point2::new(x, y)).ok_or("outside")?;
        Ok(g.geometry().index(c, r))
    }

    #[test]
    fn obstacle_points_block_with_inflation_but_seabed_does_not()
    -> Result<(), Box<dyn std::error::Error>> {
        let mut g = grid()?;
        let points: Vec<_> = (0..3)
            .map(|_| point(5.05, 5.05, -3.0, None))
            .chain((0..9).map(|_| point(2.05, 2.05, -8.0, None)))
            .collect();
        g.integrate_points(&points)?;
        let m = g.cost_map();
        assert!(m.blocked[cell(&g, 5.05, 5.05)?]);
        assert!(
            m.blocked[cell(&g, 5.3, 5.05)?],
            "inflated by the 0.3 m radius"
        );
        assert!(!m.blocked[cell(&g, 5.5, 5.05)?]);
        assert!(
            !m.blocked[cell(&g, 2.05, 2.05)?],
            "seabed below the band is not an obstacle"
        );
        assert_eq!(g.observations_at(20, 20), 9);
        Ok(())
    }

    #[test]
    fn bio_cells_get_clearance_and_soft_weight() -> Result<(), Box<dyn std::error::Error>> {
        let mut g = grid()?;
        g.integrate_points(&[point(5.05, 5.05, -3.0, Some(ClassId::BIO))])?;
        let m = g.cost_map();
        assert!(m.blocked[cell(&g, 5.95, 5.05)?], "within the 1 m clearance");
        let soft = cell(&g, 6.55, 5.05)?;
        assert!(!m.blocked[soft]);
        assert!(
            (m.bio_weight[soft] - 0.5).abs() < 0.06,
            "{}",
            m.bio_weight[soft]
        );
        assert_eq!(m.bio_weight[cell(&g, 7.5, 5.05)?], 0.0);
        Ok(())
    }

    #[test]
    fn err_loc_grows_away_from_the_trajectory() -> Result<(), Box<dyn std::error::Error>> {
        let mut g = grid()?;
        let mut cov = Matrix6::zeros();
        cov[(0, 0)] = 0.04;
        cov[(1, 1)] = 0.01;
        let pose = PoseWithCovariance::new(
            Timestamp::new(0.0)?,
            Isometry3::translation(2.05, 2.05, -3.0),
            cov,
        )?;
        g.integrate(&MapObservation::Pose(pose))?;
        assert!((g.err_loc_at(20, 20) - 0.2).abs() < 1e-6);
        assert!((g.err_loc_at(40, 20) - (0.2 + 0.05 * 2.0)).abs() < 1e-5);
        assert_eq!(
            g.err_loc_at(99, 99),
            2.0f32.min(0.2 + 0.05 * (2.0f32 * 7.9f32.powi(2)).sqrt())
        );
        Ok(())
    }

    #[test]
    fn nan_points_are_rejected_and_state_untouched() -> Result<(), Box<dyn std::error::Error>> {
        let mut g = grid()?;
        let before = g.clone();
        let r = g.integrate(&MapObservation::MapPoints(vec![
            point(1.0, 1.0, -3.0, None),
            point(f64::NAN, 1.0, 0.0, None),
        ]));
        assert_eq!(
            r.map_err(|e| e.kind).err(),
            Some(StageErrorKind::InvalidInput)
        );
        assert_eq!(g, before);
        Ok(())
    }

    proptest! {
        #[test]
        fn point_order_does_not_matter(
            pts in prop::collection::vec((0.0f64..10.0, 0.0f64..10.0, -6.0f64..0.0, 0u16..4), 1..80),
            seed in any::<u64>(),
        ) {
            let labelled: Vec<SemanticWorldPoint> = pts.iter()
                .map(|&(x, y, z, c)| point(x, y, z, (c < 3).then_some(ClassId(c))))
                .collect();
            let mut shuffled = labelled.clone();
            let mut state = seed;
            for i in (1..shuffled.len()).rev() {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                shuffled.swap(i, (state >> 33) as usize % (i + 1));
            }
            let (mut a, mut b) = (grid().map_err(|e| TestCaseError::fail(e.to_string()))?, grid().map_err(|e| TestCaseError::fail(e.to_string()))?);
            a.integrate_points(&labelled).map_err(|e| TestCaseError::fail(e.to_string()))?;
            b.integrate_points(&shuffled).map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!(a.cost_map(), b.cost_map());
            prop_assert_eq!(a.targets(), b.targets());
        }

        #[test]
        fn a_snapshot_replaces_the_previous_one(
            old in prop::collection::vec((0.0f64..10.0, 0.0f64..10.0, -6.0f64..0.0, 0u16..4), 0..60),
            new in prop::collection::vec((0.0f64..10.0, 0.0f64..10.0, -6.0f64..0.0, 0u16..4), 0..60),
            base in prop::collection::vec((0.0f64..10.0, 0.0f64..10.0, -6.0f64..0.0, 0u16..4), 0..20),
        ) {
            let pts = |v: &[(f64, f64, f64, u16)]| -> Vec<SemanticWorldPoint> {
                v.iter().map(|&(x, y, z, c)| point(x, y, z, (c < 2).then_some(ClassId(c)))).collect()
            };
            let fail = |e: GridError| TestCaseError::fail(e.to_string());
            let (mut replaced, mut fresh) = (grid().map_err(fail)?, grid().map_err(fail)?);
            replaced.integrate_points(&pts(&base)).map_err(fail)?;
            replaced.replace_snapshot(&pts(&old)).map_err(fail)?;
            replaced.replace_snapshot(&pts(&new)).map_err(fail)?;
            fresh.integrate_points(&pts(&base)).map_err(fail)?;
            fresh.replace_snapshot(&pts(&new)).map_err(fail)?;
            // Priorities are maxima and may remember the old snapshot; the planner's view and
            // the classes may not.
            prop_assert_eq!(replaced.cost_map().blocked, fresh.cost_map().blocked);
            prop_assert_eq!(&replaced.class_counts, &fresh.class_counts);
            prop_assert_eq!(&replaced.observations, &fresh.observations);
        }
    }
}
