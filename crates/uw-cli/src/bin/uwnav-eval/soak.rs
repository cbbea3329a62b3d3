//! `uwnav-eval soak`: one long simulated mission through the whole pipeline, the process's
//! resident memory and each frame's wall time sampled as it runs, summarised per simulated
//! minute. Run it optimised (`cargo run --release -p uw-cli --bin uwnav-eval -- soak`): it
//! checks that nothing grows without bound (map culling, the grid's fixed size) and that the
//! frame time stays flat. Each minute's row is appended to `soak-minutes.jsonl` (flushed) as soon
//! as the minute is done, so a soak stopped part way keeps the minutes it ran; `soak.json` with
//! the summary is written at the end.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use serde_json::json;
use uw_pipeline::FrameRecord;
use uw_pipeline::PipelineConfig;
use uw_pipeline::sim::{Faults, run_mission};

use crate::PresetArg;

#[derive(clap::Args, Debug)]
pub struct SoakArgs {
    /// Simulated mission length, seconds.
    #[arg(long, default_value_t = 1800.0)]
    duration: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, value_enum, default_value = "current")]
    preset: PresetArg,
    /// Simulated seconds summarised per row (a minute by default).
    #[arg(long, default_value_t = 60.0)]
    row_s: f64,
    #[arg(long, default_value = "target/eval/soak")]
    out: PathBuf,
    /// A pipeline configuration (`uwnav config --print-default`) instead of the defaults.
    #[arg(long)]
    config: Option<PathBuf>,
}

/// The resident set of this process, MiB (Linux's `/proc/self/status`; `None` elsewhere).
fn resident_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// The `q`-quantile (0..=1) of sorted values.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// The `q`-quantile of a stage's times over some frames.
fn stage_quantile(frames: &[FrameRecord], ms: impl Fn(&FrameRecord) -> f64, q: f64) -> f64 {
    let mut values: Vec<f64> = frames.iter().map(ms).collect();
    values.sort_by(f64::total_cmp);
    quantile(&values, q)
}

/// The figures of one row (a simulated minute by default): `(frame, wall ms, resident MiB)`
/// samples, and, once the mission is done, the pipeline's records of the same frames (each
/// stage's p99, to tell which stage a slow frame was slow in).
fn minute_row(
    minute: usize,
    chunk: &[(usize, f64, Option<f64>)],
    frames: &[FrameRecord],
) -> serde_json::Value {
    let mut ms: Vec<f64> = chunk.iter().map(|s| s.1).collect();
    ms.sort_by(f64::total_cmp);
    let rss = chunk.iter().filter_map(|s| s.2).fold(f64::NAN, f64::max);
    let mut row = json!({
        "minute": minute,
        "frames": chunk.len(),
        "resident_max_mib": rss,
        "frame_ms_p50": quantile(&ms, 0.5),
        "frame_ms_p99": quantile(&ms, 0.99),
        "frame_ms_max": ms.last().copied().unwrap_or(f64::NAN),
    });
    if !frames.is_empty() {
        let tracked = frames
            .iter()
            .filter(|f| f.state == uw_core::TrackingState::Ok)
            .count();
        row["frames_tracked"] = json!(tracked);
        row["track_ms_p99"] = json!(stage_quantile(frames, |f| f.track_ms, 0.99));
        row["map_ms_p99"] = json!(stage_quantile(frames, |f| f.map_ms, 0.99));
        row["plan_ms_p99"] = json!(stage_quantile(frames, |f| f.plan_ms, 0.99));
        row["track_ms_max"] = json!(stage_quantile(frames, |f| f.track_ms, 1.0));
    }
    row
}

