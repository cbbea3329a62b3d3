use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use uw_core::{CostMap, Planner, Route};

use crate::distances::Distances;
use crate::{AStarPlanner, PlanError, PlannerConfig};

/// Something to collect.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MissionTarget {
    /// Where it is, world metres.
    pub position_m: Point2<f64>,
    /// Cleaning priority; higher is visited earlier.
    pub priority: f32,
}

/// An ordered collection tour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionPlan {
    /// Indices into the targets, in visiting order.
    pub order: Vec<usize>,
    /// One route per visit, from the previous position.
    pub legs: Vec<Route>,
    /// Targets with no path from the start (or blocked / outside the grid), with the reason.
    pub unreachable: Vec<(usize, String)>,
    /// Length of all legs, metres.
    pub total_length_m: f64,
    /// Σ priority × distance travelled until that target is reached: what the order minimises.
    pub weighted_arrival_m: f64,
}

/// Orders targets and chains routes (see the crate docs). Distances between stops are plain
/// shortest path lengths; legs are planned with `config` (semantic by default).
pub fn plan_mission(
    map: &CostMap,
    start_m: Point2<f64>,
    targets: &[MissionTarget],
    config: PlannerConfig,
) -> Result<MissionPlan, PlanError> {
    plan_mission_with(map, start_m, targets, &mut AStarPlanner::new(config))
}

/// [`plan_mission`] with the legs planned by any [`Planner`] (the order is still found on
/// plain shortest path lengths).
pub fn plan_mission_with(
    map: &CostMap,
    start_m: Point2<f64>,
    targets: &[MissionTarget],
    leg_planner: &mut dyn Planner,
) -> Result<MissionPlan, PlanError> {
    let res = map.geometry.resolution_m;
    let start = AStarPlanner::cell_for(map, "start", &start_m)?;
    let mut unreachable = Vec::new();
    let mut candidates = Vec::new();
    for (k, t) in targets.iter().enumerate() {
        match AStarPlanner::cell_for(map, "target", &t.position_m) {
            Ok(cell) => candidates.push((k, cell)),
            Err(e) => unreachable.push((k, e.to_string())),
        }
    }
    let mut distances = Distances::new(map);
    let cells: Vec<(usize, usize)> = candidates.iter().map(|&(_, cell)| cell).collect();
    let mut stops = vec![start];
    let mut kept = Vec::new();
    let mut from_start = vec![0.0];
    for (&(k, cell), reached) in candidates.iter().zip(distances.from(map, start, &cells)) {
        match reached {
            Ok(length) => {
                stops.push(cell);
                kept.push(k);
                from_start.push(length * res);
            }
            Err(e) => unreachable.push((k, e.to_string())),
        }
    }
    unreachable.sort_by_key(|&(k, _)| k);
    // Path distances between all stops (symmetric: the grid's moves are reversible): from
    // the start as the reachability search found them, then one search per stop to the
    // stops after it.
    let n = stops.len();
    let mut dist = vec![vec![0.0; n]; n];
    for (b, &d) in from_start.iter().enumerate() {
        dist[0][b] = d;
        dist[b][0] = d;
    }
    for a in 1..n {
        for (b, length) in (a + 1..n).zip(distances.from(map, stops[a], &stops[a + 1..])) {
            let d = length? * res;
            dist[a][b] = d;
            dist[b][a] = d;
        }
    }
    let priority: Vec<f64> = std::iter::once(0.0)
        .chain(kept.iter().map(|&k| f64::from(targets[k].priority)))
        .collect();
    let cost = |order: &[usize]| -> f64 {
        let (mut at, mut travelled, mut total) = (0usize, 0.0, 0.0);
        for &s in order {
            travelled += dist[at][s];
            total += priority[s].max(0.01) * travelled;
            at = s;
        }
        total
    };
    // Priority-weighted nearest neighbour.
    let mut order = Vec::with_capacity(n - 1);
    let mut left: Vec<usize> = (1..n).collect();
    let mut at = 0;
    while !left.is_empty() {
        let (pos, _) = left
            .iter()
            .enumerate()
            .map(|(pos, &s)| (pos, dist[at][s] / priority[s].max(0.05)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((0, 0.0));
        at = left.swap_remove(pos);
        order.push(at);
    }
    // 2-opt on the weighted arrival distance.
    let mut best = cost(&order);
    let mut improved = true;
    while improved {
        improved = false;
        for i in 0..order.len() {
            for j in i + 1..order.len() {
                order[i..=j].reverse();
                let c = cost(&order);
                if c + 1e-9 < best {
                    best = c;
                    improved = true;
                } else {
                    order[i..=j].reverse();
                }
            }
        }
    }
    let mut legs = Vec::with_capacity(order.len());
    let mut from = start_m;
    for &s in &order {
        let goal = map.geometry.center_of(stops[s].0, stops[s].1);
        legs.push(
            leg_planner
                .plan(map, from, goal)
                .map_err(|e| PlanError::Leg {
                    target: kept[s - 1],
                    message: e.to_string(),
                })?,
        );
        from = goal;
    }
    Ok(MissionPlan {
        order: order.iter().map(|&s| kept[s - 1]).collect(),
        total_length_m: legs.iter().map(|l| l.length_m).sum(),
        legs,
        unreachable,
        weighted_arrival_m: best,
    })
}
