use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use std::sync::atomic::AtomicU64;

use uw_core::{CostMap, Planner, Route, StageError, StageErrorKind};

use crate::queue::BucketQueue;
use crate::smooth::smooth_path;

/// Errors of the planner.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// A start or goal point outside the grid.
    #[error("{which} ({x:.2}, {y:.2}) m is outside the grid")]
    OutsideGrid {
        /// `"start"` or `"goal"`.
        which: &'static str,
        /// World x, metres.
        x: f64,
        /// World y, metres.
        y: f64,
    },
    /// A start or goal given as a cell that the grid does not have.
    #[error("{which} cell ({col}, {row}) is outside the {width} x {height} cell grid")]
    CellOutsideGrid {
        /// `"start"` or `"goal"`.
        which: &'static str,
        /// The cell's column.
        col: usize,
        /// The cell's row.
        row: usize,
        /// Columns of the grid.
        width: usize,
        /// Rows of the grid.
        height: usize,
    },
    /// A start or goal in a blocked cell.
    #[error("{which} cell ({col}, {row}) is blocked")]
    Blocked {
        /// `"start"` or `"goal"`.
        which: &'static str,
        /// The cell's column.
        col: usize,
        /// The cell's row.
        row: usize,
    },
    /// The goal cannot be reached.
    #[error("no path after {expanded} expansions")]
    NoPath {
        /// States expanded before the search ran out.
        expanded: usize,
    },
    /// A cost map whose layers disagree with its geometry.
    #[error("invalid cost map: {0}")]
    Map(String),
    /// A setting out of range, named.
    #[error("invalid planner configuration: {0}")]
    Config(String),
    /// A leg planner given to [`crate::plan_mission_with`] failed.
    #[error("leg to target {target}: {message}")]
    Leg {
        /// Index of the target the leg led to.
        target: usize,
        /// The leg planner's error.
        message: String,
    },
}

