//! retrofit-align: similarity / rigid alignment estimators and an exact nearest-neighbour tree.
//!
//! - [`umeyama`]: weighted closed-form Sim(3)/SE(3) (Umeyama 1991) with one-pass f64
//!   accumulation, parallel for large inputs, reflection guard;
//! - [`umeyama_huber`]: iteratively re-weighted Umeyama with Huber weights;
//! - [`icp_point_to_point`]: point-to-point ICP refinement from an initial transform;
//! - [`kdtree`]: an exact 3-D nearest-neighbour tree (tight node boxes, f64 distances).
//!
//! All transforms are returned as `dst_from_src` ([`retrofit_core::Sim3`]). This crate does no I/O.

pub mod calib;
pub mod error;
pub mod icp;
pub mod kdtree;
pub mod point;
pub mod umeyama;

pub use calib::{CalibAlignOptions, align_to_calibration};
pub use error::AlignError;
pub use icp::{IcpOptions, icp_point_to_point};
pub use point::Point3;
pub use umeyama::{
    AlignReport, HuberOptions, residual_report, residual_report_weighted, umeyama, umeyama_huber,
};
