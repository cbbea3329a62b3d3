//! `uwnav`: the mission pipeline from the command line.
//!
//! - `uwnav run --sim <seed> [--preset calm|current|turbid]`: a simulated mission through
//!   every stage; writes the run folder (see `uw_pipeline::output`), `run.mcap` and `run.json`.
//!   `--euroc <dir>` runs a EuRoC-layout folder, `--mcap <bag.mcap>` a ROS 2 bag.
//! - `uwnav detect <image|dir> --model <onnx>`: boxes drawn to PNG, detections as JSON lines.
//! - `uwnav plan --grid <grid.json> --from x,y --to x,y`: one route on a saved grid.
//! - `uwnav config --print-default`: every parameter with its default, as TOML.
#![allow(
    rustdoc::invalid_html_tags,
    reason = "the doc comments are clap's --help text, where <placeholders> read as such"
)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Point2;
use opencv::core::{Point, Rect, Scalar, Vector};
use opencv::{imgcodecs, imgproc};
use uw_cli::PresetArg;
use uw_core::Planner;
use uw_detect::{DetectorConfig, YoloDetector};
use uw_grid::{Overlay, SemanticGrid};
use uw_pipeline::mcap_out::TopicRecorder;
use uw_pipeline::output::{RunStream, prepare_folder, write_atomically, write_run};
use uw_pipeline::sim::{Faults, run_mission};
use uw_pipeline::{DetectorChoice, PipelineConfig};
use uw_plan::AStarPlanner;

/// `println!` and `print!` that return an error naming standard output instead of panicking
/// when it is closed or full (`uwnav detect ... | head -c1`, `> /dev/full`).
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let mut stdout = std::io::stdout().lock();
        writeln!(stdout, $($arg)*)
            .and_then(|()| stdout.flush())
            .context("writing to standard output")?
    }};
}

macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let mut stdout = std::io::stdout().lock();
        write!(stdout, $($arg)*)
            .and_then(|()| stdout.flush())
            .context("writing to standard output")?
    }};
}

#[derive(Parser, Debug)]
#[command(
    name = "uwnav",
    about = "Underwater debris detection, SLAM, fusion and route planning"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(ValueEnum, Debug, Clone, Copy)]
enum DetectorArg {
    /// The simulator's box sensor (true classes).
    Sim,
    /// The YOLO model given with --model (or in the config).
    Yolo,
    /// A detector service over Zenoh (`uwnav serve detector`; a build with `--features zenoh`).
    Remote,
    None,
}

