//! The error type of retrofit-onnx.

use thiserror::Error;

/// Everything that can go wrong loading ONNX Runtime, loading a model, running it or aligning
/// its predictions.
#[derive(Debug, Error)]
pub enum OnnxError {
    /// No ONNX Runtime library was found. The message lists where we looked.
    #[error(
        "ONNX Runtime was not found (looked in: {searched}). Install it with \
         `python3 -m venv .venv && .venv/bin/pip install onnxruntime==1.31.1` in the repository \
         root, or set ORT_DYLIB_PATH to libonnxruntime.so.1.31.1"
    )]
    RuntimeNotFound { searched: String },
    /// A library was found but is not a usable ONNX Runtime (wrong version, not loadable, ...).
    #[error("cannot load ONNX Runtime from {path}: {reason}")]
    RuntimeLoad { path: String, reason: String },
    /// ONNX Runtime reported an error.
    #[error("ONNX Runtime error while {context}: {message}")]
    Ort { context: String, message: String },
    /// The model does not follow the backbone contract.
    #[error("model {model} does not follow the backbone contract: {problem}")]
    Contract { model: String, problem: String },
    /// A model output had an unexpected shape at run time.
    #[error("output `{name}` has shape {got:?}, expected {expected}")]
    OutputShape {
        name: String,
        got: Vec<i64>,
        expected: String,
    },
    /// The model file cannot be read.
    #[error("model {}", .path.display())]
    Model {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The requested execution provider cannot be used (and the options ask to be strict).
    #[error("execution provider {provider} is not available: {reason}")]
    ProviderUnavailable {
        provider: &'static str,
        reason: String,
    },
    /// Bad input views (none, inconsistent sizes, empty images).
    #[error("invalid input: {0}")]
    Input(String),
    /// Invalid options.
    #[error("invalid options: {0}")]
    Options(String),
    /// Image resizing failed.
    #[error("resizing failed: {0}")]
    Resize(String),
    /// Not enough usable correspondences, or a degenerate configuration, for an alignment.
    #[error("alignment failed: {0}")]
    Degenerate(String),
    /// An error from retrofit-align.
    #[error("alignment failed")]
    Align(#[from] retrofit_align::AlignError),
    /// An error from retrofit-core (maps, cameras).
    #[error(transparent)]
    Core(#[from] retrofit_core::CoreError),
}

impl OnnxError {
    pub(crate) fn ort(context: impl Into<String>, e: impl std::fmt::Display) -> Self {
        Self::Ort {
            context: context.into(),
            message: e.to_string(),
        }
    }
}
