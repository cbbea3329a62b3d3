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

/// A simulator preset on the command line (both binaries).
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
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
