//! Shortest path lengths from one cell to many: what ordering a mission needs.
//!
//! [`crate::plan_mission`] needs the plain path length between every pair of its stops. One
//! A* search per pair is `n (n - 1) / 2` searches for `n` stops; one Dijkstra search per stop,
//! stopped once every other stop is settled, is `n`, each exploring about what the longest of
//! its A* searches would. Same moves as [`crate::AStarPlanner`] (8-connected, 1 and √2
//! cells, no corner cutting), so the lengths are the same shortest lengths.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use uw_core::{CostMap, NEIGHBOURS_8};

use crate::PlanError;
use crate::astar::allowed_moves;

/// Buffers reused across searches on one map.
#[derive(Debug, Default)]
pub(crate) struct Distances {
    padded: Vec<u8>,
    moves: Vec<u8>,
    length: Vec<f64>,
    heap: BinaryHeap<Reverse<(u64, u32)>>,
}

impl Distances {
    /// Reads the map's allowed moves; call again when the map changes.
    pub(crate) fn new(map: &CostMap) -> Self {
        let mut d = Self::default();
        allowed_moves(map, &mut d.padded, &mut d.moves);
        d
    }

    /// Shortest path length in cells from `start` to each of `goals` (cells, checked free by
    /// the caller), or [`PlanError::NoPath`] for a goal that cannot be reached.
    pub(crate) fn from(
        &mut self,
        map: &CostMap,
        start: (usize, usize),
        goals: &[(usize, usize)],
    ) -> Vec<Result<f64, PlanError>> {
        let w = map.geometry.width;
        let index = |(c, r): (usize, usize)| r * w + c;
        self.length.clear();
        self.length.resize(self.moves.len(), f64::INFINITY);
        self.heap.clear();
        let mut unsettled: Vec<usize> = goals.iter().map(|&g| index(g)).collect();
        unsettled.sort_unstable();
        unsettled.dedup();
        self.length[index(start)] = 0.0;
        // Non-negative finite f64s order as their bit patterns do.
        self.heap
            .push(Reverse((0.0f64.to_bits(), index(start) as u32)));
        let mut settled = 0;
        while let Some(Reverse((bits, cell))) = self.heap.pop() {
            let (cell, g) = (cell as usize, f64::from_bits(bits));
            if g > self.length[cell] {
                continue;
            }
            settled += 1;
            if let Ok(k) = unsettled.binary_search(&cell) {
                unsettled.remove(k);
                if unsettled.is_empty() {
                    break;
                }
            }
            let (col, row) = ((cell % w) as i64, (cell / w) as i64);
            for (d, &(dx, dy)) in NEIGHBOURS_8.iter().enumerate() {
                if self.moves[cell] & (1 << d) == 0 {
                    continue;
                }
                let next = ((row + dy) as usize) * w + (col + dx) as usize;
                let step = if dx != 0 && dy != 0 {
                    std::f64::consts::SQRT_2
                } else {
                    1.0
                };
                let candidate = g + step;
                if candidate < self.length[next] {
                    self.length[next] = candidate;
                    self.heap.push(Reverse((candidate.to_bits(), next as u32)));
                }
            }
        }
        goals
            .iter()
            .map(|&goal| {
                let length = self.length[index(goal)];
                if length.is_finite() {
                    Ok(length)
                } else {
                    Err(PlanError::NoPath { expanded: settled })
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;
    use crate::astar::tests::random_map;
    use crate::{AStarPlanner, Mode, PlannerConfig};

    /// The cells of a 40 x 40 map that the lengths are taken to.
    const GOALS: [(usize, usize); 5] = [(39, 39), (0, 39), (39, 0), (20, 20), (0, 0)];

    proptest! {
        /// One search gives every goal the length plain A* finds to it, or no path where A*
        /// finds none.
        #[test]
        fn lengths_to_many_goals_are_plain_a_star_lengths(m in random_map()) {
            let mut plain = AStarPlanner::new(PlannerConfig {
                mode: Mode::Plain,
                smoothing: false,
                parallel_min_cells: usize::MAX,
                ..PlannerConfig::default()
            });
            let goals: Vec<(usize, usize)> =
                GOALS.iter().copied().filter(|&(c, r)| !m.blocked[r * 40 + c]).collect();
            let lengths = Distances::new(&m).from(&m, (0, 0), &goals);
            for (goal, length) in goals.iter().zip(lengths) {
                match (plain.search(&m, (0, 0), *goal), length) {
                    (Ok(path), Ok(length)) => prop_assert!(
                        (path.length_cells - length).abs() < 1e-9,
                        "{goal:?}: A* {} against {length}", path.length_cells
                    ),
                    (Err(PlanError::NoPath { .. }), Err(PlanError::NoPath { .. })) => {}
                    (a, b) => prop_assert!(false, "{goal:?}: A* {a:?} against {b:?}"),
                }
            }
        }
    }
}
