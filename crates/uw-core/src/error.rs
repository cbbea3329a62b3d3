use std::fmt;

/// Errors of the shared types: values that violate a type's invariant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CoreError {
    /// A value that must be finite was NaN or infinite.
    #[error("{what} must be finite, got {value}")]
    NonFinite {
        /// The quantity, e.g. `"timestamp"`.
        what: &'static str,
        /// The value given.
        value: f64,
    },
    /// A value outside its documented range.
    #[error("{what} out of range: {value} (expected {expected})")]
    OutOfRange {
        /// The quantity.
        what: &'static str,
        /// The value given.
        value: f64,
        /// The range it must lie in, in words.
        expected: &'static str,
    },
    /// Buffer sizes that disagree with the declared shape.
    #[error("{what}: expected {expected} elements, got {actual}")]
    ShapeMismatch {
        /// The buffer.
        what: &'static str,
        /// Elements the shape calls for.
        expected: usize,
        /// Elements there are.
        actual: usize,
    },
}

/// What kind of failure a stage reports through its trait, so that a composer (the pipeline)
/// can decide whether to skip the input, degrade, or stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum StageErrorKind {
    /// The input was bad (NaN, out of order, corrupt); skip it, the stage state is unchanged.
    InvalidInput,
    /// The stage cannot produce an answer now (not initialised, lost, no path); try later.
    Unavailable,
    /// Configuration or environment problem (missing model, bad parameter); stop.
    Fatal,
}

/// The error type of the stage traits: a kind the composer acts on and the stage crate's own
/// error as the source.
#[derive(Debug, thiserror::Error)]
pub struct StageError {
    /// What the composer should do about it.
    pub kind: StageErrorKind,
    /// The stage that failed, e.g. `"detect"`.
    pub stage: &'static str,
    #[source]
    /// The stage crate's own error.
    pub source: Box<dyn std::error::Error + Send + Sync + 'static>,
}

impl StageError {
    /// An error of `stage`, of `kind`, caused by `source`.
    pub fn new(
        stage: &'static str,
        kind: StageErrorKind,
        source: impl Into<Box<dyn std::error::Error + Send + Sync + 'static>>,
    ) -> Self {
        Self {
            kind,
            stage,
            source: source.into(),
        }
    }
}

impl fmt::Display for StageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let kind = match self.kind {
            StageErrorKind::InvalidInput => "invalid input",
            StageErrorKind::Unavailable => "unavailable",
            StageErrorKind::Fatal => "fatal",
        };
        write!(f, "{} stage, {kind}: {}", self.stage, self.source)
    }
}
