//! Loop correction: the pose graph of a verified loop, optimised on a thread of its own as in
//! ORB-SLAM's loop-closing thread, then applied to the map.
//!
//! At the keyframe cap a graph over 2,000 live keyframes takes 0.2-0.6 s, three to five times a
//! minute on a long survey: on the tracking thread those were its slowest frames
//! (`docs/results.md`, issue #22). Tracking goes on meanwhile against the map as it was. The
//! correction is applied at a fixed keyframe, [`LoopConfig::correction_delay_keyframes`] after
//! the loop's, waiting for the thread if it is not done, so the figures of a run never depend
//! on how fast the thread happened to be. Each keyframe moves by its node's correction (a
//! culled one with the live keyframe before it, one made since the loop with the loop's
//! keyframe), each point with its reference keyframe.
//!
//! [`LoopConfig::correction_delay_keyframes`]: crate::loop_closure::LoopConfig

use std::collections::HashMap;
use std::thread::JoinHandle;

use nalgebra::Similarity3;

use crate::loop_closure::{
    CANDIDATE_NEIGHBOURS, GraphEdge, GraphScale, LoopClosure, is_finite, optimise_pose_graph,
};
use crate::tracker::MonoTracker;

/// A loop verified at keyframe `current` against the older `candidate`.
#[derive(Debug)]
pub(crate) struct VerifiedLoop {
    pub current: usize,
    pub candidate: usize,
    pub score: f32,
    pub map_old_from_map_current: Similarity3<f64>,
    /// `(current point, old point)` inliers, fused once the loop is applied.
    pub pairs: Vec<(usize, usize)>,
    /// The most the graph may move the current keyframe, map units.
    pub limit: f64,
}

/// The graph's optimised nodes, computed on its own thread or (where none could be started)
/// at once.
#[derive(Debug)]
enum Graph {
    Running(JoinHandle<Vec<Similarity3<f64>>>),
    Done(Vec<Similarity3<f64>>),
}

/// A loop whose pose graph is being optimised.
#[derive(Debug)]
pub(crate) struct PendingCorrection {
    fix: VerifiedLoop,
    /// The keyframe at which it is applied.
    pub due_keyframe: usize,
    /// Every keyframe's `map_from_camera` when the graph was built.
    poses: Vec<Similarity3<f64>>,
    /// Each keyframe's node in the graph; none for those culled then.
    node_of: Vec<Option<usize>>,
    graph: Graph,
}

impl MonoTracker {
    /// Builds the pose graph of a verified loop and starts its optimisation: over the live
    /// keyframes, consecutive ones chained by their current relative poses, plus every loop
    /// edge (this one's included; the ends of loop edges are never culled).
    pub(crate) fn start_loop_correction(&mut self, fix: VerifiedLoop) {
        let poses: Vec<Similarity3<f64>> = self
            .map
            .keyframes
            .iter()
            .map(|k| Similarity3::from_isometry(k.camera_from_map.inverse(), 1.0))
            .collect();
        let corrected_current = fix.map_old_from_map_current * poses[fix.current];
        self.loop_edges.push(GraphEdge {
            i: fix.candidate,
            j: fix.current,
            measured: poses[fix.candidate].inverse() * corrected_current,
        });
        let live: Vec<usize> = (0..poses.len())
            .filter(|&k| !self.map.keyframes[k].culled)
            .collect();
        let mut node_of = vec![None; poses.len()];
        for (node, &k) in live.iter().enumerate() {
            node_of[k] = Some(node);
        }
        let mut edges: Vec<GraphEdge> = live
            .windows(2)
            .enumerate()
            .map(|(node, pair)| GraphEdge {
                i: node,
                j: node + 1,
                measured: poses[pair[0]].inverse() * poses[pair[1]],
            })
            .collect();
        // Ends of loop edges are live, so each has a node.
        edges.extend(self.loop_edges.iter().filter_map(|e| {
            Some(GraphEdge {
                i: node_of[e.i]?,
                j: node_of[e.j]?,
                measured: e.measured,
            })
        }));
        let nodes: Vec<Similarity3<f64>> = live.iter().map(|&k| poses[k]).collect();
        let config = &self.config.loop_closure;
        let scale = if config.correct_scale {
            GraphScale::Free
        } else {
            GraphScale::Fixed
        };
        let iterations = config.graph_iterations;
        let optimised = move |mut nodes: Vec<Similarity3<f64>>, edges: Vec<GraphEdge>| {
            optimise_pose_graph(&mut nodes, &edges, iterations, scale);
            nodes
        };
        let delay = config.correction_delay_keyframes;
        let graph = if delay == 0 {
            Graph::Done(optimised(nodes, edges))
        } else {
            let (thread_nodes, thread_edges) = (nodes.clone(), edges.clone());
            match std::thread::Builder::new()
                .name("uw-slam loop correction".into())
                .spawn(move || optimised(thread_nodes, thread_edges))
            {
                Ok(handle) => Graph::Running(handle),
                // Where the system refuses a thread, the graph is optimised here: the same
                // result, on the tracking thread.
                Err(_) => Graph::Done(optimised(nodes, edges)),
            }
        };
        self.pending_correction = Some(PendingCorrection {
            due_keyframe: fix.current + delay,
            fix,
            poses,
            node_of,
            graph,
        });
        if delay == 0 {
            self.finish_loop_correction();
        }
    }

