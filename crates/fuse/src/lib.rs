//! retrofit-fuse: multi-view depth-map fusion into one point cloud.
//!
//! Every view's depth map is lifted to world coordinates and checked against its neighbours with
//! a geometric consistency test, in the spirit of COLMAP's `StereoFusion` and OpenMVS's
//! `DensifyPointCloud` fusion:
//!
//! 1. a *seed* pixel `p` of view `i` (valid depth, on the [`FuseOptions::pixel_stride`] grid, not
//!    yet used) is unprojected to `X` (COLMAP pixel centre `(c + 0.5, r + 0.5)`);
//! 2. `X` is projected into each neighbour `j` at `q`; `j`'s depth is read at `q` by bilinear
//!    interpolation of the *inverse* depth of the four surrounding pixel centres when all four
//!    are valid and agree to within `max_relative_depth_error` (exact on planes, since `1/z` is
//!    affine in the pixel coordinates of a plane; never across a depth discontinuity), else from
//!    the nearest pixel (then `j`'s point is that pixel's own centre and depth);
//! 3. `j`'s point is transformed back into `i` and `j` counts as consistent when its
//!    reprojection error is at most [`FuseOptions::max_reproj_error_px`] and
//!    `|z_j(X) − depth_j(q)| / depth_j(q)` is at most [`FuseOptions::max_relative_depth_error`];
//! 4. the seed is kept when at least [`FuseOptions::min_consistent_views`] views agree (the seed
//!    view included). With [`FuseOptions::average_consistent`] the emitted point, colour and
//!    confidence are the mean over the seed and its consistent observations.
//! 5. to avoid emitting the same surface point once per view, the nearest pixel of every
//!    consistent observation is marked *used* in its view, and used pixels are not seeds later.
//!
//! Determinism: views are processed in order; within a view the seeds are processed in parallel
//! (rayon) but each seed reads only its own view's used-mask, which no thread writes while that
//! view is processed (marks go to *other* views, as an order-independent set union), and the
//! results are concatenated in a fixed order (per view: bands of 16 seed rows, tiles of 256
//! columns within a band, row-major within a tile). The output is therefore bit-identical for
//! any number of threads.
//!
//! Memory: besides the inputs and the output, fusion keeps one bit per input pixel (the used
//! masks) and one view's worth of output at a time.
//!
//! This crate does no I/O.

mod fuse;
mod voxel;
mod voxel_stream;

pub use fuse::{LoadedMaps, StreamView, fuse, fuse_stream, unproject_view};
pub use voxel::voxel_downsample;
pub use voxel_stream::{VoxelStream, VoxelStreamError, VoxelStreamOptions, VoxelStreamStats};

use retrofit_core::{Camera, CoreError, Map2, Rigid3};
use thiserror::Error;

/// One view to fuse. All maps have the camera's resolution.
#[derive(Debug, Clone, Copy)]
pub struct FuseView<'a> {
    /// For logs and statistics.
    pub name: &'a str,
    /// The camera at the depth map's resolution.
    pub camera: &'a Camera,
    pub cam_from_world: &'a Rigid3,
    /// Depth along the optical axis (metres); NaN, ±inf and values `<= 0` are invalid.
    pub depth: &'a Map2<f32>,
    /// Optional per-pixel confidence (higher is better). Used by
    /// [`FuseOptions::min_confidence`] and averaged into [`FusedCloud::confidence`].
    pub confidence: Option<&'a Map2<f32>>,
    /// Optional per-pixel RGB (the full-resolution image matching the depth map).
    pub colors: Option<&'a Map2<[u8; 3]>>,
    /// Indices (into the `views` slice) of the views to check against; empty means all other
    /// views. The view itself and repeated indices are ignored.
    pub neighbours: &'a [usize],
}

/// Options of [`fuse`].
#[derive(Debug, Clone, PartialEq)]
pub struct FuseOptions {
    /// Maximum reprojection error (pixels of the seed view) of a neighbour's point. Default 2.0
    /// (COLMAP's); the reconstruction pipeline uses 0.7 (`DEFAULT_FUSE_REPROJ_PX` of
    /// `retrofit-pipeline`), which drops the points spilled across depth edges.
    pub max_reproj_error_px: f64,
    /// Maximum relative depth difference `|z − d| / d` in the neighbour. Default 0.01.
    pub max_relative_depth_error: f64,
    /// Minimum number of views that agree on a point, **counting the seed view itself**
    /// (1 keeps every valid pixel, 2 needs one confirming neighbour). Default 3: the seed and
    /// two neighbours, a good trade-off for 5–16 views (COLMAP's `min_num_pixels` = 5 counts
    /// pixels of up to 50 views).
    pub min_consistent_views: usize,
    /// Pixels whose confidence is below this are invalid (as seeds and as witnesses). Ignored
    /// for views without a confidence map. Default `None`.
    pub min_confidence: Option<f32>,
    /// If set, the fused cloud is downsampled with [`voxel_downsample`] (metres). Default `None`.
    pub voxel_size: Option<f64>,
    /// Only pixels with `col % stride == 0 && row % stride == 0` are seeds (1 = every pixel).
    /// Every pixel can still confirm a seed. Default 1.
    pub pixel_stride: usize,
    /// Merge the seed and its consistent observations into one point (mean position, colour
    /// and confidence), as COLMAP does. If false the seed's own point is emitted. Default true.
    pub average_consistent: bool,
}

