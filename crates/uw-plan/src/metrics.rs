use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use uw_core::{GridGeometry, Route};

/// How good a route is, the paper's Table 3 and more.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RouteMetrics {
    /// Length along the waypoints, metres.
    pub length_m: f64,
    /// Heading changes larger than 5 degrees between consecutive segments.
    pub turns: usize,
    /// Sum of the heading changes, degrees.
    pub total_turn_deg: f64,
    /// Closest distance between the centre of a cell the route passes through and a
    /// biological cell centre, metres (infinite without any).
    pub min_bio_clearance_m: f64,
    /// No route cell within the required clearance.
    pub bio_avoidance_ok: bool,
}

/// Measures a route against biological cells (their centres, world metres) and the clearance
/// the vehicle must keep. The route is sampled every 2 cm and each sample stands for the cell it
/// falls in, so the figure is the grid's own notion of clearance.
pub fn route_metrics(
    route: &Route,
    geometry: &GridGeometry,
    bio_cells_m: &[Point2<f64>],
    required_clearance_m: f64,
) -> RouteMetrics {
    let pts: Vec<Point2<f64>> = route.waypoints.iter().map(|w| w.position_m).collect();
    let mut turns = 0;
    let mut total_turn = 0.0;
    let headings: Vec<f64> = pts
        .windows(2)
        .filter(|w| (w[1] - w[0]).norm() > 1e-9)
        .map(|w| (w[1].y - w[0].y).atan2(w[1].x - w[0].x))
        .collect();
    for h in headings.windows(2) {
        let mut d = (h[1] - h[0]).abs() % std::f64::consts::TAU;
        if d > std::f64::consts::PI {
            d = std::f64::consts::TAU - d;
        }
        total_turn += d;
        if d > 5f64.to_radians() {
            turns += 1;
        }
    }
    let mut cells = Vec::new();
    for w in pts.windows(2) {
        let n = ((w[1] - w[0]).norm() / 0.02).ceil().max(1.0) as usize;
        cells.extend(
            (0..=n)
                .filter_map(|k| geometry.cell_of(&(w[0] + (w[1] - w[0]) * (k as f64 / n as f64)))),
        );
    }
    cells.extend(pts.first().and_then(|p| geometry.cell_of(p)));
    cells.sort_unstable();
    cells.dedup();
    let min_clearance = cells
        .iter()
        .map(|&(c, r)| geometry.center_of(c, r))
        .flat_map(|p| bio_cells_m.iter().map(move |b| (p - b).norm()))
        .fold(f64::INFINITY, f64::min);
    RouteMetrics {
        length_m: route.length_m,
        turns,
        total_turn_deg: total_turn.to_degrees(),
        min_bio_clearance_m: min_clearance,
        bio_avoidance_ok: min_clearance >= required_clearance_m,
    }
}
