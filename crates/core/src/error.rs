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

/// An error and its sources on one line, `top: cause: cause` (see [`error_chain`]).
#[derive(Debug, Clone, Copy)]
pub struct ErrorChain<'a>(&'a (dyn std::error::Error + 'static));

/// Displays `e` followed by each of its sources, for messages that must be one string (a
/// skipped view's reason). Errors do not repeat their source in `Display`, so this shows each
/// cause once.
pub fn error_chain<'a>(e: &'a (dyn std::error::Error + 'static)) -> ErrorChain<'a> {
    ErrorChain(e)
}

impl std::fmt::Display for ErrorChain<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)?;
        let mut cur = self.0.source();
        while let Some(e) = cur {
            write!(f, ": {e}")?;
            cur = e.source();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Error)]
    #[error("reading x.txt")]
    struct Outer(#[source] CoreError);

    #[test]
    fn a_chain_prints_every_cause_once() {
        let e = Outer(CoreError::ZeroQuaternion);
        assert_eq!(
            error_chain(&e).to_string(),
            "reading x.txt: quaternion has zero norm"
        );
        let e = CoreError::ZeroQuaternion;
        assert_eq!(error_chain(&e).to_string(), "quaternion has zero norm");
    }
}
