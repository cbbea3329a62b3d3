//! Local mapping (ORB-SLAM3's LocalMapping): a new keyframe triangulates its unmatched
//! features against the previous keyframe's, then the last `ba_window` keyframes and their
//! points are bundle-adjusted (with older keyframes that see those points held fixed, on a
//! thread of its own: `local_bundle.rs`), the observations that end far off are dropped, and
//! the keyframe leaving the window is culled or slimmed. Loop detection follows
//! ([`crate::loop_closure`]).

use std::collections::HashMap;

use nalgebra::Isometry3;
use uw_core::{Detection, Timestamp};

use crate::SlamError;
use crate::features::{Descriptor, Features, MATCH_RATIO, match_mutual};
use crate::map::Keyframe;
use crate::tracker::MonoTracker;

/// Keyframe culling ([`MonoTracker::is_redundant`]): ORB-SLAM's 90 % and 3 observers, among
/// the live keyframes from this many before the keyframe to the newest.
const CULL_REDUNDANT_FRACTION: f64 = 0.9;
const CULL_MIN_OTHER_OBSERVERS: usize = 3;
const CULL_NEIGHBOURS: usize = 16;

impl MonoTracker {
    pub(crate) fn make_keyframe(
        &mut self,
        stamp: Timestamp,
        features: &Features,
        pose: Isometry3<f64>,
        inliers: &[(usize, usize)],
        followed: Option<&[(usize, usize)]>,
        detections: &[Detection],
    ) -> Result<(), SlamError> {
        self.settle_local_mapping()?;
        // Before this keyframe culls: the ends of a loop edge just verified are spared.
        self.settle_loop_verification()?;
        let mut point_of = vec![None; features.len()];
        for &(p, k) in inliers {
            point_of[k] = Some(p);
        }
        if let Some(last) = self.map.keyframes.last() {
            // With optical flow, its chains from the last keyframe (repetitive texture defeats
            // a descriptor match); without, mutual descriptor matches of the free features.
            let matches: Vec<(usize, usize)> = match followed {
                Some(chains) => chains
                    .iter()
                    .copied()
                    .filter(|&(i, j)| last.point_of.get(i) == Some(&None) && point_of[j].is_none())
                    .collect(),
                None => {
                    let free_new: Vec<usize> = (0..features.len())
                        .filter(|&k| point_of[k].is_none())
                        .collect();
                    let free_old: Vec<usize> = (0..last.features.len())
                        .filter(|&k| last.point_of[k].is_none())
                        .collect();
                    let a: Vec<Descriptor> = free_old
                        .iter()
                        .map(|&k| last.features.descriptors[k])
                        .collect();
                    let b: Vec<Descriptor> =
                        free_new.iter().map(|&k| features.descriptors[k]).collect();
                    match_mutual(&a, &b, self.config.max_descriptor_distance, MATCH_RATIO)
                        .into_iter()
                        .map(|(i, j)| (free_old[i], free_new[j]))
                        .collect()
                }
            };
            let last_pose = last.camera_from_map;
            let last_features = last.features.clone();
            let new_points =
                self.triangulate(&last_pose, &last_features, &pose, features, &matches, None)?;
            let last_index = self.map.keyframes.len() - 1;
            let last_stamp = self.map.keyframes[last_index].stamp;
            let pairs: Vec<(usize, usize)> = new_points.iter().map(|&(i, j, _)| (i, j)).collect();
            self.record_triangulated(last_stamp, &last_features, features, pairs);
            for (i, j, p) in new_points {
                let index = self.add_point(
                    p,
                    features.descriptors[j],
                    features.points[j],
                    detections,
                    last_index + 1,
                );
                point_of[j] = Some(index);
                self.map.keyframes[last_index].point_of[i] = Some(index);
            }
        }
        self.map.keyframes.push(Keyframe {
            stamp,
            camera_from_map: pose,
            features: features.clone(),
            point_of,
            bow: self.bow_of(features),
            culled: false,
        });
        self.frames_since_keyframe = 0;
        // The rest of the keyframe's upkeep (adjustment, culling, loop search) is finished by
        // `settle_local_mapping` before anything reads the map again (`local_bundle.rs`).
        self.start_local_mapping()
    }

