//! `cargo xtask eval slam` (`uwnav-eval eval slam`): uw-slam on KITTI odometry, a EuRoC-layout
//! camera stream or a simulated mission, measured by uw-traj (Sim(3) alignment: monocular scale
//! is arbitrary; with `--stereo` the map is metric and the SE(3)-aligned error is reported too).
//!
//! On the simulator the detector is the renderer's object-id buffer (every visible object's
//! pixel box with its true class), so feature gating can be measured without a trained network.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{Value, json};
use uw_core::nalgebra::UnitQuaternion;
use uw_core::{
    Detection, ImageFrame, ImuGravity, StampedMapPose, StampedPose, Tracker, TrackingState,
};
use uw_sim::RenderedFrame;
use uw_slam::kitti::KittiSequence;
use uw_slam::{MonoTracker, SlamConfig};
use uw_traj::plot::{self, Series};
use uw_traj::{Alignment, EvalConfig, Trajectory};

use crate::matching::MatchingAccuracy;

#[derive(clap::Args, Debug, Clone)]
pub struct SlamArgs {
    /// A KITTI odometry sequence folder (image_0/, calib.txt, times.txt, poses.txt).
    #[arg(long)]
    pub kitti: Option<PathBuf>,
    /// A EuRoC-layout sequence folder (mav0/cam0, ground truth; e.g. one `cargo xtask sim`
    /// wrote).
    #[arg(long)]
    pub euroc: Option<PathBuf>,
    /// A simulated mission with this seed.
    #[arg(long)]
    pub sim: Option<u64>,
    /// Simulated survey area `X,Y` in metres (the lawn-mower lanes cover it, then return to
    /// the start): `10,6` revisits the start after about 50 s.
    #[arg(long, value_parser = parse_area)]
    pub area: Option<[f64; 2]>,
    /// Simulated fish (moving, class bio) instead of the preset's count.
    #[arg(long)]
    pub fish: Option<usize>,
    /// Simulated stereo: initialise from the rectified pair with this baseline, metres.
    #[arg(long)]
    pub stereo: Option<f64>,
    /// Turn loop closure off (the comparison for it).
    #[arg(long)]
    pub no_loop_closure: bool,
    /// A TOML file of `uw_slam::SlamConfig` fields (the rest keep their defaults); the flags
    /// above override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A place-recognition vocabulary file instead of the embedded one.
    #[arg(long)]
    pub vocabulary: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "calm")]
    pub preset: crate::PresetArg,
    /// Simulated mission length, seconds.
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// Keep features on moving objects too (the comparison for semantic gating).
    #[arg(long)]
    pub no_gating: bool,
    /// CLAHE on the grey image before extraction (`uw_slam::contrast`).
    #[arg(long)]
    pub clahe: bool,
    /// Do not give the tracker gravity from the accelerometer (simulated, or EuRoC's `imu0`;
    /// the comparison for the level-seabed choice at a monocular initialisation).
    #[arg(long)]
    pub no_gravity: bool,
    /// Process the first N frames only.
    #[arg(long)]
    pub limit: Option<usize>,
}

/// Frame `i` of a sequence with the detections that gate its features and, simulated, the
/// rendering that knows each pixel's true depth.
type FrameSource =
    Box<dyn Fn(usize) -> Result<(ImageFrame, Vec<Detection>, Option<RenderedFrame>)>>;
/// The right image of frame `i` (simulated stereo).
type RightSource = Box<dyn Fn(usize) -> Result<ImageFrame>>;

fn parse_area(text: &str) -> Result<[f64; 2], String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|e| format!("{text}: {e}")))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x, y] if x > 2.0 && y > 2.0 => Ok([x, y]),
        _ => Err(format!("{text}: expected X,Y in metres, both above 2")),
    }
}

pub struct SlamResult {
    pub json: Value,
    pub data: String,
}

