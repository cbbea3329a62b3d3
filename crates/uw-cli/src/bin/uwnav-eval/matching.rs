//! Feature-matching accuracy (the paper's section 5.2, item 2) on the simulator: each match
//! the tracker accepted is checked against the renderer's true depth and poses. The reference
//! feature's pixel and true range give its true world point; the true pose of the latest frame
//! projects it; the match is confirmed when that lands within [`CONFIRM_PX`] of the matched
//! feature and nothing nearer hides it (`uw_sim::RenderedFrame::pixel_of`). A match on a fish
//! fails the check by construction: the fish has moved, the static-world geometry SLAM rests on
//! does not hold, which is what semantic gating is for.
//!
//! Two kinds of match (`uw_slam::matches::FrameMatches`): frame to map (a tracked frame's pose
//! inliers, the reference being the map point's observation in its reference keyframe) and
//! frame to frame (pairs a keyframe or the initialisation triangulated). What was available:
//! for frame to map, the points of the local map whose true point the truth puts within
//! [`CONFIRM_PX`] of one of the frame's features; for frame to frame, the reference keyframe's
//! features that land so (mapped ones included: an upper bound).

use std::collections::HashMap;

use serde_json::{Value, json};
use uw_core::nalgebra::Point3;
use uw_core::{CameraIntrinsics, ClassId, Timestamp, TrackedFrame, TrackingState};
use uw_sim::{RenderedFrame, Simulation};
use uw_slam::MonoTracker;
use uw_slam::matches::{AcceptedMatch, Observation};

/// A match is confirmed when the truth puts its reference within this many pixels of it.
pub const CONFIRM_PX: f64 = 2.0;

/// Counts of one kind of match.
#[derive(Debug, Default, Clone, Copy)]
struct Tally {
    accepted: usize,
    confirmed: usize,
    /// Accepted matches whose reference the truth could not place (open water, or a frame
    /// not seen): left out of the share confirmed.
    unplaced: usize,
    available: usize,
    /// Accepted matches whose feature lies on a biological object.
    on_bio: usize,
}

impl Tally {
    fn json(&self, frames: usize) -> Value {
        let placed = self.accepted - self.unplaced;
        let ratio = |a: usize, b: usize| (b > 0).then(|| a as f64 / b as f64);
        json!({
            "accepted": self.accepted,
            "accepted_per_frame": ratio(self.accepted, frames),
            "confirmed": self.confirmed,
            "confirmed_share": ratio(self.confirmed, placed),
            "unplaced": self.unplaced,
            "available": self.available,
            "recall": ratio(self.confirmed, self.available),
            "on_bio": self.on_bio,
        })
    }
}

/// The features of one frame on a grid of [`CONFIRM_PX`] cells, for "is there a feature
/// within 2 px of this pixel".
struct FeatureGrid(HashMap<(i64, i64), Vec<(f32, f32)>>);

impl FeatureGrid {
    fn new(features: &[(f32, f32)]) -> Self {
        let mut cells: HashMap<(i64, i64), Vec<(f32, f32)>> = HashMap::new();
        for &f in features {
            cells
                .entry(Self::cell(f64::from(f.0), f64::from(f.1)))
                .or_default()
                .push(f);
        }
        Self(cells)
    }

    fn cell(x: f64, y: f64) -> (i64, i64) {
        // Casts: pixel coordinates.
        (
            (x / CONFIRM_PX).floor() as i64,
            (y / CONFIRM_PX).floor() as i64,
        )
    }

    fn near(&self, (x, y): (f64, f64)) -> bool {
        let (cx, cy) = Self::cell(x, y);
        (cx - 1..=cx + 1).any(|i| {
            (cy - 1..=cy + 1).any(|j| {
                self.0.get(&(i, j)).is_some_and(|fs| {
                    fs.iter()
                        .any(|f| (f64::from(f.0) - x).hypot(f64::from(f.1) - y) <= CONFIRM_PX)
                })
            })
        })
    }
}

/// The true world point of each feature of one frame, by the bits of its pixel.
type FramePoints = HashMap<(u32, u32), Option<Point3<f64>>>;

fn key(pixel: (f32, f32)) -> (u32, u32) {
    (pixel.0.to_bits(), pixel.1.to_bits())
}

/// The running check of one simulated run.
pub struct MatchingAccuracy {
    intrinsics: CameraIntrinsics,
    /// The true world point of every feature of every frame so far (stamp bits, pixel bits).
    points: HashMap<u64, FramePoints>,
    /// Ids of the world's biological objects.
    bio_ids: Vec<u16>,
    to_map: Tally,
    to_frame: Tally,
    tracked_frames: usize,
    keyframes: usize,
}

