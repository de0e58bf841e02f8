use thiserror::Error;

/// Errors of the alignment estimators. Degenerate input never yields a NaN transform.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum AlignError {
    #[error("too few points: {n} (need at least {min})")]
    TooFewPoints { n: usize, min: usize },
    #[error("length mismatch: {what} has {got} entries, expected {expected}")]
    LengthMismatch {
        what: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("degenerate input: {0}")]
    Degenerate(String),
    #[error("non-finite value in {what} at index {index}")]
    NonFinite { what: &'static str, index: usize },
    #[error("invalid weight {value} at index {index} (weights must be finite and >= 0)")]
    InvalidWeight { index: usize, value: f64 },
    #[error("invalid options: {0}")]
    InvalidOptions(String),
    #[error("SVD failed: {0}")]
    Svd(String),
}
