//! Loop verification, on a thread of its own as in ORB-SLAM's loop-closing thread: the
//! consistent candidates of a keyframe ([`crate::loop_closure`]) are matched and placed by PnP
//! RANSAC while tracking goes on.
//!
//! A verification costs a descriptor search and a PnP RANSAC, about 27 ms where the candidate's
//! points match well but not well enough (a soak with training beside it), and after a loss
//! the old map's places stay candidates keyframe after keyframe: on the tracking thread those
//! were the slowest frames of a long survey (issue #22, `docs/results.md`). The keyframe snapshots what verification reads (its features and
//! points, each candidate's neighbourhood, the correction's limit); the thread verifies the
//! snapshot, and its verdict is taken before anything could have read what it changes: at the
//! next keyframe's start (before its culling, which spares the ends of loop edges), at a new
//! map's first keyframes, and when the input ends. So a run's figures are those of verifying
//! at the keyframe itself, at every speed of the machine. With
//! [`LoopConfig::correction_delay_keyframes`] 0 everything is done at the keyframe, on the
//! tracking thread.
//!
//! [`LoopConfig::correction_delay_keyframes`]: crate::loop_closure::LoopConfig

use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::thread::JoinHandle;

use nalgebra::{Isometry3, Point3, Similarity3};
use uw_core::CameraIntrinsics;

use crate::SlamError;
use crate::features::{Descriptor, Features, MATCH_RATIO, best_match};
use crate::loop_closure::{CANDIDATE_NEIGHBOURS, LoopFix};
use crate::loop_correction::VerifiedLoop;
use crate::tracker::MonoTracker;
use crate::tracking::{Repair, inliers_of, solve_pose};
use crate::vocabulary::Vocabulary;

/// A consistent candidate of the keyframe, with what its verification reads.
#[derive(Debug)]
struct Candidate {
    keyframe: usize,
    score: f32,
    /// The most its loop may move the keyframe, map units.
    limit: f64,
    /// Its and its neighbours' live points that the keyframe does not hold, once each, with
    /// the descriptor of the feature that holds them.
    theirs: Vec<(Descriptor, usize)>,
}

/// What verifying a keyframe's consistent candidates reads of the map, taken at the keyframe.
#[derive(Debug)]
pub(crate) struct LoopQuery {
    current: usize,
    camera_from_map: Isometry3<f64>,
    features: Features,
    /// `(feature, point)` of the keyframe's live points.
    ours: Vec<(usize, usize)>,
    /// The keyframe's centre in the map.
    centre: Point3<f64>,
    /// Best score first, as they are tried.
    candidates: Vec<Candidate>,
    /// Positions of every point above.
    positions: HashMap<usize, Point3<f64>>,
    intrinsics: CameraIntrinsics,
    vocabulary: Arc<Vocabulary>,
    max_descriptor_distance: u32,
    min_inliers: usize,
    correct_scale: bool,
}

/// A candidate that verification placed.
#[derive(Debug)]
pub(crate) struct Found {
    pub candidate: usize,
    pub score: f32,
    pub fix: LoopFix,
    limit: f64,
}

/// What came of a keyframe's candidates.
#[derive(Debug)]
pub(crate) struct Verdict {
    current: usize,
    centre: Point3<f64>,
    /// Candidates tried, the placed one included.
    verifications: usize,
    pub found: Option<Found>,
}

/// A verification running on its own thread, or done where no thread could be started.
#[derive(Debug)]
pub(crate) enum PendingVerification {
    Running(JoinHandle<Result<Verdict, SlamError>>),
    Done(Result<Verdict, SlamError>),
}

impl LoopQuery {
    /// Tries the candidates in turn until one is placed.
    pub(crate) fn verdict(&self) -> Result<Verdict, SlamError> {
        let mut verifications = 0;
        let mut found = None;
        for candidate in &self.candidates {
            verifications += 1;
            if let Some(fix) = self.verify(candidate)? {
                found = Some(Found {
                    candidate: candidate.keyframe,
                    score: candidate.score,
                    fix,
                    limit: candidate.limit,
                });
                break;
            }
        }
        Ok(Verdict {
            current: self.current,
            centre: self.centre,
            verifications,
            found,
        })
    }

