//! Exit codes: 0 success, 1 bad input, 2 internal error (the ETH3D evaluator's 2 for an
//! unreadable reconstruction is kept by `retrofit eval`). Each error is reported once, here.
//!
//! The code is chosen by the kinds of the errors in the chain (an explicit [`WithCode`] first,
//! then [`BadInput`], then the library error types); the message is the chain, each error once:
//! library errors do not repeat their source in their `Display`.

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

/// Marks an error as the user's input being bad (as an error, or as the context of one).
#[derive(Debug)]
pub struct BadInput(pub String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for BadInput {}

/// Is this library error about the input (data, options, files) rather than a defect?
fn is_bad_input(cause: &(dyn std::error::Error + 'static)) -> bool {
    #[cfg(feature = "onnx")]
    use retrofit_onnx::OnnxError as O;
    use retrofit_pipeline::PipelineError as P;
    if cause.is::<BadInput>()
        || cause.is::<retrofit_io::IoError>()
        || cause.is::<retrofit_io::depthdir::DepthDirError>()
        || cause.is::<retrofit_fuse::VoxelStreamError>()
        || cause.is::<retrofit_core::CoreError>()
        || cause.is::<std::io::Error>()
        || cause.is::<crate::output::StdoutError>()
    {
        return true;
    }
    // the scene cannot be reconstructed as given: no usable view, no depth bound, bad
    // options, a degenerate alignment to the calibration; the other variants are decided by
    // their sources (a missing model file is bad input, an ONNX Runtime failure is not)
    if let Some(e) = cause.downcast_ref::<P>() {
        return matches!(
            e,
            P::Io(_)
                | P::InvalidOptions(_)
                | P::StageOptions { .. }
                | P::NoUsableView(_)
                | P::NoDepthRange
                | P::Align(_)
                | P::Reload { .. }
                | P::OverBudget { .. }
        );
    }
    // a model that is missing or breaks the contract, a runtime that is not installed, a
    // provider that is not there under --onnx-provider-strict
    #[cfg(feature = "onnx")]
    if let Some(e) = cause.downcast_ref::<O>() {
        return matches!(
            e,
            O::Model { .. }
                | O::Contract { .. }
                | O::RuntimeNotFound { .. }
                | O::RuntimeLoad { .. }
                | O::Input(_)
                | O::Options(_)
                | O::Degenerate(_)
                | O::ProviderUnavailable { .. }
        );
    }
    if let Some(e) = cause.downcast_ref::<retrofit_select::SelectError>() {
        use retrofit_select::SelectError as S;
        return matches!(e, S::InvalidOptions(_) | S::InvalidWeights(_) | S::Json(_));
    }
    // the evaluation's and the generator's errors are all about their inputs and options
    cause.is::<retrofit_eval::EvalError>() || cause.is::<retrofit_synth::SynthError>()
}

/// The exit code of an error chain.
pub fn code_of(err: &anyhow::Error) -> u8 {
    // A marker attached with `.context(..)` is found by downcasting (anyhow looks through
    // every context layer); the chain's own errors are classified by type.
    if let Some(WithCode(c)) = err.downcast_ref::<WithCode>() {
        return *c;
    }
    if err.downcast_ref::<BadInput>().is_some() || err.chain().any(is_bad_input) {
        return BAD_INPUT;
    }
    INTERNAL
}

/// The message of an error chain: `error: <top>` and one `caused by:` line per source, each
/// error once (an exit-code marker is no message for people).
pub fn message(err: &anyhow::Error) -> String {
    let marker = |s: &str| s.starts_with("exit code ") && err.downcast_ref::<WithCode>().is_some();
    let mut lines = err.chain().map(|c| c.to_string()).filter(|s| !marker(s));
    let mut msg = format!("error: {}", lines.next().unwrap_or_default());
    for s in lines {
        msg.push_str("\n  caused by: ");
        msg.push_str(&s);
    }
    msg
}

/// Print the error chain to stderr once and return the exit code.
pub fn report(err: &anyhow::Error) -> ExitCode {
    let code = code_of(err);
    #[allow(clippy::print_stderr)]
    {
        eprintln!("{}", message(err));
    }
    ExitCode::from(code)
}

/// A command line clap refused (exit 1, the README's bad input), or `--help` / `--version`
/// (exit 0; printed through stdout, where a closed pipe is no error).
pub fn usage(e: &clap::Error) -> ExitCode {
    use clap::error::ErrorKind as K;
    match e.kind() {
        K::DisplayHelp | K::DisplayVersion => {
            if let Err(io) = e.print() {
                crate::output::record(io);
            }
            match crate::output::finish() {
                Ok(()) => ExitCode::SUCCESS,
                Err(err) => report(&anyhow::Error::new(err)),
            }
        }
        _ => {
            // stderr: nothing sensible is left to do if even that fails
            let _ = e.print();
            ExitCode::from(BAD_INPUT)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn io_missing() -> retrofit_io::IoError {
        retrofit_io::IoError::Io {
            path: "scene/cameras.txt".into(),
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
        }
    }

    #[test]
    fn an_io_error_is_bad_input_and_its_source_is_printed_once() {
        let err = anyhow::Error::new(io_missing()).context("opening the scene");
        assert_eq!(code_of(&err), BAD_INPUT);
        let m = message(&err);
        assert_eq!(
            m,
            "error: opening the scene\n  caused by: scene/cameras.txt: cannot access the file\n  caused by: entity not found"
        );
    }

    #[test]
    fn a_pipeline_error_keeps_its_source_and_kind() {
        let e = retrofit_pipeline::PipelineError::Io(io_missing());
        let err = anyhow::Error::new(e).context("reconstruction failed");
        assert_eq!(code_of(&err), BAD_INPUT);
        assert_eq!(err.chain().count(), 3, "{}", message(&err));
        assert!(err.chain().any(|c| c.is::<std::io::Error>()));
    }

    #[cfg(feature = "onnx")]
    #[test]
    fn a_missing_model_file_is_bad_input() {
        let e = retrofit_onnx::OnnxError::Model {
            path: "missing.onnx".into(),
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
        };
        let err = anyhow::Error::new(retrofit_pipeline::PipelineError::Backbone(Box::new(e)))
            .context("reconstruction failed");
        assert_eq!(code_of(&err), BAD_INPUT);
        let m = message(&err);
        assert_eq!(m.matches("entity not found").count(), 1, "{m}");
        assert!(m.contains("missing.onnx"), "{m}");
    }

    #[cfg(feature = "onnx")]
    #[test]
    fn an_ort_failure_is_internal() {
        let e = retrofit_onnx::OnnxError::Ort {
            context: "running the model".into(),
            message: "out of memory".into(),
        };
        let err = anyhow::Error::new(retrofit_pipeline::PipelineError::Backbone(Box::new(e)));
        assert_eq!(code_of(&err), INTERNAL);
    }

    #[test]
    fn an_explicit_code_wins_and_is_not_printed() {
        let err = anyhow::Error::new(io_missing()).context(WithCode(INTERNAL));
        assert_eq!(code_of(&err), INTERNAL);
        assert!(!message(&err).contains("exit code"), "{}", message(&err));
        let err = anyhow::anyhow!("plain").context(BadInput("--flag X".into()));
        assert_eq!(code_of(&err), BAD_INPUT);
        assert_eq!(message(&err), "error: --flag X\n  caused by: plain");
    }

    #[test]
    fn a_full_stdout_is_bad_input() {
        let e = crate::output::StdoutError(std::io::Error::from_raw_os_error(28));
        let err = anyhow::Error::new(e);
        assert_eq!(code_of(&err), BAD_INPUT);
        assert!(message(&err).contains("No space left on device"));
    }
}
