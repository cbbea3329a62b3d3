//! A map bounded by the places seen, not by the time spent (long missions): a keyframe that
//! leaves the bundle-adjustment window where an older keyframe already views the same place
//! from about the same pose is culled, and the points that only it holds are removed and their
//! slots reused. A survey that flies its lanes again, or a vehicle that holds station, then
//! stops growing the map once the area is covered; a first pass over new ground (every KITTI
//! frame, a short mission) culls nothing.
//!
//! "The same pose" is judged against the keyframe's own scene depth, so the test does not
//! depend on the map's scale: camera centres within [`REVISIT_DEPTH_FRACTION`] of the median
//! depth of its points, and optical axes within [`REVISIT_AXIS_DEG`]. Only keyframes older
//! than the culling neighbourhood count, so a keyframe is never culled for its own pass.

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};

use crate::map::Keyframe;
use crate::tracker::MonoTracker;

/// Camera centres closer than this fraction of the keyframe's median point depth are the
/// same place (0.25 m at a 2.5 m altitude).
const REVISIT_DEPTH_FRACTION: f64 = 0.1;
/// Optical axes within this angle view the same way, degrees.
const REVISIT_AXIS_DEG: f64 = 15.0;
/// Keyframes this recent are the keyframe's own pass, not a revisit.
const REVISIT_MIN_AGE_KEYFRAMES: usize = 16;

/// A keyframe's camera centre and optical axis in the map frame.
fn centre_and_axis(kf: &Keyframe) -> (Point3<f64>, Vector3<f64>) {
    let map_from_camera = kf.camera_from_map.inverse();
    (
        Point3::from(map_from_camera.translation.vector),
        map_from_camera.rotation * Vector3::z(),
    )
}

impl MonoTracker {
    /// Whether keyframe `k` views a place that a live keyframe at least
    /// [`REVISIT_MIN_AGE_KEYFRAMES`] older already views from about the same pose.
    pub(crate) fn revisits_covered_place(&self, k: usize) -> bool {
        let kf = &self.map.keyframes[k];
        let mut depths: Vec<f64> = kf
            .point_of
            .iter()
            .flatten()
            .filter(|&&p| self.map.points[p].alive)
            .map(|&p| (kf.camera_from_map * self.map.points[p].position).z)
            .filter(|z| z.is_finite() && *z > 0.0)
            .collect();
        if depths.is_empty() {
            return false;
        }
        let middle = depths.len() / 2;
        let median_depth = *depths.select_nth_unstable_by(middle, f64::total_cmp).1;
        let radius = REVISIT_DEPTH_FRACTION * median_depth;
        let min_cos = REVISIT_AXIS_DEG.to_radians().cos();
        let (centre, axis) = centre_and_axis(kf);
        self.map.keyframes[..k.saturating_sub(REVISIT_MIN_AGE_KEYFRAMES)]
            .iter()
            .filter(|old| !old.culled)
            .any(|old| {
                let (old_centre, old_axis) = centre_and_axis(old);
                (old_centre - centre).norm() < radius && old_axis.dot(&axis) > min_cos
            })
    }

