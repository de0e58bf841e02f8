//! Stereo kernels shared by the plane-sweep backbone (`retrofit-backbone`) and the sparse
//! full-resolution refiner (`retrofit-refine`). Pure functions, no I/O.
//!
//! Conventions are COLMAP's (see `retrofit_core`): continuous pixel coordinates put the centre
//! of pixel `(col, row)` at `(col + 0.5, row + 0.5)`; poses are `cam_from_world`.
//!
//! - [`image`]: [`rgb_to_gray`], [`rgb_f32_to_gray`], [`resize_area`].
//! - [`warp`]: [`plane_sweep_homography`], [`FrontoParallelWarp`] (the fast per-row form of the
//!   same homography, parametrised by inverse depth), [`sample_bilinear`], [`warp_bilinear`].
//! - [`zncc`]: [`zncc_box`] (cost = 1 − ZNCC with box filters), [`zncc_from_sums`],
//!   [`window_sums`].
//! - [`views`]: [`select_source_views`], [`depth_range_from_points`].

pub mod cost;
pub mod image;
pub mod views;
pub mod warp;
pub mod zncc;

pub use cost::{mean_best_k, parabola_offset};
pub use image::{resize_area, rgb_f32_to_gray, rgb_to_gray};
pub use views::{depth_range_from_points, select_source_views};
pub use warp::{FrontoParallelWarp, plane_sweep_homography, sample_bilinear, warp_bilinear};
pub use zncc::{MIN_VARIANCE, WindowSums, window_sums, zncc_box, zncc_from_sums};