    /// What happens to the keyframe that has just left the bundle-adjustment window: it is
    /// culled if redundant ([`Self::is_redundant`]) or a revisit of a covered place
    /// (`revisits.rs`), with the points only it holds, else slimmed to the features that hold a
    /// map point. Past the window nothing reads a keyframe's other features (bundle adjustment
    /// reads an older keyframe's observations, loop verification its points' descriptors), so
    /// slimming moves no result; it takes a keyframe from about 80 to about 20 KiB. A culled
    /// keyframe keeps its stamp and pose (the keyframe trajectory stays whole; a loop
    /// correction moves it with the live keyframe before it) and drops its features, points
    /// and bag of words. The map's first keyframe and the ends of loop edges are never culled.
    pub(crate) fn retire_keyframe_leaving_window(&mut self) {
        let Some(k) = self
            .map
            .keyframes
            .len()
            .checked_sub(self.config.ba_window + 1)
        else {
            return;
        };
        if let Some(stale) = self.stalest_keyframe_beyond_cap(k) {
            self.cull(stale);
        }
        if self.map.keyframes[k].culled {
            return;
        }
        let cull = self.may_cull(k)
            && ((self.config.cull_keyframes && self.is_redundant(k))
                || (self.config.bounded_map && self.revisits_covered_place(k)));
        if cull {
            self.cull(k);
            return;
        }
        let kf = &mut self.map.keyframes[k];
        let observed: Vec<usize> = (0..kf.point_of.len())
            .filter(|&f| kf.point_of[f].is_some())
            .collect();
        if observed.len() < kf.point_of.len() {
            kf.features = kf.features.select(&observed);
            kf.point_of = observed.iter().map(|&f| kf.point_of[f]).collect();
        }
    }

    /// Whether keyframe `k` may be culled: not the map's first, not the end of a loop edge.
    fn may_cull(&self, k: usize) -> bool {
        k > 0 && !self.loop_edges.iter().any(|e| e.i == k || e.j == k)
    }

    /// Culls keyframe `k` with the points only it holds; its stamp and pose stay.
    fn cull(&mut self, k: usize) {
        self.remove_points_held_only_by(k);
        let kf = &mut self.map.keyframes[k];
        kf.culled = true;
        kf.features = Features::default();
        kf.point_of = Vec::new();
        kf.bow = Vec::new();
    }

    /// Where the live keyframes exceed [`crate::SlamConfig::max_live_keyframes`], the one at or
    /// before `retired` (the keyframe leaving the window) whose points were seen longest ago,
    /// among those that may be culled (the first such, on a tie).
    fn stalest_keyframe_beyond_cap(&self, retired: usize) -> Option<usize> {
        let cap = self.config.max_live_keyframes?;
        let live = self.map.keyframes.iter().filter(|k| !k.culled).count();
        if live <= cap {
            return None;
        }
        // Once the cap binds this runs at every keyframe over every live keyframe's points
        // (about a million): each point's last sighting in one dense array (0 for a dead
        // point, as for a keyframe without points), and a keyframe is left as soon as one of
        // its points is as fresh as the stalest so far.
        let last_seen: Vec<usize> = self
            .map
            .points
            .iter()
            .map(|p| if p.alive { p.last_seen() } else { 0 })
            .collect();
        let mut stalest: Option<(usize, usize)> = None;
        for k in (0..=retired).filter(|&k| !self.map.keyframes[k].culled && self.may_cull(k)) {
            let bound = stalest.map_or(usize::MAX, |(_, seen)| seen);
            let mut freshest = 0;
            for &p in self.map.keyframes[k].point_of.iter().flatten() {
                freshest = freshest.max(last_seen[p]);
                if freshest >= bound {
                    break;
                }
            }
            if freshest < bound {
                stalest = Some((k, freshest));
            }
        }
        stalest.map(|(k, _)| k)
    }

