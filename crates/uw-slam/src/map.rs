//! The map (ORB-SLAM3's Map, MapPoint and KeyFrame): points with their descriptor, class votes
//! and reference keyframe; keyframes with their features and the point each one sees; and
//! two-view triangulation with the checks every new point passes.

use std::collections::BTreeSet;

use nalgebra::{Isometry3, Point2, Point3};
use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Vector};
use opencv::prelude::*;
use uw_core::{CameraIntrinsics, ClassId, Detection, SemanticMapPoint, Timestamp};

use crate::SlamError;
use crate::convert::projection_matrix;
use crate::features::{Descriptor, Features};
use crate::tracker::MonoTracker;
use crate::vocabulary::BowVector;

/// Nearest depth in front of a camera that a point may project from, metres of map scale.
const MIN_PROJECTION_DEPTH: f64 = 1e-6;

/// A triangulated point whose homogeneous weight is below this is at infinity: dropped.
const MIN_HOMOGENEOUS_WEIGHT: f64 = 1e-12;

#[derive(Debug, Clone)]
pub(crate) struct MapPoint {
    pub(crate) position: Point3<f64>,
    pub(crate) descriptor: Descriptor,
    pub(crate) observations: u32,
    /// The frame it was last seen in: written only by [`Map::saw`], which keeps
    /// [`Map::local_points`]'s candidates in step.
    last_seen: usize,
    /// Votes per class id (index), from the boxes it was seen in.
    pub(crate) class_votes: Vec<u32>,
    pub(crate) priority: f32,
    /// The keyframe it was triangulated from: a loop correction moves it with that keyframe.
    pub(crate) reference_keyframe: usize,
    /// False once fused into an older point by a loop closure, or removed with the culled
    /// keyframe that alone held it (its slot is then reused: `Map::free_slots`).
    pub(crate) alive: bool,
}

impl MapPoint {
    /// A point triangulated from `reference_keyframe` (seen in it and one other view), with
    /// no class votes; not yet seen by any frame until [`Map::saw`] says so.
    pub(crate) fn new(
        position: Point3<f64>,
        descriptor: Descriptor,
        reference_keyframe: usize,
    ) -> Self {
        Self {
            position,
            descriptor,
            observations: 2,
            last_seen: 0,
            class_votes: Vec::new(),
            priority: 0.0,
            reference_keyframe,
            alive: true,
        }
    }

    pub(crate) fn last_seen(&self) -> usize {
        self.last_seen
    }
}

#[derive(Debug, Clone)]
pub(crate) struct Keyframe {
    pub(crate) stamp: Timestamp,
    pub(crate) camera_from_map: Isometry3<f64>,
    pub(crate) features: Features,
    /// Map point of each feature.
    pub(crate) point_of: Vec<Option<usize>>,
    /// Bag-of-words vector (empty without loop closure).
    pub(crate) bow: BowVector,
    /// Culled as redundant (`local_mapping.rs`): stamp and pose only, no features.
    pub(crate) culled: bool,
}

/// Every point and keyframe, indexed by position (a fused point stays, marked dead, so that
/// indices held by keyframes stay valid).
#[derive(Debug, Clone, Default)]
pub(crate) struct Map {
    pub(crate) points: Vec<MapPoint>,
    pub(crate) keyframes: Vec<Keyframe>,
    /// Slots of removed points that no keyframe refers to any more (`revisits.rs`), reused by
    /// new points.
    pub(crate) free_slots: Vec<usize>,
    /// Every point whose `last_seen` was set since it last went stale, in index order: a
    /// superset of the local map ([`Map::local_points`]), so that a search of the local map
    /// costs the local map and not every slot of a long mission's map.
    recently_seen: BTreeSet<usize>,
}

impl Map {
    /// Point `p` seen at frame `frame_index`.
    pub(crate) fn saw(&mut self, p: usize, frame_index: usize) {
        self.points[p].last_seen = frame_index;
        self.recently_seen.insert(p);
    }

