use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use uw_core::{CostMap, GridGeometry, Planner, Route, StageError, StageErrorKind};

use crate::queue::BucketQueue;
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
    #[error("no path after {expanded} expansions")]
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
    /// Expansions, re-expansions of a state found again cheaper included.
    pub expanded: usize,
}

/// States per cell in semantic mode: the 8 headings a cell is entered with.
const HEADING_STATES: usize = 8;
/// The start's heading: it was entered by no move, so its first move turns by nothing. The
/// start is not a state in the records (a 9th state per cell would cost 9 bytes each); the
/// queue carries it as [`START_STATE`].
const NO_HEADING: usize = 8;
/// The queue's value for the start.
const START_STATE: u32 = u32::MAX;

/// The search record of one cell and its `N` states (1 in plain mode, 8 in semantic mode), in
/// one place so that reaching a cell touches at most two cache lines.
#[derive(Debug, Clone, Copy)]
struct CellRecord<const N: usize> {
    /// Bit `k`: state `k` was pushed.
    reached: u8,
    /// Bit `k`: state `k` was expanded, or dropped as dominated.
    closed: u8,
    /// Per state: the move that entered it (bits 0..3, an index into `NEIGHBOURS_8`) and the
    /// parent's state (bits 3..7), [`NO_HEADING`] where the parent is the start.
    link: [u8; N],
    /// Cost so far, per state; valid where `reached`.
    g: [f64; N],
}

impl<const N: usize> CellRecord<N> {
    const UNSEEN: Self = Self {
        reached: 0,
        closed: 0,
        link: [0; N],
        g: [f64::INFINITY; N],
    };
}

/// Iterates the set bits of `mask`.
fn bits(mask: u8) -> impl Iterator<Item = usize> {
    let mut mask = u32::from(mask);
    std::iter::from_fn(move || {
        (mask != 0).then(|| {
            let k = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            k
        })
    })
}

/// A* over a cost map; keeps its search buffers between calls (only the `touched` bits are
/// cleared for a new search).
#[derive(Debug, Default)]
pub struct AStarPlanner {
    pub config: PlannerConfig,
    plain_cells: Vec<CellRecord<1>>,
    heading_cells: Vec<CellRecord<HEADING_STATES>>,
    /// Per cell, bit `k`: the move `NEIGHBOURS_8[k]` stays inside, enters a free cell and cuts
    /// no corner. One byte read per expansion replaces eight unpredictable branches.
    moves: Vec<u8>,
    /// Scratch for [`allowed_moves`]: the free mask with a blocked border.
    padded: Vec<u8>,
    /// Bit per cell: its record belongs to this search. Records are only valid where set, so a
    /// cell's first touch writes its record without reading it: a store that misses the cache
    /// does not stall the search the way a load does, and these bits (1/8 byte per cell) stay
    /// in L2.
    touched: Vec<u64>,
    open: BucketQueue,
}

/// The search's lower bound on the cost from a cell to the goal.
#[derive(Debug, Clone, Copy)]
struct LowerBound {
    heuristic: Heuristic,
    goal: (f64, f64),
    /// A lower bound on the semantic cost of entering any free cell: every move adds at least
    /// this, and a path needs at least the Chebyshev distance in moves.
    per_move: f64,
}

impl LowerBound {
    fn at(&self, col: usize, row: usize) -> f64 {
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
struct EntryCost<'m> {
    err_loc_m: &'m [f32],
    bio_weight: &'m [f32],
    w_err_loc: f64,
    w_bio: f64,
}

impl EntryCost<'_> {
    fn at(&self, i: usize) -> f64 {
        self.w_err_loc * f64::from(self.err_loc_m[i]) + self.w_bio * f64::from(self.bio_weight[i])
    }
}

/// What one search needs besides its buffers.
#[derive(Debug, Clone, Copy)]
struct Problem {
    geometry: GridGeometry,
    start: (usize, usize),
    goal: (usize, usize),
    bound: LowerBound,
    w_smooth: f64,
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