impl Default for FuseOptions {
    fn default() -> Self {
        Self {
            max_reproj_error_px: 2.0,
            max_relative_depth_error: 0.01,
            min_consistent_views: 3,
            min_confidence: None,
            voxel_size: None,
            pixel_stride: 1,
            average_consistent: true,
        }
    }
}

impl FuseOptions {
    /// Checks that every threshold is finite and in range.
    pub fn validate(&self) -> Result<(), FuseError> {
        let bad = |m: String| Err(FuseError::InvalidOptions(m));
        if !(self.max_reproj_error_px.is_finite() && self.max_reproj_error_px > 0.0) {
            return bad(format!(
                "max_reproj_error_px must be finite and > 0, got {}",
                self.max_reproj_error_px
            ));
        }
        if !(self.max_relative_depth_error.is_finite()
            && self.max_relative_depth_error > 0.0
            && self.max_relative_depth_error < 1.0)
        {
            return bad(format!(
                "max_relative_depth_error must be in (0, 1), got {}",
                self.max_relative_depth_error
            ));
        }
        if self.min_consistent_views == 0 {
            return bad("min_consistent_views must be >= 1 (it counts the seed view)".into());
        }
        if let Some(c) = self.min_confidence
            && !c.is_finite()
        {
            return bad(format!("min_confidence must be finite, got {c}"));
        }
        if let Some(v) = self.voxel_size
            && !(v.is_finite() && v > 0.0)
        {
            return bad(format!("voxel_size must be finite and > 0, got {v}"));
        }
        if self.pixel_stride == 0 {
            return bad("pixel_stride must be >= 1".into());
        }
        Ok(())
    }
}

/// Per-view statistics of a fusion run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ViewFuseStats {
    pub name: String,
    /// Pixels with a valid depth (and confidence, if thresholded).
    pub valid_pixels: usize,
    /// Valid pixels on the stride grid that were tested as seeds.
    pub seeds_tested: usize,
    /// Valid pixels on the stride grid skipped because an earlier view's point used them.
    pub seeds_used_before: usize,
    /// Seeds with at least `min_consistent_views` agreeing views: one point each.
    pub consistent: usize,
}

/// Statistics of a fusion run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FuseStats {
    pub views: Vec<ViewFuseStats>,
    /// Points emitted by the consistency pass (before any voxel downsampling).
    pub fused_points: usize,
    /// Points in the returned cloud.
    pub output_points: usize,
}

/// A fused point cloud in world coordinates. All per-point vectors have the same length,
/// except `colors`, which is empty when no input view had colours.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FusedCloud {
    pub positions: Vec<[f32; 3]>,
    /// Mean colour of the point's observations that have a colour (mid-grey `[128; 3]` if none
    /// of them has); empty when no view has a colour map.
    pub colors: Vec<[u8; 3]>,
    /// Mean input confidence of the point's observations (1.0 for views without a confidence
    /// map); with `average_consistent = false`, the seed pixel's confidence.
    pub confidence: Vec<f32>,
    /// Number of views that agree on the point, the seed view included (after voxel
    /// downsampling: the maximum over the voxel's points).
    pub support: Vec<u16>,
    pub stats: FuseStats,
}

impl FusedCloud {
    pub fn len(&self) -> usize {
        self.positions.len()
    }
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// Errors of [`fuse`].
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FuseError {
    #[error("invalid fusion options: {0}")]
    InvalidOptions(String),
    #[error("view {view} ({name}): {what}")]
    Size {
        view: usize,
        name: String,
        what: &'static str,
        source: CoreError,
    },
    #[error("view {view} ({name}): invalid camera")]
    Camera {
        view: usize,
        name: String,
        source: CoreError,
    },
    #[error("view {view} ({name}): cam_from_world is not finite")]
    NonFinitePose { view: usize, name: String },
    #[error("view {view} ({name}): neighbour index {neighbour} is out of range (0..{num_views})")]
    NeighbourOutOfRange {
        view: usize,
        name: String,
        neighbour: usize,
        num_views: usize,
    },
}