    /// ORB-SLAM's redundancy test: at least [`CULL_REDUNDANT_FRACTION`] of the keyframe's
    /// points are seen by [`CULL_MIN_OTHER_OBSERVERS`] other live keyframes among those from
    /// [`CULL_NEIGHBOURS`] before it to the newest. Points only one other keyframe shares do
    /// not count: ORB-SLAM's map-point culling would already have removed them (seen by at
    /// most two keyframes).
    fn is_redundant(&self, k: usize) -> bool {
        let mut seen_by: HashMap<usize, usize> = self.map.keyframes[k]
            .point_of
            .iter()
            .flatten()
            .filter(|&&p| self.map.points[p].alive)
            .map(|&p| (p, 0))
            .collect();
        let first = k.saturating_sub(CULL_NEIGHBOURS);
        for (j, kf) in self.map.keyframes.iter().enumerate().skip(first) {
            if j == k || kf.culled {
                continue;
            }
            for p in kf.point_of.iter().flatten() {
                if let Some(count) = seen_by.get_mut(p) {
                    *count += 1;
                }
            }
        }
        let counted = seen_by.values().filter(|&&c| c >= 2).count();
        let redundant = seen_by
            .values()
            .filter(|&&c| c >= CULL_MIN_OTHER_OBSERVERS)
            .count();
        counted > 0 && redundant as f64 >= CULL_REDUNDANT_FRACTION * counted as f64
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::test_scene::{Scene, TestResult, add_keyframe, camera_at, stamp, tracker};

    #[test]
    fn a_keyframe_whose_points_others_see_is_culled_and_one_seeing_its_own_is_kept() -> TestResult {
        let (shared, own) = (Scene::new(200, 9), Scene::new(200, 10));
        let mut t = tracker(false)?;
        t.config.cull_keyframes = true;
        let mut index = Vec::new();
        let window = t.config.ba_window;
        // Keyframe 1 alone sees `own`; every other keyframe sees `shared`.
        for k in 0..window + 3 {
            let scene = if k == 1 { &own } else { &shared };
            let pose = camera_at(Vector3::new(0.02 * k as f64, 0.0, 0.0));
            let mut scene_index = if k == 1 { Vec::new() } else { index.clone() };
            add_keyframe(&mut t, scene, &mut scene_index, pose, k as f64)?;
            if k != 1 {
                index = scene_index;
            } else {
                // Two features of its own without a map point: slimmed away on retirement.
                let kf = t.map.keyframes.last_mut().ok_or("no keyframe")?;
                let extra = kf.features.select(&[0, 1]);
                kf.features.points.extend(extra.points);
                kf.features.octaves.extend(extra.octaves);
                kf.features.angles.extend(extra.angles);
                kf.features.descriptors.extend(extra.descriptors);
                kf.point_of.extend([None, None]);
            }
            t.retire_keyframe_leaving_window();
        }
        let kfs = &t.map.keyframes;
        // Keyframe 0 is the map's origin; 1 is the only view of its points; 2 left the
        // window with every point seen by many others.
        assert_eq!(
            kfs.iter().map(|k| k.culled).collect::<Vec<_>>()[..3],
            [false, false, true]
        );
        assert!(kfs[2].features.is_empty() && kfs[2].point_of.is_empty());
        assert_eq!(
            kfs[1].features.len(),
            own.points.len(),
            "slimmed to its points"
        );
        assert!(kfs[1].point_of.iter().all(Option::is_some));
        assert_eq!(
            kfs[2].camera_from_map,
            camera_at(Vector3::new(0.04, 0.0, 0.0))
        );
        assert!(
            kfs[3..].iter().all(|k| !k.culled),
            "only keyframes out of the window"
        );
        Ok(())
    }

    /// Beyond `max_live_keyframes`, the keyframes whose points were seen longest ago go first
    /// (with their points), the map's first stays, and one seen again recently stays too.
    #[test]
    fn past_the_cap_the_stalest_keyframes_are_culled_with_their_points() -> TestResult {
        for cap in [None, Some(10)] {
            let mut t = tracker(false)?;
            t.config.max_live_keyframes = cap;
            for k in 0..16 {
                // Each keyframe its own place and points, last seen at frame k.
                t.frame_index = k;
                let scene = Scene::new(100, 20 + k as u64);
                let pose = camera_at(Vector3::new(2.0 * k as f64, 0.0, 0.0));
                add_keyframe(&mut t, &scene, &mut Vec::new(), pose, k as f64)?;
                if k == 3 {
                    let last = t.map.points.len();
                    for p in last - 100..last {
                        t.map.saw(p, 1000);
                    }
                }
                t.retire_keyframe_leaving_window();
            }
            let culled: Vec<usize> = (0..16).filter(|&k| t.map.keyframes[k].culled).collect();
            match cap {
                None => assert!(culled.is_empty(), "{culled:?}"),
                Some(_) => {
                    assert_eq!(culled, [1, 2, 4, 5, 6, 7]);
                    // Only the live keyframes' points are left (no two share one).
                    let held: usize = t.map.keyframes.iter().map(|k| k.point_of.len()).sum();
                    assert_eq!(t.map_point_count(), held);
                }
            }
        }
        Ok(())
    }

    #[test]
    fn a_keyframe_triangulates_what_the_previous_one_saw_unmapped() -> TestResult {
        let mapped = Scene::new(200, 9);
        let unmapped = Scene::new(200, 10);
        let mut t = tracker(false)?;
        let mut index = Vec::new();
        add_keyframe(&mut t, &mapped, &mut index, Isometry3::identity(), 0.0)?;
        let second = camera_at(Vector3::new(0.3, 0.0, 0.0));
        add_keyframe(&mut t, &mapped, &mut index, second, 1.0)?;
        // The second keyframe also saw the unmapped points, without map points yet.
        let (extra, _) = unmapped.seen_from(&second);
        let kf = t.map.keyframes.last_mut().ok_or("no keyframe")?;
        kf.features.points.extend(extra.points);
        kf.features.octaves.extend(extra.octaves);
        kf.features.angles.extend(extra.angles);
        kf.features.descriptors.extend(extra.descriptors);
        kf.point_of.resize(kf.features.len(), None);
        let before = t.map.points.len();
        // A third view of both.
        let third = camera_at(Vector3::new(0.6, 0.05, 0.1));
        let (mut features, seen) = mapped.seen_from(&third);
        let inliers: Vec<(usize, usize)> = seen
            .iter()
            .enumerate()
            .filter_map(|(k, &s)| index[s].map(|p| (p, k)))
            .collect();
        let (new, new_seen) = unmapped.seen_from(&third);
        features.points.extend(new.points);
        features.octaves.extend(new.octaves);
        features.angles.extend(new.angles);
        features.descriptors.extend(new.descriptors);
        t.make_keyframe(stamp(2.0)?, &features, third, &inliers, None, &[])?;
        t.settle_local_mapping()?;
        assert_eq!(t.map.keyframes.len(), 3);
        let added = &t.map.points[before..];
        assert!(
            added.len() >= new_seen.len() * 9 / 10,
            "{} of {}",
            added.len(),
            new_seen.len()
        );
        for p in added {
            let truth = unmapped
                .descriptors
                .iter()
                .position(|d| *d == p.descriptor)
                .map(|i| unmapped.points[i])
                .ok_or("a new point with an unknown descriptor")?;
            assert!((p.position - truth).norm() < 1e-3);
        }
        // Exact observations: bundle adjustment leaves the true poses where they are.
        for (kf, truth) in t
            .map
            .keyframes
            .iter()
            .zip([Isometry3::identity(), second, third])
        {
            assert!(
                (kf.camera_from_map.translation.vector - truth.translation.vector).norm() < 1e-6
            );
        }
        Ok(())
    }
}
