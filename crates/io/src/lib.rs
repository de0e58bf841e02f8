//! File formats for retrofit: COLMAP sparse models, ETH3D scenes and images, PLY point clouds,
//! MeshLab projects (`.mlp`, the ETH3D ground truth), the scan-label sidecar of synthetic scenes
//! ([`scan_labels`]), depth maps (ETH3D raw, PFM, colour-mapped
//! PNG). Only this crate and the CLI touch the filesystem.
//!
//! Every error is an [`IoError`] whose message names the file, and the 1-based line for text
//! formats. Every writer is atomic ([`atomic::write_atomic`]).

pub mod atomic;
pub mod coarse_cache;
pub mod colmap;
pub mod depth;
pub mod depthdir;
pub mod error;
pub mod eth3d;
pub mod mlp;
pub mod paths;
pub mod ply;
pub mod ply_stream;
pub mod scan_labels;
pub mod spill;
pub mod sysmem;
pub mod text;

pub use error::{IoError, IoErrorKind, Result};
pub use eth3d::Eth3dScene;
pub use mlp::ScanRef;
pub use ply::PointCloud;
pub use scan_labels::{PointLabel, Primitive, ScanLabels, read_scan_labels};
