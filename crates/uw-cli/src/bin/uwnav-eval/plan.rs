//! `cargo xtask eval plan` (`uwnav-eval eval plan`): the decision layer on a simulated mission (the paper's Table 3).
//!
//! The grid is built the way the pipeline builds it: labelled map points on every object and
//! unlabelled ones on the seabed (the simulator's ground truth, so the planner is measured on
//! a known map; `mission.rs` measures it on the grid the pipeline builds from uw-slam), and the
//! vehicle's poses with the covariance of
//! the simulator's pose sensor. Then a collection
//! tour over the debris the grid holds, semantic planner against plain.

use std::path::Path;
use std::time::Instant;

use anyhow::Result;
use nalgebra::{Matrix6, Point2, Point3};
use serde_json::{Value, json};
use uw_core::{ClassId, GridMapper, MapObservation, PoseWithCovariance, SemanticWorldPoint};
use uw_grid::{GridConfig, Overlay, SemanticGrid};
use uw_plan::{MissionTarget, Mode, PlannerConfig, plan_mission, route_metrics};
use uw_sim::{Preset, SimConfig, Simulation};

pub struct PlanResult {
    pub json: Value,
    pub rows: Vec<Vec<String>>,
    pub data: String,
}

fn object_points(sim: &Simulation) -> Vec<SemanticWorldPoint> {
    let mut points = Vec::new();
    for o in &sim.world.objects {
        let c = o.center_at(0.0);
        // A ring of surface points at three heights, as a feature-based map sees an object.
        for ring in 0..3 {
            let el = (f64::from(ring) - 1.0) * 0.6;
            for k in 0..16 {
                let az = f64::from(k) / 16.0 * std::f64::consts::TAU;
                let p = Point3::new(
                    c.x + o.radius_m * el.cos() * az.cos(),
                    c.y + o.radius_m * el.cos() * az.sin(),
                    c.z + o.half_height_m * el.sin(),
                );
                points.push(SemanticWorldPoint {
                    point_in_world: p,
                    class_id: Some(o.class_id),
                    cleaning_priority: o.cleaning_priority,
                    observations: 3,
                });
            }
        }
    }
    // The seabed: unlabelled points every 0.5 m, which the height band must not turn into
    // obstacles.
    let [ax, ay] = sim.config.area_m;
    let (mut x, step) = (0.0, 0.5);
    while x < ax {
        let mut y = 0.0;
        while y < ay {
            points.push(SemanticWorldPoint {
                point_in_world: Point3::new(x, y, sim.world.seabed_z(x, y)),
                class_id: None,
                cleaning_priority: 0.0,
                observations: 3,
            });
            y += step;
        }
        x += step;
    }
    points
}