#[derive(ValueEnum, Debug, Clone, Copy)]
enum EstimatorArg {
    /// UwEkf: IMU, depth, DVL and SLAM.
    Uw,
    /// The paper's EKF: SLAM pose and thrust.
    Paper,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a mission through detection, SLAM, fusion, mapping and planning.
    Run {
        /// A simulated mission with this seed.
        #[arg(long)]
        sim: Option<u64>,
        /// A EuRoC MAV sequence folder (mav0/).
        #[arg(long)]
        euroc: Option<PathBuf>,
        /// A ROS 2 bag (MCAP): topics in `[mcap_input]` of --config.
        #[arg(long)]
        mcap: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "current")]
        preset: PresetArg,
        /// Mission length, seconds (default 60).
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
        /// Every parameter of every stage (see `uwnav config --print-default`).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Override the configured detector.
        #[arg(long, value_enum)]
        detector: Option<DetectorArg>,
        /// YOLO model for `--detector yolo`.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Wait for each frame's detections (reproducible; live runs never wait).
        #[arg(long)]
        lockstep: bool,
        /// Feed frames at the pace of their stamps, as a live run would get them.
        #[arg(long)]
        realtime: bool,
        /// Override the configured estimator.
        #[arg(long, value_enum)]
        estimator: Option<EstimatorArg>,
        /// Output folder (default target/uwnav/run-sim<seed>, replaced by each run). A folder
        /// given here must be empty or new, unless --force.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an earlier run's files in --out (other files there stay).
        #[arg(long)]
        force: bool,
        /// A Zenoh configuration file (JSON5, as Zenoh documents it) for `--detector remote`
        /// and `--publish`; without one, a loopback peer connecting to tcp/127.0.0.1:7447.
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
        /// Publish the run's topics live over Zenoh, laid out as rmw_zenoh lays out ROS 2
        /// topics.
        #[arg(long)]
        publish: bool,
    },
    /// Serve a stage to other machines over Zenoh (a build with `--features zenoh`).
    Serve {
        #[command(subcommand)]
        stage: ServeStage,
    },
    /// Detect objects in an image or every image of a folder; boxes drawn to PNG.
    Detect {
        input: PathBuf,
        #[arg(long)]
        model: PathBuf,
        /// Lowest class score kept, a fraction.
        #[arg(long, default_value_t = 0.25, allow_negative_numbers = true)]
        conf: f32,
        /// Test-time augmentation (three passes per image; slower, usually more accurate with
        /// a well-trained model: see docs/results.md).
        #[arg(long)]
        tta: bool,
        #[arg(long, default_value = "target/uwnav/detect")]
        out: PathBuf,
    },
    /// Plan one route on a saved grid (`grid.json` of a run).
    Plan {
        #[arg(long)]
        grid: PathBuf,
        /// Start, world metres: x,y (negative values too: `--from -50,1`)
        #[arg(long, value_parser = parse_xy, allow_hyphen_values = true)]
        from: Point2<f64>,
        /// Goal, world metres: x,y
        #[arg(long, value_parser = parse_xy, allow_hyphen_values = true)]
        to: Point2<f64>,
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long, default_value = "target/uwnav/plan")]
        out: PathBuf,
    },
    /// Configuration.
    Config {
        /// Print every parameter with its default, as TOML.
        #[arg(long)]
        print_default: bool,
    },
}

#[derive(Subcommand, Debug)]
enum ServeStage {
    /// Answer detection queries with a YOLO model until killed.
    Detector {
        #[arg(long)]
        model: PathBuf,
        /// Key prefix the service answers on.
        #[arg(long, default_value = "uwnav/detector")]
        key: String,
        /// A Zenoh configuration file (JSON5); without one, a peer listening on
        /// tcp/127.0.0.1:7447 only.
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
    },
}

fn parse_xy(s: &str) -> Result<Point2<f64>, String> {
    let parts: Vec<&str> = s.split(',').collect();
    let [x, y] = parts.as_slice() else {
        return Err(format!("{s:?}: expected x,y in metres"));
    };
    let v = |t: &str| {
        t.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{t:?} is not a finite number"))
    };
    Ok(Point2::new(v(x)?, v(y)?))
}

fn load_config(path: Option<&Path>) -> Result<PipelineConfig> {
    Ok(match path {
        Some(p) => PipelineConfig::load(p)?,
        None => PipelineConfig::default(),
    })
}

fn main() -> std::process::ExitCode {
    uw_cli::exit_with(run_command(Cli::parse().command))
}