impl From<PlanError> for StageError {
    fn from(e: PlanError) -> Self {
        let kind = match e {
            PlanError::OutsideGrid { .. }
            | PlanError::CellOutsideGrid { .. }
            | PlanError::Blocked { .. }
            | PlanError::Map(_) => StageErrorKind::InvalidInput,
            PlanError::NoPath { .. } | PlanError::Leg { .. } => StageErrorKind::Unavailable,
            PlanError::Config(_) => StageErrorKind::Fatal,
        };
        StageError::new("plan", kind, e)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
/// The search's distance estimate to the goal.
pub enum Heuristic {
    /// Straight-line distance; admissible.
    Euclidean,
    /// Exact distance on an empty 8-connected grid; admissible and tighter than Euclidean.
    Octile,
    /// Not admissible on an 8-connected grid (see the crate docs).
    Manhattan,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
/// What the search minimises.
pub enum Mode {
    /// `f = g + h`, shortest path.
    Plain,
    /// The paper's cost over (cell, heading) states.
    Semantic,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
/// Settings of [`AStarPlanner`]; the defaults are the paper's.
pub struct PlannerConfig {
    /// Plain shortest path or the paper's semantic cost.
    pub mode: Mode,
    /// The distance estimate.
    pub heuristic: Heuristic,
    /// Weight of `err_loc` (metres) per cell entered; the paper's 0.3.
    pub w_err_loc: f64,
    /// Weight of `bio_weight` per cell entered; the paper's 0.2.
    pub w_bio: f64,
    /// Weight of `1 - cos(turn)` per move; the paper's 0.1.
    pub w_smooth: f64,
    /// Weight of `1 - litter_density` per cell entered (the paper's litter-density term, its
    /// weight unstated there): water with little litter costs more, so routes between targets
    /// pass through litter-dense water, where the collector works. 0 (the default) leaves the
    /// cost as the paper's f and Table 3 as it was.
    pub w_litter: f64,
    /// Shortcut and B-spline the cell path.
    pub smoothing: bool,
    /// Grids with at least this many cells are searched from both ends at once, on two
    /// threads, where the machine has two cores (see the crate docs); smaller ones from the
    /// start only, where starting a thread would cost more than it saves. 0: always both
    /// ends; `usize::MAX`: never.
    pub parallel_min_cells: usize,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Semantic,
            heuristic: Heuristic::Euclidean,
            w_err_loc: 0.3,
            w_bio: 0.2,
            w_smooth: 0.1,
            w_litter: 0.0,
            smoothing: true,
            parallel_min_cells: 1 << 16,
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
    /// Expansions, re-expansions of a state found again cheaper included.
    pub expanded: usize,
}

/// States per cell in semantic mode: the 8 headings a cell is entered with.
const HEADING_STATES: usize = 8;
/// The start's heading: it was entered by no move, so its first move turns by nothing. The
/// start is not a state in the records (a 9th state per cell would cost 9 bytes each); the
/// queue carries it as [`START_STATE`].
pub(crate) const NO_HEADING: usize = 8;
/// The queue's value for the start.
pub(crate) const START_STATE: u32 = u32::MAX;

/// How a record keeps `g`: `f64` in plain mode; in semantic mode `f32` rounded up, which
/// halves the record (its size is what the search waits on). Records only prune: the queue
/// carries each entry's `g` in `f64`, and path costs are added up in `f64` from it.
pub(crate) trait StoredCost: Copy + std::fmt::Debug + Send + Sync {
    const INFINITY: Self;
    /// The least stored value at or above `g`: a record never claims a lower cost than was
    /// found, so a comparison against it never drops a cheaper state.
    fn store(g: f64) -> Self;
    fn load(self) -> f64;
}

impl StoredCost for f64 {
    const INFINITY: Self = f64::INFINITY;
    fn store(g: f64) -> Self {
        g
    }
    fn load(self) -> f64 {
        self
    }
}

impl StoredCost for f32 {
    const INFINITY: Self = f32::INFINITY;
    fn store(g: f64) -> Self {
        // Cast: rounds to nearest; then one step up where that fell below, without a branch (it
        // would be mispredicted half the time). Costs are finite and >= 0, where the next
        // float up is the next bit pattern.
        let near = g as f32;
        f32::from_bits(near.to_bits() + u32::from(f64::from(near) < g))
    }
    fn load(self) -> f64 {
        f64::from(self)
    }
}

/// How a record keeps, per state, the move that entered it and the parent's heading
/// ([`NO_HEADING`] for the start).
pub(crate) trait Links: Copy + std::fmt::Debug + Send + Sync {
    const NONE: Self;
    fn set(&mut self, state: usize, dir: usize, parent_heading: usize);
    /// `(dir, parent_heading)` of `state`.
    fn get(&self, state: usize) -> (usize, usize);
}

/// Plain mode's one state: the move in bits 0..3, the parent's heading (0 or [`NO_HEADING`])
/// in bits 3..7.
impl Links for u8 {
    const NONE: Self = 0;
    fn set(&mut self, _: usize, dir: usize, parent_heading: usize) {
        // Casts: dir < 8 and parent_heading <= 8 fit the bit fields.
        *self = dir as u8 | (parent_heading as u8) << 3;
    }
    fn get(&self, _: usize) -> (usize, usize) {
        (usize::from(*self & 7), usize::from(*self >> 3))
    }
}

/// Semantic mode's eight states: a heading state was entered by the move of its heading, so
/// only the parent's heading is kept, 4 bits per state.
impl Links for u32 {
    const NONE: Self = 0;
    fn set(&mut self, state: usize, _: usize, parent_heading: usize) {
        let shift = 4 * state;
        // Cast: parent_heading <= 8 fits 4 bits.
        *self = *self & !(0xf << shift) | (parent_heading as u32) << shift;
    }
    fn get(&self, state: usize) -> (usize, usize) {
        (state, (*self >> (4 * state) & 0xf) as usize)
    }
}

/// The search record of one cell and its `N` states (1 in plain mode, 8 in semantic mode), in
/// one place so that reaching a cell touches at most two cache lines.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CellRecord<const N: usize, G, L> {
    /// Bit `k`: state `k` was pushed.
    pub(crate) reached: u8,
    /// Bit `k`: state `k` was expanded, or dropped as dominated.
    pub(crate) closed: u8,
    /// Per state: the move that made it (an index into `NEIGHBOURS_8`) and the heading of the
    /// state it was made from, [`NO_HEADING`] for the start (see [`Links`]).
    pub(crate) link: L,
    /// Cost so far, per state (at or above the exact one); valid where `reached`.
    pub(crate) g: [G; N],
}

impl<const N: usize, G: StoredCost, L: Links> CellRecord<N, G, L> {
    const UNSEEN: Self = Self {
        reached: 0,
        closed: 0,
        link: L::NONE,
        g: [G::INFINITY; N],
    };
}

/// Iterates the set bits of `mask`.
pub(crate) fn bits(mask: u8) -> impl Iterator<Item = usize> {
    let mut mask = u32::from(mask);
    std::iter::from_fn(move || {
        (mask != 0).then(|| {
            let k = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            k
        })
    })
}

/// The buffers of one search direction, kept between searches. Aligned so that the two
/// directions' queues, which their threads update per push, share no cache line.
#[derive(Debug, Default)]
#[repr(align(128))]
pub(crate) struct Direction<const N: usize, G, L> {
    pub(crate) cells: Vec<CellRecord<N, G, L>>,
    /// Bit per cell: its record belongs to this search. Records are only valid where set, so a
    /// cell's first touch writes its record without reading it: a store that misses the cache
    /// does not stall the search the way a load does, and these bits (1/8 byte per cell) stay
    /// in L2.
    pub(crate) touched: Vec<u64>,
    pub(crate) open: BucketQueue,
    /// Both-ends search only: per cell, this direction's cheapest expanded state, where the
    /// other direction looks for meetings (`bidir.rs`).
    pub(crate) published: Vec<AtomicU64>,
}

impl<const N: usize, G: StoredCost, L: Links> Direction<N, G, L> {
    /// Sizes the buffers for `cells` cells and forgets the last search (only the `touched` bits
    /// are cleared).
    fn prepare(&mut self, cells: usize, both_ends: bool) {
        if self.cells.len() < cells {
            self.cells.resize(cells, CellRecord::UNSEEN);
        }
        self.touched.clear();
        self.touched.resize(cells.div_ceil(64), 0);
        if both_ends && self.published.len() < cells {
            self.published.resize_with(cells, AtomicU64::default);
        }
    }
}

/// A* over a cost map; keeps its search buffers between calls.
#[derive(Debug, Default)]
pub struct AStarPlanner {
    /// The settings it plans with.
    pub config: PlannerConfig,
    /// Forward and backward buffers per mode.
    plain: [Direction<1, f64, u8>; 2],
    heading: [Direction<HEADING_STATES, f32, u32>; 2],
    /// Per cell, bit `k`: the move `NEIGHBOURS_8[k]` stays inside, enters a free cell and cuts
    /// no corner. One byte read per expansion replaces eight unpredictable branches.
    moves: Vec<u8>,
    /// Scratch for [`allowed_moves`]: the free mask with a blocked border.
    padded: Vec<u8>,
    /// Tags this search's entries in `published`, so they need no clearing.
    epoch: u64,
}

/// The search's lower bound on the cost from a cell to the goal.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LowerBound {
    heuristic: Heuristic,
    goal: (f64, f64),
    /// A lower bound on the semantic cost of entering any free cell: every move adds at least
    /// this, and a path needs at least the Chebyshev distance in moves.
    per_move: f64,
}

impl LowerBound {
    pub(crate) fn at(&self, col: usize, row: usize) -> f64 {
        let (dx, dy) = (
            (col as f64 - self.goal.0).abs(),
            (row as f64 - self.goal.1).abs(),
        );
        let distance = match self.heuristic {
            Heuristic::Euclidean => (dx * dx + dy * dy).sqrt(),
            Heuristic::Octile => dx.max(dy) + (std::f64::consts::SQRT_2 - 1.0) * dx.min(dy),
            Heuristic::Manhattan => dx + dy,
        };
        distance + self.per_move * dx.max(dy)
    }
}

/// The semantic cost of entering a cell, without the step length and the turn. Read from the
/// map where the search needs it: as fast as a table filled per search, without its 8 bytes
/// per cell.
#[derive(Debug, Clone, Copy)]
pub(crate) struct EntryCost<'m> {
    err_loc_m: &'m [f32],
    bio_weight: &'m [f32],
    litter_density: &'m [f32],
    w_err_loc: f64,
    w_bio: f64,
    w_litter: f64,
}

impl EntryCost<'_> {
    pub(crate) fn at(&self, i: usize) -> f64 {
        let paper = self.w_err_loc * f64::from(self.err_loc_m[i])
            + self.w_bio * f64::from(self.bio_weight[i]);
        // Without a litter weight the sum is the paper's, to the bit.
        if self.w_litter == 0.0 {
            paper
        } else {
            paper + self.w_litter * (1.0 - f64::from(self.litter_density[i]))
        }
    }
}

