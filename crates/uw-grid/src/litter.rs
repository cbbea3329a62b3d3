//! The litter-density layer of the cost map: how much debris lies around each cell, for the
//! paper's litter-density term (uw-plan's `w_litter`).
//!
//! Each target (a connected patch of target-class cells, [`crate::SemanticGrid::targets`])
//! counts once within `radius_m` of its centre: a cell's count over the disc's area is debris
//! per square metre, and the layer is that divided by the map's largest, in [0, 1] (0
//! everywhere without targets or with a zero radius).

use uw_core::{GridGeometry, Target};

/// The layer for `targets` on `geometry`, row-major like every layer.
pub(crate) fn density(geometry: &GridGeometry, targets: &[Target], radius_m: f64) -> Vec<f32> {
    let mut count = vec![0u32; geometry.len()];
    if radius_m <= 0.0 || targets.is_empty() {
        return vec![0.0; geometry.len()];
    }
    let res = geometry.resolution_m;
    let reach = (radius_m / res).ceil() as i64;
    let (w, h) = (geometry.width as i64, geometry.height as i64);
    for target in targets {
        // The cell of the centre, or where it would be outside the grid.
        let col = ((target.position_m.x - geometry.origin_m.x) / res).floor() as i64;
        let row = ((target.position_m.y - geometry.origin_m.y) / res).floor() as i64;
        for r in (row - reach).max(0)..=(row + reach).min(h - 1) {
            for c in (col - reach).max(0)..=(col + reach).min(w - 1) {
                let centre = geometry.center_of(c as usize, r as usize);
                if (centre - target.position_m).norm() <= radius_m {
                    count[geometry.index(c as usize, r as usize)] += 1;
                }
            }
        }
    }
    let most = count.iter().copied().max().unwrap_or(0);
    if most == 0 {
        return vec![0.0; geometry.len()];
    }
    count.iter().map(|&n| n as f32 / most as f32).collect()
}

#[cfg(test)]
mod tests {
    use nalgebra::Point2;
    use uw_core::ClassId;

    use super::*;

    fn target(x: f64, y: f64) -> Target {
        Target {
            position_m: Point2::new(x, y),
            class_id: ClassId::PLASTIC,
            priority: 1.0,
            cells: 1,
        }
    }

    #[test]
    fn densest_where_targets_cluster_and_zero_far_from_all() {
        let g = GridGeometry {
            origin_m: Point2::origin(),
            resolution_m: 0.1,
            width: 100,
            height: 50,
        };
        // Two targets together at (2, 2), one alone at (8, 2); radius 1 m.
        let layer = density(
            &g,
            &[target(2.0, 2.0), target(2.2, 2.0), target(8.0, 2.0)],
            1.0,
        );
        let at = |x: f64, y: f64| {
            g.cell_of(&Point2::new(x, y))
                .map(|(c, r)| layer[g.index(c, r)])
        };
        assert_eq!(at(2.1, 2.0), Some(1.0));
        assert_eq!(at(8.0, 2.0), Some(0.5));
        assert_eq!(at(5.0, 2.0), Some(0.0));
        assert_eq!(at(5.0, 4.5), Some(0.0));
        assert!(layer.iter().all(|v| (0.0..=1.0).contains(v)));
        // A target outside the grid still counts on the cells within its reach.
        let edge = density(&g, &[target(-0.5, 2.0)], 1.0);
        assert_eq!(edge[g.index(0, 20)], 1.0);
        assert!(density(&g, &[], 1.0).iter().all(|&v| v == 0.0));
        assert!(
            density(&g, &[target(2.0, 2.0)], 0.0)
                .iter()
                .all(|&v| v == 0.0)
        );
    }
}
