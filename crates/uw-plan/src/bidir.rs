//! Searching from both ends at once, on two threads.
//!
//! The forward half searches from the start over (cell, heading it was entered with) states;
//! the backward half from the goal over (cell, heading of the next move) states, whose `g` is
//! the cost from there to the goal, with the heuristic toward the start. A forward state
//! `(c, a)` and a backward state `(c, b)` join into a path of cost
//! `g_F + w_smooth (1 − cos(b − a)) + g_B`. Each half is the one-way A*, keyed by `f`.
//!
//! The halves share `U`, the least cost of a meeting seen (each expanded state looks up the
//! other half's cheapest expanded state of its cell), and each publishes the lower edge of its
//! current bucket, `F`. Two rules, from NBA* (Pijls and Post, "Yet another bidirectional
//! algorithm for shortest paths", 2009):
//! - *Trimming.* A forward state `x` is not expanded when `g_F(x) + F_B − h_B(x) ≥ U`. A path
//!   through `x` cheaper than `U` would reach the goal through some open backward state `y`
//!   with its optimal `g_B` (as in one-way A*: nothing on such a path is trimmed), and by the
//!   consistency of `h_B` it would cost at least `g_F(x) − h_B(x) + f_B(y) ≥ U`. Likewise
//!   backward.
//! - *Stopping.* A half whose floor reaches `U` ends the search: a path cheaper than `U` would
//!   have an open state in that half with `f` below it.
//!
//! So when the search ends, no path is cheaper than `U`, a cost of a pair of states both halves
//! reached. Meetings are looked up only at expansions and across threads, so one can be
//! missed; a scan over the cells both halves reached, after they stop, finds the cheapest
//! joined pair, and the path is traced from it. Values read from the other thread may be
//! stale, which errs on the safe side: `U` only falls and floors only rise, so a stale value
//! trims less and stops later. The scan reads the records as the one-way search does (semantic
//! `g` stored in `f32` rounded up), and the path's cost is then added up in `f64`.
//!
//! Both halves expand in `f` order, which keeps consecutive expansions near each other in
//! memory. MM's priority `max(f, 2 g)` (Holte et al., 2016), tried first, grows each half as
//! a breadth-first wave: a state cost 1.6 times as much to expand, and the two threads together
//! were no faster than one.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};

use crate::astar::{
    CellRecord, Direction, GridPath, Links, NO_HEADING, PlanError, Problem, Side, StoredCost, bits,
    grid_path, trace_to_start,
};

/// Searches tagged in `published` before the tags wrap: an entry keeps 28 bits of the tag, 4
/// of the heading and the 32 of an `f32` cost.
pub(crate) const EPOCHS: u64 = 1 << 28;

/// Whether two threads can run at once; read once (it reads cgroup limits).
pub(crate) fn two_cores() -> bool {
    static CORES: OnceLock<usize> = OnceLock::new();
    *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, usize::from)) >= 2
}

/// An atomic on a cache line of its own, so that one half's writes do not evict what the
/// other reads.
#[derive(Debug)]
#[repr(align(128))]
struct Own(AtomicU64);

impl Own {
    fn new(v: f64) -> Self {
        Self(AtomicU64::new(v.to_bits()))
    }

    fn get(&self) -> f64 {
        f64::from_bits(self.0.load(Relaxed))
    }

    fn set(&self, v: f64) {
        self.0.store(v.to_bits(), Relaxed);
    }
}

/// What the halves share.
#[derive(Debug)]
struct Meeting<'a> {
    /// `U`: the least cost of a meeting seen. Costs are >= 0, where `f64` bits order as the
    /// values do, so an integer minimum updates it.
    best: Own,
    /// Each half's bucket floor (`f64::INFINITY` once its queue ran dry).
    floors: [Own; 2],
    stop: AtomicBool,
    /// Per half, per cell: its cheapest expanded state there.
    published: [&'a [AtomicU64]; 2],
    epoch: u64,
    /// `w_smooth (1 − cos)` per pair of headings; `None` in plain mode.
    turn: Option<&'a [[f64; 8]; NO_HEADING + 1]>,
}

