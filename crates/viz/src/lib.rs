//! Seeing a reconstruction: everything the CLI writes for people to look at.
//!
//! - [`plot`]: accuracy / completeness / F1 against tolerance (plotters), as SVG text (for the
//!   report) or a PNG file (`retrofit eval --plot`). The tolerance axis is labelled at exactly the
//!   evaluated tolerances, formatted as the result tables print them.
//! - [`report`]: one self-contained HTML page (inline CSS, the plot as inline SVG, thumbnails as
//!   `data:` PNGs, no script) built from a plain [`report::Report`], so that any command (and a
//!   later `bench merge`) can fill one in; [`layers`] builds the per-view part from the
//!   pipeline's [`retrofit_pipeline::ViewMaps`].
//! - `rrd` (feature `rerun`): a Rerun recording of the cameras, per-view maps and clouds,
//!   written with the Rerun SDK's file encoder (no viewer, no analytics).
//!
//! This crate writes files (the report, the recording, the plot): with `io` and the CLI it is
//! one of the crates allowed to touch the filesystem. Stage crates never depend on it.

pub mod layers;
pub mod plot;
pub mod report;
#[cfg(feature = "rerun")]
pub mod rrd;
pub mod thumbs;

use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of this crate; each names the file it concerns.
#[derive(Debug, Error)]
pub enum VizError {
    #[error(transparent)]
    Io(#[from] retrofit_io::IoError),
    /// An output path that cannot be written (checked before any work starts).
    #[error("{}: cannot write here: {reason}", .path.display())]
    NotWritable { path: PathBuf, reason: String },
    #[error("{}: drawing the plot failed: {message} (plots need system fonts through fontconfig, e.g. the fonts-dejavu package)", .path.display())]
    Plot { path: PathBuf, message: String },
    #[error("encoding a thumbnail failed: {0}")]
    Encode(String),
    #[error("{}: writing the Rerun recording failed: {message}", .path.display())]
    Rerun { path: PathBuf, message: String },
    #[error("invalid options: {0}")]
    InvalidOptions(String),
}

/// Checks that `path` can be written, without leaving anything behind: its folder exists and
/// accepts a new file, and `path` itself is not a folder. Call it before long work starts.
pub fn check_writable(path: &Path) -> Result<(), VizError> {
    let bad = |reason: String| VizError::NotWritable {
        path: path.to_path_buf(),
        reason,
    };
    if path.as_os_str().is_empty() {
        return Err(bad("the path is empty".into()));
    }
    if path.is_dir() {
        return Err(bad("it is a folder".into()));
    }
    let name = path
        .file_name()
        .ok_or_else(|| bad("the path has no file name".into()))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        return Err(bad(format!("the folder {} does not exist", dir.display())));
    }
    let mut probe_name = std::ffi::OsString::from(".");
    probe_name.push(name);
    probe_name.push(format!(".probe-{}", std::process::id()));
    let probe = dir.join(probe_name);
    match std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
    {
        Ok(f) => {
            drop(f);
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => Err(bad(e.to_string())),
    }
}

/// `n` items thinned to at most `max`, evenly and deterministically: the indices
/// `⌊i·n/max⌋` for `i < max` (all of them when `n ≤ max`).
pub fn subsample_indices(n: usize, max: usize) -> Vec<usize> {
    if n <= max {
        return (0..n).collect();
    }
    (0..max)
        .map(|i| ((i as u128 * n as u128) / max as u128) as usize)
        .collect()
}

/// Options of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct RrdOptions {
    /// At most this many points of each cloud (fused cloud; each tolerance's classified
    /// points), thinned evenly and deterministically. Default 5 000 000.
    pub max_points: usize,
    /// Per-view maps are recorded with at most this many pixels on the longer side (nearest
    /// resampling; the pinhole is rescaled with them). Default 1536, which keeps a recording
    /// of fountain-P11 (11 views at 3072×2048) under 200 MB.
    pub max_image_side: usize,
}

impl Default for RrdOptions {
    fn default() -> Self {
        Self {
            max_points: 5_000_000,
            max_image_side: 1536,
        }
    }
}

impl RrdOptions {
    pub fn validate(&self) -> Result<(), VizError> {
        if self.max_points == 0 {
            return Err(VizError::InvalidOptions(
                "--rrd-max-points must be at least 1".into(),
            ));
        }
        if self.max_image_side < 16 {
            return Err(VizError::InvalidOptions(format!(
                "--rrd-max-image-side must be at least 16 pixels, not {}",
                self.max_image_side
            )));
        }
        Ok(())
    }
}

/// Whether this build can write Rerun recordings (the `rerun` feature).
pub const RERUN_ENABLED: bool = cfg!(feature = "rerun");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subsample_is_even_distinct_and_in_range() {
        let v = subsample_indices(10, 4);
        assert_eq!(v, vec![0, 2, 5, 7]);
        assert_eq!(subsample_indices(3, 5), vec![0, 1, 2]);
        let big = subsample_indices(1_000_003, 1000);
        assert_eq!(big.len(), 1000);
        assert!(big.windows(2).all(|w| w[0] < w[1]));
        assert!(*big.last().expect("last") < 1_000_003);
    }

    #[test]
    fn check_writable_accepts_a_new_file_and_refuses_folders_and_missing_dirs() {
        let dir = tempfile::tempdir().expect("tempdir");
        let ok = dir.path().join("r.html");
        check_writable(&ok).expect("writable");
        assert!(!ok.exists(), "the check leaves nothing behind");
        assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 0);
        let e = check_writable(dir.path()).expect_err("a folder");
        assert!(e.to_string().contains("is a folder"), "{e}");
        let e = check_writable(&dir.path().join("no/such/r.html")).expect_err("missing");
        assert!(e.to_string().contains("does not exist"), "{e}");
    }
}
