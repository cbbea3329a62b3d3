//! `cargo xtask`: the project's two entry points.
//!
//! - `cargo xtask test`: provisions what the build needs (Debian packages, the ONNX Runtime
//!   library, cargo-deny), then runs fmt, clippy, every test, doc tests, cargo-deny and the
//!   layering check.
//! - `cargo xtask eval`: runs every evaluation that exists on its embedded default data and
//!   writes `target/eval/report.{json,md}`.
//!
//! Dependencies: `clap` for the command line, `anyhow` for errors (a binary), `serde_json` for
//! `cargo metadata` and the reports; the `uw-*` crates because eval composes them.

mod eval;
mod layering;
mod localize_eval;
mod plan_eval;
mod provision;

use std::path::PathBuf;
use std::process::Command;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(name = "cargo xtask", about = "uwnav project automation")]
struct Cli {
    #[command(subcommand)]
    command: Task,
}

#[derive(Subcommand, Debug)]
enum Task {
    /// Provision, then run fmt, clippy, all tests, doc tests, cargo-deny and the layering check.
    Test {
        /// Skip provisioning (for machines set up by hand).
        #[arg(long)]
        no_provision: bool,
    },
    /// Measure the stages; with no subcommand, everything on the embedded default data.
    Eval(eval::EvalArgs),
    /// Simulate a mission and write it in the EuRoC-like layout (see the uw-sim docs).
    Sim {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, value_enum, default_value = "calm")]
        preset: PresetArg,
        /// Mission length, seconds (default: the preset's).
        #[arg(long)]
        duration: Option<f64>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Only provision the machine (apt packages, ONNX Runtime, cargo-deny).
    Provision,
    /// Only run the layering check.
    Layering,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let root = workspace_root()?;
    match cli.command {
        Task::Test { no_provision } => test(&root, no_provision),
        Task::Eval(args) => eval::run(&root, args),
        Task::Sim {
            seed,
            preset,
            duration,
            out,
        } => sim(seed, preset, duration, &out),
        Task::Provision => provision::all(&root).map(|_| ()),
        Task::Layering => layering::check_workspace(&root),
    }
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum PresetArg {
    Calm,
    Current,
    Turbid,
}

impl From<PresetArg> for uw_sim::Preset {
    fn from(p: PresetArg) -> Self {
        match p {
            PresetArg::Calm => uw_sim::Preset::Calm,
            PresetArg::Current => uw_sim::Preset::Current,
            PresetArg::Turbid => uw_sim::Preset::Turbid,
        }
    }
}

fn sim(seed: u64, preset: PresetArg, duration: Option<f64>, out: &std::path::Path) -> Result<()> {
    let mut config = uw_sim::SimConfig::preset(preset.into(), seed);
    if let Some(d) = duration {
        config.duration_s = d;
    }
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

/// The directory holding the workspace `Cargo.toml` (xtask lives one below it).
fn workspace_root() -> Result<PathBuf> {
    let manifest_dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    manifest_dir
        .parent()
        .map(PathBuf::from)
        .context("xtask must live in a directory inside the workspace")
}

fn test(root: &std::path::Path, no_provision: bool) -> Result<()> {
    let tools = if no_provision {
        provision::Tools::existing(root)
    } else {
        provision::all(root)?
    };
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let run = |what: &str, args: &[&str]| -> Result<()> {
        eprintln!("\n==> {what}: cargo {}", args.join(" "));
        let status = Command::new(&cargo)
            .args(args)
            .current_dir(root)
            .envs(tools.env())
            .status()
            .with_context(|| format!("could not start cargo for {what}"))?;
        if !status.success() {
            bail!("{what} failed ({status})");
        }
        Ok(())
    };
    run("format", &["fmt", "--all", "--", "--check"])?;
    run(
        "clippy",
        &[
            "clippy",
            "--workspace",
            "--all-targets",
            "--",
            "-D",
            "warnings",
        ],
    )?;
    if provision::has_nextest() {
        run(
            "tests",
            &["nextest", "run", "--workspace", "--no-fail-fast"],
        )?;
    } else {
        run("tests", &["test", "--workspace", "--no-fail-fast"])?;
    }
    run("doc tests", &["test", "--workspace", "--doc"])?;
    eprintln!("\n==> layering");
    layering::check_workspace(root)?;
    eprintln!("\n==> cargo deny check bans licenses sources");
    let status = Command::new(&tools.cargo_deny)
        .args(["--offline", "check", "bans", "licenses", "sources"])
        .current_dir(root)
        .status()
        .with_context(|| format!("could not start {}", tools.cargo_deny.display()))?;
    if !status.success() {
        bail!("cargo deny failed ({status})");
    }
    eprintln!("\nall checks passed");
    Ok(())
}