/// What one search reads besides its buffers; cell indices are row-major.
#[derive(Debug)]
pub(crate) struct Problem<'a> {
    pub(crate) width: usize,
    pub(crate) start: usize,
    pub(crate) goal: usize,
    /// Lower bounds on the cost to the goal (forward) and from the start (backward).
    pub(crate) to_goal: LowerBound,
    pub(crate) to_start: LowerBound,
    pub(crate) tables: MoveTables,
    pub(crate) entry_cost: EntryCost<'a>,
    /// [`allowed_moves`]'s mask.
    pub(crate) moves: &'a [u8],
}

impl AStarPlanner {
    /// A planner with `config`; buffers grow on the first search.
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
            ("w_litter", c.w_litter),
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

    fn entry_cost<'m>(&self, map: &'m CostMap) -> EntryCost<'m> {
        EntryCost {
            err_loc_m: &map.err_loc_m,
            bio_weight: &map.bio_weight,
            litter_density: &map.litter_density,
            w_err_loc: self.config.w_err_loc,
            w_bio: self.config.w_bio,
            w_litter: self.config.w_litter,
        }
    }

    /// A lower bound on the semantic cost of entering a free cell (0 in plain mode): the
    /// weighted least `err_loc` plus the weighted least `bio_weight` over free cells, plus, with
    /// a litter weight, the weighted least `1 - litter_density`. `f32` minima, exact and quick
    /// to take, where the least sum would cost a pass in `f64`.
    /// The same pass refuses a free cell whose value is negative or not finite (naming it),
    /// which would break the heuristic's bound and the search's cost order.
    fn least_entry_cost(&self, map: &CostMap) -> Result<f64, PlanError> {
        if self.config.mode != Mode::Semantic {
            return Ok(0.0);
        }
        let valid = |v: f32| v.is_finite() && v >= 0.0;
        let least = |name: &str, values: &[f32]| {
            let (least, all_valid) = least_free(values, &map.blocked);
            if !all_valid {
                let i = values
                    .iter()
                    .zip(&map.blocked)
                    .position(|(&v, &b)| !b && !valid(v))
                    .unwrap_or_default();
                let (col, row) = (i % map.geometry.width, i / map.geometry.width);
                return Err(PlanError::Map(format!(
                    "{name} of free cell ({col}, {row}) is {}; it must be finite and >= 0",
                    values[i]
                )));
            }
            Ok(if least.is_finite() {
                f64::from(least)
            } else {
                0.0
            })
        };
        let semantic = self.config.w_err_loc * least("err_loc_m", &map.err_loc_m)?
            + self.config.w_bio * least("bio_weight", &map.bio_weight)?;
        if self.config.w_litter == 0.0 {
            return Ok(semantic);
        }
        let mut densest = 0.0f32;
        for (i, (&v, &blocked)) in map.litter_density.iter().zip(&map.blocked).enumerate() {
            if blocked {
                continue;
            }
            if !(0.0..=1.0).contains(&v) {
                let (col, row) = (i % map.geometry.width, i / map.geometry.width);
                return Err(PlanError::Map(format!(
                    "litter_density of free cell ({col}, {row}) is {v}; it must be in [0, 1]"
                )));
            }
            densest = densest.max(v);
        }
        Ok(semantic + self.config.w_litter * (1.0 - f64::from(densest)))
    }

    fn lower_bound(&self, goal: (usize, usize), least_entry_cost: f64) -> LowerBound {
        LowerBound {
            heuristic: self.config.heuristic,
            goal: (goal.0 as f64, goal.1 as f64),
            per_move: least_entry_cost,
        }
    }

    /// The heuristic the search uses from `from` to `goal`: the configured distance plus, in
    /// semantic mode, a lower bound on the per-cell semantic cost times the least number of moves
    /// (Chebyshev distance). Both parts are lower bounds and change by at most one move's
    /// cost per move, so the sum stays consistent (except with Manhattan).
    /// A map that [`Self::search`] refuses gets the distance alone.
    pub fn heuristic_cost(&self, map: &CostMap, from: (usize, usize), goal: (usize, usize)) -> f64 {
        self.lower_bound(goal, self.least_entry_cost(map).unwrap_or(0.0))
            .at(from.0, from.1)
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
        let geometry = map.geometry;
        for (which, (col, row)) in [("start", start), ("goal", goal)] {
            if col >= geometry.width || row >= geometry.height {
                return Err(PlanError::CellOutsideGrid {
                    which,
                    col,
                    row,
                    width: geometry.width,
                    height: geometry.height,
                });
            }
            if map.blocked[geometry.index(col, row)] {
                return Err(PlanError::Blocked { which, col, row });
            }
        }
        let semantic = self.config.mode == Mode::Semantic;
        let stride = if semantic { HEADING_STATES } else { 1 };
        geometry
            .len()
            .checked_mul(stride)
            .filter(|n| *n < u32::MAX as usize)
            .ok_or_else(|| {
                PlanError::Map(format!(
                    "{} cells are too many for one search",
                    geometry.len()
                ))
            })?;
        let least = self.least_entry_cost(map)?;
        let (start_cell, goal_cell) = (
            geometry.index(start.0, start.1),
            geometry.index(goal.0, goal.1),
        );
        if start_cell == goal_cell {
            return Ok(GridPath {
                cells: vec![start],
                cost: 0.0,
                length_cells: 0.0,
                expanded: 0,
            });
        }
        let both_ends =
            geometry.len() >= self.config.parallel_min_cells && crate::bidir::two_cores();
        if both_ends {
            self.next_epoch();
        }
        allowed_moves(map, &mut self.padded, &mut self.moves);
        let problem = Problem {
            width: geometry.width,
            start: start_cell,
            goal: goal_cell,
            to_goal: self.lower_bound(goal, least),
            to_start: self.lower_bound(start, least),
            tables: MoveTables::new(geometry.width, self.config.w_smooth),
            entry_cost: self.entry_cost(map),
            moves: &self.moves,
        };
        if semantic {
            search_in(&problem, &mut self.heading, both_ends, self.epoch)
        } else {
            search_in(&problem, &mut self.plain, both_ends, self.epoch)
        }
    }

    /// A new tag for `published` entries; after 2^28 searches the arrays are cleared and the
    /// count starts again (an entry keeps 28 bits of it).
    fn next_epoch(&mut self) {
        self.epoch += 1;
        if self.epoch >= crate::bidir::EPOCHS {
            for p in self.plain.iter_mut().map(|d| &mut d.published) {
                p.clear();
            }
            for p in self.heading.iter_mut().map(|d| &mut d.published) {
                p.clear();
            }
            self.epoch = 1;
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

/// What the search reads per move, tabled once per search.
#[derive(Debug)]
pub(crate) struct MoveTables {
    /// Index offset of each move in `NEIGHBOURS_8`.
    pub(crate) offset: [i64; 8],
    /// 1 or √2 cells.
    pub(crate) step_length: [f64; 8],
    /// Per (heading in, move): `w_smooth (1 − cos turn)`; the row [`NO_HEADING`] (the start)
    /// is 0.
    pub(crate) turn: [[f64; 8]; NO_HEADING + 1],
    /// Per pair of headings `(a, b)`: how much lower `g` at heading `a` must be than at `b`
    /// in the same cell for `a` to dominate `b`. Heading states of one cell differ only in the
    /// turn cost of their next move, so `b` is matched, continuation by continuation, by `a`
    /// when `g(b) − g(a) ≥ max_d w_smooth (turn(a, d) − turn(b, d))`: a bound that depends only
    /// on the angle between `a` and `b`.
    pub(crate) dominates: [[f64; 8]; 8],
}

impl MoveTables {
    fn new(width: usize, w_smooth: f64) -> Self {
        // 1 - cos(turn) for heading differences 0..=4 (multiples of 45 degrees).
        let turn_cost: [f64; 5] =
            std::array::from_fn(|k| 1.0 - (k as f64 * std::f64::consts::FRAC_PI_4).cos());
        let angle = |a: usize, b: usize| {
            let diff = (a + 8 - b) % 8;
            diff.min(8 - diff)
        };
        let margin: [f64; 5] = std::array::from_fn(|k| {
            (0..8)
                .map(|d| w_smooth * (turn_cost[angle(0, d)] - turn_cost[angle(k, d)]))
                .fold(0.0, f64::max)
        });
        Self {
            // Casts: a grid's width is far below i64::MAX (the caller checks the state count).
            offset: std::array::from_fn(|d| {
                let (dx, dy) = uw_core::NEIGHBOURS_8[d];
                dy * width as i64 + dx
            }),
            step_length: std::array::from_fn(|d| {
                let (dx, dy) = uw_core::NEIGHBOURS_8[d];
                if dx != 0 && dy != 0 {
                    std::f64::consts::SQRT_2
                } else {
                    1.0
                }
            }),
            turn: std::array::from_fn(|a| {
                std::array::from_fn(|d| {
                    if a == NO_HEADING {
                        0.0
                    } else {
                        w_smooth * turn_cost[angle(d, a)]
                    }
                })
            }),
            dominates: std::array::from_fn(|a| std::array::from_fn(|b| margin[angle(a, b)])),
        }
    }
}

/// A search, from the start or (both ends) from the goal.
fn search_in<const N: usize, G: StoredCost, L: Links>(
    problem: &Problem<'_>,
    dirs: &mut [Direction<N, G, L>; 2],
    both_ends: bool,
    epoch: u64,
) -> Result<GridPath, PlanError> {
    let cells = problem.moves.len();
    let [forward, backward] = dirs;
    forward.prepare(cells, both_ends);
    if both_ends {
        backward.prepare(cells, true);
        return crate::bidir::search(problem, forward, backward, epoch);
    }
    let mut side = Side::new(
        problem,
        &mut forward.cells,
        &mut forward.touched,
        &mut forward.open,
        false,
    );
    side.begin();
    // The least cost of a goal state reached so far, and that state. The queue pops in bucket
    // order only, so the search ends once the current bucket's lower edge reaches this cost
    // (every state left has f at least that), not when a goal state is first popped.
    let mut best_goal: Option<(f64, usize)> = None;
    let goal = problem.goal;
    while let Some(e) = side.pop() {
        if best_goal.is_some_and(|(cost, _)| e.floor >= cost) {
            break;
        }
        side.expanded += 1;
        if e.cell == goal {
            // Paths on from the goal come back to it dearer.
            continue;
        }
        side.expand(&e, |next, ng, state| {
            if next == goal && best_goal.is_none_or(|(cost, _)| ng < cost) {
                best_goal = Some((ng, state));
            }
        });
    }
    match best_goal {
        Some((cost, state)) => Ok(grid_path(
            trace_to_start(side.cells, state, problem),
            cost,
            side.expanded,
            problem.width,
        )),
        None => Err(PlanError::NoPath {
            expanded: side.expanded,
        }),
    }
}

/// One direction of a search over its buffers. Forward states are (cell, heading it was
/// entered with), their `g` the cost from the start. Backward states are (cell, heading of the
/// next move), their `g` the cost from there to the goal. Plain mode has one state per cell.
pub(crate) struct Side<'s, const N: usize, G, L> {
    pub(crate) cells: &'s mut [CellRecord<N, G, L>],
    pub(crate) touched: &'s mut [u64],
    open: &'s mut BucketQueue,
    problem: &'s Problem<'s>,
    /// Where this direction starts and what it heads for.
    pub(crate) from: usize,
    pub(crate) to: usize,
    bound: LowerBound,
    backward: bool,
    pub(crate) expanded: usize,
}

/// A state taken off the open list to expand.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Expansion {
    /// The lower edge of its bucket: no key left in the queue is below it.
    pub(crate) floor: f64,
    pub(crate) cell: usize,
    /// Its heading, [`NO_HEADING`] for the start.
    pub(crate) heading: usize,
    pub(crate) g: f64,
    /// The states of its cell expanded before it (all, for the start).
    pub(crate) closed_before: u8,
}

