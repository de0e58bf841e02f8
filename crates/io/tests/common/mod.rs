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
    // the message with its whole source chain, as the CLI prints it (Display names no source)
    let mut full = msg;
    let mut source = std::error::Error::source(&err);
    while let Some(s) = source {
        full.push_str(": ");
        full.push_str(&s.to_string());
        source = s.source();
    }
    full
}
