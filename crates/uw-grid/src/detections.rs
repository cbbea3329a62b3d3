//! Detections in the grid: boxes placed at the depth of the map points inside them (or at a
//! given range), and moving things forgotten where the camera sees their place without them.

use nalgebra::{Point2, Point3};
use uw_core::Detection;

use crate::grid::{GridError, SemanticGrid, offset_index};

impl SemanticGrid {
    /// Places detections seen from `world_from_camera`: at the median depth of map points
    /// inside the box when enough are there (for a biological box at most `range_m`: its points
    /// are the background), else at `range_m`; the footprint is the box's width at that depth.
    pub fn integrate_detections(
        &mut self,
        world_from_camera: &nalgebra::Isometry3<f64>,
        intrinsics: &uw_core::CameraIntrinsics,
        detections: &[Detection],
        range_m: f64,
    ) -> Result<(), GridError> {
        if !range_m.is_finite() || range_m <= 0.0 {
            return Err(GridError::NonFinite("detection range"));
        }
        let camera_from_world = world_from_camera.inverse();
        // Map points in front of the camera: (point in the world, point in the camera).
        let in_front: Vec<(Point3<f64>, Point3<f64>)> = self
            .points
            .iter()
            .chain(self.snapshot.iter().map(|p| &p.point_in_world))
            .map(|p| (*p, camera_from_world * p))
            .filter(|(_, c)| c.z > 0.0)
            .collect();
        self.clear_bio_seen(world_from_camera, &in_front, intrinsics, detections);
        let points_in_camera: Vec<Point3<f64>> = in_front.iter().map(|(_, c)| *c).collect();
        for d in detections {
            let mut depths: Vec<f64> = points_in_camera
                .iter()
                .filter(|p| {
                    intrinsics
                        .project(p)
                        .is_some_and(|px| d.bbox.contains(px.x as f32, px.y as f32))
                })
                .map(|p| p.z)
                .collect();
            let depth = if depths.len() >= self.config.min_points_in_box {
                depths.sort_by(f64::total_cmp);
                let median = depths[depths.len() / 2];
                // SLAM keeps no features on biological (moving) things, so the points inside
                // such a box are the seabed behind it: they bound its range, they do not give
                // it. Placed at the seabed, a fish would land too far and too large.
                if self.config.bio_classes.contains(&d.class_id) {
                    median.min(range_m)
                } else {
                    median
                }
            } else {
                range_m
            };
            let (u, v) = d.bbox.center();
            let centre = world_from_camera
                * intrinsics.unproject(&Point2::new(f64::from(u), f64::from(v)), depth);
            let radius_m =
                0.5 * f64::from(d.bbox.width().max(d.bbox.height())) * depth / intrinsics.fx;
            // A biological box is avoided through its clearance, and forgotten once seen gone
            // (`clear_bio_seen`): it leaves no obstacle evidence that would outlive it.
            let hit = self.in_band(centre.z) && !self.config.bio_classes.contains(&d.class_id);
            let Some((col, row)) = self.geometry.cell_of(&centre.xy()) else {
                self.out_of_bounds += 1;
                continue;
            };
            // Every cell whose centre lies in the footprint disc (never less than the cell
            // holding the centre): a lattice disc is 8-connected, so one object is one target.
            let res = self.geometry.resolution_m;
            let radius_m = radius_m.max(0.75 * res);
            let reach = (radius_m / res).ceil() as i64 + 1;
            let footprint: Vec<usize> = (-reach..=reach)
                .flat_map(|dy| (-reach..=reach).map(move |dx| (dx, dy)))
                .filter_map(|(dx, dy)| {
                    let j = offset_index(&self.geometry, col, row, dx, dy)?;
                    let c = self
                        .geometry
                        .center_of(j % self.geometry.width, j / self.geometry.width);
                    let inside = (c - centre.xy()).norm() <= radius_m || (dx, dy) == (0, 0);
                    inside.then_some(j)
                })
                .collect();
            for j in footprint {
                self.add_to_cell(j, Some(d.class_id), d.cleaning_priority, hit);
            }
        }
        Ok(())
    }

