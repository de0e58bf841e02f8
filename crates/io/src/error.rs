//! The one error type of this crate. Its `Display` always names the file and, for text formats,
//! the 1-based line: `"<path>:<line>: <message>"` or `"<path>: <message>"`. An error caused by
//! another one (the operating system's, a core constructor's, the image codec's) returns it from
//! `source()` and does not repeat it in `Display`: print the chain (the CLI does).

use retrofit_core::CoreError;
use std::fmt;
use std::path::{Path, PathBuf};

/// `path` or `path:line`, as errors print their location.
struct Loc<'a>(&'a Path, &'a Option<usize>);

impl fmt::Display for Loc<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.1 {
            Some(line) => write!(f, "{}:{line}", self.0.display()),
            None => write!(f, "{}", self.0.display()),
        }
    }
}

/// Every error of `retrofit-io`. `path` is the file being read or written (for a missing file that
/// another file refers to, the referring file, with the missing one in `missing`).
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The operating system refused (open, read, write, rename...).
    #[error("{}: cannot access the file", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Malformed content.
    #[error("{}: {message}", Loc(.path, .line))]
    Parse {
        path: PathBuf,
        line: Option<usize>,
        message: String,
    },
    /// The file ends before the data its header or structure announces.
    #[error("{}: {message}", Loc(.path, .line))]
    Truncated {
        path: PathBuf,
        line: Option<usize>,
        message: String,
    },
    /// A camera model other than SIMPLE_PINHOLE / PINHOLE.
    #[error("{}: unsupported camera model {model:?} (supported: SIMPLE_PINHOLE, PINHOLE)", Loc(.path, .line))]
    UnsupportedCameraModel {
        path: PathBuf,
        line: Option<usize>,
        model: String,
    },
    /// A well-formed value that is not acceptable (a duplicate id, a NaN, a mismatched length...).
    #[error("{}: {message}", Loc(.path, .line))]
    InvalidValue {
        path: PathBuf,
        line: Option<usize>,
        message: String,
    },
    /// A value rejected by a `retrofit-core` constructor (camera, pose, rigid matrix).
    #[error("{}: invalid value", Loc(.path, .line))]
    Core {
        path: PathBuf,
        line: Option<usize>,
        #[source]
        source: CoreError,
    },
    /// A file whose size disagrees with the size it must have.
    #[error("{}: {message}", .path.display())]
    SizeMismatch { path: PathBuf, message: String },
    /// A header that declares more data than can be real (refused before allocating).
    #[error("{}: {message}", Loc(.path, .line))]
    TooLarge {
        path: PathBuf,
        line: Option<usize>,
        message: String,
    },
    /// A file that `path` (at `line`) refers to does not exist.
    #[error("{}: {what} {} does not exist", Loc(.path, .line), .missing.display())]
    MissingFile {
        path: PathBuf,
        line: Option<usize>,
        what: &'static str,
        missing: PathBuf,
    },
    /// A scene without images.
    #[error("{}: {message}", .path.display())]
    EmptyScene { path: PathBuf, message: String },
    /// The image codec failed.
    #[error("{}: cannot decode or encode the image", .path.display())]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
}

/// What went wrong, without the details: for matching in tests and callers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum IoErrorKind {
    Io,
    Parse,
    Truncated,
    UnsupportedCameraModel,
    /// Also every [`IoError::Core`] (zero focal length, NaN pose, zero quaternion, non-rigid matrix,
    /// wrong camera parameter count).
    InvalidValue,
    SizeMismatch,
    TooLarge,
    MissingFile,
    EmptyScene,
    Image,
}

impl IoError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Self::Io { path, .. }
            | Self::Parse { path, .. }
            | Self::Truncated { path, .. }
            | Self::UnsupportedCameraModel { path, .. }
            | Self::InvalidValue { path, .. }
            | Self::Core { path, .. }
            | Self::SizeMismatch { path, .. }
            | Self::TooLarge { path, .. }
            | Self::MissingFile { path, .. }
            | Self::EmptyScene { path, .. }
            | Self::Image { path, .. } => path,
        }
    }

    /// The 1-based line in [`IoError::path`], for text formats.
    pub fn line(&self) -> Option<usize> {
        match self {
            Self::Parse { line, .. }
            | Self::Truncated { line, .. }
            | Self::UnsupportedCameraModel { line, .. }
            | Self::InvalidValue { line, .. }
            | Self::Core { line, .. }
            | Self::TooLarge { line, .. }
            | Self::MissingFile { line, .. } => *line,
            Self::Io { .. }
            | Self::SizeMismatch { .. }
            | Self::EmptyScene { .. }
            | Self::Image { .. } => None,
        }
    }

    /// The kind, for matching.
    pub fn kind(&self) -> IoErrorKind {
        match self {
            Self::Io { .. } => IoErrorKind::Io,
            Self::Parse { .. } => IoErrorKind::Parse,
            Self::Truncated { .. } => IoErrorKind::Truncated,
            Self::UnsupportedCameraModel { .. } => IoErrorKind::UnsupportedCameraModel,
            Self::InvalidValue { .. } | Self::Core { .. } => IoErrorKind::InvalidValue,
            Self::SizeMismatch { .. } => IoErrorKind::SizeMismatch,
            Self::TooLarge { .. } => IoErrorKind::TooLarge,
            Self::MissingFile { .. } => IoErrorKind::MissingFile,
            Self::EmptyScene { .. } => IoErrorKind::EmptyScene,
            Self::Image { .. } => IoErrorKind::Image,
        }
    }

    /// The core validation error inside an [`IoError::Core`].
    pub fn core_error(&self) -> Option<&CoreError> {
        match self {
            Self::Core { source, .. } => Some(source),
            _ => None,
        }
    }

    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn parse(path: &Path, line: Option<usize>, message: impl Into<String>) -> Self {
        Self::Parse {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }

    pub(crate) fn truncated(path: &Path, line: Option<usize>, message: impl Into<String>) -> Self {
        Self::Truncated {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }

    pub(crate) fn invalid(path: &Path, line: Option<usize>, message: impl Into<String>) -> Self {
        Self::InvalidValue {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }

    pub(crate) fn core(path: &Path, line: Option<usize>, source: CoreError) -> Self {
        match source {
            CoreError::UnsupportedCameraModel(model) => Self::UnsupportedCameraModel {
                path: path.to_path_buf(),
                line,
                model,
            },
            source => Self::Core {
                path: path.to_path_buf(),
                line,
                source,
            },
        }
    }
}

/// This crate's result.
pub type Result<T> = std::result::Result<T, IoError>;