impl<'s, const N: usize, G: StoredCost, L: Links> Side<'s, N, G, L> {
    const SEMANTIC: bool = N > 1;

    /// A direction from the start, or from the goal (`backward`).
    pub(crate) fn new(
        problem: &'s Problem<'s>,
        cells: &'s mut [CellRecord<N, G, L>],
        touched: &'s mut [u64],
        open: &'s mut BucketQueue,
        backward: bool,
    ) -> Self {
        Self {
            cells,
            touched,
            open,
            problem,
            from: if backward {
                problem.goal
            } else {
                problem.start
            },
            to: if backward {
                problem.start
            } else {
                problem.goal
            },
            bound: if backward {
                problem.to_start
            } else {
                problem.to_goal
            },
            backward,
            expanded: 0,
        }
    }

    /// The other direction's heuristic at `cell`: a lower bound on the cost between this
    /// direction's start and `cell`.
    pub(crate) fn bound_from_start(&self, cell: usize) -> f64 {
        let width = self.problem.width;
        let bound = if self.backward {
            self.problem.to_goal
        } else {
            self.problem.to_start
        };
        bound.at(cell % width, cell / width)
    }

    /// Whether no state of `e`'s cell was expanded cheaper (asked only by the both-ends search,
    /// so the one-way search does not pay for it).
    pub(crate) fn cheapest(&self, e: &Expansion) -> bool {
        let record = &self.cells[e.cell];
        bits(e.closed_before).all(|other| e.g < record.g[other].load())
    }

