//! Planner behaviour on hand-made and random grids.

use nalgebra::Point2;
use proptest::prelude::*;
use uw_core::{CostMap, GridGeometry};
use uw_plan::{
    AStarPlanner, Heuristic, MissionTarget, Mode, PlanError, PlannerConfig, plan_mission,
    route_metrics,
};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn map(width: usize, height: usize) -> Result<CostMap, uw_core::CoreError> {
    Ok(CostMap::free(GridGeometry::new(
        Point2::origin(),
        0.1,
        width,
        height,
    )?))
}

fn semantic(w_err: f64, w_bio: f64, w_smooth: f64) -> AStarPlanner {
    AStarPlanner::new(PlannerConfig {
        w_err_loc: w_err,
        w_bio,
        w_smooth,
        smoothing: false,
        ..PlannerConfig::default()
    })
}

#[test]
fn errors_for_bad_start_goal_and_no_path() -> TestResult {
    let mut m = map(10, 10)?;
    let mut p = AStarPlanner::new(PlannerConfig::default());
    let outside = p.plan_route(&m, Point2::new(-1.0, 0.5), Point2::new(0.5, 0.5));
    assert_eq!(
        outside,
        Err(PlanError::OutsideGrid {
            which: "start",
            x: -1.0,
            y: 0.5
        })
    );
    // A cell index past the edge is named as cells, not metres.
    let cell = p.search(&m, (0, 0), (10, 3));
    assert_eq!(
        cell,
        Err(PlanError::CellOutsideGrid {
            which: "goal",
            col: 10,
            row: 3,
            width: 10,
            height: 10
        })
    );
    assert!(
        cell.as_ref()
            .is_err_and(|e| e.to_string() == "goal cell (10, 3) is outside the 10 x 10 cell grid")
    );
    m.blocked[m.geometry.index(5, 5)] = true;
    let blocked = p.plan_route(&m, Point2::new(0.05, 0.05), Point2::new(0.55, 0.55));
    assert_eq!(
        blocked,
        Err(PlanError::Blocked {
            which: "goal",
            col: 5,
            row: 5
        })
    );
    // A wall across the grid.
    for row in 0..10 {
        m.blocked[m.geometry.index(3, row)] = true;
    }
    let mut plain = AStarPlanner::new(PlannerConfig {
        mode: Mode::Plain,
        ..PlannerConfig::default()
    });
    match plain.search(&m, (0, 0), (9, 9)) {
        Err(PlanError::NoPath { expanded }) => {
            // Every cell left of the wall, and a re-expansion or two: the open list pops a
            // bucket's states out of key order, and a state found again cheaper is expanded again.
            assert!((30..=33).contains(&expanded), "{expanded} expansions")
        }
        other => return Err(format!("expected NoPath, got {other:?}").into()),
    }
    Ok(())
}

/// The both-ends search on maps where one half can finish before the other thread has
/// started: a one-cell-wide corridor (a path exists, and the goal's half may reach the start
/// alone) and the same corridor cut (no path). Repeated, since thread timing varies.
#[test]
fn both_ends_agree_with_one_way_however_the_threads_run() -> TestResult {
    let mut m = map(12, 9)?;
    // A serpentine corridor: walls on every other row, open at alternating ends.
    for row in (1..9).step_by(2) {
        for col in 0..12 {
            let gap = if row % 4 == 1 { 11 } else { 0 };
            m.blocked[m.geometry.index(col, row)] = col != gap;
        }
    }
    let mut cut = m.clone();
    cut.blocked[cut.geometry.index(5, 4)] = true;
    for mode in [Mode::Plain, Mode::Semantic] {
        let config = PlannerConfig {
            mode,
            smoothing: false,
            ..PlannerConfig::default()
        };
        let mut one_way = AStarPlanner::new(PlannerConfig {
            parallel_min_cells: usize::MAX,
            ..config
        });
        let mut both = AStarPlanner::new(PlannerConfig {
            parallel_min_cells: 0,
            ..config
        });
        let want = one_way.search(&m, (0, 0), (0, 8))?;
        for _ in 0..50 {
            let got = both.search(&m, (0, 0), (0, 8))?;
            assert!(
                (got.cost - want.cost).abs() < 1e-9,
                "{got:?} against {want:?}"
            );
            assert_eq!(got.cells, want.cells, "the corridor has one path");
            assert!(matches!(
                both.search(&cut, (0, 0), (0, 8)),
                Err(PlanError::NoPath { .. })
            ));
        }
    }
    Ok(())
}

