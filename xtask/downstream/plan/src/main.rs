//! A route around a wall on a grid built from map points, with the packaged crates alone.
//! Prints the route length in metres.

use nalgebra::{Point2, Point3};
use uw_core::SemanticWorldPoint;
use uw_grid::{GridConfig, SemanticGrid};
use uw_plan::{AStarPlanner, PlannerConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let config = GridConfig {
        width_m: 5.0,
        height_m: 5.0,
        ..GridConfig::default()
    };
    let mut grid = SemanticGrid::new(config)?;
    // A wall at x = 2.5 m from y = 0 to 4 m, three points per cell.
    let wall: Vec<SemanticWorldPoint> = (0..40)
        .flat_map(|i| std::iter::repeat_n(i, 3))
        .map(|i| SemanticWorldPoint {
            point_in_world: Point3::new(2.55, 0.05 + 0.1 * f64::from(i), 0.0),
            class_id: None,
            cleaning_priority: 0.0,
            observations: 1,
        })
        .collect();
    grid.integrate_points(&wall)?;
    let mut planner = AStarPlanner::new(PlannerConfig::default());
    let route = planner.plan_route(
        &grid.cost_map(),
        Point2::new(1.0, 1.0),
        Point2::new(4.0, 1.0),
    )?;
    println!("{}", route.length_m);
    Ok(())
}
