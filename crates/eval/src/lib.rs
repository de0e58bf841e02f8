//! retrofit-eval: point-cloud and depth scoring.
//!
//! - [`eth3d`]: an exact re-implementation of the official ETH3D multi-view evaluator
//!   (completeness by NN with voxel weighting, accuracy by the laser-beam / free-space model),
//!   with its float32 arithmetic, plus the official stdout formatting ([`format`]);
//! - [`nn`]: plain nearest-neighbour precision / recall / F1 and Chamfer-style means/medians;
//! - [`depth`]: per-view and pooled depth-map metrics (AbsRel, RMSE, δ < τ);
//! - [`breakdown`]: the ETH3D per-point results split by GT label (per-primitive completeness,
//!   accuracy per surface class), to see where the error is;
//! - [`kdtree`]: the exact NN tree used by all of them.
//!
//! No function here touches the filesystem: callers read clouds with `retrofit-io`.

pub mod breakdown;
pub mod depth;
pub mod error;
pub mod eth3d;
pub mod format;
pub mod nn;

/// Exact 3-D nearest neighbours (re-exported from `retrofit-align`, where ICP uses it too),
/// plus Morton ordering of queries.
pub mod kdtree {
    pub use retrofit_align::kdtree::*;
}

pub use depth::{DepthMetrics, DepthOptions, DepthResult, evaluate_depth};
pub use error::EvalError;
pub use eth3d::{
    AccuracyClass, Eth3dOptions, Eth3dResult, GtScan, eth3d_accuracy_colors,
    eth3d_cloud_file_suffix, eth3d_completeness_colors, eth3d_gt_points_global, eth3d_memory_bytes,
    eth3d_official_stdout_tail, evaluate_eth3d, evaluate_eth3d_owned,
};
pub use format::{cpp_cout_f32, cpp_cout_f64};
pub use nn::{NnOptions, NnResult, evaluate_nn, evaluate_nn_owned, nn_memory_bytes};