#[test]
fn no_corner_cutting() -> TestResult {
    let mut m = map(3, 3)?;
    // Blocks (1,0) and (0,1): the diagonal (0,0)->(1,1) would squeeze between them.
    m.blocked[m.geometry.index(1, 0)] = true;
    m.blocked[m.geometry.index(0, 1)] = true;
    let mut p = AStarPlanner::new(PlannerConfig {
        mode: Mode::Plain,
        ..PlannerConfig::default()
    });
    assert!(matches!(
        p.search(&m, (0, 0), (2, 2)),
        Err(PlanError::NoPath { .. })
    ));
    Ok(())
}

#[test]
fn path_bends_away_from_bio_weight() -> TestResult {
    let mut m = map(41, 21)?;
    // A soft biological band on the straight line: crossing it costs 11 x 0.2 = 2.2, going
    // round it 4 x (sqrt 2 - 1) = 1.66.
    for row in 9..12 {
        for col in 15..26 {
            let i = m.geometry.index(col, row);
            m.bio_weight[i] = 1.0;
        }
    }
    let straight = semantic(0.0, 0.0, 0.0).search(&m, (0, 10), (40, 10))?;
    assert!(
        straight
            .cells
            .iter()
            .any(|&(c, r)| m.bio_weight[m.geometry.index(c, r)] > 0.0)
    );
    let bent = semantic(0.0, 0.2, 0.0).search(&m, (0, 10), (40, 10))?;
    let through: usize = bent
        .cells
        .iter()
        .filter(|&&(c, r)| m.bio_weight[m.geometry.index(c, r)] > 0.0)
        .count();
    assert_eq!(through, 0, "{:?}", bent.cells);
    assert!(bent.length_cells > straight.length_cells);
    Ok(())
}

#[test]
fn path_prefers_a_well_localised_corridor() -> TestResult {
    let mut m = map(40, 15)?;
    m.err_loc_m.fill(2.0);
    // A well-localised corridor along row 2, where the vehicle has been.
    for col in 0..40 {
        let i = m.geometry.index(col, 2);
        m.err_loc_m[i] = 0.05;
    }
    let path = semantic(0.3, 0.0, 0.0).search(&m, (0, 7), (39, 7))?;
    let in_corridor = path.cells.iter().filter(|&&(_, r)| r == 2).count();
    assert!(
        in_corridor >= 25,
        "{in_corridor} cells in the corridor: {:?}",
        path.cells
    );
    let plain = semantic(0.0, 0.0, 0.0).search(&m, (0, 7), (39, 7))?;
    assert!(path.length_cells > plain.length_cells);
    Ok(())
}

fn turns(cells: &[(usize, usize)]) -> usize {
    let dirs: Vec<(i64, i64)> = cells
        .windows(2)
        .map(|w| (w[1].0 as i64 - w[0].0 as i64, w[1].1 as i64 - w[0].1 as i64))
        .collect();
    dirs.windows(2).filter(|d| d[0] != d[1]).count()
}

#[test]
fn smoothness_weight_reduces_turns() -> TestResult {
    let mut m = map(40, 40)?;
    // Scattered pillars make a zig-zag cheap when turning is free.
    for (c, r) in [
        (5, 3),
        (10, 9),
        (15, 14),
        (20, 21),
        (25, 26),
        (30, 33),
        (8, 20),
        (22, 8),
        (30, 15),
        (12, 30),
    ] {
        m.blocked[m.geometry.index(c, r)] = true;
    }
    let free_turns = semantic(0.0, 0.0, 0.0).search(&m, (0, 0), (39, 25))?;
    let smooth = semantic(0.0, 0.0, 1.0).search(&m, (0, 0), (39, 25))?;
    assert!(
        turns(&smooth.cells) < turns(&free_turns.cells).max(2),
        "{} vs {}",
        turns(&smooth.cells),
        turns(&free_turns.cells)
    );
    assert!(turns(&smooth.cells) <= 2, "{:?}", smooth.cells);
    Ok(())
}

