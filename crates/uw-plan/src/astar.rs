use std::cmp::Reverse;

use radix_heap::RadixHeapMap;

use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use uw_core::{CostMap, Planner, Route, StageError, StageErrorKind};

use crate::smooth::smooth_path;

/// Errors of the planner.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("{which} ({x:.2}, {y:.2}) m is outside the grid")]
    OutsideGrid { which: &'static str, x: f64, y: f64 },
    #[error("{which} cell ({col}, {row}) is blocked")]
    Blocked {
        which: &'static str,
        col: usize,
        row: usize,
    },
    #[error("no path after expanding {expanded} nodes")]
    NoPath { expanded: usize },
    #[error("invalid cost map: {0}")]
    Map(String),
    #[error("invalid planner configuration: {0}")]
    Config(String),
    /// A leg planner given to [`crate::plan_mission_with`] failed.
    #[error("leg to target {target}: {message}")]
    Leg { target: usize, message: String },
}

impl From<PlanError> for StageError {
    fn from(e: PlanError) -> Self {
        let kind = match e {
            PlanError::OutsideGrid { .. } | PlanError::Blocked { .. } | PlanError::Map(_) => {
                StageErrorKind::InvalidInput
            }
            PlanError::NoPath { .. } | PlanError::Leg { .. } => StageErrorKind::Unavailable,
            PlanError::Config(_) => StageErrorKind::Fatal,
        };
        StageError::new("plan", kind, e)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Heuristic {
    Euclidean,
    /// Exact distance on an empty 8-connected grid; admissible and tighter than Euclidean.
    Octile,
    /// Not admissible on an 8-connected grid (see the crate docs).
    Manhattan,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// `f = g + h`, shortest path.
    Plain,
    /// The paper's cost over (cell, heading) states.
    Semantic,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlannerConfig {
    pub mode: Mode,
    pub heuristic: Heuristic,
    /// Weight of `err_loc` (metres) per cell entered; the paper's 0.3.
    pub w_err_loc: f64,
    /// Weight of `bio_weight` per cell entered; the paper's 0.2.
    pub w_bio: f64,
    /// Weight of `1 - cos(turn)` per move; the paper's 0.1.
    pub w_smooth: f64,
    /// Shortcut and B-spline the cell path.
    pub smoothing: bool,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Semantic,
            heuristic: Heuristic::Euclidean,
            w_err_loc: 0.3,
            w_bio: 0.2,
            w_smooth: 0.1,
            smoothing: true,
        }
    }
}

/// A path through cell centres from start to goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GridPath {
    /// `(col, row)` from start to goal.
    pub cells: Vec<(usize, usize)>,
    /// Search cost (cells plus weighted semantic terms).
    pub cost: f64,
    /// Geometric length in cells.
    pub length_cells: f64,
    pub expanded: usize,
}

/// The radix-heap key of `f >= 0`: its bits, which order like the value for non-negative
/// floats, raised to the key last popped. With a consistent heuristic that changes nothing but
/// the last-ulp rounding of `g + h`; with Manhattan (inconsistent) it keeps the queue monotone,
/// and the search stays complete but, as documented, not optimal.
fn f_key(f: f64, top: u64) -> u64 {
    f.to_bits().max(top)
}

const NO_HEADING: usize = 8;
const NONE: u32 = u32::MAX;

/// Per-state search record, kept together so one cache line serves a lookup.
#[derive(Debug, Clone, Copy)]
struct Slot {
    g: f64,
    parent: u32,
    /// `2 * generation` when opened in this search, `+ 1` once closed; older values mean
    /// "not seen", so a new search needs no clearing.
    tag: u32,
}

/// A* over a cost map; keeps its search buffers between calls (generation-tagged, so a new
/// search does not clear them).
#[derive(Debug, Default)]
pub struct AStarPlanner {
    pub config: PlannerConfig,
    slots: Vec<Slot>,
    generation: u32,
    /// Open states keyed by f. A* with a consistent heuristic pops f in non-decreasing order,
    /// which is what a radix heap needs; equal keys pop last-in first, i.e. deeper first.
    open: RadixHeapMap<Reverse<u64>, u32>,
}

impl AStarPlanner {
    pub fn new(config: PlannerConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    fn check_config(&self) -> Result<(), PlanError> {
        let c = &self.config;
        for (name, w) in [
            ("w_err_loc", c.w_err_loc),
            ("w_bio", c.w_bio),
            ("w_smooth", c.w_smooth),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return Err(PlanError::Config(format!(
                    "{name} must be finite and >= 0, got {w}"
                )));
            }
        }
        Ok(())
    }