    /// Clears the biological votes of the cells whose seabed this frame sees outside every
    /// biological box, within `bio_clear_range_m`: whatever lived there has moved on. The
    /// seabed is the median height of the map points in view; rays through a 16-pixel lattice
    /// meet it. A biological thing in view keeps its cells: its own box covers them.
    fn clear_bio_seen(
        &mut self,
        world_from_camera: &nalgebra::Isometry3<f64>,
        in_front: &[(Point3<f64>, Point3<f64>)],
        intrinsics: &uw_core::CameraIntrinsics,
        detections: &[Detection],
    ) {
        const STEP_PX: usize = 16;
        // Finite and >= 0 (checked at construction).
        let range = self.config.bio_clear_range_m;
        if range == 0.0 {
            return;
        }
        let (w, h) = (
            f64::from(intrinsics.width_px),
            f64::from(intrinsics.height_px),
        );
        let in_image = |px: &Point2<f64>| (0.0..w).contains(&px.x) && (0.0..h).contains(&px.y);
        let mut heights: Vec<f64> = in_front
            .iter()
            .filter(|(_, c)| c.z <= range && intrinsics.project(c).is_some_and(|px| in_image(&px)))
            .map(|(p, _)| p.z)
            .collect();
        if heights.len() < self.config.min_points_in_box {
            return;
        }
        heights.sort_by(f64::total_cmp);
        let seabed_z = heights[heights.len() / 2];
        let bio_boxes: Vec<_> = detections
            .iter()
            .filter(|d| self.config.bio_classes.contains(&d.class_id))
            .map(|d| d.bbox)
            .collect();
        let origin = world_from_camera.translation.vector;
        let mut seen = Vec::new();
        for v in (STEP_PX / 2..intrinsics.height_px as usize).step_by(STEP_PX) {
            for u in (STEP_PX / 2..intrinsics.width_px as usize).step_by(STEP_PX) {
                let (u, v) = (u as f64, v as f64);
                if bio_boxes.iter().any(|b| b.contains(u as f32, v as f32)) {
                    continue;
                }
                // The ray's point at depth 1; `s` is then the depth along the optical axis.
                let ray = world_from_camera.rotation
                    * intrinsics.unproject(&Point2::new(u, v), 1.0).coords;
                if ray.z > -1e-6 {
                    continue;
                }
                let s = (seabed_z - origin.z) / ray.z;
                if !(s > 0.0 && s <= range) {
                    continue;
                }
                let hit = origin + ray * s;
                if let Some((col, row)) = self.geometry.cell_of(&Point2::new(hit.x, hit.y)) {
                    seen.push(self.geometry.index(col, row));
                }
            }
        }
        seen.sort_unstable();
        seen.dedup();
        let k = usize::from(self.config.num_classes);
        for i in seen {
            for c in self
                .config
                .bio_classes
                .iter()
                .filter(|c| c.0 < self.config.num_classes)
            {
                self.class_counts[i * k + usize::from(c.0)] = 0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, UnitQuaternion, Vector3};
    use uw_core::{BoundingBox, CameraIntrinsics, ClassId, GridMapper, MapObservation};

    use super::*;
    use crate::grid::GridConfig;
    use crate::grid::tests::{cell, grid, point};

    #[test]
    fn detections_are_placed_at_range_and_form_targets() -> Result<(), Box<dyn std::error::Error>> {
        let mut g = grid()?;
        let k = CameraIntrinsics::new(500.0, 500.0, 320.0, 240.0, 640, 480)?;
        // Camera 4 m above (2, 3), looking straight down: optical z = world -z.
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let world_from_camera =
            Isometry3::from_parts(nalgebra::Translation3::new(2.0, 3.0, 1.0), down);
        let d = Detection {
            bbox: BoundingBox::new(300.0, 220.0, 340.0, 260.0)?,
            class_id: ClassId::PLASTIC,
            score: 0.9,
            cleaning_priority: 1.0,
        };
        g.integrate(&MapObservation::Detections {
            world_from_camera,
            intrinsics: k,
            detections: vec![d],
            range_m: 4.0,
        })?;
        let targets = g.targets();
        assert_eq!(targets.len(), 1, "{targets:?}");
        let t = &targets[0];
        assert!((t.position_m - Point2::new(2.0, 3.0)).norm() < 0.1, "{t:?}");
        assert_eq!(t.priority, 1.0);
        assert!(t.cells >= 9, "a 40 px box at 4 m is 0.32 m wide: {t:?}");
        Ok(())
    }

    #[test]
    fn a_fish_is_forgotten_once_its_place_is_seen_without_it()
    -> Result<(), Box<dyn std::error::Error>> {
        let mut g = SemanticGrid::new(GridConfig {
            bio_clear_range_m: 5.0,
            ..grid()?.config().clone()
        })?;
        let k = CameraIntrinsics::new(500.0, 500.0, 320.0, 240.0, 640, 480)?;
        // Seabed points at z = -6 (below the obstacle band) around (5, 5); the camera 4.5 m
        // above, looking down.
        let mut seabed = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                let (x, y) = (4.0 + 0.1 * f64::from(i), 4.0 + 0.1 * f64::from(j));
                seabed.push(point(x, y, -6.0, None));
            }
        }
        g.integrate(&MapObservation::MapSnapshot(seabed))?;
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let world_from_camera =
            Isometry3::from_parts(nalgebra::Translation3::new(5.0, 5.0, -1.5), down);
        let fish = Detection {
            bbox: BoundingBox::new(300.0, 220.0, 340.0, 260.0)?,
            class_id: ClassId::BIO,
            score: 0.9,
            cleaning_priority: 0.0,
        };
        let frame = |detections: Vec<Detection>| MapObservation::Detections {
            world_from_camera,
            intrinsics: k,
            detections,
            range_m: 2.0,
        };
        let (col, row) = g
            .geometry()
            .cell_of(&Point2::new(5.0, 5.0))
            .ok_or("outside")?;
        // Placed at the 2 m range (its box's points are the seabed behind it), inside the
        // obstacle band, yet no obstacle evidence: its clearance is what keeps the vehicle off.
        g.integrate(&frame(vec![fish.clone()]))?;
        assert_eq!(g.class_at(col, row), Some(ClassId::BIO));
        let i = cell(&g, 5.0, 5.0)?;
        assert_eq!(g.obstacle_hits[i], 0);
        // Still there in the next frame: its own box keeps its cells.
        g.integrate(&frame(vec![fish]))?;
        assert_eq!(g.class_at(col, row), Some(ClassId::BIO));
        // Gone: the seabed there is seen without a box.
        g.integrate(&frame(Vec::new()))?;
        assert_eq!(g.class_at(col, row), None);
        assert!(!g.cost_map().blocked[i]);
        // With clearing off, it stays.
        let mut keep = SemanticGrid::new(GridConfig {
            bio_clear_range_m: 0.0,
            ..g.config().clone()
        })?;
        keep.integrate(&frame(vec![Detection {
            bbox: BoundingBox::new(300.0, 220.0, 340.0, 260.0)?,
            class_id: ClassId::BIO,
            score: 0.9,
            cleaning_priority: 0.0,
        }]))?;
        keep.integrate(&frame(Vec::new()))?;
        assert_eq!(keep.class_at(col, row), Some(ClassId::BIO));
        Ok(())
    }
}
