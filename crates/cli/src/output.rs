//! The one writer of stdout. Every result line and JSON object goes through [`line`], so that a
//! closed or full stdout is handled in one place instead of panicking in `println!`:
//!
//! - a broken pipe (`retrofit eval … | head`, `| true`) stops the output quietly; the command
//!   finishes its work and the process exits 0 (or with the command's own error code);
//! - any other write error (a full device, `>/dev/full`) is kept and reported once by
//!   [`finish`] as an error: exit 1.
//!
//! The first error is sticky (as a C stream's error flag): later lines are dropped.

use std::io::{ErrorKind, Write as _};
use std::sync::Mutex;

/// What went wrong writing stdout, if anything.
static FAILED: Mutex<Option<std::io::Error>> = Mutex::new(None);

/// Writing to stdout failed for another reason than a closed reader.
#[derive(Debug, thiserror::Error)]
#[error("writing the results to stdout")]
pub struct StdoutError(#[source] pub std::io::Error);

/// Print `text` and a newline on stdout.
pub fn line(text: impl std::fmt::Display) {
    let mut failed = FAILED
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if failed.is_some() {
        return;
    }
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{text}").and_then(|()| out.flush()) {
        *failed = Some(e);
    }
}

/// Record an error of a write to stdout made elsewhere (clap's help).
pub fn record(e: std::io::Error) {
    let mut failed = FAILED
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    failed.get_or_insert(e);
}

/// Flush stdout and say how the output went: `Ok` also when the reader went away (a broken
/// pipe is how `| head` says "enough").
pub fn finish() -> Result<(), StdoutError> {
    let mut failed = FAILED
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if failed.is_none()
        && let Err(e) = std::io::stdout().lock().flush()
    {
        *failed = Some(e);
    }
    match failed.take() {
        None => Ok(()),
        Some(e) if e.kind() == ErrorKind::BrokenPipe => Ok(()),
        Some(e) => Err(StdoutError(e)),
    }
}
