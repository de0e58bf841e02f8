//! Helpers shared by the io integration tests.

use retrofit_io::{IoError, IoErrorKind};
use std::path::Path;

/// Asserts the kind, the path, the line, and that the message starts with `path[:line]: `.
#[track_caller]
pub fn check(err: IoError, kind: IoErrorKind, file: &Path, line: Option<usize>) -> String {
    let msg = err.to_string();
    assert_eq!(err.kind(), kind, "{msg}");
    assert_eq!(err.path(), file, "{msg}");
    assert_eq!(err.line(), line, "{msg}");
    let prefix = match line {
        Some(l) => format!("{}:{l}: ", file.display()),
        None => format!("{}: ", file.display()),
    };
    assert!(
        msg.starts_with(&prefix),
        "{msg:?} should start with {prefix:?}"
    );
    msg
}
