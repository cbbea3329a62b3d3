//! `uwnav-eval`: the measurement binary behind `cargo xtask eval` and `cargo xtask sim`.
//!
//! It lives here, not in xtask, because it composes the stages: xtask must build on a machine
//! that has none of the stages' system libraries yet, so that it can install them first.
//! Dependencies: `clap` (command line), `anyhow` (a binary's errors), `serde_json` (reports),
//! `rand`/`rand_distr` (the seeded noise of the EuRoC pose input), `indicatif` (progress bars on
//! long loops), `nalgebra`, and the stage crates it measures.
#![allow(
    rustdoc::invalid_html_tags,
    reason = "the doc comments are clap's --help text, where <placeholders> read as such"
)]

mod augment;
mod detect;
mod localize;
mod mapping;
mod matching;
mod mission;
mod plan;
#[cfg(feature = "zenoh")]
mod remote;
mod report;
mod slam;
mod soak;

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "uwnav-eval",
    about = "uwnav measurements and simulated sequences"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Measure the stages; with no subcommand, everything on the embedded default data.
    Eval(report::EvalArgs),
    /// Write augmented copies of a dataset split (Trash-ICRA19 layout) for training.
    Augment(augment::AugmentArgs),
    /// Write the image paths of a dataset split, one per line (training lists; the
    /// sequence-disjoint splits are defined here only).
    List {
        #[arg(long)]
        data: PathBuf,
        /// train, val, test, seq-holdout or seq-train.
        #[arg(long)]
        split: String,
        #[arg(long)]
        out: PathBuf,
        /// Also write every image's boxes as JSON (normalised centre and size, class, VOC
        /// `truncated` flag): the occlusion coefficient of the training loss reads it.
        #[arg(long)]
        boxes: Option<PathBuf>,
    },
    /// One long simulated mission with memory and frame time sampled (run it optimised).
    Soak(soak::SoakArgs),
    /// The remote detector over Zenoh on loopback against the local one (run it optimised).
    #[cfg(feature = "zenoh")]
    RemoteBench(remote::RemoteBenchArgs),
    /// Simulate a mission and write it in the EuRoC-like layout (see the uw-sim docs).
    Sim {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, value_enum, default_value = "calm")]
        preset: PresetArg,
        /// Mission length, seconds (default: the preset's).
        #[arg(long)]
        duration: Option<f64>,
        /// Also write a right camera (`mav0/cam1`) this far to the right, metres.
        #[arg(long)]
        stereo: Option<f64>,
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> std::process::ExitCode {
    uw_cli::exit_with(run())
}

fn run() -> Result<()> {
    // The uwnav repository (its fixtures, models and `target/eval`): `$UWNAV_ROOT`, which the
    // repository's cargo configuration sets for `cargo run` and `cargo xtask`, else the
    // current directory.
    let root = match std::env::var_os("UWNAV_ROOT") {
        Some(root) => PathBuf::from(root),
        None => std::env::current_dir().context("the current directory")?,
    };
    // Reports show `/repo/models/...`, not `/repo/./models/...`.
    let root = root.canonicalize().unwrap_or(root);
    match Cli::parse().command {
        Command::Eval(args) => report::run(&root, args),
        Command::Augment(args) => augment::run(&args),
        Command::Soak(args) => soak::run(&args),
        #[cfg(feature = "zenoh")]
        Command::RemoteBench(args) => remote::run(&args),
        Command::List {
            data,
            split,
            out,
            boxes,
        } => list(&data, &split, &out, boxes.as_deref()),
        Command::Sim {
            seed,
            preset,
            duration,
            stereo,
            out,
        } => sim(seed, preset, duration, stereo, &out),
    }
}

fn list(
    data: &std::path::Path,
    split: &str,
    out: &std::path::Path,
    boxes_out: Option<&std::path::Path>,
) -> Result<()> {
    let split = uw_detect::dataset::Split::parse(split)
        .with_context(|| format!("unknown split {split:?}"))?;
    let options = uw_detect::dataset::ReadOptions {
        decode_images: false,
        ..uw_detect::dataset::ReadOptions::trash_icra19()
    };
    let set = uw_detect::dataset::read(data, split, &options)?;
    let mut text = String::new();
    let mut boxes = serde_json::Map::new();
    for image in &set.images {
        let path = image
            .path
            .canonicalize()
            .unwrap_or_else(|_| image.path.clone());
        text.push_str(&path.to_string_lossy());
        text.push('\n');
        let (w, h) = (f64::from(image.width), f64::from(image.height));
        let rows: Vec<_> = image
            .boxes
            .iter()
            .map(|b| {
                let (x0, y0) = (f64::from(b.bbox.x_min), f64::from(b.bbox.y_min));
                let (x1, y1) = (f64::from(b.bbox.x_max), f64::from(b.bbox.y_max));
                serde_json::json!({
                    "class": b.class_id.0,
                    "xywh": [(x0 + x1) / (2.0 * w), (y0 + y1) / (2.0 * h), (x1 - x0) / w, (y1 - y0) / h],
                    "occluded": b.truncated,
                })
            })
            .collect();
        boxes.insert(path.to_string_lossy().into_owned(), rows.into());
    }
    std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
    if let Some(path) = boxes_out {
        let json = serde_json::to_string(&boxes)?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
    }
    let sequences: std::collections::BTreeSet<&str> =
        set.images.iter().map(|i| i.sequence.as_str()).collect();
    println!(
        "wrote {} images of {} sequences to {}",
        set.images.len(),
        sequences.len(),
        out.display()
    );
    Ok(())
}

pub use uw_cli::PresetArg;

fn sim(
    seed: u64,
    preset: PresetArg,
    duration: Option<f64>,
    stereo: Option<f64>,
    out: &std::path::Path,
) -> Result<()> {
    let mut config = uw_sim::SimConfig::preset(preset.into(), seed);
    if let Some(d) = duration {
        config.duration_s = d;
    }
    config.stereo_baseline_m = stereo;
    let started = std::time::Instant::now();
    let sim = uw_sim::Simulation::new(config)?;
    uw_sim::write_sequence(&sim, out)?;
    println!(
        "wrote {} frames, {} measurements, {} objects to {} in {:.1} s",
        sim.frame_count(),
        sim.measurements().len(),
        sim.world.objects.len(),
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
