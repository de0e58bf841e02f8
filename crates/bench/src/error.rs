//! The crate's one error type.

use std::path::PathBuf;
use thiserror::Error;

/// Everything that can go wrong here is bad input: a shard spec, the scheduler's environment, a
/// manifest or the results of a benchmark folder.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum BenchError {
    /// A `--shard` value that is neither `I/N` nor `auto`, or an index out of range.
    #[error("--shard {spec:?}: {reason}")]
    ShardSpec { spec: String, reason: String },
    /// `--shard auto` found no scheduler, or the scheduler's variables are inconsistent.
    #[error("--shard auto: {0}")]
    ShardEnv(String),
    /// A manifest error at a line (1-based) of the manifest.
    #[error("{}:{line}: {message}", path.display())]
    Manifest {
        path: PathBuf,
        line: usize,
        message: String,
    },
    /// A result file that cannot be used.
    #[error("{}: {message}", path.display())]
    Result { path: PathBuf, message: String },
    /// The results of a benchmark folder do not make a leaderboard.
    #[error("leaderboard: {0}")]
    Leaderboard(String),
    /// Items handed to the assignment that it cannot take (a duplicate name).
    #[error("shard assignment: {0}")]
    Assignment(String),
}

/// This crate's `Result`.
pub type Result<T, E = BenchError> = std::result::Result<T, E>;
