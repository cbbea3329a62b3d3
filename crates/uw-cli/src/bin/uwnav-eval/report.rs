//! `uwnav-eval eval` (run by `cargo xtask eval`): the measurements, written to
//! `target/eval/report.{json,md}`.
//!
//! With no subcommand every section that exists runs on its embedded default data: the shared
//! datasets when `../shared` is there, else the small copies in `fixtures/`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Serialize;
use serde_json::{Value, json};
use uw_traj::plot::{self, Series};
use uw_traj::{
    Alignment, Association, DeltaUnit, EvalConfig, PoseRelation, RpeConfig, TrajReport, Trajectory,
    TrajectoryFormat, ape, evaluate,
};

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    #[command(subcommand)]
    what: Option<EvalTask>,
    /// Where to write the report (default: target/eval).
    #[arg(long, global = true)]
    out: Option<PathBuf>,
    /// Default report only: a Trash-ICRA19 root for Table 1 (default: ../shared, else the
    /// bundled sample).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Default report only: the detector for Table 1 (default: the committed model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Default report only: the first simulation seed (missions use it and the next two).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Default report only: 200 test images, one 30 s mission, 60 s localisation.
    #[arg(long)]
    quick: bool,
}

/// What the default report runs on.
struct DefaultOptions {
    data: Option<PathBuf>,
    model: Option<PathBuf>,
    seed: u64,
    quick: bool,
}

#[derive(clap::Subcommand, Debug)]
enum EvalTask {
    /// A YOLOv8 ONNX model on a Trash-ICRA19 split: mAP (COCO- and ultralytics-style), speed.
    Detect(crate::detect::DetectArgs),
    /// Compare an estimated trajectory with a reference (APE, RPE, drift), as evo does.
    Traj(TrajArgs),
    /// uw-slam (monocular) on KITTI odometry or a simulated mission: tracked frames, APE, drift.
    Slam(crate::slam::SlamArgs),
    /// SLAM alone against PaperEkf and UwEkf on a simulated mission.
    Localize {
        /// Simulation seed.
        #[arg(long, default_value_t = 1)]
        sim: u64,
        /// Run on a EuRoC folder (with mav0/imu0 and mav0/gt0) instead of a simulation.
        #[arg(long)]
        euroc: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "current")]
        preset: crate::PresetArg,
        #[arg(long, default_value_t = 120.0)]
        duration: f64,
    },
    /// Plan a debris-collection tour on a simulated mission's semantic grid.
    Plan {
        /// Simulation seed.
        #[arg(long, default_value_t = 1)]
        sim: u64,
    },
}

