use std::path::PathBuf;

/// Everything that can go wrong reading or evaluating trajectories.
#[derive(Debug, thiserror::Error)]
pub enum TrajError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// A malformed line; `line` is 1-based.
    #[error("{path}:{line}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The line, 1-based.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// No pose of the estimate has a reference pose near enough in time.
    #[error(
        "no poses could be associated (max time difference {max_diff_s} s, offset {offset_s} s)"
    )]
    NoMatches {
        /// The largest time difference allowed, seconds.
        max_diff_s: f64,
        /// The offset added to the estimate's times, seconds.
        offset_s: f64,
    },
    /// Pairing by index needs equal lengths.
    #[error(
        "trajectories differ in length ({reference} reference, {estimate} estimate) and have no timestamps to associate"
    )]
    LengthMismatch {
        /// Poses of the reference.
        reference: usize,
        /// Poses of the estimate.
        estimate: usize,
    },
    /// Too few pose pairs for the alignment asked for.
    #[error("alignment needs at least {needed} pose pairs, got {got}")]
    TooFewPoses {
        /// Pairs it needs.
        needed: usize,
        /// Pairs there are.
        got: usize,
    },
    /// A pose that is not a number (NaN or infinite) among the pairs to score, named.
    #[error("the {which} pose at {stamp_s} s (pair {index}) is not finite")]
    NonFinite {
        /// `"estimate"` or `"reference"`.
        which: &'static str,
        /// The pair, from 0.
        index: usize,
        /// Its time stamp, seconds.
        stamp_s: f64,
    },
    /// The points do not fix an alignment (all in one place, or on a line), named.
    #[error("alignment is degenerate: {0}")]
    Degenerate(&'static str),
    /// The RPE step is longer than the trajectory.
    #[error("RPE with delta {delta} {unit} found no pose pairs; {hint}")]
    NoPairs {
        /// The step.
        delta: f64,
        /// Its unit, `"frames"` or `"m"`.
        unit: &'static str,
        /// What to try instead.
        hint: &'static str,
    },
    /// An RPE step that is not finite and positive.
    #[error("RPE delta must be finite and > 0, got {delta} {unit}")]
    BadDelta {
        /// The step.
        delta: f64,
        /// Its unit.
        unit: &'static str,
    },
    /// A plot could not be drawn or written.
    #[error("plot {path}: {reason}")]
    Plot {
        /// The PNG.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}