#[test]
fn smoothed_route_is_free_shorter_and_keeps_clear_of_bio() -> TestResult {
    let mut m = map(60, 60)?;
    for row in 10..50 {
        let i = m.geometry.index(30, row);
        m.blocked[i] = true;
    }
    let bio = Point2::new(4.55, 1.55);
    for row in 0..60 {
        for col in 0..60 {
            let d = (m.geometry.center_of(col, row) - bio).norm();
            let i = m.geometry.index(col, row);
            if d <= 1.0 {
                m.blocked[i] = true;
            }
            if d <= 2.0 {
                m.bio_weight[i] =
                    m.bio_weight[i].max(if d <= 1.0 { 1.0 } else { (2.0 - d) as f32 });
            }
        }
    }
    let mut raw = AStarPlanner::new(PlannerConfig {
        smoothing: false,
        ..PlannerConfig::default()
    });
    let mut smooth = AStarPlanner::new(PlannerConfig::default());
    let (a, b) = (Point2::new(0.55, 3.05), Point2::new(5.85, 3.55));
    let r = raw.plan_route(&m, a, b)?;
    let s = smooth.plan_route(&m, a, b)?;
    assert!(s.length_m < r.length_m, "{} vs {}", s.length_m, r.length_m);
    let metrics = route_metrics(&s, &m.geometry, &[bio], 1.0);
    assert!(metrics.bio_avoidance_ok, "{metrics:?}");
    assert!(metrics.turns <= route_metrics(&r, &m.geometry, &[bio], 1.0).turns);
    for w in s.waypoints.windows(2) {
        let n = 50;
        for k in 0..=n {
            let p = w[0].position_m
                + (w[1].position_m - w[0].position_m) * (f64::from(k) / f64::from(n));
            let (c, rr) = m.geometry.cell_of(&p).ok_or("left the grid")?;
            assert!(
                !m.blocked[m.geometry.index(c, rr)],
                "smoothed route enters blocked cell at {p}"
            );
        }
    }
    Ok(())
}

#[test]
fn mission_collects_every_reachable_target_and_reports_the_rest() -> TestResult {
    let mut m = map(100, 100)?;
    // An enclosed target: a ring of blocked cells around (8.05, 8.05).
    for row in 75..86 {
        for col in 75..86 {
            if row == 75 || row == 85 || col == 75 || col == 85 {
                let i = m.geometry.index(col, row);
                m.blocked[i] = true;
            }
        }
    }
    let targets = [
        MissionTarget {
            position_m: Point2::new(2.05, 8.05),
            priority: 0.2,
        },
        MissionTarget {
            position_m: Point2::new(8.05, 8.05),
            priority: 1.0,
        },
        MissionTarget {
            position_m: Point2::new(6.05, 1.05),
            priority: 1.0,
        },
        MissionTarget {
            position_m: Point2::new(1.05, 2.05),
            priority: 1.0,
        },
    ];
    let plan = plan_mission(
        &m,
        Point2::new(0.05, 0.05),
        &targets,
        PlannerConfig::default(),
    )?;
    let mut visited = plan.order.clone();
    visited.sort_unstable();
    assert_eq!(visited, vec![0, 2, 3]);
    assert_eq!(plan.unreachable.len(), 1);
    assert_eq!(plan.unreachable[0].0, 1);
    // High priority close by first; the low-priority far target last.
    assert_eq!(plan.order.last(), Some(&0), "{:?}", plan.order);
    assert_eq!(plan.legs.len(), 3);
    Ok(())
}