#[derive(clap::Args, Debug)]
struct TrajArgs {
    /// Reference trajectory file.
    #[arg(long = "ref")]
    reference: PathBuf,
    /// Estimated trajectory file.
    #[arg(long = "est")]
    estimate: PathBuf,
    /// Format of the reference.
    #[arg(long, value_enum)]
    format: Format,
    /// Format of the estimate: as the reference, except TUM when the reference is EuRoC.
    #[arg(long, value_enum)]
    est_format: Option<Format>,
    /// Times file for a KITTI reference (one number per line).
    #[arg(long)]
    ref_times: Option<PathBuf>,
    /// Times file for a KITTI estimate.
    #[arg(long)]
    est_times: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "se3")]
    align: AlignArg,
    /// Fit the alignment on the first N poses only.
    #[arg(long)]
    n_align: Option<usize>,
    /// RPE step.
    #[arg(long, default_value_t = 1.0)]
    delta: f64,
    #[arg(long, value_enum, default_value = "frames")]
    delta_unit: DeltaArg,
    /// RPE over all pairs instead of consecutive ones.
    #[arg(long)]
    all_pairs: bool,
    /// Choose RPE pairs on the reference (evo chooses them on the estimate).
    #[arg(long)]
    pairs_from_reference: bool,
    /// Association: largest time difference, seconds.
    #[arg(long, default_value_t = 0.01)]
    t_max_diff: f64,
    /// Association: offset added to the estimate's times, seconds.
    #[arg(long, default_value_t = 0.0)]
    t_offset: f64,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Format {
    Tum,
    Kitti,
    Euroc,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum AlignArg {
    Se3,
    Sim3,
    Scale,
    None,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum DeltaArg {
    M,
    Frames,
}

impl From<Format> for TrajectoryFormat {
    fn from(f: Format) -> Self {
        match f {
            Format::Tum => TrajectoryFormat::Tum,
            Format::Kitti => TrajectoryFormat::Kitti,
            Format::Euroc => TrajectoryFormat::Euroc,
        }
    }
}

impl From<AlignArg> for Alignment {
    fn from(a: AlignArg) -> Self {
        match a {
            AlignArg::Se3 => Alignment::Se3,
            AlignArg::Sim3 => Alignment::Sim3,
            AlignArg::Scale => Alignment::Scale,
            AlignArg::None => Alignment::None,
        }
    }
}

pub fn run(root: &Path, args: EvalArgs) -> Result<()> {
    let out = args.out.unwrap_or_else(|| root.join("target").join("eval"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    match args.what {
        Some(EvalTask::Traj(t)) => traj(&t, &out),
        Some(EvalTask::Slam(a)) => {
            let r = crate::slam::evaluate(&a, &out)?;
            write_json(&out.join("slam.json"), &r.json)?;
            println!("{}\n{}", r.data, serde_json::to_string_pretty(&r.json)?);
            println!(
                "wrote {}, slam_frames.tum, slam_reference.tum and slam_top.png",
                out.join("slam.json").display()
            );
            Ok(())
        }
        Some(EvalTask::Detect(d)) if !d.compare.is_empty() => {
            let mut rows = Vec::new();
            let mut results = Vec::new();
            let mut data = String::new();
            for model in &d.compare {
                let name = model
                    .file_stem()
                    .map_or_else(|| "model".into(), |n| n.to_string_lossy().into_owned());
                let model_out = out.join(&name);
                std::fs::create_dir_all(&model_out)?;
                let args = crate::detect::DetectArgs {
                    model: Some(model.clone()),
                    compare: Vec::new(),
                    ..d.clone()
                };
                let r = crate::detect::evaluate(root, &args, &model_out)?;
                write_json(&model_out.join("detect.json"), &r.json)?;
                rows.push(crate::detect::row(&r.json));
                data.clone_from(&r.data);
                results.push(r);
            }
            let jsons: Vec<&serde_json::Value> = results.iter().map(|r| &r.json).collect();
            write_json(&out.join("compare.json"), &jsons)?;
            println!("{data}\n");
            print_table(&crate::detect::HEADER, &rows);
            if d.bootstrap > 0 {
                let (rows, json) = crate::detect::bootstrap(&results, d.bootstrap);
                write_json(&out.join("bootstrap.json"), &json)?;
                println!(
                    "\nCOCO figures on {} draws of the {} sequences, with replacement:\n",
                    d.bootstrap, json["sequences"]
                );
                print_table(&crate::detect::BOOTSTRAP_HEADER, &rows);
                println!("\nwrote {}", out.join("bootstrap.json").display());
            }
            println!("wrote {}", out.join("compare.json").display());
            Ok(())
        }
        Some(EvalTask::Detect(d)) => {
            let r = crate::detect::evaluate(root, &d, &out)?;
            write_json(&out.join("detect.json"), &r.json)?;
            println!("{}\n", r.data);
            print_table(&crate::detect::HEADER, &[crate::detect::row(&r.json)]);
            println!();
            print_table(
                &crate::detect::CLASS_HEADER,
                &crate::detect::per_class_rows(&r.json),
            );
            println!(
                "\nlatency median {} ms (preprocess, inference, postprocess: {}); wrote {}, \
                 ground_truth.coco.json, predictions.coco.json and pr_curve.png",
                r.json["latency_ms_median"],
                r.json["latency_ms_median_steps"],
                out.join("detect.json").display()
            );
            Ok(())
        }
        Some(EvalTask::Localize {
            sim,
            euroc,
            preset,
            duration,
        }) => {
            let r = match euroc {
                Some(dir) => crate::localize::evaluate_euroc(&dir, &out)?,
                None => crate::localize::evaluate_sim(sim, preset.into(), duration, &out)?,
            };
            println!("{}\n", r.data);
            print_table(&crate::localize::HEADER, &r.rows);
            println!("wrote {}", out.join("localize.json").display());
            Ok(())
        }
        Some(EvalTask::Plan { sim }) => {
            let r = crate::plan::evaluate(sim, &out)?;
            println!("{}\n", r.data);
            print_table(&crate::plan::HEADER, &r.rows);
            println!(
                "wrote {} and {}",
                out.join("plan.json").display(),
                out.join("plan.png").display()
            );
            Ok(())
        }
        None => default_report(
            root,
            &out,
            &DefaultOptions {
                data: args.data,
                model: args.model,
                seed: args.seed,
                quick: args.quick,
            },
        ),
    }
}

fn read_trajectory(path: &Path, format: Format, times: Option<&Path>) -> Result<Trajectory> {
    Ok(match format {
        Format::Kitti => uw_traj::read_kitti(path, times)?,
        other => uw_traj::read(path, other.into(), Default::default())?,
    })
}

fn traj(args: &TrajArgs, out: &Path) -> Result<()> {
    let est_format = args.est_format.unwrap_or(match args.format {
        Format::Euroc => Format::Tum,
        other => other,
    });
    let reference = read_trajectory(&args.reference, args.format, args.ref_times.as_deref())?;
    let estimate = read_trajectory(&args.estimate, est_format, args.est_times.as_deref())?;
    let has_times = |f: Format, t: &Option<PathBuf>| f != Format::Kitti || t.is_some();
    let config = EvalConfig {
        association: (has_times(args.format, &args.ref_times)
            && has_times(est_format, &args.est_times))
        .then_some(Association {
            max_diff_s: args.t_max_diff,
            offset_s: args.t_offset,
        }),
        alignment: args.align.into(),
        align_first_n: args.n_align,
        rpe: RpeConfig {
            delta: args.delta,
            unit: match args.delta_unit {
                DeltaArg::M => DeltaUnit::Meters,
                DeltaArg::Frames => DeltaUnit::Frames,
            },
            all_pairs: args.all_pairs,
            relation: PoseRelation::TranslationPart,
            pairs_from_reference: args.pairs_from_reference,
        },
        drift_step_frames: 10,
    };
    let report = compare_and_plot(&reference, &estimate, &config, out, "estimate")?;
    let json = json!({
        "reference": args.reference,
        "estimate": args.estimate,
        "ape": report.ape,
        "rpe": report.rpe,
        "drift_pct": report.drift_pct,
        "drift_deg_per_100m": report.drift_deg_per_100m,
        "endpoint_drift_pct": report.endpoint_drift_pct,
        "length_m": report.length_m,
        "matched_poses": report.matched_poses,
        "alignment": report.alignment,
        "scale": report.sim3.scale,
        "config": report.config,
    });
    write_json(&out.join("traj.json"), &json)?;
    print_traj(&report);
    println!("wrote {}", out.join("traj.json").display());
    Ok(())
}

/// Evaluates, then draws `traj_top.png` and `ape_over_time.png` in `out`.
fn compare_and_plot(
    reference: &Trajectory,
    estimate: &Trajectory,
    config: &EvalConfig,
    out: &Path,
    label: &str,
) -> Result<TrajReport> {
    let (report, matches) = evaluate(reference, estimate, config)?;
    plot::trajectories_top_view(
        &out.join("traj_top.png"),
        &format!("trajectories ({} alignment)", config.alignment),
        &[
            Series {
                label: "reference",
                trajectory: &matches.reference,
            },
            Series {
                label,
                trajectory: &matches.estimate,
            },
        ],
    )?;
    let t0 = matches.reference.stamps_s().next().unwrap_or(0.0);
    let errors: Vec<(f64, f64)> = matches
        .reference
        .stamps_s()
        .map(|t| t - t0)
        .zip(ape(&matches, PoseRelation::TranslationPart))
        .collect();
    plot::error_over_time(
        &out.join("ape_over_time.png"),
        "APE (translation)",
        "error [m]",
        &[(label, errors)],
    )?;
    Ok(report)
}

fn print_traj(r: &TrajReport) {
    println!("matched poses     {}", r.matched_poses);
    println!("path length       {:.3} m", r.length_m);
    println!(
        "alignment         {} (scale {:.6})",
        r.alignment, r.sim3.scale
    );
    println!(
        "APE  rmse/mean/median/max  {:.6} / {:.6} / {:.6} / {:.6} m",
        r.ape.rmse, r.ape.mean, r.ape.median, r.ape.max
    );
    println!(
        "RPE  rmse/mean/median/max  {:.6} / {:.6} / {:.6} / {:.6} m ({} pairs)",
        r.rpe.rmse, r.rpe.mean, r.rpe.median, r.rpe.max, r.rpe.count
    );
    if let Some(d) = r.drift {
        println!(
            "drift             {:.3} % , {:.3} deg/100 m ({:?} segments, {})",
            d.translation_pct, d.rotation_deg_per_100m, d.segments, d.count
        );
    }
    if let Some(e) = r.endpoint_drift_pct {
        println!("endpoint drift    {e:.3} %");
    }
}

fn print_table(header: &[&str], rows: &[Vec<String>]) {
    println!("| {} |", header.join(" | "));
    println!("|{}", "---|".repeat(header.len()));
    for row in rows {
        println!("| {} |", row.join(" | "));
    }
}

pub(crate) fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}

/// One section of the report: a titled table with the data and settings it came from.
struct Section {
    title: String,
    data: String,
    settings: String,
    header: Vec<&'static str>,
    rows: Vec<Vec<String>>,
    json: Value,
}

/// Table 1's INT8 rows: the quantised model and its float source on `args`' images, at each of
/// [`crate::detect::INT8_THREADS`], the float one first (issue #27). Each run's files go to
/// `<out>/int8/<model>-<threads>t/`.
fn int8_rows(
    root: &Path,
    args: &crate::detect::DetectArgs,
    out: &Path,
) -> Result<(Vec<Vec<String>>, Value)> {
    let mut rows = Vec::new();
    let mut results = Vec::new();
    for threads in crate::detect::INT8_THREADS {
        for model in [crate::detect::INT8_SOURCE, crate::detect::INT8_MODEL] {
            let model = root.join(model);
            let stem = model.file_stem().map(|s| s.to_string_lossy().into_owned());
            let run_out = out
                .join("int8")
                .join(format!("{}-{threads}t", stem.unwrap_or_default()));
            std::fs::create_dir_all(&run_out)?;
            let run = crate::detect::DetectArgs {
                model: Some(model),
                threads,
                ..args.clone()
            };
            let r = crate::detect::evaluate(root, &run, &run_out)?;
            rows.push(crate::detect::row(&r.json));
            results.push(r.json);
        }
    }
    Ok((rows, Value::Array(results)))
}

/// The embedded default: every evaluation that exists, on the default data.
fn default_report(root: &Path, out: &Path, o: &DefaultOptions) -> Result<()> {
    let plan_out = out.join("plan");
    std::fs::create_dir_all(&plan_out)?;
    let plan = crate::plan::evaluate(o.seed, &plan_out)?;
    let localize_out = out.join("localize");
    std::fs::create_dir_all(&localize_out)?;
    let localize = crate::localize::evaluate_sim(
        o.seed,
        uw_sim::Preset::Current,
        if o.quick { 60.0 } else { 120.0 },
        &localize_out,
    )?;
    let mission_out = out.join("mission");
    std::fs::create_dir_all(&mission_out)?;
    let mission = if o.quick {
        crate::mission::evaluate(&[o.seed], 30.0, &mission_out)?
    } else {
        crate::mission::evaluate(&[o.seed, o.seed + 1, o.seed + 2], 60.0, &mission_out)?
    };
    let mapping_out = out.join("mapping");
    std::fs::create_dir_all(&mapping_out)?;
    let mapping =
        crate::mapping::evaluate_runs(o.seed, if o.quick { 30.0 } else { 60.0 }, &mapping_out)?;
    let detect_out = out.join("detect");
    std::fs::create_dir_all(&detect_out)?;
    let detect_args = crate::detect::DetectArgs {
        data: o.data.clone(),
        model: o.model.clone(),
        limit: o.quick.then_some(200),
        ..crate::detect::DetectArgs::defaults()
    };
    let detect = crate::detect::evaluate(root, &detect_args, &detect_out)?;
    write_json(&detect_out.join("detect.json"), &detect.json)?;
    let mut detect_rows = vec![crate::detect::row(&detect.json)];
    detect_rows.extend(
        crate::detect::per_class_rows(&detect.json)
            .into_iter()
            .map(|r| {
                let mut row = vec![format!("  class {} ({} boxes)", r[0], r[1])];
                row.extend(r[2..5].iter().cloned());
                row.extend(["-".to_string(), "-".into(), "-".into(), "-".into()]);
                row
            }),
    );
    let summary_rows = vec![crate::detect::summary_row(&detect.json)];
    let summary_json = detect.json["coco_summary"].clone();
    let (int8_rows, int8_json) = int8_rows(root, &detect_args, &detect_out)?;
    detect_rows.extend(int8_rows);
    let mut detect_json = detect.json;
    detect_json["int8"] = int8_json;
    let sections = vec![
        Section {
            title: "Table 1: detection".into(),
            data: detect.data,
            settings: format!(
                "model {}; conf 0.001, NMS IoU 0.7, max 300 per image; COCO-style = pycocotools' \
                 101-point AP (the exported detect/*.coco.json re-score identically); ultralytics-style \
                 = 101-point interp + trapezoid; FPS = 1000 / median per-image latency (letterbox, \
                 inference, NMS) after 3 warm-up runs, decode excluded; PR curves in detect/pr_curve.png; \
                 then the INT8 rows: {} (`cargo xtask quantize`, QDQ) beside its float source, at \
                 {:?} threads, on the same images",
                detect_json["model"].as_str().unwrap_or("?"),
                crate::detect::INT8_MODEL,
                crate::detect::INT8_THREADS,
            ),
            header: crate::detect::HEADER.to_vec(),
            rows: detect_rows,
            json: detect_json,
        },
        Section {
            title: "Table 1b: the full COCO summary of Table 1's detections".into(),
            data: "as Table 1".into(),
            settings: "pycocotools' COCOeval.summarize() for boxes, in percent: AP over IoU \
                       0.50:0.95, at 0.50 and 0.75, for small (area < 32²), medium and large \
                       (> 96²) boxes at 100 detections per image; AR at 1, 10 and 100 \
                       detections, and by size; computed by uw_detect::coco_summary, equal to \
                       pycocotools on fixtures/coco (the exported detect/*.coco.json re-score \
                       the same); - where no ground truth of the size exists"
                .into(),
            header: crate::detect::SUMMARY_HEADER.to_vec(),
            rows: summary_rows,
            json: summary_json,
        },
        traj_reference_section(root, out)?,
        Section {
            title: "Table 4: mapping (uw-slam alone), the map against the true surfaces".into(),
            data: mapping.data,
            settings: "monocular uw-slam with its defaults (simulator: true boxes gate features); \
                       APE translation after Sim(3) alignment of the frame trajectory; the final \
                       map put in the world by the keyframe trajectory's Sim(3) alignment, each \
                       point's least distance to the nearest true surface (seabed height field, \
                       debris, plant and ROV spheroids; fish left out), grouped by that \
                       surface: RMSE, median, 90th percentile, shares within 5 and 10 cm; KITTI \
                       has no surface truth; run folders in mapping/"
                .into(),
            header: crate::mapping::HEADER.to_vec(),
            rows: mapping.mapping_rows,
            json: mapping.json,
        },
        Section {
            title: "Table 4b: feature matching (uw-slam alone), each accepted match against the truth".into(),
            data: mapping.matching_data,
            settings: "the simulated runs of Table 4 again with semantic gating off (features on \
                       bio boxes too), CLAHE before extraction, and both; a match is confirmed \
                       when the true depth of its reference feature and the true poses put it \
                       within 2 px of the matched feature, unhidden (a match on a moving fish \
                       fails by construction); to map = a tracked frame's pose inliers (reference: \
                       the point's observation in its reference keyframe), per tracked frame; \
                       to frame = the pairs a keyframe or the initialisation triangulated, per \
                       such frame; recall = confirmed / available, available = local-map points \
                       (to map) or reference-keyframe features, mapped ones included (to frame), \
                       that the truth puts within 2 px of one of the frame's features; on bio = \
                       accepted matches whose feature lies on a plant or fish; run folders in \
                       mapping/"
                .into(),
            header: crate::mapping::MATCHING_HEADER.to_vec(),
            rows: mapping.matching_rows,
            json: mapping.matching_json,
        },
        Section {
            title: "Table 2: localisation, SLAM alone against fusion".into(),
            data: localize.data,
            settings: "pose input: the simulator's noisy-pose sensor (5 cm, 0.6 deg white noise plus a 1 cm/sqrt(s) random-walk drift, 2 % dropout) standing in for uw-slam; IMU 200 Hz, depth 10 Hz, DVL 5 Hz with bottom-lock loss; RMSE is APE translation without alignment, in cm; drift over 10-80 % path segments (the paper's columns); plot in localize/localize_top.png".into(),
            header: crate::localize::HEADER.to_vec(),
            rows: localize.rows,
            json: localize.json,
        },
        Section {
            title: "Table 2b: the whole pipeline (uw-slam + UwEkf + grid + planner) on simulated missions".into(),
            data: mission.data,
            settings: "detector: the simulator's box sensor on the detection thread (lockstep); monocular uw-slam anchored in the world by the fused pose at its origin frame, scale fitted to the dead-reckoned (IMU, DVL, depth) displacement over the first 2 m, fused only if that fit explains 95 % of it; SLAM alone = those anchored poses, PaperEkf = the paper's filter on those poses and the commanded thrust (run after the mission on the same inputs), fused = UwEkf on the same frames; RMSE is APE translation without alignment against the truth, in cm, drift over 10-80 % path segments (the paper's columns); targets, route and bio cells from the grid the run built, priority per 100 m = the visited targets' priorities per 100 m of the final route (Table 3's collection efficiency); run folders in mission/seed*/".into(),
            header: crate::mission::HEADER.to_vec(),
            rows: mission.rows,
            json: mission.json,
        },
        Section {
            title: "Table 3: planning on a simulated mission".into(),
            data: plan.data,
            settings: "10 cm grid, vehicle radius 0.3 m, bio clearance 1.0 m; semantic: f = g + h + 0.3 err_loc + 0.2 w_bio + 0.1 (1 - cos turn) over (cell, heading), shortcut + B-spline; the litter row adds 0.2 (1 - litter_density) per cell entered (targets within 2 m per area, over the map's largest; the paper's litter term, off by default); tour by priority-weighted nearest neighbour + 2-opt; map points and poses from the simulator (the grid the pipeline builds itself from SLAM, detections and fused poses is measured in Table 2b); plot in plan/plan.png".into(),
            header: crate::plan::HEADER.to_vec(),
            rows: plan.rows,
            json: plan.json,
        },
    ];
    let mut md = String::from("# uwnav evaluation report\n\nMade by `cargo xtask eval`.\n");
    for s in &sections {
        let _ = write!(
            md,
            "\n## {}\n\nData: {}\n\nSettings: {}\n\n",
            s.title, s.data, s.settings
        );
        let _ = writeln!(md, "| {} |", s.header.join(" | "));
        let _ = writeln!(md, "|{}", "---|".repeat(s.header.len()));
        for row in &s.rows {
            let _ = writeln!(md, "| {} |", row.join(" | "));
        }
    }
    let json = json!({
        "generated_by": "cargo xtask eval",
        "sections": sections.iter().map(|s| json!({
            "title": s.title, "data": s.data, "settings": s.settings, "results": s.json,
        })).collect::<Vec<_>>(),
    });
    write_json(&out.join("report.json"), &json)?;
    std::fs::write(out.join("report.md"), &md)?;
    println!("{md}");
    println!(
        "wrote {} and {}",
        out.join("report.json").display(),
        out.join("report.md").display()
    );
    Ok(())
}

/// Trajectory metrics on KITTI 00 (ORB-SLAM2 estimate against ground truth) beside evo's
/// published figures: the check that every later localisation number is measured right.
fn traj_reference_section(root: &Path, out: &Path) -> Result<Section> {
    let shared =
        uw_core::data::shared_dataset("trajectory_reference").map_err(anyhow::Error::msg)?;
    let (dir, source) = match shared {
        Some(d) => (d, "shared/datasets/trajectory_reference"),
        None => (
            root.join("fixtures").join("trajectory"),
            "fixtures/trajectory (first 300 poses)",
        ),
    };
    let times = dir.join("KITTI_00_gt_times.txt");
    let reference = uw_traj::read_kitti(&dir.join("KITTI_00_gt.txt"), Some(&times))?;
    let estimate = uw_traj::read_kitti(&dir.join("KITTI_00_ORB.txt"), None)?;
    let base = EvalConfig {
        association: None,
        ..EvalConfig::default()
    };
    let section_out = out.join("traj_kitti00");
    std::fs::create_dir_all(&section_out)?;
    let ape_report = compare_and_plot(&reference, &estimate, &base, &section_out, "ORB-SLAM2")?;
    let rpe_config = EvalConfig {
        alignment: Alignment::None,
        rpe: RpeConfig {
            delta: 10.0,
            unit: DeltaUnit::Meters,
            ..RpeConfig::default()
        },
        ..base
    };
    let (rpe_report, _) = evaluate(&reference, &estimate, &rpe_config)?;
    let evo = |name: &str| -> Result<Option<Value>> {
        let path = dir.join(name);
        if !path.is_file() {
            return Ok(None);
        }
        Ok(Some(serde_json::from_str(&std::fs::read_to_string(
            &path,
        )?)?))
    };
    let evo_ape = evo("evo_KITTI_00_ORB_ape_se3.json")?;
    // The shared folder's RPE figures are from an older evo, which started consecutive pairs
    // by path at the first pose 10 m on; evo 1.38.1's, computed by
    // fixtures/trajectory/evo_figures.py, start at pose 0 as uw-traj does. On the fixture's
    // 300 poses neither applies.
    let evo_rpe = match evo("evo_KITTI_00_ORB_rpe_delta10m.json")? {
        Some(_) => {
            let path = root.join("fixtures/trajectory/evo-1.38.1.json");
            let figures: Value = serde_json::from_str(&std::fs::read_to_string(&path)?)?;
            Some(figures["kitti_00_orb_rpe_10m"].clone())
        }
        None => None,
    };
    let mut rows = Vec::new();
    for (metric, ours, published) in [
        (
            "APE rmse (SE3 Umeyama) [m]",
            ape_report.ape.rmse,
            evo_ape.as_ref().map(|v| &v["rmse"]),
        ),
        (
            "APE mean [m]",
            ape_report.ape.mean,
            evo_ape.as_ref().map(|v| &v["mean"]),
        ),
        (
            "RPE rmse (10 m, consecutive, unaligned) [m]",
            rpe_report.rpe.rmse,
            evo_rpe.as_ref().map(|v| &v["rmse"]),
        ),
        (
            "RPE mean [m]",
            rpe_report.rpe.mean,
            evo_rpe.as_ref().map(|v| &v["mean"]),
        ),
    ] {
        let published = published.and_then(Value::as_f64);
        rows.push(vec![
            metric.to_string(),
            format!("{ours:.7}"),
            published.map_or("-".into(), |p| format!("{p:.7}")),
            published.map_or("-".into(), |p| format!("{:.1e}", ((ours - p) / p).abs())),
        ]);
    }
    if ape_report.matched_poses == 0 {
        bail!("no poses matched in {}", dir.display());
    }
    rows.push(vec![
        "drift (KITTI segments) [%]".into(),
        ape_report
            .drift_pct
            .map_or("-".into(), |d| format!("{d:.3}")),
        "-".into(),
        "-".into(),
    ]);
    Ok(Section {
        title: "Trajectory metrics against evo (KITTI 00, ORB-SLAM2)".into(),
        data: format!(
            "{source}: {} poses, {:.1} m",
            ape_report.matched_poses, ape_report.length_m
        ),
        settings: "APE translation part after SE(3) Umeyama, against evo's published figures; RPE \
                   translation, delta 10 m, pairs on the estimate, unaligned, against evo 1.38.1 \
                   (fixtures/trajectory/evo-1.38.1.json); plots in traj_kitti00/"
            .into(),
        header: vec!["metric", "uwnav", "evo", "relative difference"],
        rows,
        json: json!({ "ape": ape_report, "rpe": rpe_report, "evo_ape": evo_ape, "evo_rpe": evo_rpe }),
    })
}
