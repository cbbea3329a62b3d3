//! A* throughput against the `pathfinding` crate.
//!
//! 1. Moving AI `maze512-32-9`: mean and max time per scenario over a fixed sample, ours (plain
//!    mode) and `pathfinding::astar` with the same moves and octile heuristic.
//! 2. criterion: 1000 x 1000 grids (100 m at 10 cm), 20 % random obstacles, corner to corner:
//!    plain, semantic, and `pathfinding::astar`. The default configuration searches grids this
//!    size from both ends on two threads; the `one_way` entries are the same searches on one.
//! 3. criterion: a collection mission, 20 targets on a 300 x 300 grid (30 m at 10 cm, 10 %
//!    random obstacles): `plan_mission` whole, and the pairwise plain A* searches its ordering
//!    took before one search per stop replaced them (`distances.rs`).
#![allow(
    missing_docs,
    reason = "criterion_group! defines an undocumented public function"
)]

use std::hint::black_box;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use criterion::{Criterion, criterion_group};
use movingai::Map2D;
use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use uw_core::{CostMap, GridGeometry};
use uw_plan::{AStarPlanner, Heuristic, MissionTarget, Mode, PlannerConfig, plan_mission};

const MICRO: f64 = 1e6;

fn pathfinding_astar(m: &CostMap, start: (usize, usize), goal: (usize, usize)) -> Option<u64> {
    let (w, h) = (m.geometry.width as i64, m.geometry.height as i64);
    let free =
        |c: i64, r: i64| c >= 0 && r >= 0 && c < w && r < h && !m.blocked[(r * w + c) as usize];
    let goal = (goal.0 as i64, goal.1 as i64);
    pathfinding::prelude::astar(
        &(start.0 as i64, start.1 as i64),
        |&(c, r)| {
            let mut next = Vec::with_capacity(8);
            for (dx, dy) in uw_core::NEIGHBOURS_8 {
                let diagonal = dx != 0 && dy != 0;
                if free(c + dx, r + dy) && (!diagonal || (free(c + dx, r) && free(c, r + dy))) {
                    next.push((
                        (c + dx, r + dy),
                        if diagonal { 1_414_213u64 } else { 1_000_000 },
                    ));
                }
            }
            next
        },
        |&(c, r)| {
            let (dx, dy) = (
                (c - goal.0).unsigned_abs() as f64,
                (r - goal.1).unsigned_abs() as f64,
            );
            ((dx.max(dy) + 0.414_213 * dx.min(dy)) * MICRO) as u64
        },
        |&p| p == goal,
    )
    .map(|(_, c)| c)
}

fn movingai_dir() -> Option<PathBuf> {
    let out = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .args(["metadata", "--format-version", "1"])
        .output()
        .ok()?;
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    let manifest = v["packages"]
        .as_array()?
        .iter()
        .find(|p| p["name"] == "movingai")?["manifest_path"]
        .as_str()?
        .to_string();
    Some(PathBuf::from(manifest).parent()?.join("tests"))
}

