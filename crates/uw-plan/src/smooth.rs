use nalgebra::Point2;
use uw_core::{CostMap, Route, Waypoint};

/// Samples per cell when checking a segment against the grid: dense enough that a segment
/// cannot pass a blocked cell (or its corner) unseen.
const SAMPLES_PER_CELL: f64 = 8.0;

/// Largest bio weight along a segment, `None` when it touches a blocked cell or leaves the
/// grid.
fn segment_bio(map: &CostMap, a: &Point2<f64>, b: &Point2<f64>) -> Option<f32> {
    let n = ((b - a).norm() / map.geometry.resolution_m * SAMPLES_PER_CELL)
        .ceil()
        .max(1.0) as usize;
    let mut worst = 0.0f32;
    for k in 0..=n {
        let p = a + (b - a) * (k as f64 / n as f64);
        let (c, r) = map.geometry.cell_of(&p)?;
        let i = map.geometry.index(c, r);
        if map.blocked[i] {
            return None;
        }
        worst = worst.max(map.bio_weight[i]);
    }
    Some(worst)
}

/// Whether every sample of a polyline lies in a free cell.
pub(crate) fn polyline_free(map: &CostMap, points: &[Point2<f64>]) -> bool {
    points
        .windows(2)
        .all(|w| segment_bio(map, &w[0], &w[1]).is_some())
}

fn bio_at(map: &CostMap, p: &Point2<f64>) -> f32 {
    map.geometry
        .cell_of(p)
        .map_or(1.0, |(c, r)| map.bio_weight[map.geometry.index(c, r)])
}

/// Shortcut, then round corners with the quadratic B-spline (see the crate docs).
pub fn smooth_path(map: &CostMap, cells: &[Point2<f64>]) -> Vec<Point2<f64>> {
    if cells.len() < 3 {
        return cells.to_vec();
    }
    // Greedy shortcut: from each kept point, the farthest later point reachable by a free
    // segment that is no closer to living things than the cells it replaces.
    const LOOKAHEAD: usize = 400;
    let mut polygon = vec![cells[0]];
    let mut i = 0;
    while i + 1 < cells.len() {
        let mut best = i + 1;
        let mut worst_bio_replaced = bio_at(map, &cells[i]).max(bio_at(map, &cells[i + 1]));
        for j in i + 2..cells.len().min(i + LOOKAHEAD) {
            worst_bio_replaced = worst_bio_replaced.max(bio_at(map, &cells[j]));
            match segment_bio(map, &cells[i], &cells[j]) {
                Some(bio) if bio <= worst_bio_replaced + 1e-6 => best = j,
                _ => {}
            }
        }
        polygon.push(cells[best]);
        i = best;
    }
    // Corner rounding.
    let mut out = vec![polygon[0]];
    for k in 1..polygon.len() - 1 {
        let (prev, corner, next) = (polygon[k - 1], polygon[k], polygon[k + 1]);
        let (into, out_of) = (prev - corner, next - corner);
        let (l_in, l_out) = (into.norm(), out_of.norm());
        let mut d = 0.5 * l_in.min(l_out);
        let mut rounded = None;
        for _ in 0..3 {
            let a = corner + into * (d / l_in);
            let b = corner + out_of * (d / l_out);
            let curve: Vec<Point2<f64>> = (0..=8)
                .map(|s| {
                    let t = f64::from(s) / 8.0;
                    Point2::from(
                        a.coords * (1.0 - t).powi(2)
                            + corner.coords * (2.0 * t * (1.0 - t))
                            + b.coords * t * t,
                    )
                })
                .collect();
            let mut with_ends = vec![*out.last().unwrap_or(&prev)];
            with_ends.extend(&curve);
            if polyline_free(map, &with_ends) {
                rounded = Some(curve);
                break;
            }
            d *= 0.5;
        }
        match rounded {
            Some(curve) => out.extend(curve),
            None => out.push(corner),
        }
    }
    out.push(polygon[polygon.len() - 1]);
    out.dedup_by(|a, b| (*a - *b).norm() < 1e-9);
    if polyline_free(map, &out) {
        out
    } else {
        cells.to_vec()
    }
}

/// Waypoints with headings (towards the next point; the last keeps the previous heading).
pub(crate) fn route_from_points(points: Vec<Point2<f64>>, expanded: usize) -> Route {
    let mut waypoints = Vec::with_capacity(points.len());
    let mut heading = 0.0;
    for (k, p) in points.iter().enumerate() {
        if let Some(next) = points.get(k + 1) {
            let d = next - p;
            heading = d.y.atan2(d.x);
        }
        waypoints.push(Waypoint {
            position_m: *p,
            heading_rad: heading,
        });
    }
    let length_m = points.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    Route {
        waypoints,
        length_m,
        expanded_nodes: expanded,
    }
}