/// A random grid with ~20 % blocked cells, start and goal freed.
fn random_map() -> impl Strategy<Value = CostMap> {
    (5usize..25, 5usize..25).prop_flat_map(|(w, h)| {
        (
            prop::collection::vec(prop::bool::weighted(0.2), w * h),
            prop::collection::vec(0.0f32..1.0, w * h),
            prop::collection::vec(0.0f32..1.0, w * h),
            prop::collection::vec(0.0f32..=1.0, w * h),
            // A floor under err_loc, as after a survey: the heuristic's per-move term.
            0.0f32..0.5,
        )
            .prop_map(move |(blocked, bio, err, litter, floor)| {
                let geometry = GridGeometry {
                    origin_m: Point2::origin(),
                    resolution_m: 0.1,
                    width: w,
                    height: h,
                };
                let mut m = CostMap {
                    geometry,
                    blocked,
                    bio_weight: bio,
                    err_loc_m: err.into_iter().map(|e| e + floor).collect(),
                    litter_density: litter,
                };
                m.blocked[0] = false;
                let last = w * h - 1;
                m.blocked[last] = false;
                m
            })
    })
}

/// Dijkstra by the `pathfinding` crate on the same moves, in integer micro-cells.
fn dijkstra_length(m: &CostMap) -> Option<f64> {
    let (w, h) = (m.geometry.width as i64, m.geometry.height as i64);
    let free =
        |c: i64, r: i64| c >= 0 && r >= 0 && c < w && r < h && !m.blocked[(r * w + c) as usize];
    let goal = (w - 1, h - 1);
    pathfinding::prelude::dijkstra(
        &(0i64, 0i64),
        |&(c, r)| {
            let mut next = Vec::new();
            for (dx, dy) in uw_core::NEIGHBOURS_8 {
                let diagonal = dx != 0 && dy != 0;
                if free(c + dx, r + dy) && (!diagonal || (free(c + dx, r) && free(c, r + dy))) {
                    next.push((
                        (c + dx, r + dy),
                        if diagonal { 1_414_214u64 } else { 1_000_000 },
                    ));
                }
            }
            next
        },
        |&p| p == goal,
    )
    .map(|(_, cost)| cost as f64 / 1e6)
}

proptest! {
    #[test]
    fn paths_never_enter_blocked_cells_or_cut_corners(m in random_map(), mode in prop_oneof![Just(Mode::Plain), Just(Mode::Semantic)]) {
        let goal = (m.geometry.width - 1, m.geometry.height - 1);
        let mut p = AStarPlanner::new(PlannerConfig { mode, smoothing: false, ..PlannerConfig::default() });
        if let Ok(path) = p.search(&m, (0, 0), goal) {
            prop_assert_eq!(path.cells.first(), Some(&(0, 0)));
            prop_assert_eq!(path.cells.last(), Some(&goal));
            for w in path.cells.windows(2) {
                let ((c0, r0), (c1, r1)) = (w[0], w[1]);
                prop_assert!(!m.blocked[m.geometry.index(c1, r1)]);
                prop_assert!(c0.abs_diff(c1) <= 1 && r0.abs_diff(r1) <= 1 && w[0] != w[1]);
                if c0 != c1 && r0 != r1 {
                    prop_assert!(!m.blocked[m.geometry.index(c1, r0)] && !m.blocked[m.geometry.index(c0, r1)], "corner cut at {:?}", w);
                }
            }
        }
    }

    #[test]
    fn zero_weights_give_dijkstra_optimum(m in random_map(), heuristic in prop_oneof![Just(Heuristic::Euclidean), Just(Heuristic::Octile)]) {
        let goal = (m.geometry.width - 1, m.geometry.height - 1);
        let reference = dijkstra_length(&m);
        for (mode, parallel_min_cells) in [Mode::Plain, Mode::Semantic].into_iter().flat_map(|mode| [(mode, 0), (mode, usize::MAX)]) {
            let mut p = AStarPlanner::new(PlannerConfig { mode, heuristic, w_err_loc: 0.0, w_bio: 0.0, w_smooth: 0.0, w_litter: 0.0, smoothing: false, parallel_min_cells });
            match (p.search(&m, (0, 0), goal), reference) {
                (Ok(path), Some(d)) => {
                    prop_assert!((path.cost - d).abs() < 1e-5, "{:?}: {} vs {}", mode, path.cost, d);
                    prop_assert!((path.length_cells - d).abs() < 1e-5);
                }
                (Err(PlanError::NoPath { .. }), None) => {}
                (got, want) => prop_assert!(false, "A* {:?} but Dijkstra {:?}", got, want),
            }
        }
    }

    #[test]
    fn heuristic_never_overestimates_in_optimal_modes(m in random_map()) {
        let goal = (m.geometry.width - 1, m.geometry.height - 1);
        for heuristic in [Heuristic::Euclidean, Heuristic::Octile] {
            // Semantic cost with all weights: the true remaining cost from every path cell is at
            // least the heuristic the search uses there.
            let mut p = AStarPlanner::new(PlannerConfig { heuristic, smoothing: false, ..PlannerConfig::default() });
            let Ok(path) = p.search(&m, (0, 0), goal) else { continue };
            for &(c, r) in &path.cells {
                let Ok(rest) = p.search(&m, (c, r), goal) else { continue };
                let h = p.heuristic_cost(&m, (c, r), goal);
                prop_assert!(h <= rest.cost + 1e-9, "h {} > cost {}", h, rest.cost);
            }
        }
    }
}

