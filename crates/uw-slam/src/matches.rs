//! What the latest frame matched, as pixels, for scoring the tracker's matching against a
//! ground truth (uwnav-eval's matching accuracy on the simulator, which knows every pixel's
//! depth). The tracker keeps the indices as it goes; these methods turn them into pixels of
//! the frames they came from, so a caller with the true depth and poses of those frames can
//! check each match without knowing the map's internals.

use std::collections::{BTreeMap, HashMap};

use uw_core::Timestamp;

use crate::tracker::MonoTracker;

/// A feature seen in an earlier frame: that frame's stamp and the feature's pixel (OpenCV's
/// convention, pixel centres at integer coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The frame it was seen in.
    pub stamp: Timestamp,
    /// Where, pixels.
    pub pixel: (f32, f32),
}

/// One accepted match: a feature of the latest frame and what it was matched to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcceptedMatch {
    /// The latest frame's feature, pixels.
    pub pixel: (f32, f32),
    /// For a frame-to-map match, the map point's observation in the keyframe it was
    /// triangulated from; for a frame-to-frame match, the other frame's feature.
    pub reference: Observation,
}

/// The matches the latest frame's pose and map rest on.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameMatches {
    /// Every feature of the latest frame, pixels: a later frame's references are among them.
    pub features: Vec<(f32, f32)>,
    /// Frame to map: the inliers of the pose (empty for a frame not tracked).
    pub to_map: Vec<AcceptedMatch>,
    /// Frame to frame: the pairs this frame triangulated into new points (a keyframe's with
    /// the keyframe before it, an initialisation's with its reference view).
    pub to_frame: Vec<AcceptedMatch>,
}

impl MonoTracker {
    /// The latest frame's accepted matches. A map point whose reference keyframe no longer
    /// holds its feature (a culled keyframe) has no observation to give and is left out.
    pub fn last_matches(&self) -> FrameMatches {
        let features = &self.previous_features;
        let points: Vec<usize> = self.last_inliers.iter().map(|&(p, _)| p).collect();
        let to_map = self
            .last_inliers
            .iter()
            .zip(self.reference_observations(&points))
            .filter_map(|(&(_, k), reference)| {
                Some(AcceptedMatch {
                    pixel: *features.points.get(k)?,
                    reference: reference?,
                })
            })
            .collect();
        FrameMatches {
            features: features.points.clone(),
            to_map,
            to_frame: self.last_triangulated.clone(),
        }
    }

    /// The reference observation of every point in the local map the latest frame was
    /// searched against (live, seen within `local_map_frames`): what a frame-to-map match
    /// could have found.
    pub fn local_map_observations(&self) -> Vec<Observation> {
        let points: Vec<usize> = self
            .map
            .local_points(self.frame_index, self.config.local_map_frames)
            .collect();
        self.reference_observations(&points)
            .into_iter()
            .flatten()
            .collect()
    }

    /// Where each point was seen in the keyframe it was triangulated from: one pass over each
    /// reference keyframe's features, not one per point.
    fn reference_observations(&self, points: &[usize]) -> Vec<Option<Observation>> {
        let mut by_keyframe: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (n, &p) in points.iter().enumerate() {
            by_keyframe
                .entry(self.map.points[p].reference_keyframe)
                .or_default()
                .push(n);
        }
        let mut observations = vec![None; points.len()];
        for (kf, wanted) in by_keyframe {
            let Some(keyframe) = self.map.keyframes.get(kf) else {
                continue;
            };
            let feature_of: HashMap<usize, usize> = keyframe
                .point_of
                .iter()
                .enumerate()
                .filter_map(|(k, q)| q.map(|q| (q, k)))
                .collect();
            for n in wanted {
                observations[n] = feature_of
                    .get(&points[n])
                    .and_then(|&k| keyframe.features.points.get(k))
                    .map(|&pixel| Observation {
                        stamp: keyframe.stamp,
                        pixel,
                    });
            }
        }
        observations
    }

    /// Records pairs `(i in reference, j in features)` triangulated on this frame.
    pub(crate) fn record_triangulated(
        &mut self,
        reference_stamp: Timestamp,
        reference: &crate::features::Features,
        features: &crate::features::Features,
        pairs: impl IntoIterator<Item = (usize, usize)>,
    ) {
        self.last_triangulated
            .extend(pairs.into_iter().map(|(i, j)| AcceptedMatch {
                pixel: features.points[j],
                reference: Observation {
                    stamp: reference_stamp,
                    pixel: reference.points[i],
                },
            }));
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Vector3};

    use crate::test_scene::{Scene, TestResult, add_keyframe, stamp, tracker};
    use crate::tracker::State;

    fn near(a: (f32, f32), b: (f32, f32)) -> bool {
        (a.0 - b.0).hypot(a.1 - b.1) < 1e-3
    }

    #[test]
    fn a_tracked_frames_matches_name_the_pixels_of_the_same_scene_points() -> TestResult {
        let scene = Scene::new(300, 11);
        let mut t = tracker(false)?;
        add_keyframe(&mut t, &scene, &mut Vec::new(), Isometry3::identity(), 0.0)?;
        t.state = State::Tracking;
        let truth = Isometry3::new(
            Vector3::new(0.04, 0.01, -0.08),
            Vector3::new(0.0, 0.01, 0.0),
        );
        let (features, seen) = scene.seen_from(&truth);
        let (in_keyframe, seen_there) = scene.seen_from(&Isometry3::identity());
        let motion = t.predicted_motion(Some(0.1));
        t.step_tracking(&features, &[], &[], stamp(0.1)?, (&motion, Some(0.1)), &[])?;
        // What `step` does after each frame.
        t.previous_features = features.clone();
        let matches = t.last_matches();
        assert_eq!(matches.features, features.points);
        assert!(
            matches.to_map.len() > 250,
            "{} matches",
            matches.to_map.len()
        );
        for m in &matches.to_map {
            // The scene point at the match's pixel now is the one at its reference pixel.
            let k = features
                .points
                .iter()
                .position(|&p| near(p, m.pixel))
                .ok_or("no feature")?;
            let there = seen_there
                .iter()
                .position(|&i| i == seen[k])
                .ok_or("unseen before")?;
            assert_eq!(m.reference.stamp, stamp(0.0)?);
            assert!(near(m.reference.pixel, in_keyframe.points[there]), "{m:?}");
        }
        // Every point of the map was seen within the local window: all are there.
        assert_eq!(t.local_map_observations().len(), t.map.points.len());
        Ok(())
    }
}