fn run_command(command: Command) -> Result<()> {
    match command {
        Command::Run {
            sim,
            euroc,
            mcap,
            preset,
            duration,
            config,
            detector,
            model,
            lockstep,
            realtime,
            estimator,
            out,
            force,
            zenoh_config,
            publish,
        } => {
            let mut config = load_config(config.as_deref())?;
            if zenoh_config.is_some() {
                config.zenoh.config = zenoh_config;
            }
            config.zenoh.publish |= publish;
            match (detector, model) {
                (Some(DetectorArg::Yolo), None)
                    if !matches!(config.detector, DetectorChoice::Yolo { .. }) =>
                {
                    bail!(
                        "--detector yolo needs --model <onnx> (or a [detector] section in --config)"
                    )
                }
                (Some(DetectorArg::Yolo) | None, Some(model)) => {
                    config.detector = DetectorChoice::Yolo {
                        model,
                        config: DetectorConfig::default(),
                    }
                }
                (Some(DetectorArg::Remote), _)
                    if !matches!(config.detector, DetectorChoice::Remote(_)) =>
                {
                    config.detector =
                        DetectorChoice::Remote(uw_pipeline::RemoteDetectorConfig::default());
                }
                (Some(DetectorArg::Sim), _) => config.detector = DetectorChoice::Sim,
                (Some(DetectorArg::None), _) => config.detector = DetectorChoice::None,
                _ => {}
            }
            config.run.lockstep_detection |= lockstep;
            config.run.realtime |= realtime;
            match estimator {
                Some(EstimatorArg::Uw) => config.estimator = uw_pipeline::EstimatorChoice::Uw,
                Some(EstimatorArg::Paper) => config.estimator = uw_pipeline::EstimatorChoice::Paper,
                None => {}
            }
            // The default folder is uwnav's own and each run replaces it; one the user names
            // is never mixed into.
            let replace = force || out.is_none();
            match (sim, euroc, mcap) {
                (Some(seed), None, None) => {
                    let out =
                        out.unwrap_or_else(|| PathBuf::from(format!("target/uwnav/run-sim{seed}")));
                    run_sim(seed, preset, duration, &config, &out, replace)
                }
                (None, Some(dir), None) => {
                    let out = out.unwrap_or_else(|| PathBuf::from("target/uwnav/run-euroc"));
                    let seq = uw_pipeline::euroc::EurocSequence::open(&dir)?;
                    run_recorded(&seq, &config, &out, replace)
                }
                (None, None, Some(bag)) => {
                    let out = out.unwrap_or_else(|| PathBuf::from("target/uwnav/run-mcap"));
                    let seq = uw_pipeline::mcap_in::BagSequence::open(&bag, &config.mcap_input)?;
                    run_recorded(&seq, &config, &out, replace)
                }
                _ => bail!("give one of --sim <seed>, --euroc <dir> or --mcap <bag.mcap>"),
            }
        }
        Command::Detect {
            input,
            model,
            conf,
            tta,
            out,
        } => detect(&input, &model, conf, tta, &out),
        Command::Plan {
            grid,
            from,
            to,
            config,
            out,
        } => plan(&grid, from, to, config.as_deref(), &out),
        Command::Serve {
            stage:
                ServeStage::Detector {
                    model,
                    key,
                    zenoh_config,
                },
        } => serve_detector(&model, &key, zenoh_config.as_deref()),
        Command::Config { print_default } => {
            if !print_default {
                bail!("nothing to do: try `uwnav config --print-default`");
            }
            out!("{}", PipelineConfig::default().to_toml()?);
            Ok(())
        }
    }
}

/// The output folder made ready (refused when it holds another run, unless `replace`) and its
/// streamed files opened, before the mission starts: a folder that cannot be written is found
/// now, not after the run.
fn open_run_folder(out: &Path, replace: bool, config: &PipelineConfig) -> Result<RunStream> {
    prepare_folder(out, replace)?;
    let stream = RunStream::create(out)?;
    let mut topics = TopicRecorder::new(&config.mcap);
    if config.mcap.enabled {
        topics = topics.with_bag(out)?;
    }
    if let Some(live) = uw_pipeline::remote::live_publisher(&config.zenoh)? {
        topics = topics.with_live(live);
    }
    Ok(stream.with_topics(topics))
}

/// A recorded sequence (EuRoC folder, ROS 2 bag) through the pipeline.
fn run_recorded(
    seq: &dyn uw_pipeline::recorded::Recorded,
    config: &PipelineConfig,
    out: &Path,
    replace: bool,
) -> Result<()> {
    let mut config = config.clone();
    if config.detector == DetectorChoice::Sim {
        // The box sensor exists only inside the simulator; recorded data gets a model or none.
        eprintln!("no simulator here: running without a detector (give --model for YOLO)");
        config.detector = DetectorChoice::None;
    }
    let config = &config;
    let mut stream = open_run_folder(out, replace, config)?;
    let bar = progress_bar(seq.frame_stamps().len());
    let outcome =
        uw_pipeline::recorded::run_recorded(seq, config, Some(&mut stream), &mut |done, _| {
            bar.set_position(done as u64)
        })?;
    bar.finish_and_clear();
    finish_run(outcome, config, out, &mut stream)
}