impl Meeting<'_> {
    /// The turn between a forward state's heading and a backward state's next move; either
    /// end's start has none.
    fn turn(&self, forward: usize, backward: usize) -> f64 {
        match self.turn {
            Some(turn) if backward != NO_HEADING => turn[forward][backward],
            _ => 0.0,
        }
    }

    fn publish(&self, half: usize, cell: usize, heading: usize, g: f64) {
        let g = f32::store(g).to_bits();
        // Casts: heading <= 8 fits 4 bits.
        let entry = self.epoch << 36 | (heading as u64) << 32 | u64::from(g);
        self.published[half][cell].store(entry, Relaxed);
    }

    /// Joins an expanded state with the other half's cheapest state of its cell, if any.
    fn meet(&self, half: usize, cell: usize, heading: usize, g: f64) {
        let entry = self.published[1 - half][cell].load(Relaxed);
        if entry >> 36 != self.epoch {
            return;
        }
        // Casts: the fields were packed by `publish`.
        let (their_heading, their_g) = ((entry >> 32 & 0xf) as usize, entry as u32);
        let joined = if half == 0 {
            self.turn(heading, their_heading)
        } else {
            self.turn(their_heading, heading)
        };
        let cost = g + f64::from(f32::from_bits(their_g)) + joined;
        if cost < self.best.get() {
            self.best.0.fetch_min(cost.to_bits(), Relaxed);
        }
    }
}

/// Runs one half until the search ends. Returns whether it proved that there is no path (its
/// queue ran dry without a meeting or the other end), and the half.
fn half<'s, const N: usize, G: StoredCost, L: Links>(
    mut side: Side<'s, N, G, L>,
    meeting: &Meeting<'_>,
    me: usize,
) -> (bool, Side<'s, N, G, L>) {
    side.begin();
    // `U` and the other half's floor as last read.
    let (mut best, mut other_floor) = (f64::INFINITY, 0.0);
    let mut floor = f64::NAN;
    loop {
        let Some(e) = side.pop() else {
            meeting.floors[me].set(f64::INFINITY);
            meeting.stop.store(true, Relaxed);
            // Nothing is trimmed before a meeting, so without one this half has seen all it can
            // reach; the other half may not have started yet.
            let to = side.to;
            let reached = side.touched[to / 64] >> (to % 64) & 1 == 1;
            return (meeting.best.get().is_infinite() && !reached, side);
        };
        // Shared values are exchanged once per bucket: floors only change there.
        if e.floor != floor {
            floor = e.floor;
            meeting.floors[me].set(floor);
            best = meeting.best.get();
            other_floor = meeting.floors[1 - me].get();
            if best <= floor || meeting.stop.load(Relaxed) {
                meeting.stop.store(true, Relaxed);
                return (false, side);
            }
        }
        if best.is_finite() && e.g + other_floor - side.bound_from_start(e.cell) >= best {
            continue;
        }
        side.expanded += 1;
        if side.cheapest(&e) {
            meeting.publish(me, e.cell, e.heading, e.g);
        }
        meeting.meet(me, e.cell, e.heading, e.g);
        if e.cell != side.to {
            side.expand(&e, |_, _, _| {});
        }
    }
}

/// The search from both ends; `forward` and `backward` are prepared for this grid.
pub(crate) fn search<const N: usize, G: StoredCost, L: Links>(
    problem: &Problem<'_>,
    forward: &mut Direction<N, G, L>,
    backward: &mut Direction<N, G, L>,
    epoch: u64,
) -> Result<GridPath, PlanError> {
    let cells = problem.moves.len();
    let meeting = Meeting {
        best: Own::new(f64::INFINITY),
        floors: [Own::new(0.0), Own::new(0.0)],
        stop: AtomicBool::new(false),
        published: [&forward.published[..cells], &backward.published[..cells]],
        epoch,
        turn: (N > 1).then_some(&problem.tables.turn),
    };
    // Each half's `Side` lives on its own thread's stack: side by side on one stack, the two
    // would share cache lines that both threads write per expansion (false sharing).
    let f = Side::new(
        problem,
        &mut forward.cells[..cells],
        &mut forward.touched,
        &mut forward.open,
        false,
    );
    let b = Side::new(
        problem,
        &mut backward.cells[..cells],
        &mut backward.touched,
        &mut backward.open,
        true,
    );
    let ((no_path_f, f), (no_path_b, b)) = std::thread::scope(|scope| {
        let back = scope.spawn(|| half(b, &meeting, 1));
        let forward = half(f, &meeting, 0);
        match back.join() {
            Ok(backward) => (forward, backward),
            Err(panic) => std::panic::resume_unwind(panic),
        }
    });
    let expanded = f.expanded + b.expanded;
    let best = if no_path_f || no_path_b {
        None
    } else {
        best_meeting(&f, &b, &meeting)
    };
    let Some((cell, heading_f, heading_b)) = best else {
        return Err(PlanError::NoPath { expanded });
    };
    let mut path = if cell == problem.start {
        vec![cell]
    } else {
        trace_to_start(f.cells, cell * N + heading_f, problem)
    };
    if cell != problem.goal {
        trace_to_goal(b.cells, cell, heading_b, problem, &mut path);
    }
    let cost = path_cost(&path, problem, N > 1);
    Ok(grid_path(path, cost, expanded, problem.width))
}