    /// Matches the keyframe's map points to the candidate's neighbourhood by descriptor, then
    /// places the keyframe in the old map by PnP RANSAC on the old points (pixel-accurate,
    /// unlike a fit to noisy triangulated points). With `correct_scale`, the scale between the
    /// maps is the median ratio of the depths, in the keyframe's camera, of each matched old
    /// point and the keyframe's point of the same feature; otherwise 1. Returns
    /// `map_old_from_map_current` and the inlier `(current point, old point)` pairs.
    fn verify(&self, candidate: &Candidate) -> Result<Option<LoopFix>, SlamError> {
        let position_of = |p: usize| {
            self.positions
                .get(&p)
                .copied()
                .unwrap_or_else(Point3::origin)
        };
        // The old features grouped by vocabulary node: a current feature is compared only with
        // those of its own node (DBoW2's direct index), a tenth of the all-pairs work.
        let level = self.vocabulary.grouping_level();
        let mut by_node: HashMap<u32, Vec<usize>> = HashMap::new();
        for (j, (descriptor, _)) in candidate.theirs.iter().enumerate() {
            by_node
                .entry(self.vocabulary.node(descriptor, level))
                .or_default()
                .push(j);
        }
        let their_descriptors: Vec<Descriptor> = candidate.theirs.iter().map(|t| t.0).collect();
        // Best current feature per old point (the closest descriptor wins).
        let mut best_for_old: HashMap<usize, (usize, u32)> = HashMap::new();
        for (i, &(k, _)) in self.ours.iter().enumerate() {
            let descriptor = &self.features.descriptors[k];
            let Some(group) = by_node.get(&self.vocabulary.node(descriptor, level)) else {
                continue;
            };
            if let Some((j, d)) = best_match(
                descriptor,
                &their_descriptors,
                group.iter().copied(),
                self.max_descriptor_distance,
                MATCH_RATIO,
            ) && best_for_old.get(&j).is_none_or(|&(_, old)| d < old)
            {
                best_for_old.insert(j, (i, d));
            }
        }
        let mut matches: Vec<(usize, usize)> =
            best_for_old.iter().map(|(&j, &(i, _))| (i, j)).collect();
        // Hash order is not the run's: sort, so that the same run closes the same loops.
        matches.sort_unstable();
        if matches.len() < self.min_inliers {
            return Ok(None);
        }
        // (old point, current feature) for PnP; the current point of each feature.
        let pairs: Vec<(usize, usize)> = matches
            .iter()
            .map(|&(i, j)| (candidate.theirs[j].1, self.ours[i].0))
            .collect();
        let current_point: HashMap<usize, usize> = self.ours.iter().copied().collect();
        let Some((camera_from_map_old, _)) = solve_pose(
            &self.intrinsics,
            &self.features,
            &pairs,
            None,
            Repair::Never,
            position_of,
        )?
        else {
            return Ok(None);
        };
        let inliers = inliers_of(
            &self.intrinsics,
            &self.features,
            &camera_from_map_old,
            &pairs,
            position_of,
        );
        if inliers.len() < self.min_inliers {
            return Ok(None);
        }
        let mut ratios: Vec<f64> = inliers
            .iter()
            .filter_map(|&(old, k)| {
                let depth_old = (camera_from_map_old * position_of(old)).z;
                let depth_ours = (self.camera_from_map * position_of(*current_point.get(&k)?)).z;
                (depth_old > 0.0 && depth_ours > 0.0).then(|| depth_old / depth_ours)
            })
            .collect();
        if ratios.is_empty() || ratios.len() < self.min_inliers {
            return Ok(None);
        }
        ratios.sort_by(f64::total_cmp);
        let scale = if self.correct_scale {
            ratios[ratios.len() / 2]
        } else {
            1.0
        };
        let similarity = Similarity3::from_isometry(camera_from_map_old.inverse(), 1.0)
            * Similarity3::from_scaling(scale)
            * Similarity3::from_isometry(self.camera_from_map, 1.0);
        let fused = inliers
            .iter()
            .filter_map(|&(old, k)| Some((*current_point.get(&k)?, old)))
            .collect();
        Ok(Some((similarity, fused)))
    }
}