/// The tracker's configuration: `--config`'s file (else the defaults), then the flags given.
/// A flag not given leaves the file's value (loop closure off in the file stays off).
fn slam_config(args: &SlamArgs) -> Result<SlamConfig> {
    let mut config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            toml::from_str::<SlamConfig>(&text)
                .with_context(|| format!("{}: not a uw-slam configuration", path.display()))?
        }
        None => SlamConfig::default(),
    };
    if args.no_gating {
        config.dynamic_classes.clear();
    }
    if args.clahe {
        config.contrast.clahe = true;
    }
    if args.no_loop_closure {
        config.loop_closure.enabled = false;
    }
    if let Some(vocabulary) = &args.vocabulary {
        config.loop_closure.vocabulary = Some(vocabulary.clone());
    }
    Ok(config)
}

pub fn evaluate(args: &SlamArgs, out: &Path) -> Result<SlamResult> {
    let config = slam_config(args)?;
    if args.stereo.is_some() && args.sim.is_none() && args.euroc.is_none() {
        bail!("--stereo needs --sim or --euroc (a rectified pair)");
    }
    let mut right: Option<RightSource> = None;
    // The accelerometer's gravity and `camera_from_body`, where the data has an IMU.
    let mut gravity: Option<(ImuGravity, UnitQuaternion<f64>)> = None;
    // The simulation, when the frames are simulated: its world scores the map.
    let mut truth: Option<std::sync::Arc<uw_sim::Simulation>> = None;
    // Frames, detections and the reference camera trajectory, per source.
    let (frames, count, reference, intrinsics, data): (FrameSource, usize, Trajectory, _, String) =
        match (&args.kitti, &args.euroc, args.sim) {
            (None, Some(dir), None) => {
                let sequence = uw_pipeline::euroc::EurocSequence::open(dir)?;
                let camera = sequence.camera;
                if !args.no_gravity {
                    gravity = Some((
                        ImuGravity::from_measurements(&sequence.measurements),
                        camera.body_from_camera.rotation.inverse(),
                    ));
                }
                if let Some(baseline) = args.stereo {
                    let cam1 = uw_slam::euroc::EurocCamera::open(dir, "cam1")?;
                    let left_from_right = camera.body_from_camera.inverse() * cam1.body_from_camera;
                    let offset = left_from_right.translation.vector;
                    let rectified = camera
                        .distortion
                        .iter()
                        .chain(&cam1.distortion)
                        .all(|&d| d == 0.0)
                        && left_from_right.rotation.angle() < 1e-6
                        && offset.y.abs() < 1e-6
                        && offset.z.abs() < 1e-6
                        && (offset.x - baseline).abs() < 1e-3;
                    if !rectified {
                        bail!(
                            "{}: cam0/cam1 are not a rectified pair with a {baseline} m baseline \
                             (cam1 at ({:.3}, {:.3}, {:.3}) m in cam0); stereo initialisation \
                             needs one",
                            dir.display(),
                            offset.x,
                            offset.y,
                            offset.z
                        );
                    }
                    right = Some(Box::new(move |i| Ok(cam1.frame(i)?)));
                }
                let gt = uw_pipeline::euroc::ground_truth_path(dir).ok_or_else(|| {
                    anyhow::anyhow!("{}: no ground truth in mav0/", dir.display())
                })?;
                // EuRoC's ground truth is the body: the camera is body_from_camera on it.
                let body = uw_traj::read_euroc(&gt)?;
                let reference = Trajectory {
                    poses: body
                        .poses
                        .iter()
                        .map(|p| StampedPose {
                            stamp: p.stamp,
                            world_from_body: p.world_from_body * camera.body_from_camera,
                        })
                        .collect(),
                };
                let intrinsics = camera.intrinsics;
                let data = format!(
                    "EuRoC-layout {} ({} frames)",
                    dir.display(),
                    camera.frames.len()
                );
                let count = camera.frames.len();
                (
                    Box::new(move |i| Ok((camera.frame(i)?, Vec::new(), None))),
                    count,
                    reference,
                    intrinsics,
                    data,
                )
            }
            (Some(dir), None, None) => {
                let seq = KittiSequence::open(dir)?;
                let reference =
                    uw_traj::read_kitti(&dir.join("poses.txt"), Some(&dir.join("times.txt")))?;
                let n = seq.images.len();
                let intrinsics = seq.intrinsics;
                let gaps = match seq.missing_frames.as_slice() {
                    [] => String::new(),
                    missing => {
                        let listed: Vec<String> =
                            missing.iter().take(5).map(usize::to_string).collect();
                        let more = if missing.len() > 5 { ", ..." } else { "" };
                        format!(
                            "; {} numbered frames have no image and are skipped: {}{more}",
                            missing.len(),
                            listed.join(", ")
                        )
                    }
                };
                let data = format!("KITTI odometry {} ({n} frames{gaps})", dir.display());
                if !gaps.is_empty() {
                    eprintln!("note: {data}");
                }
                (
                    Box::new(move |i| Ok((seq.frame(i)?, Vec::new(), None))),
                    n,
                    reference,
                    intrinsics,
                    data,
                )
            }
            (None, None, Some(seed)) => {
                let mut sim_config = uw_sim::SimConfig::preset(args.preset.into(), seed);
                sim_config.duration_s = args.duration;
                if let Some(area) = args.area {
                    sim_config.area_m = area;
                }
                if let Some(fish) = args.fish {
                    sim_config.fish = fish;
                }
                sim_config.stereo_baseline_m = args.stereo;
                let sim = std::sync::Arc::new(uw_sim::Simulation::new(sim_config)?);
                truth = Some(sim.clone());
                if args.stereo.is_some() {
                    let sim = sim.clone();
                    right = Some(Box::new(move |i| Ok(sim.render_right(i)?.image)));
                }
                let body_from_camera = sim.body_from_camera();
                if !args.no_gravity {
                    gravity = Some((
                        ImuGravity::from_measurements(sim.measurements()),
                        body_from_camera.rotation.inverse(),
                    ));
                }
                let reference = Trajectory {
                    poses: (0..sim.frame_count())
                        .filter_map(|i| {
                            let gt = sim.frame_ground_truth(i)?;
                            Some(StampedPose {
                                stamp: gt.stamp,
                                world_from_body: gt.world_from_body * body_from_camera,
                            })
                        })
                        .collect(),
                };
                let intrinsics = *sim.intrinsics();
                let data = format!(
                    "uw-sim seed {seed}, preset {:?}, {} s ({} frames)",
                    args.preset,
                    args.duration,
                    sim.frame_count()
                );
                let count = sim.frame_count();
                (
                    Box::new(move |i| {
                        let r = sim.render(i)?;
                        let detections = sim.truth_boxes(&r);
                        Ok((r.image.clone(), detections, Some(r)))
                    }),
                    count,
                    reference,
                    intrinsics,
                    data,
                )
            }
            _ => bail!("give exactly one of --kitti <dir>, --euroc <dir> or --sim <seed>"),
        };
    let n = args.limit.unwrap_or(usize::MAX).min(count);
    let mut tracker = MonoTracker::new(intrinsics, config)?;
    let mut matching = truth.as_deref().map(MatchingAccuracy::new);
    let mut estimate = Trajectory::default();
    let mut posed_late = 0usize;
    let bar = ProgressBar::new(n as u64).with_style(
        ProgressStyle::with_template("slam {bar:40} {pos}/{len} {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut tracking_s = 0.0;
    // Each frame's state as the tracker reported it (frames posed later become "ok").
    let mut states: Vec<&'static str> = Vec::with_capacity(n);
    let mut stamps = Vec::with_capacity(n);
    for i in 0..n {
        bar.inc(1);
        let (frame, detections, rendered) = frames(i)?;
        let started = Instant::now();
        if let (Some(right), Some(baseline), 0) = (&right, args.stereo, i) {
            if !tracker.initialise_stereo(&frame, &right(i)?, baseline, &detections)? {
                bail!("stereo initialisation found too few points on the first pair");
            }
            tracking_s += started.elapsed().as_secs_f64();
            stamps.push(frame.stamp);
            states.push("ok");
            estimate.poses.push(StampedPose {
                stamp: frame.stamp,
                world_from_body: nalgebra::Isometry3::identity(),
            });
            continue;
        }
        if let Some((imu, camera_from_body)) = &gravity
            && let Some(down_in_body) = imu.down_in_body(frame.stamp)
        {
            tracker.observe_gravity(camera_from_body * down_in_body);
        }
        let result = tracker.track(&frame, &detections)?;
        tracking_s += started.elapsed().as_secs_f64();
        if let (Some(matching), Some(rendered)) = (&mut matching, &rendered) {
            matching.observe(&tracker, &result, rendered);
        }
        stamps.push(frame.stamp);
        states.push(match result.state {
            TrackingState::Ok => "ok",
            TrackingState::Lost => "lost",
            TrackingState::Initializing => "initialising",
        });
        if result.state == TrackingState::Ok {
            estimate.poses.push(StampedPose {
                stamp: result.stamp,
                // The map stands in for the world: the evaluation's Sim(3) alignment finds
                // world_from_map.
                world_from_body: result.map_from_camera,
            });
        }
        // Frames reported initialising (or lost, where one started a new map), posed once
        // the map exists.
        for late in tracker.take_late_poses() {
            posed_late += 1;
            if let Some(k) = stamps.iter().position(|s| *s == late.stamp) {
                states[k] = "ok";
            }
            estimate.poses.push(late.as_trajectory_pose());
        }
    }
    bar.finish_and_clear();
    // The last keyframe's adjustment, a loop verification and a correction still running go
    // into the keyframes and the map.
    tracker.finish();
    estimate.poses.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
    // A frame posed late was reported initialising, or lost where it started a new map:
    // counted from the final states.
    let count = |state: &str| states.iter().filter(|s| **s == state).count();
    let (tracked, lost, initialising) = (count("ok"), count("lost"), count("initialising"));
    if estimate.poses.is_empty() {
        let reason = format!(
            "never initialised on {n} frames: {}",
            tracker.initialisation_attempts().describe(tracker.config())
        );
        let json = json!({
            "data": data,
            "frames": n,
            "tracked_frames": 0,
            "initialising_frames": initialising,
            "lost_frames": lost,
            "states": states,
            "optical_flow_from_frame": tracker.optical_flow_since(),
            "optical_flow_off_at": tracker.optical_flow_off_at(),
            "new_maps_at": tracker.new_maps_at(),
            "failure": reason,
        });
        crate::report::write_json(&out.join("slam.json"), &json)?;
        bail!("{reason} (wrote {})", out.join("slam.json").display());
    }
    let eval = EvalConfig {
        alignment: Alignment::Sim3,
        association: Some(uw_traj::Association {
            max_diff_s: 0.01,
            offset_s: 0.0,
        }),
        ..EvalConfig::default()
    };
    let (report, matches) = uw_traj::evaluate(&reference, &estimate, &eval)?;
    uw_traj::write_tum(&out.join("slam_frames.tum"), &estimate)?;
    // The ground truth beside the estimate, so that evo (or any TUM reader) scores the same pair.
    uw_traj::write_tum(&out.join("slam_reference.tum"), &reference)?;
    plot::trajectories_top_view(
        &out.join("slam_top.png"),
        "uw-slam (Sim(3) aligned)",
        &[
            Series {
                label: "ground truth",
                trajectory: &matches.reference,
            },
            Series {
                label: "uw-slam",
                trajectory: &matches.estimate,
            },
        ],
    )?;
    let map = tracker.map_points();
    uw_slam::ply::write_ply(&out.join("map.ply"), &map)?;
    let keyframes = Trajectory {
        poses: tracker
            .keyframe_poses()
            .iter()
            .map(StampedMapPose::as_trajectory_pose)
            .collect(),
    };
    uw_traj::write_tum(&out.join("slam_keyframes.tum"), &keyframes)?;
    // The keyframe trajectory as it ends, after every loop correction. A keyframe trajectory
    // that cannot be scored (a NaN pose) is named, and the frames' figures are still written.
    let keyframe_report = uw_traj::evaluate(&reference, &keyframes, &eval)
        .map(|(report, _)| report)
        .map_err(|e| {
            eprintln!("warning: the keyframe trajectory is not scored: {e}");
            e.to_string()
        });
    // The map as it ends, put in the world by the keyframes' Sim(3) alignment, against the
    // simulator's true surfaces.
    let mapping_accuracy = match (&truth, &keyframe_report) {
        (Some(sim), Ok(keyframe_report)) => {
            let points: Vec<_> = map
                .iter()
                .map(|p| keyframe_report.sim3.apply_point(&p.point_in_map))
                .collect();
            Some(sim.world.mapping_accuracy(&points))
        }
        _ => None,
    };
    // A stereo map is metric: the error without fitting a scale.
    let metric_ape_m = match args.stereo {
        Some(_) => Some(
            uw_traj::evaluate(
                &reference,
                &estimate,
                &EvalConfig {
                    alignment: Alignment::Se3,
                    ..eval
                },
            )?
            .0
            .ape
            .rmse,
        ),
        None => None,
    };
    let json = json!({
        "data": data,
        "frames": n,
        "tracked_frames": tracked,
        "posed_after_initialisation": posed_late,
        "initialising_frames": initialising,
        "lost_frames": lost,
        "keyframes": tracker.keyframe_count(),
        "live_keyframes": tracker.live_keyframe_count(),
        "map_points": map.len(),
        "labelled_map_points": map.iter().filter(|p| p.class_id.is_some()).count(),
        "ape_rmse_m": report.ape.rmse,
        "alignment": "sim3",
        "scale": report.sim3.scale,
        "length_m": report.length_m,
        "drift_pct": report.drift_pct,
        "endpoint_drift_pct": report.endpoint_drift_pct,
        "fps": n as f64 / tracking_s.max(1e-9),
        "semantic_gating": !args.no_gating,
        "gravity_hint": gravity.is_some(),
        "keyframe_ape_rmse_m": keyframe_report.as_ref().ok().map(|r| r.ape.rmse),
        "keyframe_error": keyframe_report.as_ref().err(),
        "mapping_accuracy": mapping_accuracy,
        "matching_accuracy": matching.as_ref().map(MatchingAccuracy::json),
        "clahe": args.clahe,
        "optical_flow_from_frame": tracker.optical_flow_since(),
        "optical_flow_off_at": tracker.optical_flow_off_at(),
        "new_maps_at": tracker.new_maps_at(),
        "loop_closure": !args.no_loop_closure,
        "loop_closures": tracker.loop_closures(),
        "refused_loops": tracker.refused_loops(),
        "loop_verifications": tracker.loop_verifications(),
        "stereo_baseline_m": args.stereo,
        "se3_ape_rmse_m": metric_ape_m,
        "states": states,
    });
    Ok(SlamResult { json, data })
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: SlamArgs,
    }

    fn config_of(arguments: &[&str]) -> Result<SlamConfig> {
        let cli =
            Cli::try_parse_from(std::iter::once("eval-slam").chain(arguments.iter().copied()))?;
        slam_config(&cli.args)
    }

    /// A flag not given keeps the file's value: `enabled = false` in `--config` was turned on
    /// again (and the file's vocabulary dropped) by the absent `--no-loop-closure`.
    #[test]
    fn the_config_file_keeps_what_no_flag_overrides() -> Result<()> {
        let path = std::env::temp_dir().join(format!("uw-eval-slam-{}.toml", std::process::id()));
        std::fs::write(
            &path,
            "[loop_closure]\nenabled = false\nvocabulary = \"v.bin\"\n",
        )?;
        let file = path.to_string_lossy().into_owned();
        let from_file = config_of(&["--sim", "1", "--config", &file])?;
        assert!(!from_file.loop_closure.enabled);
        assert_eq!(
            from_file.loop_closure.vocabulary,
            Some(PathBuf::from("v.bin"))
        );
        let flagged = config_of(&["--sim", "1", "--config", &file, "--vocabulary", "w.bin"])?;
        assert_eq!(
            flagged.loop_closure.vocabulary,
            Some(PathBuf::from("w.bin"))
        );
        std::fs::remove_file(&path)?;
        assert!(config_of(&["--sim", "1"])?.loop_closure.enabled);
        assert!(
            !config_of(&["--sim", "1", "--no-loop-closure"])?
                .loop_closure
                .enabled
        );
        Ok(())
    }
}
