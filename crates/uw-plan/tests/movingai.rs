//! The plain mode against the Moving AI Lab benchmark: every sampled scenario's optimal length.
//!
//! The maps and scenario files ship inside the `movingai` crate's package (its `tests/` folder);
//! we find that folder through `cargo metadata` and read them with the crate's parser.

use std::path::PathBuf;
use std::process::Command;

use movingai::Map2D;
use movingai::parser::{parse_map_file, parse_scen_file};
use nalgebra::Point2;
use uw_core::{CostMap, GridGeometry};
use uw_plan::{AStarPlanner, Heuristic, Mode, PlannerConfig};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn movingai_dir() -> Result<PathBuf, Box<dyn std::error::Error>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()?;
    let metadata: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let manifest = metadata["packages"]
        .as_array()
        .and_then(|p| p.iter().find(|p| p["name"] == "movingai"))
        .and_then(|p| p["manifest_path"].as_str())
        .ok_or("movingai not in cargo metadata")?;
    Ok(PathBuf::from(manifest)
        .parent()
        .ok_or("manifest without folder")?
        .join("tests"))
}

/// Moving AI maps as cost maps: `.` and `G` are free, everything else blocked (these maps have
/// no swamp or water).
pub fn cost_map(map: &movingai::MovingAiMap) -> Result<CostMap, uw_core::CoreError> {
    let geometry = GridGeometry::new(Point2::origin(), 1.0, map.width(), map.height())?;
    let mut m = CostMap::free(geometry);
    for row in 0..map.height() {
        for col in 0..map.width() {
            m.blocked[row * map.width() + col] = !map.is_traversable((col, row));
        }
    }
    Ok(m)
}

fn check(map_name: &str, every: usize) -> TestResult {
    let dir = movingai_dir()?;
    let map = parse_map_file(&dir.join(map_name))?;
    let scenarios = parse_scen_file(&dir.join(format!("{map_name}.scen")))?;
    let m = cost_map(&map)?;
    let mut worst = 0.0f64;
    let mut checked = 0;
    for heuristic in [Heuristic::Euclidean, Heuristic::Octile] {
        let mut planner = AStarPlanner::new(PlannerConfig {
            mode: Mode::Plain,
            heuristic,
            smoothing: false,
            ..PlannerConfig::default()
        });
        for s in scenarios.iter().step_by(every) {
            let path = planner.search(&m, s.start_pos, s.goal_pos)?;
            let diff = (path.length_cells - s.optimal_length).abs();
            worst = worst.max(diff);
            assert!(
                diff <= 1e-3,
                "{map_name} {:?} -> {:?}: {} vs optimal {}",
                s.start_pos,
                s.goal_pos,
                path.length_cells,
                s.optimal_length
            );
            checked += 1;
        }
    }
    eprintln!("{map_name}: {checked} searches, worst difference to the optimal length {worst:.2e}");
    Ok(())
}

#[test]
fn maze512_scenarios_have_optimal_length() -> TestResult {
    // Every 40th of the 8,010 scenarios: all lengths, from 1 to over 1,000 cells.
    check("maze512-32-9.map", 40)
}

#[test]
fn arena_scenarios_have_optimal_length() -> TestResult {
    check("arena.map", 1)
}