    fn entry_cost<'m>(&self, map: &'m CostMap) -> EntryCost<'m> {
        EntryCost {
            err_loc_m: &map.err_loc_m,
            bio_weight: &map.bio_weight,
            w_err_loc: self.config.w_err_loc,
            w_bio: self.config.w_bio,
        }
    }

    /// A lower bound on the semantic cost of entering a free cell (0 in plain mode): the
    /// weighted least `err_loc` plus the weighted least `bio_weight` over free cells. Two
    /// `f32` minima, exact and quick to take, where the least sum would cost a pass in `f64`.
    /// The same pass refuses a free cell whose value is negative or not finite (naming it),
    /// which would break the heuristic's bound and the search's cost order.
    fn least_entry_cost(&self, map: &CostMap) -> Result<f64, PlanError> {
        if self.config.mode != Mode::Semantic {
            return Ok(0.0);
        }
        let invalid = |v: f32| !(v.is_finite() && v >= 0.0);
        let least = |name: &str, values: &[f32]| {
            let (least, valid) = values.iter().zip(&map.blocked).fold(
                (f32::INFINITY, true),
                |(least, valid), (&v, &b)| {
                    if b {
                        (least, valid)
                    } else {
                        (least.min(v), valid && !invalid(v))
                    }
                },
            );
            if !valid {
                let i = values
                    .iter()
                    .zip(&map.blocked)
                    .position(|(&v, &b)| !b && invalid(v))
                    .unwrap_or_default();
                let (col, row) = (i % map.geometry.width, i / map.geometry.width);
                return Err(PlanError::Map(format!(
                    "{name} of free cell ({col}, {row}) is {}; it must be finite and >= 0",
                    values[i]
                )));
            }
            // Infinite only without free cells.
            Ok(if least.is_finite() {
                f64::from(least)
            } else {
                0.0
            })
        };
        Ok(self.config.w_err_loc * least("err_loc_m", &map.err_loc_m)?
            + self.config.w_bio * least("bio_weight", &map.bio_weight)?)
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
                return Err(PlanError::OutsideGrid {
                    which,
                    x: col as f64,
                    y: row as f64,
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
        self.touched.clear();
        self.touched.resize(geometry.len().div_ceil(64), 0);
        allowed_moves(map, &mut self.padded, &mut self.moves);
        let problem = Problem {
            geometry,
            start,
            goal,
            bound: self.lower_bound(goal, self.least_entry_cost(map)?),
            w_smooth: self.config.w_smooth,
        };
        let entry_cost = self.entry_cost(map);
        if semantic {
            if self.heading_cells.len() < geometry.len() {
                self.heading_cells
                    .resize(geometry.len(), CellRecord::UNSEEN);
            }
            run(
                &mut self.heading_cells,
                &mut self.touched,
                &mut self.open,
                &self.moves,
                &problem,
                &entry_cost,
            )
        } else {
            if self.plain_cells.len() < geometry.len() {
                self.plain_cells.resize(geometry.len(), CellRecord::UNSEEN);
            }
            run(
                &mut self.plain_cells,
                &mut self.touched,
                &mut self.open,
                &self.moves,
                &problem,
                &entry_cost,
            )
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
struct MoveTables {
    /// Index offset of each move in `NEIGHBOURS_8`.
    offset: [i64; 8],
    /// 1 or √2 cells.
    step_length: [f64; 8],
    /// Per (heading in, move): `w_smooth (1 − cos turn)`; the row [`NO_HEADING`] (the start)
    /// is 0.
    turn: [[f64; 8]; NO_HEADING + 1],
    /// Per pair of headings `(a, b)`: how much lower `g` at heading `a` must be than at `b`
    /// in the same cell for `a` to dominate `b`. Heading states of one cell differ only in the
    /// turn cost of their next move, so `b` is matched, continuation by continuation, by `a`
    /// when `g(b) − g(a) ≥ max_d w_smooth (turn(a, d) − turn(b, d))`: a bound that depends only
    /// on the angle between `a` and `b`.
    dominates: [[f64; 8]; 8],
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

/// The search proper, compiled once per state layout: `N` is 1 (plain) or 8 (semantic).
/// `entry_cost` is read in semantic mode only; `moves` is [`allowed_moves`]'s mask.
fn run<const N: usize>(
    cells: &mut [CellRecord<N>],
    touched: &mut [u64],
    open: &mut BucketQueue,
    moves: &[u8],
    problem: &Problem,
    entry_cost: &EntryCost<'_>,
) -> Result<GridPath, PlanError> {
    let semantic = N > 1;
    let Problem {
        geometry,
        start,
        goal,
        bound,
        w_smooth,
    } = *problem;
    let MoveTables {
        offset,
        step_length,
        turn,
        dominates,
    } = MoveTables::new(geometry.width, w_smooth);
    let start_cell = geometry.index(start.0, start.1);
    let goal_index = geometry.index(goal.0, goal.1);
    if start_cell == goal_index {
        return Ok(GridPath {
            cells: vec![start],
            cost: 0.0,
            length_cells: 0.0,
            expanded: 0,
        });
    }
    // The start cell as if reached at no cost in every state, and closed: nothing re-enters it.
    let record = &mut cells[start_cell];
    touched[start_cell / 64] |= 1 << (start_cell % 64);
    (record.reached, record.closed, record.g) = (u8::MAX, u8::MAX, [0.0; N]);
    open.clear();
    open.push(bound.at(start.0, start.1), 0.0, START_STATE);
    let mut expanded = 0usize;
    // The least cost of a goal state reached so far, and that state. The queue pops in bucket
    // order only, so the search ends once the current bucket's lower edge reaches this cost
    // (every state left has f at least that), not when a goal state is first popped.
    let mut best_goal: Option<(f64, usize)> = None;
    while let Some(popped) = open.pop() {
        if best_goal.is_some_and(|(cost, _)| popped.floor >= cost) {
            break;
        }
        let (cell, heading_in, g) = if popped.value == START_STATE {
            (start_cell, NO_HEADING, 0.0)
        } else {
            let s = popped.value as usize;
            let (cell, heading_in) = (s / N, s % N);
            let bit = 1u8 << heading_in;
            let record = &mut cells[cell];
            let g = record.g[heading_in];
            // Stale: pushed again since with a lower g, that entry expands it. Closed: expanded
            // with this g already (a lower g reopens it).
            if popped.g > g || record.closed & bit != 0 {
                continue;
            }
            let closed_before = record.closed;
            record.closed |= bit;
            // Dominated by an expanded heading state of its cell (see below): its every
            // continuation is already matched.
            if semantic
                && bits(closed_before)
                    .any(|other| g - record.g[other] >= dominates[other][heading_in])
            {
                continue;
            }
            (cell, heading_in, g)
        };
        expanded += 1;
        if cell == goal_index {
            // Paths on from the goal come back to it dearer.
            continue;
        }
        // One division per expansion, for the heuristic's coordinates.
        let (col, row) = (cell % geometry.width, cell / geometry.width);
        for dir in bits(moves[cell]) {
            let (dx, dy) = uw_core::NEIGHBOURS_8[dir];
            // Casts: the mask keeps the move inside the grid.
            let next = (cell as i64 + offset[dir]) as usize;
            let mut step = step_length[dir];
            let heading = if semantic {
                step += entry_cost.at(next);
                step += turn[heading_in][dir];
                dir
            } else {
                0
            };
            let ng = g + step;
            let next_bit = 1u8 << heading;
            let record = &mut cells[next];
            let (word, touch) = (next / 64, 1u64 << (next % 64));
            if touched[word] & touch == 0 {
                touched[word] |= touch;
                record.reached = 0;
                record.closed = 0;
            } else if (record.reached & next_bit != 0 && ng >= record.g[heading])
                // Skip a state that a reached heading state of the same cell dominates. Only
                // pushed states dominate, and pushed states are never dropped, so the chain of
                // dominating states always ends at one that is expanded: exact.
                || (semantic
                    && bits(record.reached & !next_bit)
                        .any(|other| ng - record.g[other] >= dominates[other][dir]))
            {
                continue;
            }
            record.reached |= next_bit;
            // Reopened if it was expanded with a higher g.
            record.closed &= !next_bit;
            record.g[heading] = ng;
            // Casts: dir < 8 and heading_in <= 8 fit the link's bit fields.
            record.link[heading] = dir as u8 | (heading_in as u8) << 3;
            let state = next * N + heading;
            if next == goal_index && best_goal.is_none_or(|(cost, _)| ng < cost) {
                best_goal = Some((ng, state));
            }
            // Cast: states < u32::MAX, checked by the caller.
            open.push(
                // Casts: the mask keeps the move inside the grid.
                ng + bound.at((col as i64 + dx) as usize, (row as i64 + dy) as usize),
                ng,
                state as u32,
            );
        }
    }
    if let Some((cost, state)) = best_goal {
        return Ok(reconstruct(cells, state, geometry.width, cost, expanded));
    }
    Err(PlanError::NoPath { expanded })
}

/// Fills `moves` with each cell's allowed moves (bit `k` for `NEIGHBOURS_8[k]`): inside the
/// grid, into a free cell, and for a diagonal both cells it passes between free. Row slices of a
/// padded copy keep it branch-free: a few instructions per cell (cachegrind).
fn allowed_moves(map: &CostMap, padded: &mut Vec<u8>, moves: &mut Vec<u8>) {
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

fn reconstruct<const N: usize>(
    cells: &[CellRecord<N>],
    goal_state: usize,
    width: usize,
    cost: f64,
    expanded: usize,
) -> GridPath {
    let mut path = Vec::new();
    let mut s = goal_state;
    loop {
        let (cell, heading) = (s / N, s % N);
        path.push((cell % width, cell / width));
        let link = cells[cell].link[heading];
        let (dx, dy) = uw_core::NEIGHBOURS_8[usize::from(link & 7)];
        // Cast: the parent cell is inside the grid, it was expanded.
        let parent = (cell as i64 - dy * width as i64 - dx) as usize;
        let parent_heading = usize::from(link >> 3);
        if parent_heading == NO_HEADING {
            path.push((parent % width, parent / width));
            break;
        }
        s = parent * N + if N == 1 { 0 } else { parent_heading };
    }
    path.reverse();
    let length_cells = path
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
        cells: path,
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
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn random_map() -> impl Strategy<Value = CostMap> {
        (
            prop::collection::vec(0.0f64..1.0, 40 * 40),
            prop::collection::vec(0.0f32..2.0, 40 * 40),
            prop::collection::vec(0.0f32..1.0, 40 * 40),
        )
            .prop_map(|(blocked, err, bio)| {
                let geometry = GridGeometry {
                    origin_m: Point2::origin(),
                    resolution_m: 0.1,
                    width: 40,
                    height: 40,
                };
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
        let geometry = GridGeometry {
            origin_m: Point2::origin(),
            resolution_m: 0.1,
            width: 5,
            height: 5,
        };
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
        let geometry = GridGeometry {
            origin_m: Point2::origin(),
            resolution_m: 0.1,
            width: 5,
            height: 5,
        };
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
        /// that the fine buckets give (which `tests/planning.rs` checks against Dijkstra).
        #[test]
        fn out_of_order_pops_still_give_the_optimum(
            m in random_map(),
            mode in prop_oneof![Just(Mode::Plain), Just(Mode::Semantic)],
            w_smooth in 0.0f64..1.0,
        ) {
            let config = PlannerConfig { mode, w_smooth, smoothing: false, ..PlannerConfig::default() };
            let mut fine = AStarPlanner::new(config);
            let mut coarse = AStarPlanner { open: BucketQueue::with_width(8.0), ..AStarPlanner::new(config) };
            match (fine.search(&m, (0, 0), (39, 39)), coarse.search(&m, (0, 0), (39, 39))) {
                (Ok(a), Ok(b)) => {
                    prop_assert!((a.cost - b.cost).abs() < 1e-9, "{} against {}", a.cost, b.cost);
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