    /// Seeds the queue with the starting cell, reached at no cost in every state and closed:
    /// nothing re-enters it.
    pub(crate) fn begin(&mut self) {
        let from = self.from;
        let record = &mut self.cells[from];
        self.touched[from / 64] |= 1 << (from % 64);
        (record.reached, record.closed, record.g) = (u8::MAX, u8::MAX, [G::store(0.0); N]);
        self.open.clear();
        let h = self
            .bound
            .at(from % self.problem.width, from / self.problem.width);
        self.open.push(h, 0.0, START_STATE);
    }

    /// The next state to expand, closing it; stale, closed and dominated entries are skipped.
    pub(crate) fn pop(&mut self) -> Option<Expansion> {
        let dominates = &self.problem.tables.dominates;
        while let Some(popped) = self.open.pop() {
            if popped.value == START_STATE {
                return Some(Expansion {
                    floor: popped.floor,
                    cell: self.from,
                    heading: NO_HEADING,
                    g: 0.0,
                    closed_before: 0,
                });
            }
            let s = popped.value as usize;
            let (cell, heading) = (s / N, s % N);
            let bit = 1u8 << heading;
            let record = &mut self.cells[cell];
            let g = popped.g;
            // Stale: pushed again since with a lower g, that entry expands it. Closed: expanded
            // with this g already (a lower g reopens it).
            if g > record.g[heading].load() || record.closed & bit != 0 {
                continue;
            }
            let closed_before = record.closed;
            record.closed |= bit;
            // Dominated by an expanded heading state of its cell (see below): its every
            // continuation is already matched.
            if Self::SEMANTIC
                && bits(closed_before)
                    .any(|other| g - record.g[other].load() >= dominates[other][heading])
            {
                continue;
            }
            return Some(Expansion {
                floor: popped.floor,
                cell,
                heading,
                g,
                closed_before,
            });
        }
        None
    }

