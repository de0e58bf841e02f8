//! Sparse full-resolution refinement of a coarse depth map at selected pixels.
//!
//! For every selected full-resolution pixel the refiner re-matches the reference against the
//! source views with full-resolution ZNCC (`window × window`, cost `1 − ZNCC`, mean of the best
//! `best_k` sources), over a small candidate set of fronto-parallel planes around the coarse
//! estimate:
//!
//! - the coarse planes are `num_coarse_planes` planes uniform in inverse depth over
//!   `depth_range` (the backbone's hypotheses); candidates live on the finer lattice with
//!   `sub_steps` planes per coarse step;
//! - a pixel's candidates are `±radius_steps` coarse steps (at `1 / sub_steps` spacing) around
//!   the coarse depth of its low-resolution cell **and** `±neighbour_radius_steps` around the
//!   coarse depths of the cell's neighbours within `neighbourhood` cells (so a pixel whose cell
//!   was fattened across a depth edge still sees the other side's depth);
//! - the search is coarse-to-fine (`coarse_stride`, default 2): the cell's candidate windows
//!   are evaluated every `coarse_stride` lattice steps on the global grid, then each pixel
//!   evaluates the steps between its best and the neighbouring grid candidates, and decides
//!   over the union of both;
//! - a well-matched best candidate at the end of its window (the cost may still fall outside
//!   it) gets its window re-centred on it, at most `max_recentre` times;
//! - if the best local cost is still above `wide_search_threshold` (a genuinely poor local
//!   best), or there is no valid candidate, and the reference window is textured (grey-level
//!   std ≥ `wide_search_min_std`: on weak texture ZNCC is noise at every depth), the pixel is
//!   searched again over every `wide_stride`-th coarse plane and then locally around its best
//!   of those, and the better of the two results is kept (fixes gross mismatches).
//!
//! Per pixel: depth from the best candidate with a parabolic fit (when both lattice neighbours
//! are candidates), confidence = peak probability and entropy = normalised entropy of the
//! softmax of `−cost / T` over the candidate set (`H / log |C|`), best cost.
//!
//! **Slanted planes** (`slanted`). The candidates above are fronto-parallel planes. With
//! `slanted`, a pixel whose cell's 3×3 coarse neighbourhood fits a slanted plane (the polish's
//! fit, [`PolishOptions::slanted`]) is then searched with windows warped by that plane, around
//! the plane through its depth, and takes the slanted depth where it matches better (a lower
//! cost at an interior minimum): PatchMatch's plane test for the refined pixels. Edges, holes
//! and grazing planes keep the fronto-parallel result.
//!
//! **Tiled kernel.** All selected pixels of one low-resolution cell share the same candidate set,
//! so per candidate plane and source view the cell's selected pixels share one warped patch (the
//! bounding box of those pixels grown by half a window) and separable box sums over it. Cells are
//! worked in tiles of `tile_cells × tile_cells`: a plane that several cells of a tile need is
//! warped once over their common box (a 4×4-pixel cell with a 7×7 window warps 100 samples for
//! 16 pixels alone, a 2×2 tile of them 196 for 64), and each pixel is only summed at its own
//! candidates. The cost grows with the number of selected pixels (and cells touched), not with
//! the image area.
//! The warp is evaluated at absolute reference coordinates and window sums are added in a fixed
//! order, so a pixel's result does not depend on which other pixels are selected: refining a
//! subset gives exactly the results of refining every pixel, restricted to the subset.

mod error;
mod kernel;
mod lattice;
mod options;
mod polish;

pub use error::RefineError;
pub use options::RefineOptions;
pub use polish::{
    FillCandidate, PolishOptions, PolishOutput, fill_candidates, fill_depth, polish_sparse,
};

use kernel::{Cell, Counts, Member, PixelResult, Refiner, Scratch};

use rayon::prelude::*;
use retrofit_core::{BackboneView, Camera, Map2, Rigid3};

/// A full-resolution view: gray image, its camera at that resolution, its pose.
#[derive(Debug, Clone, Copy)]
pub struct RefineView<'a> {
    pub gray: &'a Map2<f32>,
    pub camera: &'a Camera,
    pub cam_from_world: &'a Rigid3,
}

/// The input of [`refine_sparse`].
#[derive(Debug, Clone)]
pub struct RefineInput<'a> {
    pub reference: RefineView<'a>,
    pub sources: Vec<RefineView<'a>>,
    /// The coarse prediction of the reference (its `depth` and `camera` at low resolution;
    /// depth along the same optical axis and in the same metric frame as `reference`).
    pub coarse: &'a BackboneView,
    /// The depth range the coarse planes span.
    pub depth_range: (f64, f64),
    /// The number of coarse planes (uniform in inverse depth over `depth_range`), ≥ 2.
    pub num_coarse_planes: usize,
    /// Full-resolution `(col, row)` pixels to refine (any order; sorted by row then col is
    /// fastest).
    pub selected: &'a [(u32, u32)],
}