    /// The cell of a world point, checked to be inside and free.
    pub fn cell_for(
        map: &CostMap,
        which: &'static str,
        p: &Point2<f64>,
    ) -> Result<(usize, usize), PlanError> {
        let (col, row) = map.geometry.cell_of(p).ok_or(PlanError::OutsideGrid {
            which,
            x: p.x,
            y: p.y,
        })?;
        if map.blocked[map.geometry.index(col, row)] {
            return Err(PlanError::Blocked { which, col, row });
        }
        Ok((col, row))
    }

    /// Searches from `start` to `goal` cells.
    pub fn search(
        &mut self,
        map: &CostMap,
        start: (usize, usize),
        goal: (usize, usize),
    ) -> Result<GridPath, PlanError> {
        self.check_config()?;
        map.validate().map_err(|e| PlanError::Map(e.to_string()))?;
        let geo = map.geometry;
        let (w, h) = (geo.width, geo.height);
        for (which, (col, row)) in [("start", start), ("goal", goal)] {
            if col >= w || row >= h {
                return Err(PlanError::OutsideGrid {
                    which,
                    x: col as f64,
                    y: row as f64,
                });
            }
            if map.blocked[geo.index(col, row)] {
                return Err(PlanError::Blocked { which, col, row });
            }
        }
        let semantic = self.config.mode == Mode::Semantic;
        let stride = if semantic { NO_HEADING + 1 } else { 1 };
        let states = geo
            .len()
            .checked_mul(stride)
            .filter(|n| *n < NONE as usize)
            .ok_or_else(|| {
                PlanError::Map(format!("{} cells are too many for one search", geo.len()))
            })?;
        if self.slots.len() < states {
            self.slots.resize(
                states,
                Slot {
                    g: f64::INFINITY,
                    parent: NONE,
                    tag: 0,
                },
            );
        }
        self.generation += 1;
        if self.generation >= u32::MAX / 2 {
            // Tags would wrap: clear once every 2 billion searches.
            self.slots.iter_mut().for_each(|s| s.tag = 0);
            self.generation = 1;
        }
        let (open_tag, closed_tag) = (2 * self.generation, 2 * self.generation + 1);
        let heuristic = self.config.heuristic;
        let (gx, gy) = (goal.0 as f64, goal.1 as f64);
        let h_of = |col: usize, row: usize| {
            let (dx, dy) = ((col as f64 - gx).abs(), (row as f64 - gy).abs());
            match heuristic {
                Heuristic::Euclidean => (dx * dx + dy * dy).sqrt(),
                Heuristic::Octile => dx.max(dy) + (std::f64::consts::SQRT_2 - 1.0) * dx.min(dy),
                Heuristic::Manhattan => dx + dy,
            }
        };
        let (w_err, w_bio, w_smooth) = (
            self.config.w_err_loc,
            self.config.w_bio,
            self.config.w_smooth,
        );
        // 1 - cos(turn) for heading differences 0..=4 (multiples of 45 degrees).
        // Dominance: heading states of one cell differ only in the turn cost of their next
        // move. A state at heading b is matched, continuation by continuation, by a state at
        // heading a of the same cell whose g is lower by at least
        // max over next moves d of w_smooth (turn(a, d) - turn(b, d)); that bound depends only
        // on the angle between a and b (index: multiples of 45 degrees).
        let turn_cost: [f64; 5] =
            std::array::from_fn(|k| 1.0 - (k as f64 * std::f64::consts::FRAC_PI_4).cos());
        let turn = |a: usize, b: usize| {
            let diff = (a + 8 - b) % 8;
            turn_cost[diff.min(8 - diff)]
        };
        let dominance: [f64; 5] = std::array::from_fn(|k| {
            (0..8)
                .map(|d| w_smooth * (turn(0, d) - turn(k, d)))
                .fold(0.0, f64::max)
        });
        let start_state =
            geo.index(start.0, start.1) * stride + if semantic { NO_HEADING } else { 0 };
        self.open.clear();
        self.slots[start_state] = Slot {
            g: 0.0,
            parent: NONE,
            tag: open_tag,
        };
        // Cast: states < u32::MAX, checked above.
        self.open.push(
            Reverse(f_key(h_of(start.0, start.1), 0)),
            start_state as u32,
        );
        let mut expanded = 0usize;
        let goal_index = geo.index(goal.0, goal.1);
        let blocked = &map.blocked;
        while let Some((Reverse(top), state)) = self.open.pop() {
            let s = state as usize;
            let slot = &mut self.slots[s];
            // A state pushed again with a lower g pops before its older entry (same h): the
            // older one finds it closed.
            if slot.tag == closed_tag {
                continue;
            }
            let g = slot.g;
            let cell = s / stride;
            let heading_in = s % stride;
            // Dominated by an expanded heading state of its cell (see below): its every
            // continuation is already matched.
            if semantic && heading_in != NO_HEADING {
                let base = cell * stride;
                let dominated = (0..NO_HEADING).any(|other| {
                    let o = &self.slots[base + other];
                    let diff = (other + 8 - heading_in) % 8;
                    other != heading_in
                        && o.tag == closed_tag
                        && g - o.g >= dominance[diff.min(8 - diff)]
                });
                if dominated {
                    self.slots[s].tag = closed_tag;
                    continue;
                }
            }
            self.slots[s].tag = closed_tag;
            expanded += 1;
            if cell == goal_index {
                return Ok(self.reconstruct(s, stride, w, g, expanded));
            }
            let (col, row) = ((cell % w) as i64, (cell / w) as i64);
            for (dir, &(dx, dy)) in uw_core::NEIGHBOURS_8.iter().enumerate() {
                let (nc, nr) = (col + dx, row + dy);
                if nc < 0 || nr < 0 || nc >= w as i64 || nr >= h as i64 {
                    continue;
                }
                // Casts: inside the grid.
                let next = nr as usize * w + nc as usize;
                if blocked[next] {
                    continue;
                }
                let diagonal = dx != 0 && dy != 0;
                if diagonal
                    && (blocked[row as usize * w + nc as usize]
                        || blocked[nr as usize * w + col as usize])
                {
                    continue;
                }
                let mut step = if diagonal {
                    std::f64::consts::SQRT_2
                } else {
                    1.0
                };
                if semantic {
                    step += w_err * f64::from(map.err_loc_m[next])
                        + w_bio * f64::from(map.bio_weight[next]);
                    if heading_in != NO_HEADING {
                        step += w_smooth * turn(dir, heading_in);
                    }
                }
                let next_state = next * stride + if semantic { dir } else { 0 };
                let ng = g + step;
                // Skip a state that a reached heading state of the same cell dominates. Only
                // pushed states dominate, and pushed states are never dropped, so the chain of
                // dominating states always ends at one that is expanded: exact.
                if semantic {
                    let base = next * stride;
                    let dominated = (0..NO_HEADING).any(|other| {
                        let o = &self.slots[base + other];
                        let diff = (other + 8 - dir) % 8;
                        other != dir
                            && (o.tag == open_tag || o.tag == closed_tag)
                            && ng - o.g >= dominance[diff.min(8 - diff)]
                    });
                    if dominated {
                        continue;
                    }
                }
                let slot = &mut self.slots[next_state];
                let seen = slot.tag == open_tag || slot.tag == closed_tag;
                if !seen || (slot.tag == open_tag && ng < slot.g) {
                    *slot = Slot {
                        g: ng,
                        parent: state,
                        tag: open_tag,
                    };
                    let f = ng + h_of(nc as usize, nr as usize);
                    self.open.push(Reverse(f_key(f, top)), next_state as u32);
                }
            }
        }
        Err(PlanError::NoPath { expanded })
    }