    /// Pushes the successors of `e` (backward: its predecessors); `pushed(cell, g, state)`
    /// sees each push.
    pub(crate) fn expand(&mut self, e: &Expansion, mut pushed: impl FnMut(usize, f64, usize)) {
        let MoveTables {
            offset,
            step_length,
            turn,
            dominates,
        } = &self.problem.tables;
        let entry_cost = &self.problem.entry_cost;
        let width = self.problem.width;
        // One division per expansion, for the heuristic's coordinates.
        let (col, row) = (e.cell % width, e.cell / width);
        // Backward, every state made enters this cell next.
        let entry_here = if Self::SEMANTIC && self.backward {
            entry_cost.at(e.cell)
        } else {
            0.0
        };
        let heading_in = e.heading;
        for dir in bits(self.problem.moves[e.cell]) {
            let (dx, dy) = uw_core::NEIGHBOURS_8[dir];
            // Casts: the mask keeps the move inside the grid.
            let next = (e.cell as i64 + offset[dir]) as usize;
            // Backward, the state made is the neighbour's, whose move is the reverse of `dir`
            // (moves are allowed both ways alike).
            let move_of_state = if self.backward { (dir + 4) % 8 } else { dir };
            let mut step = step_length[dir];
            let heading = if Self::SEMANTIC {
                step += if self.backward {
                    entry_here
                } else {
                    entry_cost.at(next)
                };
                // The turn table is symmetric: backward, the turn from the new state's move
                // into the expanded state's.
                step += turn[heading_in][move_of_state];
                move_of_state
            } else {
                0
            };
            let ng = e.g + step;
            let next_bit = 1u8 << heading;
            let record = &mut self.cells[next];
            let (word, touch) = (next / 64, 1u64 << (next % 64));
            if self.touched[word] & touch == 0 {
                self.touched[word] |= touch;
                // Written whole, not updated: the record is not read on first touch.
                (record.reached, record.closed, record.link) = (0, 0, L::NONE);
            } else if (record.reached & next_bit != 0 && ng >= record.g[heading].load())
                // Skip a state that a reached heading state of the same cell dominates. Only
                // pushed states dominate, and pushed states are never dropped, so the chain of
                // dominating states always ends at one that is expanded: exact.
                || (Self::SEMANTIC
                    && bits(record.reached & !next_bit)
                        .any(|other| ng - record.g[other].load() >= dominates[other][heading]))
            {
                continue;
            }
            record.reached |= next_bit;
            // Reopened if it was expanded with a higher g.
            record.closed &= !next_bit;
            record.g[heading] = G::store(ng);
            record.link.set(heading, move_of_state, heading_in);
            let state = next * N + heading;
            pushed(next, ng, state);
            // Casts: the mask keeps the move inside the grid.
            let h = self
                .bound
                .at((col as i64 + dx) as usize, (row as i64 + dy) as usize);
            // Cast: states < u32::MAX, checked by the caller.
            self.open.push(ng + h, ng, state as u32);
        }
    }
}

