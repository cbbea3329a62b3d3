//! The keyframe's local bundle adjustment, on a thread of its own (ORB-SLAM3 runs local
//! mapping beside tracking). A new keyframe copies out its window (poses, points and their
//! observations, with the older keyframes that hold it fixed); a thread adjusts the copy while
//! the next frame is converted and its features extracted; then the result is written back and
//! the rest of the keyframe's upkeep runs (the keyframe leaving the window culled or slimmed,
//! the loop search), before anything reads the map again: at the next frame, before optical
//! flow projects map points, else after extraction, which reads no map. So the map, and every
//! later frame, is what adjusting at the keyframe made it, to the bit; the keyframe frame's
//! own reported pose is tracking's rather than the adjusted one.

use std::sync::Arc;
use std::thread::JoinHandle;

use nalgebra::{Isometry3, Point3};
use uw_core::CameraIntrinsics;

use crate::SlamError;
use crate::bundle::{BundleConfig, Observation};
use crate::map::project;
use crate::tracker::MonoTracker;

/// A young map, with no older keyframes to hold it, fixes this many window keyframes (gauge
/// and scale); otherwise the oldest alone is fixed.
const YOUNG_MAP_FIXED_KEYFRAMES: usize = 2;
/// Observations reprojecting farther than this many Huber widths after adjustment are dropped.
const OUTLIER_HUBER_WIDTHS: f64 = 2.0;

/// A window's bundle adjustment, copied out of the map: the window's keyframes are
/// `first..`, then the fixed older ones; `window_points[i]` is the map index of `points[i]`.
#[derive(Debug)]
pub(crate) struct LocalBundle {
    first: usize,
    window: usize,
    window_points: Vec<usize>,
    poses: Vec<Isometry3<f64>>,
    fixed: Vec<bool>,
    points: Vec<Point3<f64>>,
    observations: Vec<Observation>,
}

/// What the adjustment made of a [`LocalBundle`]'s poses and points.
#[derive(Debug)]
pub(crate) struct Adjusted {
    poses: Vec<Isometry3<f64>>,
    points: Vec<Point3<f64>>,
}

impl LocalBundle {
    fn solve(&self, intrinsics: &CameraIntrinsics) -> Adjusted {
        let (mut poses, mut points) = (self.poses.clone(), self.points.clone());
        crate::bundle::adjust(
            intrinsics,
            &mut poses,
            &self.fixed,
            &mut points,
            &self.observations,
            &BundleConfig::default(),
        );
        Adjusted { poses, points }
    }
}

/// The newest keyframe's upkeep not finished yet.
#[derive(Debug)]
pub(crate) enum PendingLocalMapping {
    /// Nothing to adjust (a window of fewer than 3 keyframes).
    Nothing,
    /// Adjusting on its thread.
    Running(Arc<LocalBundle>, JoinHandle<Adjusted>),
    /// Adjusted here: on the tracking thread as configured, or where the system refused a
    /// thread.
    Done(Arc<LocalBundle>, Adjusted),
}

impl MonoTracker {
    /// Starts the newest keyframe's bundle adjustment on a thread; the rest of its upkeep
    /// waits for [`Self::settle_local_mapping`].
    /// Without [`crate::SlamConfig::local_mapping_thread`] all of it runs here.
    pub(crate) fn start_local_mapping(&mut self) -> Result<(), SlamError> {
        let on_thread = self.config.local_mapping_thread;
        let pending = match self.local_bundle() {
            None => PendingLocalMapping::Nothing,
            Some(bundle) if !on_thread => {
                let adjusted = bundle.solve(&self.intrinsics);
                PendingLocalMapping::Done(Arc::new(bundle), adjusted)
            }
            Some(bundle) => {
                let (bundle, intrinsics) = (Arc::new(bundle), self.intrinsics);
                let shared = Arc::clone(&bundle);
                match std::thread::Builder::new()
                    .name("uw-slam local mapping".into())
                    .spawn(move || shared.solve(&intrinsics))
                {
                    Ok(handle) => PendingLocalMapping::Running(bundle, handle),
                    Err(_) => {
                        let adjusted = bundle.solve(&intrinsics);
                        PendingLocalMapping::Done(bundle, adjusted)
                    }
                }
            }
        };
        self.pending_local_mapping = Some(pending);
        if on_thread {
            Ok(())
        } else {
            self.settle_local_mapping()
        }
    }

    /// Finishes the newest keyframe's upkeep, waiting for its adjustment: the adjusted poses
    /// and points written back, the observations that end far off dropped, the keyframe
    /// leaving the window culled or slimmed, the loop search; then optical flow follows the
    /// keyframe's points (those it has just triangulated too: else the next frame finds them
    /// only by descriptor, which repetitive texture defeats, and counts them as lost). A thread
    /// that panicked adjusted nothing.
    pub(crate) fn settle_local_mapping(&mut self) -> Result<(), SlamError> {
        let adjusted = match self.pending_local_mapping.take() {
            None => return Ok(()),
            Some(PendingLocalMapping::Nothing) => None,
            Some(PendingLocalMapping::Done(bundle, adjusted)) => Some((bundle, adjusted)),
            Some(PendingLocalMapping::Running(bundle, handle)) => {
                handle.join().ok().map(|adjusted| (bundle, adjusted))
            }
        };
        if let Some((bundle, adjusted)) = adjusted {
            self.apply_local_bundle(&bundle, adjusted);
        }
        self.retire_keyframe_leaving_window();
        self.close_loop()?;
        self.remember_tracks(&self.newest_keyframe_points());
        self.chain_from_newest_keyframe();
        Ok(())
    }

