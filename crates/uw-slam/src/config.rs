//! [`SlamConfig`]: every setting of the tracker, with the defaults that serve KITTI, the
//! simulator and real footage alike.

use uw_core::ClassId;

use crate::contrast::ContrastConfig;
use crate::features::FeatureConfig;
use crate::loop_closure::LoopConfig;

/// The default [`SlamConfig::new_map_after_lost_s`]: a second of relocalisation attempts (ten
/// frames at 10 Hz, one at a low-rate camera's 1 Hz).
const NEW_MAP_AFTER_LOST_S: f64 = 1.0;
/// Default of [`SlamConfig::max_live_keyframes`]: at about 30 KiB a retired keyframe with its
/// points, about 60 MiB of map.
const MAX_LIVE_KEYFRAMES: usize = 2000;
/// Default of [`SlamConfig::flow_recovery_frames`].
const FLOW_RECOVERY_FRAMES: usize = 50;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
/// Every setting of [`crate::MonoTracker`]; the defaults serve KITTI, the simulator and the
/// SUBVO pool footage alike.
pub struct SlamConfig {
    /// Contrast enhancement before extraction.
    pub contrast: ContrastConfig,
    /// Feature extraction.
    pub features: FeatureConfig,
    /// Matches needed to try an initialisation.
    pub init_min_matches: usize,
    /// Median pixel displacement needed before initialising (parallax).
    pub init_min_parallax_px: f64,
    /// Points the initial map must triangulate.
    pub init_min_points: usize,
    /// Largest reprojection error of an inlier, pixels.
    pub max_reprojection_px: f64,
    /// Minimum angle between the two rays of a triangulated point, degrees.
    pub min_parallax_deg: f64,
    /// Projection search window, pixels (first pass; the second pass uses a third of it).
    pub search_radius_px: f32,
    /// Largest Hamming distance of a descriptor match, bits.
    pub max_descriptor_distance: u32,
    /// Inliers a tracked pose needs; fewer and the frame is lost.
    pub min_inliers: usize,
    /// A frame becomes a keyframe at least every this many frames.
    pub keyframe_interval: usize,
    /// A frame also becomes a keyframe when it tracks fewer than this fraction of the points
    /// the newest keyframe holds (the view has moved on).
    pub keyframe_tracked_ratio: f64,
    /// Points not seen for this many frames leave the local map.
    pub local_map_frames: usize,
    /// Keyframes in the local bundle adjustment.
    pub ba_window: usize,
    /// Cull redundant keyframes as they leave the bundle-adjustment window (ORB-SLAM's rule;
    /// `local_mapping.rs`). Off by default: with a keyframe every three frames it culls about
    /// one in five on the simulated survey and moved Table 2b's fused RMSE from 11.0 / 5.0 /
    /// 2.8 cm to 10.5 / 5.9 / 4.1 cm (seeds 1-3); slimming the retired keyframes, which moves
    /// nothing, already takes most of their memory.
    pub cull_keyframes: bool,
    /// Cull the keyframes that revisit a place an older keyframe already views from about the
    /// same pose, with the points only they hold, as they leave the bundle-adjustment window
    /// (`revisits.rs`): a long mission's map is then bounded by the area it covers, not by
    /// its duration. A first pass over new ground culls nothing.
    pub bounded_map: bool,
    /// The most live (not culled) keyframes the map keeps. Past it, the live keyframe whose
    /// points were seen longest ago is culled with the points only it holds, as a revisit is
    /// (`revisits.rs`), so memory is bounded whatever the map's health: where the map bends
    /// and its revisits stop looking like revisits, the culling of `bounded_map` no longer
    /// bounds it. `None`: no bound.
    pub max_live_keyframes: Option<usize>,
    /// Older keyframes observing the window's points that join the bundle adjustment, fixed
    /// (the nearest ones first).
    pub ba_fixed_neighbours: usize,
    /// Adjust each keyframe's window on a thread of its own, finished at the next frame
    /// (`local_bundle.rs`): the map and every later frame are the same to the bit, and the
    /// keyframe frame reports tracking's pose rather than the adjusted one (as ORB-SLAM3's
    /// do). Off: adjusted at the keyframe, on the tracking thread.
    pub local_mapping_thread: bool,
    /// Classes whose boxes get no features (moving things: bio by default).
    pub dynamic_classes: Vec<ClassId>,
    /// A dynamic box covering more than this fraction of the image does not mask features:
    /// a moving object is never most of the view, and masking it would lose the frame to
    /// one false detection.
    pub max_mask_fraction: f64,
    /// Loop closure.
    pub loop_closure: LoopConfig,
    /// Stereo initialisation: how far off the left feature's row a right match may lie,
    /// pixels (a rectified pair puts it on the same row).
    pub stereo_row_px: f32,
    /// Stereo initialisation: nearest depth searched, metres (bounds the disparity).
    pub stereo_min_depth_m: f64,
    /// Follow features from frame to frame by optical flow (`flow.rs`): the initialisation's
    /// matches, the first correspondences of tracking and the pairs a new keyframe
    /// triangulates, instead of descriptor matching alone (which repetitive texture defeats).
    /// Off by default (on KITTI 07 it tracks every frame at 0.259 m against the descriptor
    /// path's 0.2275 m); `flow_fallback_attempts` and `flow_fallback_on_loss` switch it on
    /// where descriptors fail, as on the SUBVO pool (`docs/results.md`). True forces it from
    /// the first frame.
    pub optical_flow: bool,
    /// With `optical_flow` off, flow is switched on for the rest of the sequence once this
    /// many initialisation attempts had enough descriptor matches and parallax but no motion
    /// that explains them clearly: the matches are mostly wrong, as on repetitive texture (a
    /// tiled pool floor, sand ripples). 0 never switches. KITTI 07 and the simulated
    /// missions initialise before any such attempt (`docs/results.md`).
    pub flow_fallback_attempts: usize,
    /// With `optical_flow` off, a frame that tracking loses (the descriptor search around the
    /// motion model's prediction and the relocalisation both fail) switches flow on and is
    /// tracked again, followed by flow from the frame before; flow then stays on. Repetitive
    /// texture can let descriptors initialise and then lose every tile a few frames later
    /// (the pool with a focal length 20 % off). KITTI 07 never loses a frame, so never
    /// switches (`docs/results.md`).
    pub flow_fallback_on_loss: bool,
    /// Flow switched on by a lost frame (`flow_fallback_on_loss`) is switched off again after
    /// this many frames tracked with it, and twice as many each later time a loss needs it: a
    /// loss on good texture (a jerk, a blur) should not cost flow's time and drift for the rest
    /// of the mission (on the simulator flow costs 11 ms a frame and half again the APE), while
    /// texture that defeats descriptors keeps losing them and soon keeps flow for long. 0 keeps
    /// it on for good. Flow switched on by the initialisation's fallback or by `optical_flow`
    /// stays on.
    pub flow_recovery_frames: usize,
    /// A frame lost after an interval unlike the motion model's own is tracked again with
    /// the model's motion over its own interval (one step), then with no motion: a low-rate
    /// camera's long gap need not be motion (the vehicle slowed or stopped), and the stretched
    /// prediction can lead the search past the right match.
    pub retry_motion_hypotheses: bool,
    /// A frame after an interval unlike the motion model's own is tracked from whichever of
    /// the model stretched over the interval, its own step and no motion tracks the most
    /// inliers: on a tiled floor the stretched prediction is followed onto the neighbouring
    /// tile where the vehicle slowed (`docs/results.md`, SUBVO, session 32). A camera at a
    /// steady rate never meets such an interval (KITTI 07 and the simulator are unchanged).
    pub gap_motion_hypotheses: bool,
    /// A loss that relocalisation has not ended after this many seconds (and two frames)
    /// starts a new map from the current frame (one with at least `init_min_matches`
    /// features: a blank view starts none), joined to the old one where it lost track:
    /// its first pose is the old map's last, its scale the old map's recent step per frame
    /// (`recovery.rs`). ORB-SLAM3 starts a new map in its atlas after such a loss; without
    /// one, a turn into a view never mapped (the SUBVO pool's first turn) ends the run. The
    /// old map stays for relocalisation. `None` never starts one. KITTI 07 and the simulated
    /// missions lose no frame, so never start one (`docs/results.md`).
    pub new_map_after_lost_s: Option<f64>,
    /// Burned-in overlays (a date stamp) found from the images and kept free of features.
    pub static_mask: crate::static_mask::StaticMaskConfig,
}

