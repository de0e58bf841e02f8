//! Logging (tracing to stderr) and progress bars (indicatif).

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::sync::atomic::{AtomicBool, Ordering};
use tracing_subscriber::EnvFilter;

static QUIET: AtomicBool = AtomicBool::new(false);

pub fn init_logging(verbose: u8, quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
    let default = match (quiet, verbose) {
        (true, _) => "warn",
        (false, 0) => "info",
        (false, 1) => "debug",
        (false, _) => "trace",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .compact()
        .init();
}

/// A progress bar on stderr for `len` steps of `stage`; hidden with `--quiet` or when stderr is
/// not a terminal.
pub fn bar(stage: &str, len: u64) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    if QUIET.load(Ordering::Relaxed) {
        pb.set_draw_target(ProgressDrawTarget::hidden());
    }
    pb.set_style(
        ProgressStyle::with_template("{prefix:>14} [{bar:30}] {pos}/{len} {msg} ({elapsed})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_prefix(stage.to_string());
    pb
}

/// Adapts the pipeline's progress callbacks to indicatif bars.
#[derive(Debug, Default)]
pub struct Bars {
    current: std::sync::Mutex<Option<ProgressBar>>,
}

impl retrofit_pipeline::Progress for Bars {
    fn stage(&self, name: &str, total: u64) {
        let mut cur = self.current.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(pb) = cur.take() {
            pb.finish();
        }
        *cur = Some(bar(name, total));
    }
    fn advance(&self, n: u64) {
        if let Some(pb) = self
            .current
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .as_ref()
        {
            pb.inc(n);
        }
    }
    fn finish(&self) {
        if let Some(pb) = self
            .current
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take()
        {
            pb.finish();
        }
    }
}
