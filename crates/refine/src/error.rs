//! The refiner's errors.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum RefineError {
    #[error("invalid refine options: {0}")]
    InvalidOptions(String),
    #[error("refine input: {0}")]
    InvalidInput(String),
    #[error("no source views to refine against")]
    NoSources,
    #[error("selected pixel ({col}, {row}) is outside the {width}x{height} reference image")]
    PixelOutOfBounds {
        col: u32,
        row: u32,
        width: usize,
        height: usize,
    },
}