impl Default for SlamConfig {
    fn default() -> Self {
        Self {
            contrast: ContrastConfig::default(),
            features: FeatureConfig::default(),
            init_min_matches: 100,
            init_min_parallax_px: 5.0,
            init_min_points: 80,
            max_reprojection_px: 2.0,
            min_parallax_deg: 0.5,
            search_radius_px: 15.0,
            max_descriptor_distance: 64,
            min_inliers: 20,
            keyframe_interval: 3,
            keyframe_tracked_ratio: 0.6,
            local_map_frames: 15,
            ba_window: 8,
            cull_keyframes: false,
            bounded_map: true,
            max_live_keyframes: Some(MAX_LIVE_KEYFRAMES),
            ba_fixed_neighbours: 4,
            local_mapping_thread: true,
            dynamic_classes: vec![ClassId::BIO],
            max_mask_fraction: 0.25,
            loop_closure: LoopConfig::default(),
            stereo_row_px: 1.5,
            stereo_min_depth_m: 0.3,
            optical_flow: false,
            flow_fallback_attempts: 3,
            flow_fallback_on_loss: true,
            flow_recovery_frames: FLOW_RECOVERY_FRAMES,
            retry_motion_hypotheses: true,
            gap_motion_hypotheses: true,
            new_map_after_lost_s: Some(NEW_MAP_AFTER_LOST_S),
            static_mask: crate::static_mask::StaticMaskConfig::default(),
        }
    }
}
