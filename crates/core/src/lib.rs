//! Core types shared by every retrofit crate.
//!
//! Conventions (COLMAP's):
//! - transforms are named `tgt_from_src`, e.g. [`Rigid3`] `cam_from_world` maps a point in world
//!   coordinates to camera coordinates: `p_in_cam = cam_from_world * p_in_world`;
//! - camera axes are OpenCV's: x right, y down, z forward;
//! - units are metres and radians;
//! - the centre of the top-left pixel is at (0.5, 0.5), so pixel `(col, row)` has its centre at
//!   `(col + 0.5, row + 0.5)`.
//!
//! This crate does no I/O.

pub mod backbone;
pub mod camera;
pub mod error;
pub mod map;
pub mod memory;
pub mod pose;
pub mod prob;
pub mod scene;
pub mod spill;
pub mod views;

pub use backbone::{
    Backbone, BackboneError, BackboneInput, BackboneView, Done, Partial, Predictions,
    UncertaintySource, ViewPrediction, predict_each,
};
pub use camera::{Camera, CameraModel};
pub use error::{CoreError, ErrorChain, error_chain};
pub use map::{Map2, valid_depth};
pub use pose::{Rigid3, Sim3};
pub use scene::{Image, Point2D, Point3D, SparseModel};
pub use spill::{MemorySpill, SpillError, SpillStore};
pub use views::{ViewSource, ViewSourceError};

/// Re-exported so that every crate uses the same nalgebra.
pub use nalgebra;

/// 3-vector of f64 (metres).
pub type Vec3 = nalgebra::Vector3<f64>;
/// 2-vector of f64 (pixels).
pub type Vec2 = nalgebra::Vector2<f64>;