fn progress_bar(frames: usize) -> ProgressBar {
    ProgressBar::new(frames as u64).with_style(
        ProgressStyle::with_template("mission {bar:40} {pos}/{len} frames {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    )
}

fn run_sim(
    seed: u64,
    preset: PresetArg,
    duration: f64,
    config: &PipelineConfig,
    out: &Path,
    replace: bool,
) -> Result<()> {
    let preset = uw_sim::Preset::from(preset);
    let mut sim_config = uw_sim::SimConfig::preset(preset, seed);
    sim_config.duration_s = duration;
    sim_config.validate()?;
    let mut stream = open_run_folder(out, replace, config)?;
    let sim = Arc::new(uw_sim::Simulation::new(sim_config)?);
    let bar = progress_bar(sim.frame_count());
    let outcome = run_mission(
        sim,
        config,
        &Faults::default(),
        Some(&mut stream),
        &mut |done, _| bar.set_position(done as u64),
    )?;
    bar.finish_and_clear();
    finish_run(outcome, config, out, &mut stream)
}

/// Writes the run folder and `run.json`, prints the summary.
fn finish_run(
    mut outcome: uw_pipeline::sim::SimOutcome,
    config: &PipelineConfig,
    out: &Path,
    stream: &mut RunStream,
) -> Result<()> {
    let bag = stream.finish_mcap(&outcome.record, &outcome.stages);
    if let Some(why) = &stream.mcap_failed {
        outcome
            .record
            .note("run.mcap stopped", format!("run.mcap stopped: {why}"));
    }
    if let Some(why) = &stream.live_failed {
        outcome
            .record
            .note("live topics stopped", format!("live topics stopped: {why}"));
    }
    let mut written = write_run(
        out,
        &outcome.record,
        &outcome.stages,
        &outcome.body_from_camera,
        Some(&outcome.ground_truth),
    )?;
    written.extend(bag.as_ref().map(|b| b.path.clone()));
    let mut run_json = uw_pipeline::output::run_json(&outcome.record, config, &outcome.data)?;
    run_json["mcap"] = serde_json::to_value(&bag)?;
    run_json["metrics"] = serde_json::to_value(&outcome.metrics)?;
    run_json["error"] = serde_json::to_value(&outcome.error)?;
    let path = out.join("run.json");
    write_atomically(
        &path,
        (serde_json::to_string_pretty(&run_json)? + "\n").as_bytes(),
    )?;
    let m = &outcome.metrics;
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    outln!("{}", outcome.data);
    outln!(
        "  frames                {} ({} tracked, {} lost)",
        m.frames,
        outcome.record.counts.frames_tracked,
        outcome.record.counts.frames_lost
    );
    outln!(
        "  throughput            {:.1} frames/s wall, {:.1} frames/s pipeline",
        m.frames_per_s,
        m.pipeline_frames_per_s
    );
    outln!(
        "  detection             {} results, {} frames skipped",
        outcome.record.counts.detection_results,
        outcome.record.counts.detection_skipped
    );
    outln!(
        "  map scale             {} fitted, {} fused (true {})",
        f(m.map_scale),
        f(m.estimator_map_scale),
        f(m.true_scale)
    );
    outln!(
        "  RMSE SLAM alone [m]   {}   drift {} %",
        f(m.slam_rmse_m),
        f(m.slam_drift_pct)
    );
    outln!(
        "  RMSE fused [m]        {}   drift {} %",
        f(m.fused_rmse_m),
        f(m.fused_drift_pct)
    );
    outln!(
        "  targets collected     {}/{}, route {:.1} m",
        m.targets_collected,
        m.targets,
        m.route_length_m
    );
    outln!(
        "  bio avoidance         {}",
        m.bio_avoidance_ok.map_or("-".into(), |ok| if ok {
            "100 %".to_string()
        } else {
            "violated".into()
        })
    );
    for note in &outcome.record.notes {
        outln!("  note: {note}");
    }
    outln!(
        "wrote {} files and run.json to {}",
        written.len(),
        out.display()
    );
    if let Some(e) = outcome.error {
        bail!(
            "the run stopped early: {e} (everything up to there is in {})",
            out.display()
        );
    }
    Ok(())
}

/// The image itself, or every image under a folder (recursively, sorted).
fn image_files(input: &Path) -> Result<Vec<PathBuf>> {
    if !input.is_dir() {
        return Ok(vec![input.to_path_buf()]);
    }
    let (mut files, mut dirs) = (Vec::new(), vec![input.to_path_buf()]);
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).with_context(|| dir.display().to_string())? {
            let path = entry.with_context(|| dir.display().to_string())?.path();
            let is_image = path.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                ["jpg", "jpeg", "png", "bmp"].contains(&e.to_ascii_lowercase().as_str())
            });
            if path.is_dir() {
                dirs.push(path);
            } else if is_image {
                files.push(path);
            }
        }
    }
    files.sort();
    Ok(files)
}