    /// The local map at frame `frame_index`, in index order: live points seen within the last
    /// `local_map_frames` frames.
    pub(crate) fn local_points(
        &self,
        frame_index: usize,
        local_map_frames: usize,
    ) -> impl Iterator<Item = usize> + '_ {
        self.recently_seen
            .iter()
            .copied()
            .filter(move |&p| self.is_local(p, frame_index, local_map_frames))
    }

    /// Drops from [`Map::local_points`]'s candidates the points that are dead or stale at
    /// `frame_index`; frames only move on, so they come back only when seen again.
    pub(crate) fn forget_stale(&mut self, frame_index: usize, local_map_frames: usize) {
        let mut seen = std::mem::take(&mut self.recently_seen);
        seen.retain(|&p| self.is_local(p, frame_index, local_map_frames));
        self.recently_seen = seen;
    }

    fn is_local(&self, p: usize, frame_index: usize, local_map_frames: usize) -> bool {
        let point = &self.points[p];
        point.alive && frame_index.saturating_sub(point.last_seen) <= local_map_frames
    }

    pub(crate) fn alive_points(&self) -> usize {
        self.points.iter().filter(|p| p.alive).count()
    }

    /// The live points as uw-core's semantic map points: each labelled with its majority class
    /// (none without votes), in map coordinates.
    pub(crate) fn semantic_points(&self) -> Vec<SemanticMapPoint> {
        self.points
            .iter()
            .filter(|p| p.alive)
            .map(|p| {
                let class = p
                    .class_votes
                    .iter()
                    .enumerate()
                    .max_by_key(|(_, v)| **v)
                    .filter(|(_, v)| **v > 0)
                    .map(|(c, _)| ClassId(c as u16));
                SemanticMapPoint {
                    point_in_map: p.position,
                    class_id: class,
                    cleaning_priority: p.priority,
                    observations: p.observations,
                }
            })
            .collect()
    }
}

/// Pixel coordinates of a map point seen by a camera; `None` at or behind it.
pub(crate) fn project(
    k: &CameraIntrinsics,
    camera_from_map: &Isometry3<f64>,
    point_in_map: &Point3<f64>,
) -> Option<Point2<f64>> {
    let point_in_camera = camera_from_map * point_in_map;
    if point_in_camera.z <= MIN_PROJECTION_DEPTH {
        return None;
    }
    k.project(&point_in_camera)
}

/// The detection box (highest score) a pixel falls in, for labelling map points.
pub(crate) fn class_at(detections: &[Detection], (x, y): (f32, f32)) -> Option<&Detection> {
    detections
        .iter()
        .filter(|d| {
            d.bbox.x_min <= x && x <= d.bbox.x_max && d.bbox.y_min <= y && y <= d.bbox.y_max
        })
        .max_by(|a, b| a.score.total_cmp(&b.score))
}

impl MonoTracker {
    /// A new point seen at `pixel` (labelled with the box it falls in), first seen now.
    pub(crate) fn add_point(
        &mut self,
        position: Point3<f64>,
        descriptor: Descriptor,
        pixel: (f32, f32),
        detections: &[Detection],
        reference_keyframe: usize,
    ) -> usize {
        let mut point = MapPoint::new(position, descriptor, reference_keyframe);
        if let Some(d) = class_at(detections, pixel) {
            let c = usize::from(d.class_id.0);
            point.class_votes.resize(c + 1, 0);
            point.class_votes[c] += 1;
            point.priority = d.cleaning_priority;
        }
        let slot = match self.map.free_slots.pop() {
            Some(slot) => {
                self.map.points[slot] = point;
                slot
            }
            None => {
                self.map.points.push(point);
                self.map.points.len() - 1
            }
        };
        self.map.saw(slot, self.frame_index);
        slot
    }