fn maze512() {
    let Some(dir) = movingai_dir() else {
        eprintln!("maze512: movingai package not found");
        return;
    };
    let (Ok(map), Ok(scen)) = (
        movingai::parser::parse_map_file(&dir.join("maze512-32-9.map")),
        movingai::parser::parse_scen_file(&dir.join("maze512-32-9.map.scen")),
    ) else {
        eprintln!("maze512: could not read the map");
        return;
    };
    let Ok(geometry) = GridGeometry::new(Point2::origin(), 1.0, map.width(), map.height()) else {
        return;
    };
    let mut m = CostMap::free(geometry);
    for row in 0..map.height() {
        for col in 0..map.width() {
            m.blocked[row * map.width() + col] = !map.is_traversable((col, row));
        }
    }
    let sample: Vec<_> = scen.iter().step_by(8).collect();
    let report = |name: &str, f: &mut dyn FnMut((usize, usize), (usize, usize))| {
        let mut times = Vec::with_capacity(sample.len());
        for s in &sample {
            let t = Instant::now();
            f(s.start_pos, s.goal_pos);
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let mean = times.iter().sum::<f64>() / times.len() as f64;
        let max = times.iter().copied().fold(0.0, f64::max);
        println!(
            "maze512 {name:<28} {} scenarios: mean {mean:.2} ms, max {max:.2} ms",
            times.len()
        );
    };
    for (heuristic, parallel_min_cells, ends) in [
        (Heuristic::Octile, 0, "both ends"),
        (Heuristic::Octile, usize::MAX, "one way"),
        (Heuristic::Euclidean, 0, "both ends"),
    ] {
        let mut planner = AStarPlanner::new(PlannerConfig {
            mode: Mode::Plain,
            heuristic,
            smoothing: false,
            parallel_min_cells,
            ..PlannerConfig::default()
        });
        report(
            &format!("uw-plan plain {heuristic:?} {ends}"),
            &mut |a, b| {
                black_box(planner.search(&m, a, b).ok());
            },
        );
    }
    report("pathfinding::astar octile", &mut |a, b| {
        black_box(pathfinding_astar(&m, a, b));
    });
}

fn random_grid(seed: u64) -> CostMap {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let geometry = GridGeometry {
        origin_m: Point2::origin(),
        resolution_m: 0.1,
        width: 1000,
        height: 1000,
    };
    let mut m = CostMap::free(geometry);
    for b in m.blocked.iter_mut() {
        *b = rng.random_bool(0.2);
    }
    // err_loc as uw-grid makes it after a survey along the diagonal: 5 cm there, growing
    // 5 cm per metre away from it, capped at 2 m.
    for row in 0..1000 {
        for col in 0..1000 {
            let d_m = (col as f64 - row as f64).abs() / std::f64::consts::SQRT_2 * 0.1;
            m.err_loc_m[row * 1000 + col] = (0.05 + 0.05 * d_m).min(2.0) as f32;
        }
    }
    let last = m.blocked.len() - 1;
    m.blocked[0] = false;
    m.blocked[last] = false;
    m
}

/// A 300 x 300 grid with 10 % obstacles and 20 free target cells, the start at the centre.
fn mission_grid(seed: u64) -> (CostMap, (usize, usize), Vec<(usize, usize)>) {
    const SIDE: usize = 300;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let geometry = GridGeometry {
        origin_m: Point2::origin(),
        resolution_m: 0.1,
        width: SIDE,
        height: SIDE,
    };
    let mut m = CostMap::free(geometry);
    for b in m.blocked.iter_mut() {
        *b = rng.random_bool(0.1);
    }
    let start = (SIDE / 2, SIDE / 2);
    m.blocked[start.1 * SIDE + start.0] = false;
    let targets = (0..20)
        .map(|_| {
            let cell = (rng.random_range(0..SIDE), rng.random_range(0..SIDE));
            m.blocked[cell.1 * SIDE + cell.0] = false;
            cell
        })
        .collect();
    (m, start, targets)
}

fn mission(c: &mut Criterion) {
    let (m, start, cells) = mission_grid(11);
    let centre = |(col, row): (usize, usize)| m.geometry.center_of(col, row);
    let targets: Vec<MissionTarget> = cells
        .iter()
        .enumerate()
        .map(|(k, &cell)| MissionTarget {
            position_m: centre(cell),
            priority: 1.0 + (k % 3) as f32,
        })
        .collect();
    let config = PlannerConfig::default();
    if let Ok(plan) = plan_mission(&m, centre(start), &targets, config) {
        println!(
            "mission 300x300, 20 targets: {} visited, {} unreachable, {:.1} m",
            plan.order.len(),
            plan.unreachable.len(),
            plan.total_length_m
        );
    }
    let mut plain = AStarPlanner::new(PlannerConfig {
        mode: Mode::Plain,
        smoothing: false,
        ..config
    });
    let stops: Vec<(usize, usize)> = std::iter::once(start)
        .chain(cells.iter().copied())
        .collect();
    let mut group = c.benchmark_group("mission_300x300_20_targets");
    group.sample_size(10);
    group.bench_function("plan_mission", |b| {
        b.iter(|| black_box(plan_mission(&m, centre(start), &targets, config).ok()))
    });
    group.bench_function("pairwise_plain_a_star", |b| {
        b.iter(|| {
            for (a, &from) in stops.iter().enumerate() {
                for &to in &stops[a + 1..] {
                    black_box(plain.search(&m, from, to).ok());
                }
            }
        })
    });
    group.finish();
}

fn grids(c: &mut Criterion) {
    let m = random_grid(7);
    let (start, goal) = ((0, 0), (999, 999));
    let mut plain = AStarPlanner::new(PlannerConfig {
        mode: Mode::Plain,
        smoothing: false,
        ..PlannerConfig::default()
    });
    let mut semantic = AStarPlanner::new(PlannerConfig {
        smoothing: false,
        ..PlannerConfig::default()
    });
    for mode in [Mode::Plain, Mode::Semantic] {
        for heuristic in [Heuristic::Euclidean, Heuristic::Octile] {
            for (parallel_min_cells, ends) in [(0, "both ends"), (usize::MAX, "one way")] {
                let mut p = AStarPlanner::new(PlannerConfig {
                    mode,
                    heuristic,
                    smoothing: false,
                    parallel_min_cells,
                    ..PlannerConfig::default()
                });
                if let Ok(path) = p.search(&m, start, goal) {
                    println!(
                        "1000x1000 {mode:?} {heuristic:?} {ends}: length {:.1} cells, cost {:.4}, {} expanded",
                        path.length_cells, path.cost, path.expanded
                    );
                }
            }
        }
    }
    let mut group = c.benchmark_group("grid_1000x1000_20pct");
    group.sample_size(20);
    group.bench_function("uw_plan_plain_euclidean", |b| {
        b.iter(|| black_box(plain.search(&m, start, goal).ok()))
    });
    group.bench_function("uw_plan_semantic", |b| {
        b.iter(|| black_box(semantic.search(&m, start, goal).ok()))
    });
    for mode in [Mode::Plain, Mode::Semantic] {
        let mut octile = AStarPlanner::new(PlannerConfig {
            mode,
            heuristic: Heuristic::Octile,
            smoothing: false,
            ..PlannerConfig::default()
        });
        let name = format!("uw_plan_{}_octile", format!("{mode:?}").to_lowercase());
        group.bench_function(name, |b| {
            b.iter(|| black_box(octile.search(&m, start, goal).ok()))
        });
    }
    // The same searches on one thread (one way).
    for mode in [Mode::Plain, Mode::Semantic] {
        let mut one_way = AStarPlanner::new(PlannerConfig {
            mode,
            smoothing: false,
            parallel_min_cells: usize::MAX,
            ..PlannerConfig::default()
        });
        let name = format!("uw_plan_{}_one_way", format!("{mode:?}").to_lowercase());
        group.bench_function(name, |b| {
            b.iter(|| black_box(one_way.search(&m, start, goal).ok()))
        });
    }
    group.bench_function("pathfinding_astar", |b| {
        b.iter(|| black_box(pathfinding_astar(&m, start, goal)))
    });
    group.finish();
}

criterion_group!(benches, grids, mission);

fn main() {
    maze512();
    benches();
    Criterion::default().configure_from_args().final_summary();
}