/// The cheapest joined pair over the cells both halves reached: `(cell, forward heading,
/// backward heading)`. Each end's start cell is reached at no cost in every heading.
fn best_meeting<const N: usize, G: StoredCost, L: Links>(
    f: &Side<'_, N, G, L>,
    b: &Side<'_, N, G, L>,
    meeting: &Meeting<'_>,
) -> Option<(usize, usize, usize)> {
    // The starts' records mark all 8 bits; plain mode has one state.
    let states = if N == 1 { 1 } else { u8::MAX };
    let mut best: Option<(f64, usize, usize, usize)> = None;
    for (word, (&x, &y)) in f.touched.iter().zip(b.touched.iter()).enumerate() {
        let mut both = x & y;
        while both != 0 {
            let cell = word * 64 + both.trailing_zeros() as usize;
            both &= both - 1;
            let (rf, rb): (&CellRecord<N, G, L>, &CellRecord<N, G, L>) =
                (&f.cells[cell], &b.cells[cell]);
            for hf in bits(rf.reached & states) {
                for hb in bits(rb.reached & states) {
                    let cost = rf.g[hf].load() + rb.g[hb].load() + meeting.turn(hf, hb);
                    if best.is_none_or(|(least, ..)| cost < least) {
                        best = Some((cost, cell, hf, hb));
                    }
                }
            }
        }
    }
    best.map(|(_, cell, hf, hb)| (cell, hf, hb))
}

/// Appends the cells after the backward state `(cell, heading)` up to the goal, by its links.
fn trace_to_goal<const N: usize, G, L: Links>(
    cells: &[CellRecord<N, G, L>],
    cell: usize,
    heading: usize,
    problem: &Problem<'_>,
    path: &mut Vec<usize>,
) {
    let (mut cell, mut heading) = (cell, heading);
    loop {
        let (dir, next_heading) = cells[cell].link.get(heading);
        // Cast: the next cell is inside the grid, it was expanded.
        let next = (cell as i64 + problem.tables.offset[dir]) as usize;
        path.push(next);
        if next_heading == NO_HEADING {
            break;
        }
        (cell, heading) = (next, if N == 1 { 0 } else { next_heading });
    }
}

/// A path's cost, added up in `f64` move by move as the one-way search does.
fn path_cost(path: &[usize], problem: &Problem<'_>, semantic: bool) -> f64 {
    let width = problem.width;
    let mut cost = 0.0;
    let mut heading = NO_HEADING;
    for w in path.windows(2) {
        // Casts: cell coordinates are far below i64::MAX.
        let delta = (
            (w[1] % width) as i64 - (w[0] % width) as i64,
            (w[1] / width) as i64 - (w[0] / width) as i64,
        );
        let dir = uw_core::NEIGHBOURS_8
            .iter()
            .position(|&d| d == delta)
            .unwrap_or_default();
        // Summed in the order the search sums a move, so a path costs the same either way.
        let mut step = problem.tables.step_length[dir];
        if semantic {
            step += problem.entry_cost.at(w[1]);
            step += problem.tables.turn[heading][dir];
            heading = dir;
        }
        cost += step;
    }
    cost
}
