#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! The uwnav command-line tools, kept apart from the libraries they run (as rerun keeps
//! rerun-cli apart): `uwnav` (`run --sim|--euroc`, `detect`, `plan`, `config`) and
//! `uwnav-eval` (every measurement of the report: `cargo xtask eval` runs it). This library
//! holds only what both binaries share.
//!
//! Dependencies and why: the `uw-*` crates (the stages and their composition); `clap` (the
//! command lines); `anyhow` (binaries' errors); `indicatif` (progress bars on long runs);
//! `opencv` (drawing boxes for `uwnav detect`, image I/O of `uwnav-eval augment`); `rand`/`rand_distr` (the
//! seeded noise of the EuRoC pose input, seeded augmentation); `serde`, `serde_json`, `toml`
//! (reports and configuration); `nalgebra` (poses).

/// An error and its causes on one line, each said once. The libraries' errors name their
/// source in their own message ("grid.json: No such file or directory"), which anyhow's
/// default report would print again under "Caused by" (with a backtrace when
/// `RUST_BACKTRACE` is set): a user reads the error once.
pub fn report(error: &anyhow::Error) -> String {
    let mut text = error.to_string();
    for cause in error.chain().skip(1) {
        let cause = cause.to_string();
        if !text.contains(&cause) {
            text.push_str(": ");
            text.push_str(&cause);
        }
    }
    text
}

/// Runs a binary's `main`: exit status 1 with the [`report`] on standard error.
pub fn exit_with(result: anyhow::Result<()>) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {}", report(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// A simulator preset on the command line (both binaries).
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum PresetArg {
    /// Clear water, no current.
    Calm,
    /// A steady current with gusts.
    Current,
    /// Murky water: strong attenuation, backscatter and particles.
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
