//! `uwnav run --euroc`: a sequence in the EuRoC layout (written by uw-sim, with its depth and
//! DVL extensions) through the pipeline, and the refusals a user meets.

use uw_pipeline::euroc::{EurocSequence, run_sequence};
use uw_pipeline::{DetectorChoice, PipelineConfig, PipelineError};

#[test]
fn a_sequence_in_the_euroc_layout_runs_end_to_end() -> Result<(), PipelineError> {
    let dir = std::env::temp_dir().join(format!("uwnav-euroc-{}", std::process::id()));
    let mut sim_config = uw_sim::SimConfig::preset(uw_sim::Preset::Calm, 1);
    sim_config.duration_s = 12.0;
    let sim = uw_sim::Simulation::new(sim_config)?;
    uw_sim::write_sequence(&sim, &dir)?;
    let seq = EurocSequence::open(&dir)?;
    assert_eq!(seq.camera.frames.len(), sim.frame_count());
    assert_eq!(seq.camera.intrinsics, *sim.intrinsics());
    let config = PipelineConfig {
        detector: DetectorChoice::None,
        ..PipelineConfig::default()
    };
    let outcome = run_sequence(&seq, &config, None, &mut |_, _| {})?;
    let m = &outcome.metrics;
    assert!(outcome.error.is_none(), "{:?}", outcome.error);
    assert!(
        outcome.record.counts.frames_tracked >= 110,
        "{:?}",
        outcome.record.counts
    );
    assert!(
        outcome.record.counts.slam_poses_fused > 30,
        "{:?}",
        outcome.record.counts
    );
    let fused = m.fused_rmse_m.unwrap_or(f64::NAN);
    assert!(fused < 0.1, "fused rmse {fused} m: {m:?}");
    // The shared segment has no camera: a clear refusal naming what is missing.
    let err = EurocSequence::open(&dir.join("nowhere"));
    assert!(
        matches!(&err, Err(PipelineError::Config(m)) if m.contains("mav0/cam0/data.csv")),
        "{err:?}"
    );
    std::fs::remove_dir_all(&dir).map_err(|source| PipelineError::Io { path: dir, source })?;
    Ok(())
}

#[test]
fn a_broken_csv_line_is_named() -> Result<(), PipelineError> {
    let dir = std::env::temp_dir().join(format!("uwnav-euroc-bad-{}", std::process::id()));
    let mav = dir.join("mav0");
    for sub in ["cam0/data", "imu0"] {
        std::fs::create_dir_all(mav.join(sub)).map_err(|source| PipelineError::Io {
            path: mav.clone(),
            source,
        })?;
    }
    let write = |p: &str, t: &str| {
        std::fs::write(mav.join(p), t).map_err(|source| PipelineError::Io {
            path: mav.join(p),
            source,
        })
    };
    write(
        "cam0/data.csv",
        "#timestamp [ns],filename\n1000,1000.png\n2000,2000.png\n",
    )?;
    write(
        "cam0/sensor.yaml",
        "intrinsics: [458.654, 457.296, 367.215, 248.375]\nresolution: [752, 480]\n\
         distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n",
    )?;
    write(
        "imu0/data.csv",
        "#t,wx,wy,wz,ax,ay,az\n1000,0,0,0,0,0,9.8\n1500,0,0,x,0,0,9.8\n",
    )?;
    let err = EurocSequence::open(&dir);
    let text = format!("{err:?}");
    assert!(
        text.contains("imu0/data.csv") && text.contains("line 3"),
        "{text}"
    );
    write(
        "imu0/data.csv",
        "#t,wx,wy,wz,ax,ay,az\n1000,0,0,0,0,0,9.8\n",
    )?;
    let seq = EurocSequence::open(&dir)?;
    assert_eq!(seq.camera.intrinsics.width_px, 752);
    assert!((seq.camera.distortion[0] + 0.28340811).abs() < 1e-12);
    // A repeated IMU stamp (here with a wild 500 m/s² sample) is refused, naming both lines.
    write(
        "imu0/data.csv",
        "#t,wx,wy,wz,ax,ay,az\n1000,0,0,0,0,0,9.8\n1000,0,0,0,500,0,9.8\n",
    )?;
    let text = EurocSequence::open(&dir).map_or_else(|e| e.to_string(), |_| String::new());
    assert!(
        text.contains("line 3") && text.contains("repeats line 2"),
        "{text}"
    );
    write(
        "imu0/data.csv",
        "#t,wx,wy,wz,ax,ay,az\n1000,0,0,0,0,0,9.8\n",
    )?;
    // A camera of 0 x 0 pixels would skip every frame: refused when the sequence opens.
    write(
        "cam0/sensor.yaml",
        "intrinsics: [458.654, 457.296, 367.215, 248.375]\nresolution: [0, 0]\n",
    )?;
    let text = EurocSequence::open(&dir).map_or_else(|e| e.to_string(), |_| String::new());
    assert!(
        text.contains("sensor.yaml") && text.contains("image width"),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).map_err(|source| PipelineError::Io { path: dir, source })?;
    Ok(())
}
