//! Monocular tracking on real pool footage (SUBVO, `../shared/datasets/subvo_pool_0_109`, 110
//! frames at about 1 Hz over a tiled floor) with the default configuration: descriptor
//! matching cannot hold the tiles, and optical flow is switched on where it fails, while
//! initialising or, with a focal length 20 % off, when tracking first loses a frame, which is
//! then tried again under other motion predictions; a loss that nothing ends (the first turn)
//! starts a new map.

use uw_core::{Tracker, TrackingState};
use uw_slam::kitti::KittiSequence;
use uw_slam::{MonoTracker, SlamConfig};

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Frames tracked, and the frame optical flow was switched on from.
type Outcome = (usize, Option<usize>);

/// Frames tracked and the frame flow was switched on from, with the focal length scaled.
fn track(
    focal_scale: f64,
    config: SlamConfig,
) -> Result<Option<Outcome>, Box<dyn std::error::Error>> {
    let Some(dir) = uw_core::data::shared_dataset("subvo_pool_0_109")? else {
        return Ok(None);
    };
    let sequence = KittiSequence::open(&dir)?;
    let mut intrinsics = sequence.intrinsics;
    intrinsics.fx *= focal_scale;
    intrinsics.fy *= focal_scale;
    let mut tracker = MonoTracker::new(intrinsics, config)?;
    // Each frame's stamp and whether it has a pose: as tracked, or later (the frames that
    // waited for an initialisation, a new map's first frames).
    let mut posed = Vec::new();
    for i in 0..sequence.images.len() {
        let frame = sequence.frame(i)?;
        let state = tracker.track(&frame, &[])?.state;
        posed.push((frame.stamp, state == TrackingState::Ok));
        for late in tracker.take_late_poses() {
            posed
                .iter_mut()
                .filter(|(stamp, _)| *stamp == late.stamp)
                .for_each(|(_, ok)| *ok = true);
        }
    }
    let tracked = posed.iter().filter(|(_, ok)| *ok).count();
    Ok(Some((tracked, tracker.optical_flow_since())))
}

#[test]
fn a_focal_length_20_percent_off_either_way_is_tracked_through_losses() -> TestResult {
    let Some((short, since)) = track(0.8, SlamConfig::default())? else {
        return Ok(());
    };
    let Some((long, _)) = track(1.2, SlamConfig::default())? else {
        return Ok(());
    };
    let without = SlamConfig {
        flow_fallback_on_loss: false,
        retry_motion_hypotheses: false,
        new_map_after_lost_s: None,
        ..SlamConfig::default()
    };
    let Some((descriptors_only, never)) = track(0.8, without)? else {
        return Ok(());
    };
    eprintln!(
        "SUBVO, focal x0.8: {short} tracked, flow from frame {since:?}; x1.2: {long}; \
         x0.8 without the retries of a lost frame: {descriptors_only}"
    );
    // Measured in docs/results.md (session 18): 24-25 tracked at x0.8 without the retries,
    // 3 to 4 times as many with them.
    assert_eq!(never, None);
    assert!(
        descriptors_only <= 30,
        "{descriptors_only} tracked by descriptors alone"
    );
    assert!(
        since.is_some_and(|f| f <= descriptors_only + 1),
        "flow from {since:?}"
    );
    // With a new map after each loss that relocalisation does not end, 109 and 107 of 110
    // frames are posed (in one map 78-88, lost in the first turn: docs/results.md).
    for (scale, tracked) in [(0.8, short), (1.2, long)] {
        assert!(tracked >= 90, "x{scale}: {tracked} tracked");
    }
    Ok(())
}

#[test]
fn the_default_configuration_initialises_on_the_tiles() -> TestResult {
    let Some((tracked, since)) = track(1.0, SlamConfig::default())? else {
        return Ok(());
    };
    let one_map = SlamConfig {
        new_map_after_lost_s: None,
        ..SlamConfig::default()
    };
    let Some((in_one_map, _)) = track(1.0, one_map)? else {
        return Ok(());
    };
    eprintln!("SUBVO: {tracked} tracked, flow from frame {since:?}; {in_one_map} without new maps");
    // Measured (docs/results.md): flow from frame 5; 84 frames in one map, lost for good in
    // the first turn, and 108 with the maps started after it (the frames of the descriptor
    // attempts before flow, posed once the map exists, included; 104 without them).
    assert!(since.is_some_and(|f| f <= 10), "flow from {since:?}");
    assert!(in_one_map >= 75, "{in_one_map} of 110 tracked in one map");
    assert!(tracked >= 105, "{tracked} of 110 tracked");
    Ok(())
}
