use std::path::PathBuf;

/// Everything that can go wrong reading or evaluating trajectories.
#[derive(Debug, thiserror::Error)]
pub enum TrajError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A malformed line; `line` is 1-based.
    #[error("{path}:{line}: {reason}")]
    Parse {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error(
        "no poses could be associated (max time difference {max_diff_s} s, offset {offset_s} s)"
    )]
    NoMatches { max_diff_s: f64, offset_s: f64 },
    #[error(
        "trajectories differ in length ({reference} reference, {estimate} estimate) and have no timestamps to associate"
    )]
    LengthMismatch { reference: usize, estimate: usize },
    #[error("alignment needs at least {needed} pose pairs, got {got}")]
    TooFewPoses { needed: usize, got: usize },
    #[error("alignment is degenerate: {0}")]
    Degenerate(&'static str),
    #[error("RPE with delta {delta} {unit} found no pose pairs; {hint}")]
    NoPairs {
        delta: f64,
        unit: &'static str,
        hint: &'static str,
    },
    #[error("RPE delta must be finite and > 0, got {delta} {unit}")]
    BadDelta { delta: f64, unit: &'static str },
    #[error("plot {path}: {reason}")]
    Plot { path: PathBuf, reason: String },
}