pub fn run(args: &SoakArgs) -> Result<()> {
    let mut sim_config = uw_sim::SimConfig::preset(args.preset.into(), args.seed);
    sim_config.duration_s = args.duration;
    let camera_hz = sim_config.camera_rate_hz;
    let sim = Arc::new(uw_sim::Simulation::new(sim_config)?);
    let mut config = match &args.config {
        Some(path) => PipelineConfig::load(path)?,
        None => PipelineConfig::default(),
    };
    // Every frame waits for its boxes: the frame time then includes detection.
    config.run.lockstep_detection = true;
    if !(args.row_s.is_finite() && args.row_s > 0.0) {
        anyhow::bail!("--row-s {}: must be finite and > 0", args.row_s);
    }
    let frames_per_minute = (args.row_s * camera_hz).round().max(1.0) as usize;
    // (frame, wall ms of the frame, resident MiB after it)
    let mut samples: Vec<(usize, f64, Option<f64>)> = Vec::new();
    std::fs::create_dir_all(&args.out).with_context(|| args.out.display().to_string())?;
    let stream_path = args.out.join("soak-minutes.jsonl");
    let mut stream =
        std::fs::File::create(&stream_path).with_context(|| stream_path.display().to_string())?;
    // The callback cannot return an error: the first failed write is kept and reported.
    let mut stream_error: Option<std::io::Error> = None;
    let mut last = Instant::now();
    let started = Instant::now();
    let outcome = run_mission(
        sim,
        &config,
        &Faults::default(),
        None,
        &mut |done, total| {
            let now = Instant::now();
            samples.push((done, (now - last).as_secs_f64() * 1e3, resident_mib()));
            last = now;
            if samples.len().is_multiple_of(frames_per_minute) {
                let minute = samples.len() / frames_per_minute;
                let row = minute_row(minute, &samples[samples.len() - frames_per_minute..], &[]);
                let written = writeln!(stream, "{row}").and_then(|()| stream.flush());
                if let (Err(e), None) = (written, &stream_error) {
                    stream_error = Some(e);
                }
                eprint!("\rsoak: {done}/{total} frames");
            }
        },
    )?;
    eprintln!();
    if let Some(e) = stream_error {
        return Err(e).with_context(|| stream_path.display().to_string());
    }
    let wall_s = started.elapsed().as_secs_f64();
    let rows: Vec<serde_json::Value> = samples
        .chunks(frames_per_minute)
        .enumerate()
        .map(|(k, chunk)| {
            let first = k * frames_per_minute;
            let frames = outcome
                .record
                .frames
                .get(first..(first + chunk.len()).min(outcome.record.frames.len()))
                .unwrap_or_default();
            minute_row(k + 1, chunk, frames)
        })
        .collect();
    let rss_of = |row: Option<&serde_json::Value>| {
        row.and_then(|r| r["resident_max_mib"].as_f64())
            .unwrap_or(f64::NAN)
    };
    let growth_mib = rss_of(rows.last()) - rss_of(rows.first());
    let summary = json!({
        "simulated_s": args.duration,
        "wall_s": wall_s,
        "frames": samples.len(),
        "frames_tracked": outcome.record.counts.frames_tracked,
        "map_points_final": outcome.stages.tracker.map_points().len(),
        "plans": outcome.record.counts.plans,
        "fused_rmse_m": outcome.metrics.fused_rmse_m,
        "resident_growth_after_first_minute_mib": growth_mib,
        "minutes": rows,
        "error": outcome.error,
    });
    let path = args.out.join("soak.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| path.display().to_string())?;
    println!(
        "| minute | frames | tracked | resident max [MiB] | frame p50 [ms] | p99 [ms] | max [ms] | \
         p99 track / map / plan [ms] |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for r in summary["minutes"].as_array().into_iter().flatten() {
        let figure = |key: &str| r[key].as_f64().unwrap_or(f64::NAN);
        println!(
            "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} / {:.1} / {:.1} |",
            r["minute"],
            r["frames"],
            r["frames_tracked"],
            figure("resident_max_mib"),
            figure("frame_ms_p50"),
            figure("frame_ms_p99"),
            figure("frame_ms_max"),
            figure("track_ms_p99"),
            figure("map_ms_p99"),
            figure("plan_ms_p99"),
        );
    }
    println!(
        "{} frames in {wall_s:.0} s; resident memory grew {growth_mib:.1} MiB after the first \
         minute; {} map points at the end; wrote {}",
        samples.len(),
        summary["map_points_final"],
        path.display()
    );
    Ok(())
}