/// Where the drawing of `image` goes: its path below `input` (a folder) or its name, with
/// `.png` added to the whole name, so `x.jpg`, `x.png` and `sub/x.jpg` stay three files.
fn drawn_path(input: &Path, image: &Path, out: &Path) -> PathBuf {
    let relative = image
        .strip_prefix(input)
        .ok()
        .filter(|r| !r.as_os_str().is_empty())
        .or_else(|| image.file_name().map(Path::new))
        .unwrap_or(Path::new("image"));
    let mut name = relative.as_os_str().to_owned();
    name.push(".png");
    out.join(name)
}

fn detect(input: &Path, model: &Path, conf: f32, tta: bool, out: &Path) -> Result<()> {
    let mut detector = YoloDetector::load(
        model,
        DetectorConfig {
            conf,
            tta,
            ..DetectorConfig::default()
        },
    )?;
    std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
    let names = uw_core::Detector::class_names(&detector).to_vec();
    let colours = [
        Scalar::new(40.0, 40.0, 230.0, 0.0),
        Scalar::new(40.0, 200.0, 40.0, 0.0),
        Scalar::new(230.0, 120.0, 30.0, 0.0),
    ];
    let (mut ok, mut failed) = (0, 0);
    for path in image_files(input)? {
        // A bad image is reported and skipped; the others are still processed.
        let result = (|| -> Result<()> {
            let mut bgr = uw_detect::yolo::read_bgr(&path)?;
            let detections = detector.detect_bgr(&bgr)?;
            for d in &detections {
                let colour = colours[usize::from(d.class_id.0) % colours.len()];
                let b = &d.bbox;
                let rect = Rect::new(
                    b.x_min as i32,
                    b.y_min as i32,
                    b.width().max(1.0) as i32,
                    b.height().max(1.0) as i32,
                );
                imgproc::rectangle(&mut bgr, rect, colour, 2, imgproc::LINE_8, 0)?;
                let label = format!(
                    "{} {:.2}",
                    names
                        .get(usize::from(d.class_id.0))
                        .map_or("?", String::as_str),
                    d.score
                );
                imgproc::put_text(
                    &mut bgr,
                    &label,
                    Point::new(b.x_min as i32, (b.y_min as i32 - 4).max(10)),
                    imgproc::FONT_HERSHEY_SIMPLEX,
                    0.5,
                    colour,
                    1,
                    imgproc::LINE_AA,
                    false,
                )?;
            }
            let png = drawn_path(input, &path, out);
            let mut encoded = Vector::<u8>::new();
            if !imgcodecs::imencode(".png", &bgr, &mut encoded, &Vector::new())? {
                bail!("{}: could not encode the drawing", png.display());
            }
            if let Some(parent) = png.parent() {
                std::fs::create_dir_all(parent).with_context(|| parent.display().to_string())?;
            }
            std::fs::write(&png, encoded.as_slice()).with_context(|| png.display().to_string())?;
            // JSON holds text: a file name that is not UTF-8 is written with U+FFFD in place
            // of its bad bytes (the drawing itself keeps the exact name).
            let line = serde_json::json!({
                "image": path.to_string_lossy(),
                "png": png.to_string_lossy(),
                "detections": detections,
            });
            outln!("{line}");
            Ok(())
        })();
        match result {
            Ok(()) => ok += 1,
            Err(e) => {
                failed += 1;
                // Most errors name the file already; the others get it in front.
                let text = uw_cli::report(&e);
                let name = path.display().to_string();
                if text.contains(&name) {
                    eprintln!("{text}");
                } else {
                    eprintln!("{name}: {text}");
                }
            }
        }
    }
    eprintln!("{ok} images drawn to {}, {failed} failed", out.display());
    if ok == 0 {
        bail!("no image could be processed");
    }
    Ok(())
}

