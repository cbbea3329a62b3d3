//! Stereo initialisation on a rendered rectified pair: the map starts in metres, so the
//! monocular tracking that follows needs no external scale.

use uw_sim::{Preset, SimConfig, Simulation};
use uw_slam::{MonoTracker, SlamConfig};
use uw_traj::{Alignment, Trajectory};

mod common;

type TestResult = Result<(), Box<dyn std::error::Error>>;

#[test]
fn stereo_pair_gives_a_metric_map() -> TestResult {
    let mut config = SimConfig::preset(Preset::Calm, 3);
    config.duration_s = 30.0;
    config.stereo_baseline_m = Some(0.3);
    let sim = Simulation::new(config)?;
    let mut tracker = MonoTracker::new(*sim.intrinsics(), SlamConfig::default())?;
    let (left, right) = (sim.render(0)?.image, sim.render_right(0)?.image);
    assert!(tracker.initialise_stereo(&left, &right, 0.3, &[])?);
    assert!(
        !tracker.initialise_stereo(&left, &right, 0.3, &[])?,
        "initialised twice"
    );
    let run = common::track(
        &sim,
        &mut tracker,
        common::Feed {
            from: 1,
            ..Default::default()
        },
    )?;
    let (reference, estimate, tracked) = (&run.reference, &run.estimate, run.ok_frames());
    // The initial map's scale: the distance travelled over the first half second (about
    // 25 cm), estimated against true, before monocular scale drift sets in.
    let moved = |t: &Trajectory, k: usize| {
        (t.poses[k].world_from_body.translation.vector
            - t.poses[0].world_from_body.translation.vector)
            .norm()
    };
    let initial_scale = moved(reference, 5) / moved(estimate, 5);
    let se3 = common::report(reference, estimate, Alignment::Se3)?;
    let sim3 = common::report(reference, estimate, Alignment::Sim3)?;
    eprintln!(
        "stereo init, 30 s: {tracked}/{} tracked; true/estimated distance {:.4} over the first \
         0.5 s, Sim(3) scale {:.4} over the run; APE {:.3} m with SE(3) alignment (metric), \
         {:.3} m with Sim(3), path {:.1} m",
        sim.frame_count() - 1,
        initial_scale,
        sim3.sim3.scale,
        se3.ape.rmse,
        sim3.ape.rmse,
        se3.length_m
    );
    assert!(tracked as f64 >= 0.98 * (sim.frame_count() - 1) as f64);
    assert!(
        (initial_scale - 1.0).abs() < 0.03,
        "initial scale {initial_scale}"
    );
    assert!(
        (sim3.sim3.scale - 1.0).abs() < 0.06,
        "scale {}",
        sim3.sim3.scale
    );
    assert!(
        se3.ape.rmse <= 0.02 * se3.length_m,
        "metric APE {} m",
        se3.ape.rmse
    );
    // A bad baseline is refused, not used.
    let mut fresh = MonoTracker::new(*sim.intrinsics(), SlamConfig::default())?;
    assert!(
        fresh
            .initialise_stereo(&left, &right, f64::NAN, &[])
            .is_err()
    );
    Ok(())
}