/// The semantic cost's weights, for [`semantic_dijkstra`].
#[derive(Debug, Clone, Copy)]
struct Weights {
    err: f64,
    bio: f64,
    smooth: f64,
    litter: f64,
}

/// The semantic cost by brute force: `pathfinding`'s Dijkstra over every (cell, heading) state,
/// costs in integer nano-units.
fn semantic_dijkstra(m: &CostMap, w: Weights) -> Option<f64> {
    let Weights {
        err: w_err,
        bio: w_bio,
        smooth: w_smooth,
        litter: w_litter,
    } = w;
    let (w, h) = (m.geometry.width as i64, m.geometry.height as i64);
    let free =
        |c: i64, r: i64| c >= 0 && r >= 0 && c < w && r < h && !m.blocked[(r * w + c) as usize];
    let goal = (w - 1, h - 1);
    pathfinding::prelude::dijkstra(
        &(0i64, 0i64, 8usize),
        |&(c, r, heading)| {
            let mut next = Vec::new();
            for (dir, &(dx, dy)) in uw_core::NEIGHBOURS_8.iter().enumerate() {
                let diagonal = dx != 0 && dy != 0;
                if !(free(c + dx, r + dy) && (!diagonal || (free(c + dx, r) && free(c, r + dy)))) {
                    continue;
                }
                let i = ((r + dy) * w + c + dx) as usize;
                let mut cost = if diagonal {
                    std::f64::consts::SQRT_2
                } else {
                    1.0
                };
                cost += w_err * f64::from(m.err_loc_m[i])
                    + w_bio * f64::from(m.bio_weight[i])
                    + w_litter * (1.0 - f64::from(m.litter_density[i]));
                if heading != 8 {
                    let diff = (dir + 8 - heading) % 8;
                    cost += w_smooth
                        * (1.0 - (diff.min(8 - diff) as f64 * std::f64::consts::FRAC_PI_4).cos());
                }
                next.push(((c + dx, r + dy, dir), (cost * 1e9).round() as u64));
            }
            next
        },
        |&(c, r, _)| (c, r) == goal,
    )
    .map(|(_, cost)| cost as f64 / 1e9)
}

proptest! {
    #[test]
    fn semantic_mode_finds_the_semantic_optimum(m in random_map(), w_err in 0.0f64..1.0, w_bio in 0.0f64..1.0, w_smooth in 0.0f64..1.0, w_litter in prop_oneof![Just(0.0f64), 0.0f64..1.0], both_ends: bool) {
        let goal = (m.geometry.width - 1, m.geometry.height - 1);
        let parallel_min_cells = if both_ends { 0 } else { usize::MAX };
        let mut p = AStarPlanner::new(PlannerConfig { w_err_loc: w_err, w_bio, w_smooth, w_litter, smoothing: false, parallel_min_cells, ..PlannerConfig::default() });
        let weights = Weights { err: w_err, bio: w_bio, smooth: w_smooth, litter: w_litter };
        match (p.search(&m, (0, 0), goal), semantic_dijkstra(&m, weights)) {
            (Ok(path), Some(best)) => prop_assert!((path.cost - best).abs() < 1e-6 * best.max(1.0), "A* {} vs optimum {}", path.cost, best),
            (Err(PlanError::NoPath { .. }), None) => {}
            (got, want) => prop_assert!(false, "A* {:?} but Dijkstra {:?}", got, want),
        }
    }
}
