//! Exit codes: 0 success, 1 bad input, 2 internal error (the ETH3D evaluator's 2 for an
//! unreadable reconstruction is kept by `retrofit eval`). Each error is reported once, here.

use std::process::ExitCode;

/// Exit code for bad input (a malformed file, a bad argument, a missing path).
pub const BAD_INPUT: u8 = 1;
/// Exit code for an internal error (and, in `eval`, an unreadable reconstruction).
pub const INTERNAL: u8 = 2;

/// An error with an explicit exit code, attached by a command that knows better than the
/// default classification (e.g. `eval`'s unreadable reconstruction → 2).
#[derive(Debug)]
pub struct WithCode(pub u8);

impl std::fmt::Display for WithCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "exit code {}", self.0)
    }
}
impl std::error::Error for WithCode {}

/// Marks an error as the user's input being bad.
#[derive(Debug)]
pub struct BadInput(pub String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for BadInput {}

/// Classify an error chain: library errors about input data are bad input.
fn code_of(err: &anyhow::Error) -> u8 {
    // A `WithCode` is attached with `.context(..)`, which anyhow downcasts to from the error.
    if let Some(WithCode(c)) = err.downcast_ref::<WithCode>() {
        return *c;
    }
    for cause in err.chain() {
        if cause.is::<BadInput>()
            || cause.is::<retrofit_io::IoError>()
            || cause.is::<retrofit_core::CoreError>()
            || cause.is::<std::io::Error>()
        {
            return BAD_INPUT;
        }
        // the scene cannot be reconstructed as given: no usable view, no depth bound, bad
        // options, a degenerate alignment to the calibration
        if let Some(e) = cause.downcast_ref::<retrofit_pipeline::PipelineError>() {
            use retrofit_pipeline::PipelineError as P;
            if matches!(
                e,
                P::InvalidOptions(_) | P::NoUsableView(_) | P::NoDepthRange | P::Align(_)
            ) {
                return BAD_INPUT;
            }
        }
    }
    INTERNAL
}

/// Print the error chain to stderr once and return the exit code.
pub fn report(err: &anyhow::Error) -> ExitCode {
    let code = code_of(err);
    // The exit-code marker is no message for people: leave it out of the chain.
    let marker = WithCode(code).to_string();
    let mut lines = err.chain().map(|c| c.to_string()).filter(|s| *s != marker);
    let mut msg = format!("error: {}", lines.next().unwrap_or_default());
    for s in lines {
        if !msg.contains(&s) {
            msg.push_str(&format!("\n  caused by: {s}"));
        }
    }
    #[allow(clippy::print_stderr)]
    {
        eprintln!("{msg}");
    }
    ExitCode::from(code)
}