    /// Removes the points that keyframe `k` (about to be culled) holds and no other live
    /// keyframe does; their slots are reused by later points. The points it shares that had it
    /// as their reference keyframe take the newest live keyframe holding them instead (a loop
    /// correction moves a point with its reference keyframe, and a culled one only follows
    /// the live keyframe before it).
    pub(crate) fn remove_points_held_only_by(&mut self, k: usize) {
        // A mark per point slot, not a hash set: the scan below touches every live keyframe's
        // points (about a million at the keyframe cap). The freed slots are given back in
        // index order, so a run reuses the same slots every time (a hash set's order differs
        // from process to process, and so did the 900 s survey's figures).
        let mut mine: Vec<usize> = self.map.keyframes[k]
            .point_of
            .iter()
            .flatten()
            .copied()
            .filter(|&p| self.map.points[p].alive)
            .collect();
        mine.sort_unstable();
        mine.dedup();
        let mut newest_holder: HashMap<usize, usize> = HashMap::new();
        let mut is_mine = vec![false; self.map.points.len()];
        for &p in &mine {
            is_mine[p] = true;
        }
        for (j, kf) in self.map.keyframes.iter().enumerate() {
            if j == k || kf.culled {
                continue;
            }
            for &p in kf.point_of.iter().flatten() {
                if is_mine[p] {
                    newest_holder.insert(p, j);
                }
            }
        }
        for &p in &mine {
            let point = &mut self.map.points[p];
            match newest_holder.get(&p).copied() {
                Some(j) if point.reference_keyframe == k => point.reference_keyframe = j,
                Some(_) => {}
                None => {
                    point.alive = false;
                    point.class_votes = Vec::new();
                    self.map.free_slots.push(p);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use nalgebra::Vector3;

    use crate::test_scene::{Scene, TestResult, add_keyframe, camera_at, tracker};

    /// Keyframes along a line and back again over the same poses: the second pass revisits.
    #[test]
    fn a_second_pass_over_the_same_poses_is_culled_and_its_points_freed() -> TestResult {
        let mut t = tracker(false)?;
        let window = t.config.ba_window;
        let steps = super::REVISIT_MIN_AGE_KEYFRAMES + window;
        let mut first_pass_points = 0;
        for k in 0..2 * steps {
            // Each keyframe sees points of its own (a fresh scene), the second pass at the
            // first pass's positions.
            let x = 0.05 * (k % steps) as f64;
            let scene = Scene::new(60, 100 + k as u64);
            let mut index = Vec::new();
            add_keyframe(
                &mut t,
                &scene,
                &mut index,
                camera_at(Vector3::new(x, 0.0, 0.0)),
                k as f64,
            )?;
            t.retire_keyframe_leaving_window();
            if k + 1 == steps {
                first_pass_points = t.map.alive_points();
            }
        }
        let culled: Vec<bool> = t.map.keyframes.iter().map(|k| k.culled).collect();
        let retired = 2 * steps - window;
        assert!(
            culled[..steps].iter().all(|c| !c),
            "the first pass is new ground"
        );
        assert!(
            culled[steps..retired].iter().all(|c| *c),
            "every retired keyframe of the second pass: {culled:?}"
        );
        assert!(
            culled[retired..].iter().all(|c| !c),
            "the window is never culled"
        );
        // The culled keyframes' points (seen by no one else) are gone: the map holds the
        // first pass and the window.
        let window_points: usize = t.map.keyframes[retired..]
            .iter()
            .map(|k| k.point_of.len())
            .sum();
        assert_eq!(t.map.alive_points(), first_pass_points + window_points);
        // Freed in index order, keyframe by keyframe: the same run reuses the same slots.
        let freed = &t.map.free_slots;
        assert!(freed.len() > 100 && freed.is_sorted(), "{freed:?}");
        let slots = t.map.points.len();
        let scene = Scene::new(1, 999);
        t.add_point(scene.points[0], scene.descriptors[0], (10.0, 10.0), &[], 0);
        assert_eq!(t.map.points.len(), slots, "a freed slot is reused");
        Ok(())
    }

    #[test]
    fn points_shared_with_live_keyframes_stay_and_move_to_a_live_reference() -> TestResult {
        let mut t = tracker(false)?;
        let window = t.config.ba_window;
        let steps = super::REVISIT_MIN_AGE_KEYFRAMES + window;
        // The second pass sees one scene throughout: its points are made by its first
        // keyframe (their reference), which is culled, and held by every later one.
        let shared = Scene::new(60, 7);
        let mut shared_index = Vec::new();
        for k in 0..2 * steps {
            let x = 0.05 * (k % steps) as f64;
            let pose = camera_at(Vector3::new(x, 0.0, 0.0));
            if k < steps {
                add_keyframe(
                    &mut t,
                    &Scene::new(60, 100 + k as u64),
                    &mut Vec::new(),
                    pose,
                    k as f64,
                )?;
            } else {
                add_keyframe(&mut t, &shared, &mut shared_index, pose, k as f64)?;
            }
            t.retire_keyframe_leaving_window();
        }
        assert!(t.map.keyframes[steps].culled);
        let held: HashSet<usize> = t
            .map
            .keyframes
            .iter()
            .filter(|k| !k.culled)
            .flat_map(|k| k.point_of.iter().flatten().copied())
            .collect();
        let mut kept = 0;
        for &p in shared_index.iter().flatten() {
            let point = &t.map.points[p];
            // A point only the culled keyframes saw (at the edge of their view) is gone.
            assert_eq!(point.alive, held.contains(&p), "point {p}");
            if point.alive {
                kept += 1;
                assert!(!t.map.keyframes[point.reference_keyframe].culled);
            }
        }
        assert!(kept > 0);
        Ok(())
    }

    #[test]
    fn a_keyframe_seeing_another_way_or_elsewhere_is_new_ground() -> TestResult {
        let mut t = tracker(false)?;
        let scene = Scene::new(60, 7);
        let mut index = Vec::new();
        add_keyframe(&mut t, &scene, &mut index, camera_at(Vector3::zeros()), 0.0)?;
        for k in 1..=super::REVISIT_MIN_AGE_KEYFRAMES {
            let mut index = Vec::new();
            let far = camera_at(Vector3::new(10.0 * k as f64, 0.0, 0.0));
            add_keyframe(
                &mut t,
                &Scene::new(60, 10 + k as u64),
                &mut index,
                far,
                k as f64,
            )?;
        }
        let last = super::REVISIT_MIN_AGE_KEYFRAMES + 1;
        // The same centre as keyframe 0, turned 30 degrees about the vertical.
        let turned = nalgebra::Isometry3::rotation(Vector3::y() * 30f64.to_radians());
        add_keyframe(&mut t, &scene, &mut index, turned, last as f64)?;
        assert!(!t.revisits_covered_place(last));
        let mut index = Vec::new();
        add_keyframe(
            &mut t,
            &scene,
            &mut index,
            camera_at(Vector3::zeros()),
            99.0,
        )?;
        assert!(t.revisits_covered_place(last + 1));
        Ok(())
    }
}