/// The least value over free cells (not finite where no cell is free), and whether every free
/// cell's value is finite and >= 0. On `f32` bit patterns the finite values >= 0 are exactly
/// those below +infinity's, ordered as the values are, so this is an integer min and max that
/// compile to vector code: a float fold with a branch per cell cost a tenth of the search's
/// instructions (cachegrind).
fn least_free(values: &[f32], blocked: &[bool]) -> (f32, bool) {
    let (mut least, mut most) = (u32::MAX, 0u32);
    for (&v, &b) in values.iter().zip(blocked) {
        // + 0.0 turns -0.0 (a valid 0) into +0.0.
        let bits = (v + 0.0).to_bits();
        let free = u32::from(!b).wrapping_neg();
        least = least.min(bits | !free);
        most = most.max(bits & free);
    }
    (f32::from_bits(least), most < f32::INFINITY.to_bits())
}

/// Fills `moves` with each cell's allowed moves (bit `k` for `NEIGHBOURS_8[k]`): inside the
/// grid, into a free cell, and for a diagonal both cells it passes between free. Row slices of a
/// padded copy keep it branch-free: a few instructions per cell (cachegrind).
pub(crate) fn allowed_moves(map: &CostMap, padded: &mut Vec<u8>, moves: &mut Vec<u8>) {
    let (w, h) = (map.geometry.width, map.geometry.height);
    let pw = w + 2;
    padded.clear();
    padded.resize(pw * (h + 2), 0);
    for (row, free) in map.blocked.chunks_exact(w).enumerate() {
        let line = &mut padded[(row + 1) * pw + 1..(row + 1) * pw + 1 + w];
        for (p, b) in line.iter_mut().zip(free) {
            *p = u8::from(!*b);
        }
    }
    moves.clear();
    moves.resize(w * h, 0);
    for (row, out) in moves.chunks_exact_mut(w).enumerate() {
        // Rows row - 1, row, row + 1 of the grid, each starting one column left of column 0.
        let below = &padded[row * pw..row * pw + pw];
        let here = &padded[(row + 1) * pw..(row + 1) * pw + pw];
        let above = &padded[(row + 2) * pw..(row + 2) * pw + pw];
        for (c, m) in out.iter_mut().enumerate() {
            let (e, n, west, s) = (here[c + 2], above[c + 1], here[c], below[c + 1]);
            *m = e
                | (above[c + 2] & e & n) << 1
                | n << 2
                | (above[c] & n & west) << 3
                | west << 4
                | (below[c] & west & s) << 5
                | s << 6
                | (below[c + 2] & s & e) << 7;
        }
    }
}

/// The cells from the start to the forward state `state`, by its parent links.
pub(crate) fn trace_to_start<const N: usize, G, L: Links>(
    cells: &[CellRecord<N, G, L>],
    state: usize,
    problem: &Problem<'_>,
) -> Vec<usize> {
    let mut path = Vec::new();
    let (mut cell, mut heading) = (state / N, state % N);
    loop {
        path.push(cell);
        let (dir, parent_heading) = cells[cell].link.get(heading);
        // Cast: the parent cell is inside the grid, it was expanded.
        let parent = (cell as i64 - problem.tables.offset[dir]) as usize;
        if parent_heading == NO_HEADING {
            path.push(parent);
            break;
        }
        (cell, heading) = (parent, if N == 1 { 0 } else { parent_heading });
    }
    path.reverse();
    path
}

