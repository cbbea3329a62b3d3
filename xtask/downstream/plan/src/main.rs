//! A route around a wall on a grid built from map points, with the packaged crates alone, sent
//! through a ROS 2 bag (uw-ros) and read back. Prints the length of the route read back, metres.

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
    let bag = std::env::temp_dir().join(format!("downstream-route-{}.mcap", std::process::id()));
    let stamp = uw_core::Timestamp::new(1.0)?;
    let mut writer = uw_ros::BagWriter::create(&bag)?;
    writer.write("/route", 1_000_000_000, &uw_ros::convert::path(stamp, &route.waypoints, 0.0))?;
    writer.finish()?;
    let contents = uw_ros::BagReader::open(&bag)?.read(|topic| topic == "/route")?;
    std::fs::remove_file(&bag)?;
    let path: uw_ros::msg::Path = contents.messages.first().ok_or("no route in the bag")?.decode()?;
    let length_m: f64 = path
        .poses
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0].pose.position, w[1].pose.position);
            (b.x - a.x).hypot(b.y - a.y)
        })
        .sum();
    println!("{length_m}");
    Ok(())
}