impl MatchingAccuracy {
    pub fn new(sim: &Simulation) -> Self {
        Self {
            intrinsics: *sim.intrinsics(),
            points: HashMap::new(),
            bio_ids: sim
                .world
                .objects
                .iter()
                .filter(|o| o.class_id == ClassId::BIO)
                .map(|o| o.id)
                .collect(),
            to_map: Tally::default(),
            to_frame: Tally::default(),
            tracked_frames: 0,
            keyframes: 0,
        }
    }

    fn true_point(&self, reference: &Observation) -> Option<Point3<f64>> {
        *self
            .points
            .get(&reference.stamp.as_secs().to_bits())?
            .get(&key(reference.pixel))?
    }

    fn on_bio(&self, truth: &RenderedFrame, pixel: (f32, f32)) -> bool {
        let k = &self.intrinsics;
        let (col, row) = (pixel.0.round(), pixel.1.round());
        if col < 0.0 || row < 0.0 || col >= k.width_px as f32 || row >= k.height_px as f32 {
            return false;
        }
        // Casts: inside the image.
        let id = truth.object_ids[row as usize * k.width_px as usize + col as usize];
        self.bio_ids.contains(&id)
    }

    /// Adds `matches` to `tally`: each confirmed or not by `truth`.
    fn check(&self, truth: &RenderedFrame, matches: &[AcceptedMatch], tally: &mut Tally) {
        for m in matches {
            tally.accepted += 1;
            tally.on_bio += usize::from(self.on_bio(truth, m.pixel));
            let Some(point) = self.true_point(&m.reference) else {
                tally.unplaced += 1;
                continue;
            };
            let confirmed = truth.pixel_of(&self.intrinsics, &point).is_some_and(|q| {
                (q.0 - f64::from(m.pixel.0)).hypot(q.1 - f64::from(m.pixel.1)) <= CONFIRM_PX
            });
            tally.confirmed += usize::from(confirmed);
        }
    }

    /// How many of `points` (true world points) the truth puts within [`CONFIRM_PX`] of one of
    /// this frame's features, unhidden.
    fn available(
        &self,
        truth: &RenderedFrame,
        grid: &FeatureGrid,
        points: &[Point3<f64>],
    ) -> usize {
        points
            .iter()
            .filter(|p| {
                truth
                    .pixel_of(&self.intrinsics, p)
                    .is_some_and(|q| grid.near(q))
            })
            .count()
    }

    /// Checks the frame the tracker has just processed (`truth` is its rendering).
    pub fn observe(&mut self, tracker: &MonoTracker, result: &TrackedFrame, truth: &RenderedFrame) {
        let matches = tracker.last_matches();
        let stamp: Timestamp = result.stamp;
        let own: FramePoints = matches
            .features
            .iter()
            .map(|&f| (key(f), truth.point_at(&self.intrinsics, f)))
            .collect();
        self.points.insert(stamp.as_secs().to_bits(), own);
        let grid = FeatureGrid::new(&matches.features);
        let (mut to_map, mut to_frame) = (self.to_map, self.to_frame);
        self.check(truth, &matches.to_map, &mut to_map);
        self.check(truth, &matches.to_frame, &mut to_frame);
        if result.state == TrackingState::Ok && !matches.to_map.is_empty() {
            self.tracked_frames += 1;
            let local: Vec<Point3<f64>> = tracker
                .local_map_observations()
                .iter()
                .filter_map(|o| self.true_point(o))
                .collect();
            to_map.available += self.available(truth, &grid, &local);
        }
        if let Some(first) = matches.to_frame.first() {
            self.keyframes += 1;
            let reference: Vec<Point3<f64>> = self
                .points
                .get(&first.reference.stamp.as_secs().to_bits())
                .map(|ps| ps.values().flatten().copied().collect())
                .unwrap_or_default();
            to_frame.available += self.available(truth, &grid, &reference);
        }
        (self.to_map, self.to_frame) = (to_map, to_frame);
    }

    /// The figures so far.
    pub fn json(&self) -> Value {
        json!({
            "confirm_px": CONFIRM_PX,
            "tracked_frames": self.tracked_frames,
            "triangulating_frames": self.keyframes,
            "frame_to_map": self.to_map.json(self.tracked_frames),
            "frame_to_frame": self.to_frame.json(self.keyframes),
        })
    }
}