/// The keys of the `[grid]` table a config file sets.
fn grid_keys(config: Option<&Path>) -> Result<Vec<String>> {
    let Some(path) = config else {
        return Ok(Vec::new());
    };
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    let value: toml::Table = text
        .parse()
        .with_context(|| format!("{}: not TOML", path.display()))?;
    Ok(value
        .get("grid")
        .and_then(toml::Value::as_table)
        .map(|t| t.keys().cloned().collect())
        .unwrap_or_default())
}

fn plan(
    grid_path: &Path,
    from: Point2<f64>,
    to: Point2<f64>,
    config: Option<&Path>,
    out: &Path,
) -> Result<()> {
    let written = grid_keys(config)?;
    let config = load_config(config)?;
    let mut grid = SemanticGrid::load(grid_path)?;
    if !written.is_empty() {
        let (changed, fixed) =
            grid.apply_planning_settings(&config.grid, |k| written.iter().any(|w| w == k))?;
        if !changed.is_empty() {
            eprintln!("[grid] from --config: {}", changed.join(", "));
        }
        if !fixed.is_empty() {
            eprintln!(
                "note: [grid] {} of --config not used: {} was built with its own",
                fixed.join(", "),
                grid_path.display()
            );
        }
    }
    let map = grid.cost_map();
    let mut planner = AStarPlanner::new(config.planner);
    let started = std::time::Instant::now();
    let route = planner.plan(&map, from, to)?;
    let ms = started.elapsed().as_secs_f64() * 1e3;
    std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
    let json = serde_json::json!({
        "from": [from.x, from.y], "to": [to.x, to.y], "planning_ms": ms,
        "config": config.planner, "route": route,
    });
    let path = out.join("route.json");
    std::fs::write(&path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| path.display().to_string())?;
    grid.render_png(
        &out.join("route.png"),
        &[Overlay {
            label: "route".into(),
            points_m: route.waypoints.iter().map(|w| w.position_m).collect(),
            rgb: (230, 20, 200),
        }],
    )?;
    outln!(
        "route of {:.2} m, {} waypoints, {} nodes expanded, {ms:.1} ms; wrote {} and route.png",
        // Adding 0 turns a -0 length (start == goal) into 0.
        route.length_m + 0.0,
        route.waypoints.len(),
        route.expanded_nodes,
        path.display()
    );
    Ok(())
}

/// `uwnav serve detector`: the YOLO model behind a Zenoh queryable, until the process is killed.
#[cfg(feature = "zenoh")]
fn serve_detector(model: &Path, key: &str, zenoh_config: Option<&Path>) -> Result<()> {
    let mut detector = YoloDetector::load(model, DetectorConfig::default())
        .with_context(|| format!("loading {}", model.display()))?;
    let session = uw_zenoh::session::open(zenoh_config, uw_zenoh::Role::Service)?;
    eprintln!(
        "serving {} on {key}/detect ({}); Ctrl-C stops",
        model.display(),
        zenoh_config.map_or_else(
            || format!("listening on {} only", uw_zenoh::session::DEFAULT_ENDPOINT),
            |p| format!("Zenoh configuration {}", p.display())
        )
    );
    let stop = std::sync::atomic::AtomicBool::new(false);
    let name = model.file_name().map_or_else(
        || model.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    uw_zenoh::serve_detector(&session, key, &mut detector, &name, &stop)?;
    Ok(())
}

/// `uwnav serve detector` in a build without Zenoh: refused with the command that builds it.
#[cfg(not(feature = "zenoh"))]
fn serve_detector(_model: &Path, _key: &str, _zenoh_config: Option<&Path>) -> Result<()> {
    bail!(
        "this uwnav was built without Zenoh: build it with \
         `cargo build --release -p uw-cli --features zenoh`"
    )
}
