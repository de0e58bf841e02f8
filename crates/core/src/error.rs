use thiserror::Error;

/// Errors from validating core types. Readers wrap these with the file and line they came from.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CoreError {
    #[error("unsupported camera model {0:?} (supported: SIMPLE_PINHOLE, PINHOLE)")]
    UnsupportedCameraModel(String),
    #[error("camera model {model} takes {expected} parameters, got {got}")]
    WrongParameterCount {
        model: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    #[error("quaternion has zero norm")]
    ZeroQuaternion,
    #[error("matrix is not rigid: {0}")]
    NotRigid(String),
    #[error("map size {got_w}x{got_h} does not match expected {want_w}x{want_h}")]
    SizeMismatch {
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
}