/// One entry per selected pixel, in the order of `selected`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RefineOutput {
    /// Refined depth (NaN where no candidate could be matched).
    pub depth: Vec<f32>,
    /// Normalised entropy over the pixel's candidate set, in [0, 1].
    pub entropy: Vec<f32>,
    /// Peak probability.
    pub confidence: Vec<f32>,
    /// Aggregated cost (1 − ZNCC) at the best candidate (NaN where none).
    pub best_cost: Vec<f32>,
    /// Pixels that got the wide search (their local best cost was above the threshold).
    pub wide_searched: usize,
    /// Pixel-passes whose window was re-centred on a minimum at its end.
    pub recentred: usize,
    /// Low-resolution cells (tiles) touched.
    pub cells: usize,
    /// Pixels whose depth came from the slanted pass ([`RefineOptions::slanted`]).
    pub slanted: usize,
}

pub(crate) fn check_view(what: &str, v: &RefineView) -> Result<(), RefineError> {
    v.camera
        .validate()
        .map_err(|e| RefineError::InvalidInput(format!("{what}: {e}")))?;
    if v.gray.width() != v.camera.width as usize || v.gray.height() != v.camera.height as usize {
        return Err(RefineError::InvalidInput(format!(
            "{what}: image {}x{} does not match its camera {}x{}",
            v.gray.width(),
            v.gray.height(),
            v.camera.width,
            v.camera.height
        )));
    }
    Ok(())
}

/// Refines the coarse depth at the selected full-resolution pixels (see the crate docs).
/// Deterministic; parallel over low-resolution cells.
pub fn refine_sparse(
    input: &RefineInput,
    opts: &RefineOptions,
) -> Result<RefineOutput, RefineError> {
    opts.validate()?;
    let refiner = Refiner::new(input, opts)?;
    let coarse = &input.coarse.depth;
    if coarse.is_empty() {
        return Err(RefineError::InvalidInput(
            "the coarse depth map is empty".into(),
        ));
    }
    let (w, h) = (refiner.w, refiner.h);
    // group the selected pixels by low-res cell (same mapping as Map2::resize_nearest)
    let (lw, lh) = (coarse.width(), coarse.height());
    let cell_of = |c: u32, r: u32| {
        let x = (((f64::from(c) + 0.5) * lw as f64 / w as f64) as usize).min(lw - 1);
        let y = (((f64::from(r) + 0.5) * lh as f64 / h as f64) as usize).min(lh - 1);
        (x, y)
    };
    // ... in tiles of `tile_cells`² cells, which share the warps of the planes their cells have
    // in common (the results do not depend on the tiling): ordered by tile, cell, pixel
    let t = opts.tile_cells;
    let tile_of = |(x, y): Cell| (y / t, x / t);
    let mut order: Vec<((usize, usize), Cell, usize)> = input
        .selected
        .iter()
        .enumerate()
        .map(|(i, &(c, r))| {
            let (x, y) = cell_of(c, r);
            (tile_of((x, y)), (y, x), i)
        })
        .collect();
    order.sort_unstable();
    let mut groups: Vec<(Cell, Vec<Member>)> = Vec::new();
    for &(_, (y, x), i) in &order {
        let (c, r) = input.selected[i];
        let member = (i, (c as usize, r as usize));
        match groups.last_mut() {
            Some((k, m)) if *k == (x, y) => m.push(member),
            _ => groups.push(((x, y), vec![member])),
        }
    }
    let tiles: Vec<&[(Cell, Vec<Member>)]> = groups
        .chunk_by(|a, b| tile_of(a.0) == tile_of(b.0))
        .collect();
    let results: Vec<(Vec<(usize, PixelResult)>, Counts)> = tiles
        .par_iter()
        .map_init(Scratch::default, |sc, cells| refiner.tile(sc, cells))
        .collect();
    let n = input.selected.len();
    let mut out = RefineOutput {
        depth: vec![f32::NAN; n],
        entropy: vec![1.0; n],
        confidence: vec![0.0; n],
        best_cost: vec![f32::NAN; n],
        wide_searched: results.iter().map(|r| r.1.wide).sum(),
        recentred: results.iter().map(|r| r.1.recentred).sum(),
        cells: groups.len(),
        slanted: 0,
    };
    for (i, r) in results.into_iter().flat_map(|r| r.0) {
        out.depth[i] = r.depth;
        out.entropy[i] = r.entropy;
        out.confidence[i] = r.confidence;
        out.best_cost[i] = r.cost;
    }
    if opts.slanted {
        out.slanted = polish::slanted_pass(&refiner, &mut out.depth, &mut out.best_cost);
    }
    Ok(out)
}