    /// The last `ba_window` keyframes and their points, with up to `ba_fixed_neighbours` older
    /// keyframes that see those points held fixed; `None` for a window under 3 keyframes.
    fn local_bundle(&self) -> Option<LocalBundle> {
        let n = self.map.keyframes.len();
        let window = self.config.ba_window.min(n);
        if window < 3 {
            return None;
        }
        let first = n - window;
        // The window's points by slot, as a dense index over every point: the search for
        // older keyframes below looks up each of their points, and at the keyframe cap that is
        // up to a million lookups a keyframe (a hash map's took tens of milliseconds).
        let mut slot_of: Vec<Option<u32>> = vec![None; self.map.points.len()];
        let mut window_points: Vec<usize> = Vec::new();
        let mut points = Vec::new();
        let mut observations = Vec::new();
        for (w, kf) in self.map.keyframes[first..].iter().enumerate() {
            for (f, p) in kf.point_of.iter().enumerate() {
                let Some(p) = *p else { continue };
                let slot = match slot_of[p] {
                    Some(slot) => slot as usize,
                    None => {
                        slot_of[p] = Some(points.len() as u32);
                        window_points.push(p);
                        points.push(self.map.points[p].position);
                        points.len() - 1
                    }
                };
                let (x, y) = kf.features.points[f];
                observations.push(Observation {
                    pose: w,
                    point: slot,
                    pixel: (f64::from(x), f64::from(y)),
                });
            }
        }
        let mut poses: Vec<Isometry3<f64>> = self.map.keyframes[first..]
            .iter()
            .map(|k| k.camera_from_map)
            .collect();
        // Older keyframes that see the window's points join, fixed, as in ORB-SLAM's local BA:
        // their observations tie the window to the map behind it, which holds the scale (4 of
        // them: KITTI 07 0.31 -> 0.23 m APE, calm preset seed 3 0.061 -> 0.017 m). Then the
        // oldest window keyframe alone is fixed; a young map, with no older keyframes, fixes
        // two (gauge and scale).
        let mut outside = 0;
        for older in (0..first).rev() {
            if outside >= self.config.ba_fixed_neighbours {
                break;
            }
            let kf = &self.map.keyframes[older];
            let pose = window + outside;
            let seen = kf.point_of.iter().enumerate().filter_map(|(f, p)| {
                let slot = slot_of[(*p)?]? as usize;
                let (x, y) = kf.features.points[f];
                Some(Observation {
                    pose,
                    point: slot,
                    pixel: (f64::from(x), f64::from(y)),
                })
            });
            let before = observations.len();
            observations.extend(seen);
            if observations.len() > before {
                poses.push(kf.camera_from_map);
                outside += 1;
            }
        }
        let fixed_in_window = if outside > 0 {
            1
        } else {
            YOUNG_MAP_FIXED_KEYFRAMES
        };
        // A map started after a loss shares no point with the old one: its first two
        // keyframes hold its gauge and scale as a young map's do.
        let origin = self.map_origin_keyframe..self.map_origin_keyframe + YOUNG_MAP_FIXED_KEYFRAMES;
        let fixed: Vec<bool> = (0..window + outside)
            .map(|w| w < fixed_in_window || w >= window || origin.contains(&(first + w)))
            .collect();
        Some(LocalBundle {
            first,
            window,
            window_points,
            poses,
            fixed,
            points,
            observations,
        })
    }

    /// Writes an adjustment back (nothing has changed the map since it was copied out) and
    /// drops the window's observations that now reproject far off.
    fn apply_local_bundle(&mut self, bundle: &LocalBundle, adjusted: Adjusted) {
        let first = bundle.first;
        let window_poses = &adjusted.poses[..bundle.window];
        for (kf, pose) in self.map.keyframes[first..].iter_mut().zip(window_poses) {
            kf.camera_from_map = *pose;
        }
        for (&p, position) in bundle.window_points.iter().zip(&adjusted.points) {
            self.map.points[p].position = *position;
        }
        let limit = OUTLIER_HUBER_WIDTHS * BundleConfig::default().huber_px;
        for kf in &mut self.map.keyframes[first..] {
            for (f, p) in kf.point_of.iter_mut().enumerate() {
                let Some(index) = *p else { continue };
                let (x, y) = kf.features.points[f];
                let good = project(
                    &self.intrinsics,
                    &kf.camera_from_map,
                    &self.map.points[index].position,
                )
                .is_some_and(|q| (q.x - f64::from(x)).hypot(q.y - f64::from(y)) <= limit);
                if !good {
                    *p = None;
                }
            }
        }
        if let Some(last) = self.map.keyframes.last() {
            self.camera_from_map = last.camera_from_map;
        }
    }
}
