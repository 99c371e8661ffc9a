//! Errors of the PILQR library: every bad input is reported, never turned into a panic or a
//! silently non-finite controller.

/// What went wrong, with enough context to find the offending input.
#[derive(Debug, thiserror::Error)]
pub enum PilqrError {
    /// Two pieces of input disagree on a size (state, action or horizon).
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    Dimension {
        what: String,
        expected: String,
        got: String,
    },
    /// A state, action, noise or cost value is NaN or infinite.
    #[error("non-finite value in {0}")]
    NonFinite(String),
    /// Not enough data for the requested estimate.
    #[error("too few samples: {0}")]
    TooFewSamples(String),
    /// A matrix that must be positive definite is not, even after the documented fallbacks.
    #[error("no positive-definite solution: {0}")]
    NotPositiveDefinite(String),
    /// A hyper-parameter is out of its valid range.
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// The agent failed to reset or step.
    #[error("agent error: {0}")]
    Agent(String),
}

/// Result type of this crate.
pub type Result<T> = std::result::Result<T, PilqrError>;

/// Builds a [`PilqrError::Dimension`] from anything printable.
pub(crate) fn dim_err(
    what: impl Into<String>,
    expected: impl std::fmt::Display,
    got: impl std::fmt::Display,
) -> PilqrError {
    PilqrError::Dimension {
        what: what.into(),
        expected: expected.to_string(),
        got: got.to_string(),
    }
}