    fn reconstruct(
        &self,
        goal_state: usize,
        stride: usize,
        width: usize,
        cost: f64,
        expanded: usize,
    ) -> GridPath {
        let mut cells = Vec::new();
        let mut s = goal_state as u32;
        while s != NONE {
            let cell = s as usize / stride;
            cells.push((cell % width, cell / width));
            s = self.slots[s as usize].parent;
        }
        cells.reverse();
        let length_cells = cells
            .windows(2)
            .map(|w| {
                if w[0].0 != w[1].0 && w[0].1 != w[1].1 {
                    std::f64::consts::SQRT_2
                } else {
                    1.0
                }
            })
            .sum();
        GridPath {
            cells,
            cost,
            length_cells,
            expanded,
        }
    }

    /// Searches between world points and returns the (optionally smoothed) route.
    pub fn plan_route(
        &mut self,
        map: &CostMap,
        start_m: Point2<f64>,
        goal_m: Point2<f64>,
    ) -> Result<Route, PlanError> {
        let start = Self::cell_for(map, "start", &start_m)?;
        let goal = Self::cell_for(map, "goal", &goal_m)?;
        let path = self.search(map, start, goal)?;
        let centres: Vec<Point2<f64>> = path
            .cells
            .iter()
            .map(|&(c, r)| map.geometry.center_of(c, r))
            .collect();
        let points = if self.config.smoothing {
            smooth_path(map, &centres)
        } else {
            centres
        };
        Ok(crate::smooth::route_from_points(points, path.expanded))
    }
}

impl Planner for AStarPlanner {
    fn plan(
        &mut self,
        map: &CostMap,
        start_m: Point2<f64>,
        goal_m: Point2<f64>,
    ) -> Result<Route, StageError> {
        Ok(self.plan_route(map, start_m, goal_m)?)
    }
}