/// A [`GridPath`] of row-major cell indices.
pub(crate) fn grid_path(path: Vec<usize>, cost: f64, expanded: usize, width: usize) -> GridPath {
    let cells: Vec<(usize, usize)> = path.iter().map(|&i| (i % width, i / width)).collect();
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;
    use uw_core::GridGeometry;

    impl AStarPlanner {
        /// Buckets `width` cells wide in every direction's queue.
        fn with_bucket_width(mut self, width: f64) -> Self {
            for open in self.plain.iter_mut().map(|d| &mut d.open) {
                *open = BucketQueue::with_width(width);
            }
            for open in self.heading.iter_mut().map(|d| &mut d.open) {
                *open = BucketQueue::with_width(width);
            }
            self
        }
    }

    /// A square grid of 10 cm cells at the origin.
    pub(crate) fn square(cells: usize) -> GridGeometry {
        GridGeometry {
            origin_m: Point2::origin(),
            resolution_m: 0.1,
            width: cells,
            height: cells,
        }
    }

    pub(crate) fn random_map() -> impl Strategy<Value = CostMap> {
        (
            prop::collection::vec(0.0f64..1.0, 40 * 40),
            prop::collection::vec(0.0f32..2.0, 40 * 40),
            prop::collection::vec(0.0f32..1.0, 40 * 40),
        )
            .prop_map(|(blocked, err, bio)| {
                let geometry = square(40);
                let mut m = CostMap::free(geometry);
                m.blocked = blocked.iter().map(|&u| u < 0.25).collect();
                m.err_loc_m = err;
                m.bio_weight = bio;
                let last = m.blocked.len() - 1;
                m.blocked[0] = false;
                m.blocked[last] = false;
                m
            })
    }

    #[test]
    fn semantic_mode_refuses_a_nan_or_negative_cost_layer() {
        let geometry = square(5);
        let mut m = CostMap::free(geometry);
        m.err_loc_m[geometry.index(3, 2)] = f32::NAN;
        let mut semantic = AStarPlanner::new(PlannerConfig::default());
        let nan = semantic.search(&m, (0, 0), (4, 4));
        assert!(
            matches!(&nan, Err(PlanError::Map(text)) if text.contains("err_loc_m of free cell (3, 2) is NaN")),
            "{nan:?}"
        );
        // Behind an obstacle it is never entered; plain mode reads no cost layer.
        m.blocked[geometry.index(3, 2)] = true;
        assert!(semantic.search(&m, (0, 0), (4, 4)).is_ok());
        m.blocked[geometry.index(3, 2)] = false;
        m.bio_weight[geometry.index(1, 1)] = -0.5;
        assert!(matches!(
            semantic.search(&m, (0, 0), (4, 4)),
            Err(PlanError::Map(_))
        ));
        let mut plain = AStarPlanner::new(PlannerConfig {
            mode: Mode::Plain,
            ..PlannerConfig::default()
        });
        assert!(plain.search(&m, (0, 0), (4, 4)).is_ok());
    }

    #[test]
    fn start_at_the_goal_is_a_one_cell_path() -> Result<(), PlanError> {
        let geometry = square(5);
        let m = CostMap::free(geometry);
        for mode in [Mode::Plain, Mode::Semantic] {
            let mut p = AStarPlanner::new(PlannerConfig {
                mode,
                ..PlannerConfig::default()
            });
            let path = p.search(&m, (2, 3), (2, 3))?;
            assert_eq!((path.cells, path.cost), (vec![(2, 3)], 0.0));
            // The next search from there is a fresh one: the start's record is not left behind.
            let path = p.search(&m, (2, 2), (2, 3))?;
            assert_eq!(path.cells, vec![(2, 2), (2, 3)]);
        }
        Ok(())
    }

    proptest! {
        /// Buckets 8 cells wide pop most states out of order, so states are expanded before
        /// their best `g` is known and reopened later; the result must still be the optimum
        /// that the fine buckets give (which `tests/planning.rs` checks against Dijkstra),
        /// searching from the start or from both ends. Semantic records keep `g` in `f32`, so
        /// two paths into a state whose costs differ by less than its rounding may be taken in
        /// either order: equal to 1e-6 relative.
        #[test]
        fn out_of_order_pops_still_give_the_optimum(
            m in random_map(),
            mode in prop_oneof![Just(Mode::Plain), Just(Mode::Semantic)],
            w_smooth in 0.0f64..1.0,
            both_ends: bool,
        ) {
            let config = PlannerConfig { mode, w_smooth, smoothing: false, parallel_min_cells: usize::MAX, ..PlannerConfig::default() };
            let mut fine = AStarPlanner::new(config);
            let parallel_min_cells = if both_ends { 0 } else { usize::MAX };
            let mut coarse = AStarPlanner::new(PlannerConfig { parallel_min_cells, ..config }).with_bucket_width(8.0);
            match (fine.search(&m, (0, 0), (39, 39)), coarse.search(&m, (0, 0), (39, 39))) {
                (Ok(a), Ok(b)) => {
                    let tolerance = if mode == Mode::Plain { 1e-9 } else { 1e-6 * a.cost };
                    prop_assert!((a.cost - b.cost).abs() <= tolerance, "{} against {}", a.cost, b.cost);
                    prop_assert_eq!(b.cells.first(), Some(&(0, 0)));
                    prop_assert_eq!(b.cells.last(), Some(&(39, 39)));
                    prop_assert!(b.cells.iter().all(|&(c, r)| !m.blocked[r * 40 + c]));
                    if mode == Mode::Plain {
                        prop_assert!((b.length_cells - b.cost).abs() < 1e-9);
                    }
                }
                (Err(PlanError::NoPath { .. }), Err(PlanError::NoPath { .. })) => {}
                (a, b) => prop_assert!(false, "{a:?} against {b:?}"),
            }
        }
    }
}