impl MonoTracker {
    /// The snapshot that verifies keyframe `current` against its consistent `candidates`
    /// (keyframe, score; best first); `None` without a vocabulary.
    pub(crate) fn loop_query(
        &self,
        current: usize,
        candidates: &[(usize, f32)],
    ) -> Option<LoopQuery> {
        let vocabulary = Arc::clone(self.vocabulary.as_ref()?);
        let config = &self.config.loop_closure;
        let kf = &self.map.keyframes[current];
        let alive = |p: usize| self.map.points[p].alive;
        let ours: Vec<(usize, usize)> = kf
            .point_of
            .iter()
            .enumerate()
            .filter_map(|(k, p)| p.filter(|&p| alive(p)).map(|p| (k, p)))
            .collect();
        let shared: HashSet<usize> = ours.iter().map(|&(_, p)| p).collect();
        let mut positions: HashMap<usize, Point3<f64>> = HashMap::new();
        for &p in &shared {
            positions.insert(p, self.map.points[p].position);
        }
        let candidates = candidates
            .iter()
            .map(|&(candidate, score)| {
                let mut theirs = Vec::new();
                let mut seen = HashSet::new();
                let last_old = (candidate + CANDIDATE_NEIGHBOURS)
                    .min(current.saturating_sub(config.min_keyframe_gap));
                for old in candidate.saturating_sub(CANDIDATE_NEIGHBOURS)..=last_old {
                    let old_kf = &self.map.keyframes[old];
                    for (k, p) in old_kf.point_of.iter().enumerate() {
                        if let Some(p) = *p
                            && alive(p)
                            && !shared.contains(&p)
                            && seen.insert(p)
                        {
                            theirs.push((old_kf.features.descriptors[k], p));
                            positions.insert(p, self.map.points[p].position);
                        }
                    }
                }
                Candidate {
                    keyframe: candidate,
                    score,
                    limit: self.correction_limit(current, candidate),
                    theirs,
                }
            })
            .collect();
        Some(LoopQuery {
            current,
            camera_from_map: kf.camera_from_map,
            features: kf.features.clone(),
            ours,
            centre: self.centre(current),
            candidates,
            positions,
            intrinsics: self.intrinsics,
            vocabulary,
            max_descriptor_distance: self.config.max_descriptor_distance,
            min_inliers: config.min_inliers,
            correct_scale: config.correct_scale,
        })
    }

    /// Verifies a keyframe's candidates: on a thread of its own, its verdict taken by
    /// [`Self::settle_loop_verification`], or at once with a correction delay of 0.
    pub(crate) fn start_loop_verification(&mut self, query: LoopQuery) -> Result<(), SlamError> {
        if self.config.loop_closure.correction_delay_keyframes == 0 {
            let verdict = query.verdict()?;
            self.take_verdict(verdict);
            return Ok(());
        }
        let query = Arc::new(query);
        let on_thread = Arc::clone(&query);
        self.pending_verification = Some(
            match std::thread::Builder::new()
                .name("uw-slam loop verification".into())
                .spawn(move || on_thread.verdict())
            {
                Ok(handle) => PendingVerification::Running(handle),
                // Where the system refuses a thread, the same verdict is found here.
                Err(_) => PendingVerification::Done(query.verdict()),
            },
        );
        Ok(())
    }

    /// Takes the verdict of the verification in progress, if any, waiting for its thread.
    /// A thread that panicked verified nothing.
    pub(crate) fn settle_loop_verification(&mut self) -> Result<(), SlamError> {
        let verdict = match self.pending_verification.take() {
            None => return Ok(()),
            Some(PendingVerification::Done(verdict)) => verdict?,
            Some(PendingVerification::Running(handle)) => match handle.join() {
                Ok(verdict) => verdict?,
                Err(_) => return Ok(()),
            },
        };
        self.take_verdict(verdict);
        Ok(())
    }

    /// A placed loop is refused where it would move the keyframe by more than its limit, else
    /// its correction starts (`loop_correction.rs`).
    fn take_verdict(&mut self, verdict: Verdict) {
        self.loop_verifications += verdict.verifications;
        let Some(found) = verdict.found else {
            return;
        };
        let (similarity, pairs) = found.fix;
        let raw = (similarity.transform_point(&verdict.centre) - verdict.centre).norm();
        if raw > found.limit {
            self.refuse_loop(verdict.current);
        } else {
            self.start_loop_correction(VerifiedLoop {
                current: verdict.current,
                candidate: found.candidate,
                score: found.score,
                map_old_from_map_current: similarity,
                pairs,
                limit: found.limit,
            });
        }
    }
}