    /// Applies the loop correction in progress, if any, waiting for its pose graph: called at
    /// the keyframe it is due, and once the input ends (through
    /// [`uw_core::Tracker::finish`]) so that keyframe poses and map points include it.
    /// Nothing changes, and the loop counts as refused, where the graph diverged or moved the
    /// loop's keyframe by more than its limit.
    pub fn finish_loop_correction(&mut self) {
        let Some(pending) = self.pending_correction.take() else {
            return;
        };
        let PendingCorrection {
            fix,
            poses,
            node_of,
            graph,
            ..
        } = pending;
        // A graph thread that panicked has no result: refused like a diverged graph.
        let nodes = match graph {
            Graph::Done(nodes) => Some(nodes),
            Graph::Running(handle) => handle.join().ok(),
        };
        let current = fix.current;
        let accepted = nodes.filter(|nodes| {
            let moved = node_of[current].map_or(f64::INFINITY, |node| {
                (nodes[node].isometry.translation.vector
                    - poses[current].isometry.translation.vector)
                    .norm()
            });
            nodes.iter().all(is_finite) && moved <= fix.limit
        });
        let Some(nodes) = accepted else {
            // Nothing is corrected with a graph that diverged or bent; the loop's edge goes
            // too, so that it cannot poison the next optimisation (no loop was started since).
            self.loop_edges.pop();
            self.refuse_loop(current);
            return;
        };
        self.refusal_wait = 0;
        self.apply_correction(&fix, &poses, &node_of, &nodes);
    }

    /// Moves keyframes and points by the optimised graph, fuses the loop's matched points into
    /// the old ones and brings the old place back into the local map.
    fn apply_correction(
        &mut self,
        fix: &VerifiedLoop,
        poses: &[Similarity3<f64>],
        node_of: &[Option<usize>],
        nodes: &[Similarity3<f64>],
    ) {
        // Each keyframe's correction (`map_corrected_from_map`): its node's, else the live
        // keyframe's before it (keyframe 0 is never culled); keyframes made since the graph
        // was built take the loop keyframe's, the last in the graph.
        let mut corrections: Vec<Similarity3<f64>> = poses
            .iter()
            .zip(node_of)
            .scan(Similarity3::identity(), |correction, (pose, node)| {
                if let Some(node) = node {
                    *correction = nodes[*node] * pose.inverse();
                }
                Some(*correction)
            })
            .collect();
        let loop_keyframe = corrections[fix.current];
        corrections.resize(self.map.keyframes.len(), loop_keyframe);
        let corrected: Vec<Similarity3<f64>> = self
            .map
            .keyframes
            .iter()
            .zip(&corrections)
            .map(|(kf, correction)| {
                correction * Similarity3::from_isometry(kf.camera_from_map.inverse(), 1.0)
            })
            .collect();
        // Through the reference keyframe's camera, as its pose was before and is now (the
        // same as the correction alone, but with the rounding of a correction made at once).
        for point in self.map.points.iter_mut().filter(|p| p.alive) {
            let r = point.reference_keyframe.min(corrected.len() - 1);
            let point_in_camera = self.map.keyframes[r].camera_from_map * point.position;
            point.position = corrected[r] * point_in_camera;
        }
        for (kf, pose) in self.map.keyframes.iter_mut().zip(&corrected) {
            kf.camera_from_map = pose.isometry.inverse();
        }
        let current = fix.current;
        // Fuse the current duplicates into the old points. A pair whose point has gone since
        // (culled, its slot perhaps reused by a point made after the loop's keyframe) is left.
        let points = &self.map.points;
        let still_there = |p: usize| points[p].alive && points[p].reference_keyframe <= current;
        let mut merged: HashMap<usize, usize> = HashMap::new();
        for &(ours, theirs) in &fix.pairs {
            if ours != theirs && still_there(ours) && still_there(theirs) {
                merged.entry(ours).or_insert(theirs);
            }
        }
        for (&ours, &theirs) in &merged {
            let observations = self.map.points[ours].observations;
            self.map.points[ours].alive = false;
            self.map.points[theirs].observations += observations;
        }
        for kf in &mut self.map.keyframes {
            for p in kf.point_of.iter_mut().flatten() {
                if let Some(&theirs) = merged.get(p) {
                    *p = theirs;
                }
            }
        }
        // The old place joins the local map, so tracking continues against it.
        let candidate = fix.candidate;
        let joined: Vec<usize> = (candidate.saturating_sub(CANDIDATE_NEIGHBOURS)
            ..=(candidate + CANDIDATE_NEIGHBOURS).min(current))
            .flat_map(|old| self.map.keyframes[old].point_of.iter().flatten().copied())
            .collect();
        for p in joined {
            self.map.saw(p, self.frame_index);
        }
        // The newest frame moves with the newest keyframe.
        let newest = corrections[corrections.len() - 1];
        self.velocity.translation.vector *= newest.scaling();
        self.camera_from_map = (newest
            * Similarity3::from_isometry(self.camera_from_map.inverse(), 1.0))
        .isometry
        .inverse();
        let before = poses[current].isometry.translation.vector;
        let after = corrected[current].isometry.translation.vector;
        self.loop_closures.push(LoopClosure {
            stamp: self.map.keyframes[current].stamp,
            keyframe: current,
            matched_keyframe: candidate,
            matched_stamp: self.map.keyframes[candidate].stamp,
            score: fix.score,
            inliers: fix.pairs.len(),
            scale: fix.map_old_from_map_current.scaling(),
            correction: (after - before).norm(),
            fused_points: merged.len(),
        });
    }
}
