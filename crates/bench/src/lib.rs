//! retrofit-bench: the pieces that let retrofit run on a cluster scheduler (Slurm array jobs,
//! Kubernetes Indexed Jobs) without bringing a scheduler of its own.
//!
//! - [`shard`]: `--shard I/N` and `--shard auto` (the index and count from the scheduler's
//!   environment, given as an explicit map);
//! - [`assign`]: the fixed, documented assignment of work items (views, benchmark pairs) to
//!   shards, balanced by a weight (greedy longest-processing-time);
//! - [`manifest`]: `MANIFEST.toml`, the scenes × configurations of a benchmark, with the line of
//!   every entry for error messages;
//! - [`leaderboard`]: the per-pair results and the leaderboard (Markdown, CSV, JSON) made from
//!   them.
//!
//! No function here touches the filesystem or the process environment: the CLI reads the files
//! and the environment and hands their contents over.

pub mod assign;
pub mod error;
pub mod leaderboard;
pub mod manifest;
pub mod shard;

pub use assign::{Item, assign, items_of, loads};
pub use error::BenchError;
pub use leaderboard::{Leaderboard, PairResult, Plan, RESULT_FORMAT, Row, Scores};
pub use manifest::{ConfigEntry, ConfigOption, Manifest, OptionValue, SceneEntry, pair_key};
pub use shard::{Env, Shard, ShardSource, ShardSpec};