pub fn evaluate(seed: u64, out: &Path) -> Result<PlanResult> {
    let mut config = SimConfig::preset(Preset::Current, seed);
    config.duration_s = 120.0;
    let sim = Simulation::new(config)?;
    let grid_config = uw_pipeline::sim::sim_grid_config(&sim, &GridConfig::default());
    let mut grid = SemanticGrid::new(grid_config.clone())?;
    let started = Instant::now();
    grid.integrate(&MapObservation::MapPoints(object_points(&sim)))?;
    let sigma = sim.config.noise.pose_sigma_m.max(1e-3);
    let mut cov = Matrix6::zeros();
    for i in 0..6 {
        cov[(i, i)] = sigma * sigma;
    }
    for s in sim.ground_truth().iter().step_by(100) {
        grid.integrate(&MapObservation::Pose(PoseWithCovariance::new(
            s.stamp,
            s.world_from_body,
            cov,
        )?))?;
    }
    let grid_ms = started.elapsed().as_secs_f64() * 1e3;
    let map = grid.cost_map();
    let targets: Vec<MissionTarget> = grid
        .targets()
        .iter()
        .map(|t| MissionTarget {
            position_m: t.position_m,
            priority: t.priority,
        })
        .collect();
    let g = *grid.geometry();
    let bio_cells: Vec<Point2<f64>> = (0..g.height)
        .flat_map(|r| (0..g.width).map(move |c| (c, r)))
        .filter(|&(c, r)| grid.class_at(c, r) == Some(ClassId::BIO))
        .map(|(c, r)| g.center_of(c, r))
        .collect();
    let start = Point2::new(1.0, 1.0);
    let mut rows = Vec::new();
    let mut results = serde_json::Map::new();
    let mut overlays = Vec::new();
    for (name, planner, rgb) in [
        (
            "semantic (paper cost, B-spline)",
            PlannerConfig::default(),
            (230, 20, 200),
        ),
        (
            "semantic + litter density (w_litter 0.2)",
            PlannerConfig {
                w_litter: LITTER_WEIGHT,
                ..PlannerConfig::default()
            },
            (20, 150, 60),
        ),
        (
            "plain A* (f = g + h, no smoothing)",
            PlannerConfig {
                mode: Mode::Plain,
                smoothing: false,
                ..PlannerConfig::default()
            },
            (40, 40, 40),
        ),
    ] {
        let t = Instant::now();
        let plan = plan_mission(&map, start, &targets, planner)?;
        let plan_ms = t.elapsed().as_secs_f64() * 1e3;
        let mut route = uw_core::Route {
            waypoints: Vec::new(),
            length_m: 0.0,
            expanded_nodes: 0,
        };
        for leg in &plan.legs {
            route.waypoints.extend(&leg.waypoints);
            route.length_m += leg.length_m;
            route.expanded_nodes += leg.expanded_nodes;
        }
        let m = route_metrics(&route, &g, &bio_cells, grid_config.bio_clearance_m);
        let collected: f32 = plan.order.iter().map(|&k| targets[k].priority).sum();
        let efficiency = if route.length_m > 0.0 {
            f64::from(collected) / route.length_m * 100.0
        } else {
            0.0
        };
        rows.push(vec![
            name.to_string(),
            format!(
                "{}/{} ({} unreachable)",
                plan.order.len(),
                targets.len(),
                plan.unreachable.len()
            ),
            format!("{:.1}", route.length_m),
            format!("{} / {:.0}", m.turns, m.total_turn_deg),
            format!("{:.2}", m.min_bio_clearance_m),
            if m.bio_avoidance_ok {
                "100 %".into()
            } else {
                "violated".into()
            },
            format!("{efficiency:.2}"),
            format!("{plan_ms:.1}"),
        ]);
        overlays.push(Overlay {
            label: name.split(' ').next().unwrap_or(name).to_string(),
            points_m: route.waypoints.iter().map(|w| w.position_m).collect(),
            rgb,
        });
        results.insert(
            name.to_string(),
            json!({
                "targets": targets.len(), "collected": plan.order.len(), "unreachable": plan.unreachable,
                "order": plan.order, "length_m": route.length_m, "turns": m.turns, "total_turn_deg": m.total_turn_deg,
                "min_bio_clearance_m": m.min_bio_clearance_m, "bio_avoidance_success": m.bio_avoidance_ok,
                "collection_efficiency_per_100m": efficiency, "planning_time_ms": plan_ms,
                "expanded_nodes": route.expanded_nodes, "config": planner,
            }),
        );
    }
    grid.save(&out.join("grid.json"))?;
    grid.render_png(&out.join("plan.png"), &overlays)?;
    let json = json!({
        "sim": { "seed": seed, "preset": "current", "objects": sim.world.objects.len() },
        "grid": { "cells": [g.width, g.height], "resolution_m": g.resolution_m, "build_ms": grid_ms, "bio_cells": bio_cells.len(), "config": grid_config },
        "planners": results,
    });
    std::fs::write(
        out.join("plan.json"),
        serde_json::to_string_pretty(&json)? + "\n",
    )?;
    Ok(PlanResult {
        json,
        rows,
        data: format!(
            "uw-sim seed {seed}, preset current: {} objects ({} debris targets in the grid), {}x{} cells of {:.1} m, start (1, 1)",
            sim.world.objects.len(),
            targets.len(),
            g.width,
            g.height,
            g.resolution_m
        ),
    })
}

/// The litter-density weight Table 3's extra row measures (the paper gives none): as large as
/// the biological weight, so that the term can move routes as much.
const LITTER_WEIGHT: f64 = 0.2;

pub const HEADER: [&str; 8] = [
    "planner",
    "targets collected",
    "length [m]",
    "turns / total [deg]",
    "min bio clearance [m]",
    "bio avoidance",
    "priority per 100 m",
    "planning [ms]",
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulated_missions_avoid_bio_and_collect_every_reachable_target() -> Result<()> {
        for seed in 1..=3 {
            let out =
                std::env::temp_dir().join(format!("uwnav-plan-{seed}-{}", std::process::id()));
            std::fs::create_dir_all(&out)?;
            let r = evaluate(seed, &out)?;
            for (name, p) in r.json["planners"]
                .as_object()
                .map(|o| o.iter().collect::<Vec<_>>())
                .unwrap_or_default()
            {
                let unreachable = p["unreachable"].as_array().map_or(0, Vec::len) as u64;
                assert_eq!(p["bio_avoidance_success"], true, "seed {seed} {name}: {p}");
                assert_eq!(
                    p["collected"].as_u64(),
                    p["targets"].as_u64().map(|t| t - unreachable),
                    "seed {seed} {name}"
                );
                assert!(
                    p["targets"].as_u64().is_some_and(|t| t >= 5),
                    "seed {seed}: too few targets"
                );
            }
            assert!(out.join("plan.png").is_file() && out.join("grid.json").is_file());
            std::fs::remove_dir_all(&out)?;
        }
        Ok(())
    }
}
