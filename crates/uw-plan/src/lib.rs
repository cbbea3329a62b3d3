#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! Decision, part two: routes on the semantic grid.
//!
//! # Search
//! [`AStarPlanner`] searches the 8-connected grid of a [`uw_core::CostMap`]: moves of 1 and
//! √2 cells, never into a blocked cell, and a diagonal move only when both cells it passes
//! between are free (no corner cutting).
//!
//! - [`Mode::Plain`]: `f = g + h` with `g` the path length in cells. With the Euclidean or
//!   octile heuristic this is textbook A* with a consistent heuristic, so the path is a
//!   shortest one (the tests reproduce every Moving AI scenario's optimal length).
//! - [`Mode::Semantic`]: the paper's cost. Entering cell `c'` from `c` costs
//!   `step + w_err · err_loc(c') + w_bio · bio_weight(c') + w_smooth · (1 − cos θ)`, with `step`
//!   1 or √2, `err_loc` in metres, `bio_weight` in [0, 1] and `θ` the turn between the incoming
//!   and outgoing move (0 for the first move). With `w_litter > 0` (default 0), the paper's
//!   litter-density term `w_litter · (1 − litter_density(c'))` is added: `litter_density` in
//!   [0, 1] (uw-grid's debris per area around the cell, over the map's largest), so a cell
//!   far from litter costs up to `w_litter` more and routes pass through litter-dense water. Because the turn depends on the incoming
//!   direction, the search runs over (cell, heading) states, 8 headings plus "no heading" at the
//!   start, so that `g` is well defined (reading the turn off a parent pointer, as the paper
//!   does, makes the cost depend on expansion order). Every added term is ≥ 0, and in this
//!   mode the heuristic adds to the configured distance the least semantic cost of entering
//!   any free cell times the Chebyshev distance (each move enters one cell, and a path needs at
//!   least that many moves). Both parts change by at most one move's cost per move, so the
//!   Euclidean and octile heuristics stay admissible and consistent: the semantic mode returns
//!   a path of minimum *semantic* cost ([`AStarPlanner::heuristic_cost`] is what it uses).
//!   Heading states are pruned by dominance, exactly: two heading states `a`, `b` of one cell
//!   differ only in the turn cost of their next move, so `b` is matched in every continuation by
//!   `a` when `g(b) − g(a) ≥ max_d w_smooth (turn(a, d) − turn(b, d))`, a bound that depends only
//!   on the angle between `a` and `b` (0.71 w_smooth for 45°, up to 2 w_smooth for 180°). Such a
//!   `b` is not pushed when an open or expanded `a` dominates it, and not expanded when an
//!   expanded one does. A proptest checks the result against a brute-force Dijkstra over all
//!   states. The records keep `g` in `f32`, rounded up, which makes them 40 bytes instead of
//!   80 (the search spends most of its time waiting on them): a record never claims less than
//!   was found, so no cheaper state is dropped, the queue carries each entry's `g` in `f64`,
//!   and costs are added up in `f64`. What `f32` gives up is the order of two paths into one
//!   state whose costs differ by less than its rounding (2^-24 relative): either may win.
//!
//! The open list (`queue.rs`) spreads keys over buckets 1/32 cell wide and pops bucket by
//! bucket, last in first out within one, so a push and a pop are each a `Vec` operation. The
//! search stays exact without an exact order: a state found again with a lower `g` is reopened
//! (even after its expansion), and the search ends when the current bucket's lower edge reaches
//! the best goal cost found, not when it first pops the goal. Then every state left has
//! `f` at least that cost, and with a consistent heuristic the first open state of an optimal
//! path always has `f` at most the optimum, so the goal cost is the optimum. A proptest with
//! buckets 8 cells wide, which scrambles the order, checks the same optimum; on the 1000 x 1000
//! bench about 1 expansion in 1,000 is a re-expansion. Each cell's search record (which
//! states are reached and closed, their `g` and parent links) sits in one place; a bit per
//! cell marks records of the current search, so a cell's first touch writes its record without
//! reading it, and a byte per cell, filled per search, holds its allowed moves.
//!
//! Grids of at least [`PlannerConfig::parallel_min_cells`] cells (65,536 by default) are
//! searched from both ends at once, on two threads, where the machine has two cores
//! (`bidir.rs`). The backward half runs over (cell, heading of the next move) states from the
//! goal. Both halves are the A* above, and NBA*'s two rules (Pijls and Post, 2009) end them: a
//! state is not expanded when its `g` plus the other half's lowest `f` minus the other half's
//! heuristic at it reaches the best meeting cost found, and the search ends when either half's
//! lowest `f` does. A scan over the cells both halves reached then picks the cheapest meeting,
//! so a meeting one thread missed seeing the other's is not lost. This is exact in the same
//! sense as the one-way search (the proptests run both against brute-force Dijkstra), and
//! `expanded` counts both halves. On the 1000 x 1000 bench the halves expand 340,000 states
//! together where one-way A* expands 438,000, about half on each core. Among equally cheap
//! paths, which one it returns can change from run to run (it depends on how far each thread
//! got); `parallel_min_cells: usize::MAX` keeps the one-way search's reproducible choice.
//! - [`Heuristic::Manhattan`] overestimates diagonal moves (2 against √2) and is **not
//!   admissible**: it is offered because the paper names it, and trades optimality for fewer
//!   expansions.
//!
//! # Smoothing
//! The cell path is shortcut (a straight segment replaces a run of cells when every cell it
//! touches is free and it passes no closer to biological cells than the cells it replaces),
//! then each corner is rounded by the quadratic uniform B-spline of the shortcut polygon
//! (corner `P` between segment midpoints `A`, `B` becomes the curve with control points
//! `A, P, B`). A rounding whose samples would enter a blocked cell is shrunk, and after three
//! tries the sharp corner is kept: the smooth route falls back to the raw path exactly where it
//! must.
//!
//! # Missions
//! [`plan_mission`] orders debris targets (priority-weighted nearest neighbour, improved by
//! 2-opt on the priority-weighted arrival distance) using true path distances, and chains
//! semantic routes; unreachable targets are reported, not fatal.
//!
//! Dependencies: `nalgebra` (points), `serde` (configuration and
//! results), `thiserror` (the crate's error). Dev: `movingai` (benchmark maps and scenarios), `pathfinding` (the A* we
//! compare against), `criterion`, `proptest`.

mod astar;
mod bidir;
mod distances;
mod metrics;
mod mission;
mod queue;
mod smooth;

pub use astar::{AStarPlanner, GridPath, Heuristic, Mode, PlanError, PlannerConfig};
pub use metrics::{RouteMetrics, route_metrics};
pub use mission::{MissionPlan, MissionTarget, plan_mission, plan_mission_with};
pub use smooth::smooth_path;
