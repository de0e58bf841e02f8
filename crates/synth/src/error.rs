use thiserror::Error;

/// Errors from building a synthetic scene.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SynthError {
    /// An option is out of its documented range.
    #[error("invalid synth option: {0}")]
    InvalidOptions(String),
    /// A preset name that [`crate::Preset::from_str`](std::str::FromStr) does not know.
    #[error("unknown preset {name:?} (known: {known})")]
    UnknownPreset { name: String, known: String },
    /// An image format name that is neither `png` nor `jpeg`.
    #[error("unknown image format {0:?} (known: png, jpeg)")]
    UnknownImageFormat(String),
    /// The triangle mesh could not be built (empty, or bad indices).
    #[error("invalid scene mesh: {0}")]
    Mesh(String),
    /// A map had the wrong size (should not happen; reported rather than panicking).
    #[error(transparent)]
    Core(#[from] retrofit_core::CoreError),
}