    /// Triangulates matches `(i in a, j in b)` between two posed views; returns those passing
    /// cheirality, reprojection and parallax checks, with the point in the map frame.
    pub(crate) fn triangulate(
        &self,
        a_pose: &Isometry3<f64>,
        a: &Features,
        b_pose: &Isometry3<f64>,
        b: &Features,
        matches: &[(usize, usize)],
        mask: Option<&Mat>,
    ) -> Result<Vec<(usize, usize, Point3<f64>)>, SlamError> {
        let chosen: Vec<(usize, usize)> = matches
            .iter()
            .enumerate()
            .filter(|(n, _)| mask.is_none_or(|m| m.at::<u8>(*n as i32).is_ok_and(|v| *v != 0)))
            .map(|(_, m)| *m)
            .collect();
        if chosen.is_empty() {
            return Ok(Vec::new());
        }
        let pa: Vector<Point2f> = chosen
            .iter()
            .map(|&(i, _)| Point2f::new(a.points[i].0, a.points[i].1))
            .collect();
        let pb: Vector<Point2f> = chosen
            .iter()
            .map(|&(_, j)| Point2f::new(b.points[j].0, b.points[j].1))
            .collect();
        let mut points4 = Mat::default();
        calib3d::triangulate_points(
            &projection_matrix(&self.intrinsics, a_pose)?,
            &projection_matrix(&self.intrinsics, b_pose)?,
            &pa,
            &pb,
            &mut points4,
        )?;
        let mut points4_f64 = Mat::default();
        points4.convert_to(&mut points4_f64, core::CV_64F, 1.0, 0.0)?;
        let (centre_a, centre_b) = (
            a_pose.inverse().translation.vector,
            b_pose.inverse().translation.vector,
        );
        let min_cos = self.config.min_parallax_deg.to_radians().cos();
        let mut out = Vec::new();
        for (n, &(i, j)) in chosen.iter().enumerate() {
            let col = n as i32;
            let w = *points4_f64.at_2d::<f64>(3, col)?;
            if w.abs() < MIN_HOMOGENEOUS_WEIGHT {
                continue;
            }
            let p = Point3::new(
                *points4_f64.at_2d::<f64>(0, col)? / w,
                *points4_f64.at_2d::<f64>(1, col)? / w,
                *points4_f64.at_2d::<f64>(2, col)? / w,
            );
            let ok = |pose: &Isometry3<f64>, px: (f32, f32)| {
                project(&self.intrinsics, pose, &p).is_some_and(|q| {
                    (q.x - f64::from(px.0)).hypot(q.y - f64::from(px.1))
                        <= self.config.max_reprojection_px
                })
            };
            if !ok(a_pose, a.points[i]) || !ok(b_pose, b.points[j]) {
                continue;
            }
            let (ra, rb) = (
                (p.coords - centre_a).normalize(),
                (p.coords - centre_b).normalize(),
            );
            if ra.dot(&rb) > min_cos {
                continue;
            }
            out.push((i, j, p));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;
    use proptest::prelude::*;
    use uw_core::{BoundingBox, ClassId};

    use super::*;
    use crate::test_scene::{Scene, TestResult, camera_at, tracker};

    /// One step of a map's life for [`local_points_are_those_a_full_scan_finds`].
    #[derive(Debug, Clone)]
    enum Step {
        Saw(usize),
        Died(usize),
        NextFrame,
    }

    fn step() -> impl Strategy<Value = Step> {
        prop_oneof![
            (0..POINTS).prop_map(Step::Saw),
            (0..POINTS).prop_map(Step::Died),
            Just(Step::NextFrame),
        ]
    }

    const POINTS: usize = 40;
    const LOCAL_MAP_FRAMES: usize = 3;

    proptest! {
        /// The kept candidates give the local map a scan of every slot would give, in the
        /// same order, whatever is seen, dies or goes stale.
        #[test]
        fn local_points_are_those_a_full_scan_finds(
            steps in proptest::collection::vec(step(), 0..200),
        ) {
            let mut map = Map::default();
            // Each point made at frame 0, as `MonoTracker::add_point` makes them.
            for p in 0..POINTS {
                map.points.push(MapPoint::new(Point3::origin(), [0; 4], 0));
                map.saw(p, 0);
            }
            let mut frame = 0;
            for s in steps {
                match s {
                    Step::Saw(p) => map.saw(p, frame),
                    Step::Died(p) => map.points[p].alive = false,
                    Step::NextFrame => {
                        frame += 1;
                        map.forget_stale(frame, LOCAL_MAP_FRAMES);
                    }
                }
                let scanned: Vec<usize> = (0..POINTS)
                    .filter(|&p| {
                        map.points[p].alive && frame - map.points[p].last_seen() <= LOCAL_MAP_FRAMES
                    })
                    .collect();
                let kept: Vec<usize> = map.local_points(frame, LOCAL_MAP_FRAMES).collect();
                prop_assert_eq!(kept, scanned);
            }
        }
    }

    /// Pairs of feature indices in `a` and `b` that see the same scene point.
    fn common(a: &[usize], b: &[usize]) -> Vec<(usize, usize)> {
        a.iter()
            .enumerate()
            .filter_map(|(i, s)| b.iter().position(|t| t == s).map(|j| (i, j)))
            .collect()
    }

    #[test]
    fn triangulation_recovers_points_and_drops_those_without_parallax() -> TestResult {
        let t = tracker(false)?;
        let (a_pose, b_pose) = (
            Isometry3::identity(),
            camera_at(Vector3::new(0.5, 0.0, 0.0)),
        );
        let near = Scene::new(150, 4);
        let (a, ia) = near.seen_from(&a_pose);
        let (b, ib) = near.seen_from(&b_pose);
        let matches = common(&ia, &ib);
        let points = t.triangulate(&a_pose, &a, &b_pose, &b, &matches, None)?;
        assert_eq!(points.len(), matches.len());
        for (i, _, p) in &points {
            assert!((p - near.points[ia[*i]]).norm() < 1e-4);
        }
        // 400 m away a 0.5 m baseline sees under 0.1 degree of parallax: no point is kept.
        let far = near.moved(Vector3::new(0.0, 0.0, 400.0));
        let (a, ia) = far.seen_from(&a_pose);
        let (b, ib) = far.seen_from(&b_pose);
        let matches = common(&ia, &ib);
        assert!(!matches.is_empty());
        assert!(
            t.triangulate(&a_pose, &a, &b_pose, &b, &matches, None)?
                .is_empty()
        );
        Ok(())
    }

    #[test]
    fn points_vote_the_class_of_the_box_they_are_seen_in() -> TestResult {
        let mut t = tracker(false)?;
        let plastic = Detection {
            bbox: BoundingBox::new(100.0, 100.0, 200.0, 200.0)?,
            class_id: ClassId::PLASTIC,
            score: 0.9,
            cleaning_priority: 1.0,
        };
        let inside = t.add_point(
            Point3::new(0.0, 0.0, 5.0),
            [0; 4],
            (150.0, 150.0),
            &[plastic],
            0,
        );
        let outside = t.add_point(Point3::new(1.0, 0.0, 5.0), [1; 4], (300.0, 150.0), &[], 0);
        let labelled = t.map.semantic_points();
        assert_eq!(labelled[inside].class_id, Some(ClassId::PLASTIC));
        assert_eq!(labelled[inside].cleaning_priority, 1.0);
        assert_eq!(labelled[outside].class_id, None);
        assert_eq!(t.map.alive_points(), 2);
        Ok(())
    }

    #[test]
    fn projection_needs_the_point_in_front() {
        let k = crate::test_scene::intrinsics();
        let ahead = project(&k, &Isometry3::identity(), &Point3::new(0.0, 0.0, 2.0));
        assert_eq!(ahead, Some(nalgebra::Point2::new(k.cx, k.cy)));
        assert_eq!(
            project(&k, &Isometry3::identity(), &Point3::new(0.0, 0.0, -2.0)),
            None
        );
        assert_eq!(
            project(&k, &Isometry3::identity(), &Point3::new(1.0, 0.0, 0.0)),
            None
        );
    }
}
