//! A synthetic scene for the stages' unit tests: random points in front of a pinhole camera,
//! each with its own random ORB descriptor, seen from chosen poses as exact features (no
//! noise, so every stage's geometry can be checked to tight tolerances).

use nalgebra::{Isometry3, Point3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use uw_core::{CameraIntrinsics, Timestamp};

use crate::SlamConfig;
use crate::features::{Descriptor, Features};
use crate::map::{Keyframe, MapPoint, project};
use crate::tracker::MonoTracker;

pub(crate) type TestResult = Result<(), Box<dyn std::error::Error>>;

pub(crate) fn intrinsics() -> CameraIntrinsics {
    CameraIntrinsics {
        fx: 500.0,
        fy: 500.0,
        cx: 320.0,
        cy: 240.0,
        width_px: 640,
        height_px: 480,
    }
}

#[derive(Debug, Clone)]
pub(crate) struct Scene {
    pub(crate) points: Vec<Point3<f64>>,
    pub(crate) descriptors: Vec<Descriptor>,
}

impl Scene {
    /// `n` points 4 to 8 m ahead of the origin camera, spread over its view.
    pub(crate) fn new(n: usize, seed: u64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let points = (0..n)
            .map(|_| {
                let z = rng.random_range(4.0..8.0);
                Point3::new(
                    rng.random_range(-0.55..0.55) * z,
                    rng.random_range(-0.4..0.4) * z,
                    z,
                )
            })
            .collect();
        let descriptors = (0..n).map(|_| rng.random::<[u64; 4]>()).collect();
        Self {
            points,
            descriptors,
        }
    }

    /// The scene moved by `delta`: the same descriptors at displaced positions.
    pub(crate) fn moved(&self, delta: Vector3<f64>) -> Self {
        Self {
            points: self.points.iter().map(|p| p + delta).collect(),
            descriptors: self.descriptors.clone(),
        }
    }

    /// Exact features of the points `camera_from_map` sees, with the scene index of each.
    pub(crate) fn seen_from(&self, camera_from_map: &Isometry3<f64>) -> (Features, Vec<usize>) {
        let k = intrinsics();
        let mut features = Features::default();
        let mut index = Vec::new();
        for (i, p) in self.points.iter().enumerate() {
            let Some(q) = project(&k, camera_from_map, p).filter(|q| k.contains(q)) else {
                continue;
            };
            features.points.push((q.x as f32, q.y as f32));
            features.octaves.push(0);
            features.angles.push(0.0);
            features.descriptors.push(self.descriptors[i]);
            index.push(i);
        }
        (features, index)
    }
}

/// A tracker with loop closure off (no vocabulary) unless `loops` is set. Without images,
/// optical flow is off: features are matched by descriptor.
pub(crate) fn tracker(loops: bool) -> Result<MonoTracker, crate::SlamError> {
    let mut config = SlamConfig::default();
    config.loop_closure.enabled = loops;
    config.optical_flow = false;
    MonoTracker::new(intrinsics(), config)
}

pub(crate) fn stamp(s: f64) -> Result<Timestamp, uw_core::CoreError> {
    Timestamp::new(s)
}

/// A camera at `position` looking along the map's z axis (the origin camera's orientation).
pub(crate) fn camera_at(position: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::translation(position.x, position.y, position.z).inverse()
}

/// Puts the scene's points into the tracker's map at their true positions and a keyframe at
/// `camera_from_map` seeing them; returns the map index of each scene point. The last
/// keyframe's upkeep and a loop verification in progress are settled first, as a new keyframe
/// does.
pub(crate) fn add_keyframe(
    tracker: &mut MonoTracker,
    scene: &Scene,
    point_index: &mut Vec<Option<usize>>,
    camera_from_map: Isometry3<f64>,
    stamp_s: f64,
) -> TestResult {
    tracker.settle_local_mapping()?;
    tracker.settle_loop_verification()?;
    point_index.resize(scene.points.len(), None);
    let (features, seen) = scene.seen_from(&camera_from_map);
    let mut point_of = Vec::with_capacity(seen.len());
    for &i in &seen {
        let index = *point_index[i].get_or_insert_with(|| {
            tracker.map.points.push(MapPoint::new(
                scene.points[i],
                scene.descriptors[i],
                tracker.map.keyframes.len(),
            ));
            let index = tracker.map.points.len() - 1;
            tracker.map.saw(index, tracker.frame_index);
            index
        });
        point_of.push(Some(index));
    }
    let bow = tracker.bow_of(&features);
    tracker.map.keyframes.push(Keyframe {
        stamp: stamp(stamp_s)?,
        camera_from_map,
        features,
        point_of,
        bow,
        culled: false,
    });
    Ok(())
}
