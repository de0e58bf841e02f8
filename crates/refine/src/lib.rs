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

mod polish;
pub use polish::{PolishOptions, PolishOutput, polish_sparse};

use rayon::prelude::*;
use retrofit_core::prob::{normalized_entropy, softmax_in_place};
use retrofit_core::{BackboneView, Camera, Map2, Rigid3};
use retrofit_stereo::{FrontoParallelWarp, zncc_from_sums};
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum RefineError {
    #[error("invalid refine options: {0}")]
    InvalidOptions(String),
    #[error("refine input: {0}")]
    InvalidInput(String),
    #[error("no source views to refine against")]
    NoSources,
    #[error("selected pixel ({col}, {row}) is outside the {width}x{height} reference image")]
    PixelOutOfBounds {
        col: u32,
        row: u32,
        width: usize,
        height: usize,
    },
}

/// Options of the sparse refiner.
#[derive(Debug, Clone, PartialEq)]
pub struct RefineOptions {
    /// Search ±`radius_steps` coarse plane steps around each coarse depth.
    pub radius_steps: usize,
    /// Candidate planes per coarse step (the lattice is `1 / sub_steps` of the coarse spacing),
    /// 1..=64.
    pub sub_steps: usize,
    /// Take candidate depths from the pixel's low-resolution cell and its neighbours within this
    /// many cells (1 = the 3×3 neighbourhood), 0..=4.
    pub neighbourhood: usize,
    /// The neighbours' depths are searched ±`neighbour_radius_steps` coarse steps (the cell's
    /// own depth ±`radius_steps`): they only have to bring the right surface in reach; the fine
    /// step and the re-centring do the rest. 0..=`radius_steps`.
    pub neighbour_radius_steps: usize,
    /// ZNCC window side at full resolution (odd, 3..=31).
    pub window: usize,
    /// Aggregate as the mean of the best `best_k` source costs, ≥ 1.
    pub best_k: usize,
    /// Pixels whose best local cost (1 − ZNCC) is above this (a genuinely poor local best) are
    /// searched over all coarse planes too; ≥ 2 disables the wide search.
    pub wide_search_threshold: f32,
    /// The wide search scores every `wide_stride`-th coarse plane, then searches
    /// ±`wide_stride` coarse steps (at least ±`radius_steps`) around the best, 1..=8.
    pub wide_stride: usize,
    /// ... and whose reference window is textured: its intensity standard deviation (grey
    /// levels in [0, 1]) is at least this. On weak texture ZNCC is noise everywhere, so a wider
    /// search finds no better match, only a different random one; ≥ 0.
    pub wide_search_min_std: f32,
    /// A well-matched best candidate at the end of its window gets its window re-centred on
    /// it at most this many times (the minimum may lie just outside), 0..=8.
    pub max_recentre: usize,
    /// Softmax temperature over `−cost`, > 0.
    pub temperature: f32,
    /// Coarse-to-fine search: the candidate windows are first evaluated every `coarse_stride`
    /// lattice steps (on the global grid of multiples of it, so that neighbouring windows share
    /// candidates), then each pixel searches the `coarse_stride − 1` steps on either side of
    /// its best. 1 evaluates every lattice step (exhaustive); 1..=`sub_steps`.
    pub coarse_stride: usize,
    /// Work tiles of `tile_cells × tile_cells` low-resolution cells: the cells of a tile that
    /// need the same candidate plane share one warped patch of it. Changes only the speed,
    /// never a result; 1..=8.
    pub tile_cells: usize,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            radius_steps: 2,
            sub_steps: 4,
            neighbourhood: 1,
            neighbour_radius_steps: 1,
            window: 7,
            best_k: 2,
            wide_search_threshold: 0.3,
            wide_search_min_std: 0.02,
            wide_stride: 2,
            max_recentre: 2,
            temperature: 0.05,
            coarse_stride: 2,
            tile_cells: 2,
        }
    }
}

impl RefineOptions {
    pub fn validate(&self) -> Result<(), RefineError> {
        let bad = |m: String| Err(RefineError::InvalidOptions(m));
        if !(1..=64).contains(&self.sub_steps) {
            return bad(format!("sub_steps = {} not in 1..=64", self.sub_steps));
        }
        if self.radius_steps > 64 {
            return bad(format!("radius_steps = {} > 64", self.radius_steps));
        }
        if self.neighbourhood > 4 {
            return bad(format!("neighbourhood = {} > 4", self.neighbourhood));
        }
        if self.neighbour_radius_steps > self.radius_steps {
            return bad(format!(
                "neighbour_radius_steps = {} > radius_steps = {}",
                self.neighbour_radius_steps, self.radius_steps
            ));
        }
        if !(1..=8).contains(&self.tile_cells) {
            return bad(format!("tile_cells = {} not in 1..=8", self.tile_cells));
        }
        if !(1..=8).contains(&self.wide_stride) {
            return bad(format!("wide_stride = {} not in 1..=8", self.wide_stride));
        }
        if self.window.is_multiple_of(2) || !(3..=31).contains(&self.window) {
            return bad(format!("window = {} must be odd in 3..=31", self.window));
        }
        if self.max_recentre > 8 {
            return bad(format!("max_recentre = {} > 8", self.max_recentre));
        }
        if self.best_k == 0 {
            return bad("best_k must be at least 1".into());
        }
        if self.wide_search_threshold.is_nan() || self.wide_search_threshold < 0.0 {
            return bad(format!(
                "wide_search_threshold = {} must be ≥ 0",
                self.wide_search_threshold
            ));
        }
        if !(self.wide_search_min_std.is_finite() && self.wide_search_min_std >= 0.0) {
            return bad(format!(
                "wide_search_min_std = {} must be finite and ≥ 0",
                self.wide_search_min_std
            ));
        }
        if !(1..=self.sub_steps).contains(&self.coarse_stride) {
            return bad(format!(
                "coarse_stride = {} not in 1..=sub_steps ({})",
                self.coarse_stride, self.sub_steps
            ));
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return bad(format!(
                "temperature = {} must be finite and > 0",
                self.temperature
            ));
        }
        Ok(())
    }
}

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
}

#[derive(Debug, Clone, Copy)]
struct PixelResult {
    depth: f32,
    entropy: f32,
    confidence: f32,
    cost: f32,
    /// The best candidate lies at the end of a candidate window (the cost may still fall
    /// outside it).
    at_window_end: bool,
    /// Lattice index of the best candidate.
    k: u32,
}

impl PixelResult {
    const INVALID: Self = Self {
        depth: f32::NAN,
        entropy: 1.0,
        confidence: 0.0,
        cost: f32::NAN,
        at_window_end: false,
        k: 0,
    };

    /// Whether `self` has a lower (valid) cost than `other`.
    fn better_than(&self, other: &Self) -> bool {
        self.cost.is_finite() && (other.cost.is_nan() || self.cost < other.cost)
    }
}

/// The inverse-depth lattice: `rho(k) = rho0 + k · step`, `k ∈ 0..len`.
#[derive(Debug, Clone, Copy)]
struct Lattice {
    rho0: f64,
    step: f64,
    len: usize,
    sub: usize,
}

impl Lattice {
    fn rho(&self, k: f64) -> f64 {
        self.rho0 + k * self.step
    }
    fn index_of_depth(&self, z: f64) -> Option<usize> {
        if !(z.is_finite() && z > 0.0) {
            return None;
        }
        let k = ((1.0 / z - self.rho0) / self.step).round();
        Some(k.clamp(0.0, (self.len - 1) as f64) as usize)
    }
    /// Sorted, de-duplicated `[k − r, k + r]` windows around `centres` `(k, r)`, clipped.
    fn windows(&self, centres: &[(usize, usize)]) -> Vec<u32> {
        let mut v: Vec<u32> = Vec::new();
        for &(k, r) in centres {
            let lo = k.saturating_sub(r);
            let hi = (k + r).min(self.len - 1);
            v.extend((lo..=hi).map(|x| x as u32));
        }
        v.sort_unstable();
        v.dedup();
        v
    }
    /// Sorted, de-duplicated multiples of `stride` covering each `[k − r, k + r]` of `centres`
    /// `(k, r)` (the nearest multiples outside it included), clipped to the lattice.
    fn grid_windows(&self, centres: &[(usize, usize)], stride: usize) -> Vec<u32> {
        let last = self.len - 1;
        let mut v: Vec<u32> = Vec::new();
        for &(k, r) in centres {
            let lo = k.saturating_sub(r) / stride * stride;
            let hi = (k + r).div_ceil(stride) * stride;
            v.extend((lo..=hi).step_by(stride).map(|x| x.min(last) as u32));
        }
        v.sort_unstable();
        v.dedup();
        v
    }
    /// Every `stride`-th coarse plane.
    fn coarse(&self, stride: usize) -> Vec<u32> {
        (0..self.len)
            .step_by(self.sub * stride)
            .map(|x| x as u32)
            .collect()
    }
}

/// A low-resolution cell `(col, row)`.
type Cell = (usize, usize);
/// A selected pixel: its index in `selected` and its full-resolution `(col, row)`.
type Member = (usize, (usize, usize));

/// Most source views the kernel aggregates per pixel without allocating.
const MAX_STACK_SOURCES: usize = 16;

struct Refiner<'a> {
    input: &'a RefineInput<'a>,
    opts: &'a RefineOptions,
    warps: Vec<FrontoParallelWarp>,
    lattice: Lattice,
    half: usize,
    w: usize,
    h: usize,
}

/// Ref-side window statistics of one pixel.
#[derive(Debug, Clone, Copy)]
struct RefStats {
    n: f32,
    sum: f32,
    sum_sq: f32,
}

impl RefStats {
    /// The window's intensity variance.
    fn variance(&self) -> f32 {
        let m = self.sum / self.n;
        (self.sum_sq / self.n - m * m).max(0.0)
    }
}

/// Per-thread working memory of the kernel, reused across cells (no per-pixel allocation).
#[derive(Default)]
struct Scratch {
    /// Reference patch (0 outside the image).
    a: Vec<f32>,
    /// Warped source patch and its validity (0 / 1); 0 outside the reference image.
    val: Vec<f32>,
    valid: Vec<f32>,
    /// Horizontal window sums (b, b², a·b, valid).
    hs: Vec<[f32; 4]>,
    /// Per-pixel source costs of the current candidate, `[pixel][source]`.
    src: Vec<f32>,
    /// Aggregated costs `[pixel][candidate]`.
    costs: Vec<f32>,
    /// Softmax buffer.
    q: Vec<f32>,
    /// One pixel's merged candidates and costs of the coarse-to-fine search.
    merged_cands: Vec<u32>,
    merged_costs: Vec<f32>,
}

/// Counters of one refinement.
#[derive(Debug, Clone, Copy, Default)]
struct Counts {
    wide: usize,
    recentred: usize,
}

impl Refiner<'_> {
    fn ref_stats(&self, col: usize, row: usize) -> RefStats {
        let g = self.input.reference.gray;
        let (c0, c1) = (
            col.saturating_sub(self.half),
            (col + self.half + 1).min(self.w),
        );
        let (r0, r1) = (
            row.saturating_sub(self.half),
            (row + self.half + 1).min(self.h),
        );
        let (mut s, mut ss) = (0.0f32, 0.0f32);
        for r in r0..r1 {
            for &v in &g.row(r)[c0..c1] {
                s += v;
                ss += v * v;
            }
        }
        RefStats {
            n: ((c1 - c0) * (r1 - r0)) as f32,
            sum: s,
            sum_sq: ss,
        }
    }

    /// Aggregated costs `sc.costs[pixel · |cands| + candidate]` of `pixels` (full-res
    /// (col, row)) over the lattice indices `cands`, sharing one warped patch (the pixels'
    /// bounding box grown by half a window) per candidate and source.
    ///
    /// A pixel's cost depends only on the pixel, the candidate and the sources, not on the other
    /// pixels of the tile: the warp is evaluated at absolute coordinates and the window sums
    /// are added in the same order whatever the tile, so refining a subset gives bit-identical
    /// results to refining everything.
    #[allow(clippy::needless_range_loop)]
    fn costs(
        &self,
        sc: &mut Scratch,
        pixels: &[(usize, usize)],
        stats: &[RefStats],
        cands: &[u32],
    ) {
        let half = self.half;
        let win = 2 * half + 1;
        let ns = self.warps.len();
        let np = pixels.len();
        let nc = cands.len();
        sc.costs.clear();
        sc.costs.resize(np * nc, f32::NAN);
        if np == 0 || nc == 0 {
            return;
        }
        let cmin = pixels.iter().map(|p| p.0).min().unwrap_or(0);
        let cmax = pixels.iter().map(|p| p.0).max().unwrap_or(0);
        let rmin = pixels.iter().map(|p| p.1).min().unwrap_or(0);
        let rmax = pixels.iter().map(|p| p.1).max().unwrap_or(0);
        let bw = cmax - cmin + 1; // output columns of the horizontal sums
        let pw = bw + 2 * half;
        let ph = rmax - rmin + 1 + 2 * half;
        let c0 = cmin as isize - half as isize;
        let r0 = rmin as isize - half as isize;
        // the part of the patch inside the reference image, in patch coordinates
        let j0 = (-c0).max(0) as usize;
        let j1 = ((self.w as isize - c0).min(pw as isize)).max(0) as usize;
        let i0 = (-r0).max(0) as usize;
        let i1 = ((self.h as isize - r0).min(ph as isize)).max(0) as usize;
        let g = self.input.reference.gray;
        sc.a.clear();
        sc.a.resize(pw * ph, 0.0);
        for i in i0..i1 {
            let r = (r0 + i as isize) as usize;
            let grow = g.row(r);
            for j in j0..j1 {
                sc.a[i * pw + j] = grow[(c0 + j as isize) as usize];
            }
        }
        // outside the reference image val / valid stay 0 for every candidate
        sc.val.clear();
        sc.val.resize(pw * ph, 0.0);
        sc.valid.clear();
        sc.valid.resize(pw * ph, 0.0);
        // a full grid of horizontal sums pays off when the tile is dense; otherwise each pixel
        // sums its own rows (the same additions in the same order)
        let grid = ph * bw <= np * win;
        if grid {
            sc.hs.clear();
            sc.hs.resize(bw * ph, [0.0; 4]);
        }
        sc.src.clear();
        sc.src.resize(np * ns, f32::NAN);
        let mut per_src = [0.0f32; MAX_STACK_SOURCES];
        let mut per_src_heap = if ns > MAX_STACK_SOURCES {
            vec![0.0f32; ns]
        } else {
            Vec::new()
        };
        for (ci, &k) in cands.iter().enumerate() {
            let rho = self.lattice.rho(f64::from(k));
            for (si, warp) in self.warps.iter().enumerate() {
                let all_valid = warp_patch(
                    warp,
                    self.input.sources[si].gray,
                    rho,
                    (c0, r0),
                    pw,
                    (i0, i1),
                    (j0, j1),
                    &mut sc.val,
                    &mut sc.valid,
                );
                let (a, val, valid) = (&sc.a, &sc.val, &sc.valid);
                // horizontal window sum of row `i` at output column `j` (patch column j .. j+win)
                let hsum = |i: usize, j: usize| {
                    let mut acc = [0.0f32; 4];
                    let x0 = i * pw + j;
                    for t in 0..win {
                        let x = x0 + t;
                        let b = val[x];
                        acc[0] += b;
                        acc[1] += b * b;
                        acc[2] += a[x] * b;
                        acc[3] += valid[x];
                    }
                    acc
                };
                if grid {
                    for i in 0..ph {
                        for j in 0..bw {
                            sc.hs[i * bw + j] = hsum(i, j);
                        }
                    }
                }
                for (pi, (&(col, row), st)) in pixels.iter().zip(stats).enumerate() {
                    let (j, iy) = (col - cmin, row - rmin);
                    let mut acc = [0.0f32; 4];
                    for t in 0..win {
                        let s = if grid {
                            sc.hs[(iy + t) * bw + j]
                        } else {
                            hsum(iy + t, j)
                        };
                        acc[0] += s[0];
                        acc[1] += s[1];
                        acc[2] += s[2];
                        acc[3] += s[3];
                    }
                    sc.src[pi * ns + si] = if all_valid || acc[3] + 0.5 >= st.n {
                        1.0 - zncc_from_sums(st.n, st.sum, st.sum_sq, acc[0], acc[1], acc[2])
                    } else {
                        f32::NAN
                    };
                }
            }
            for pi in 0..np {
                let buf: &mut [f32] = if ns > MAX_STACK_SOURCES {
                    &mut per_src_heap
                } else {
                    &mut per_src[..ns]
                };
                buf.copy_from_slice(&sc.src[pi * ns..(pi + 1) * ns]);
                sc.costs[pi * nc + ci] = mean_best_k(buf, self.opts.best_k);
            }
        }
    }

    /// The per-pixel result from its costs over `cands` (sorted lattice indices).
    fn decide(&self, q: &mut Vec<f32>, costs: &[f32], cands: &[u32]) -> PixelResult {
        let mut best = usize::MAX;
        let mut best_c = f32::INFINITY;
        for (i, &c) in costs.iter().enumerate() {
            if c < best_c {
                best_c = c;
                best = i;
            }
        }
        if best == usize::MAX {
            return PixelResult::INVALID;
        }
        let k = cands[best];
        let mut off = 0.0f32;
        if best > 0
            && best + 1 < cands.len()
            && cands[best - 1] + 1 == k
            && cands[best + 1] == k + 1
        {
            off = parabola_offset(costs[best - 1], best_c, costs[best + 1]);
        }
        q.clear();
        q.extend(costs.iter().map(|c| -c));
        softmax_in_place(q, self.opts.temperature);
        let rho = self.lattice.rho(f64::from(k) + f64::from(off));
        let has = |x: u32| cands.binary_search(&x).is_ok();
        let at_window_end =
            (k > 0 && !has(k - 1)) || ((k as usize) + 1 < self.lattice.len && !has(k + 1));
        PixelResult {
            depth: (1.0 / rho) as f32,
            entropy: normalized_entropy(q),
            confidence: q[best],
            cost: best_c,
            at_window_end,
            k,
        }
    }

    /// The aggregated cost of every pixel at every candidate of its own list, aligned with
    /// `lists.cands`.
    ///
    /// The candidates needed by the same pixels go through one [`Self::costs`] call: per
    /// candidate and source one warped patch over those pixels' box. So the cells of a tile
    /// that need the same plane warp it once, and a pixel is only summed at its own
    /// candidates. A pixel's costs do not depend on the other pixels (see [`Self::costs`]).
    fn costs_lists(
        &self,
        sc: &mut Scratch,
        pixels: &[(usize, usize)],
        stats: &[RefStats],
        lists: &Lists,
    ) -> Vec<f32> {
        let mut out = vec![f32::NAN; lists.cands.len()];
        // (candidate, pixel, slot in `out`), by candidate then pixel: a counting sort over the
        // lattice, filled in pixel order
        let mut start = vec![0u32; self.lattice.len + 1];
        for &k in &lists.cands {
            start[k as usize + 1] += 1;
        }
        for k in 0..self.lattice.len {
            start[k + 1] += start[k];
        }
        let mut entries = vec![(0u32, 0u32, 0u32); lists.cands.len()];
        for p in 0..lists.len() {
            for slot in lists.range(p) {
                let k = lists.cands[slot];
                let at = &mut start[k as usize];
                entries[*at as usize] = (k, p as u32, slot as u32);
                *at += 1;
            }
        }
        // one run of entries per candidate, ordered by its pixel set (then candidate)
        let mut runs: Vec<std::ops::Range<usize>> = Vec::new();
        for (i, e) in entries.iter().enumerate() {
            match runs.last_mut() {
                Some(r) if entries[r.start].0 == e.0 => r.end = i + 1,
                _ => runs.push(i..i + 1),
            }
        }
        let pixel_set = |r: &std::ops::Range<usize>| entries[r.clone()].iter().map(|e| e.1);
        runs.sort_by(|a, b| {
            pixel_set(a)
                .cmp(pixel_set(b))
                .then(entries[a.start].0.cmp(&entries[b.start].0))
        });
        let (mut gp, mut gs, mut ks) = (Vec::new(), Vec::new(), Vec::new());
        let mut g0 = 0;
        while g0 < runs.len() {
            let mut g1 = g0 + 1;
            while g1 < runs.len() && pixel_set(&runs[g1]).eq(pixel_set(&runs[g0])) {
                g1 += 1;
            }
            gp.clear();
            gs.clear();
            ks.clear();
            for p in pixel_set(&runs[g0]) {
                gp.push(pixels[p as usize]);
                gs.push(stats[p as usize]);
            }
            ks.extend(runs[g0..g1].iter().map(|r| entries[r.start].0));
            self.costs(sc, &gp, &gs, &ks);
            let nk = ks.len();
            for (ki, r) in runs[g0..g1].iter().enumerate() {
                for (pi, e) in entries[r.clone()].iter().enumerate() {
                    out[e.2 as usize] = sc.costs[pi * nk + ki];
                }
            }
            g0 = g1;
        }
        out
    }

    /// Decides every pixel over its own list and costs.
    fn decide_lists(&self, sc: &mut Scratch, lists: &Lists, costs: &[f32]) -> Vec<PixelResult> {
        let mut q = std::mem::take(&mut sc.q);
        let out = (0..lists.len())
            .map(|p| self.decide(&mut q, &costs[lists.range(p)], lists.get(p)))
            .collect();
        sc.q = q;
        out
    }

    /// Searches each pixel `pixels[i]` over its own window `windows[i] = [lo, hi]` of lattice
    /// indices and returns the per-pixel results (each as if the pixel had been searched
    /// alone).
    fn search_windows(
        &self,
        sc: &mut Scratch,
        pixels: &[(usize, usize)],
        stats: &[RefStats],
        windows: &[(u32, u32)],
    ) -> Vec<PixelResult> {
        let mut lists = Lists::default();
        for &(lo, hi) in windows {
            lists.push(lo..=hi);
        }
        let costs = self.costs_lists(sc, pixels, stats, &lists);
        self.decide_lists(sc, &lists, &costs)
    }

    /// The coarse-to-fine local search: each pixel's grid candidates (`grids[cell_of[i]]`,
    /// every `coarse_stride` steps over its cell's centre windows, shared by the cell), then
    /// the steps between its best and the next grid candidates. Each pixel decides over the
    /// union of the two (sorted), so its result depends only on the pixel and its cell's
    /// centres.
    fn coarse_to_fine(
        &self,
        sc: &mut Scratch,
        pixels: &[(usize, usize)],
        stats: &[RefStats],
        grids: &[Vec<u32>],
        cell_of: &[usize],
        results: &mut [PixelResult],
    ) {
        let stride = self.opts.coarse_stride;
        let mut l1 = Lists::default();
        for &c in cell_of {
            l1.push(grids[c].iter().copied());
        }
        let c1 = self.costs_lists(sc, pixels, stats, &l1);
        // each pixel's best grid candidate and its fine steps (the grid points excluded)
        let mut l2 = Lists::default();
        let mut has_best = Vec::with_capacity(pixels.len());
        for (p, &c) in cell_of.iter().enumerate() {
            let (grid, row) = (&grids[c], &c1[l1.range(p)]);
            let mut best = None;
            for (i, &cost) in row.iter().enumerate() {
                if cost.is_finite() && best.is_none_or(|(_, b)| cost < b) {
                    best = Some((i, cost));
                }
            }
            has_best.push(best.is_some());
            match best {
                Some((i, _)) => {
                    let (lo, hi) = self.window_around(grid[i], stride - 1);
                    l2.push((lo..=hi).filter(|k| grid.binary_search(k).is_err()));
                }
                None => l2.push(std::iter::empty()),
            }
        }
        let c2 = self.costs_lists(sc, pixels, stats, &l2);
        let mut q = std::mem::take(&mut sc.q);
        let (mut mk, mut mc) = (
            std::mem::take(&mut sc.merged_cands),
            std::mem::take(&mut sc.merged_costs),
        );
        for (p, res) in results.iter_mut().enumerate() {
            if !has_best[p] {
                continue;
            }
            // merge the grid and the pixel's fine steps (both sorted, disjoint) by index
            let (gk, gc) = (l1.get(p), &c1[l1.range(p)]);
            let (fk, fc) = (l2.get(p), &c2[l2.range(p)]);
            mk.clear();
            mc.clear();
            let (mut i, mut j) = (0, 0);
            while i < gk.len() || j < fk.len() {
                if j == fk.len() || (i < gk.len() && gk[i] < fk[j]) {
                    mk.push(gk[i]);
                    mc.push(gc[i]);
                    i += 1;
                } else {
                    mk.push(fk[j]);
                    mc.push(fc[j]);
                    j += 1;
                }
            }
            *res = self.decide(&mut q, &mc, &mk);
        }
        sc.q = q;
        sc.merged_cands = mk;
        sc.merged_costs = mc;
    }

    /// The window `k ± r`, clipped to the lattice.
    fn window_around(&self, k: u32, r: usize) -> (u32, u32) {
        let lo = (k as usize).saturating_sub(r);
        let hi = (k as usize + r).min(self.lattice.len - 1);
        (lo as u32, hi as u32)
    }

    /// `(lattice index, search radius)` of the cell's own coarse depth and its neighbours'.
    fn centres(&self, cell: Cell) -> Vec<(usize, usize)> {
        let opts = self.opts;
        let coarse = &self.input.coarse.depth;
        let (lw, lh) = (coarse.width(), coarse.height());
        let nb = opts.neighbourhood;
        let radius = opts.radius_steps * opts.sub_steps;
        let neighbour_radius = opts.neighbour_radius_steps * opts.sub_steps;
        let mut centres = Vec::new();
        for y in cell.1.saturating_sub(nb)..(cell.1 + nb + 1).min(lh) {
            for x in cell.0.saturating_sub(nb)..(cell.0 + nb + 1).min(lw) {
                if let Some(k) = self.lattice.index_of_depth(f64::from(*coarse.get(x, y))) {
                    let own = (x, y) == cell;
                    centres.push((k, if own { radius } else { neighbour_radius }));
                }
            }
        }
        centres
    }

    /// Refines the selected pixels of one tile of low-res cells (each cell with its members
    /// `(original index, (col, row))`). A pixel's result depends only on the pixel and its
    /// own cell; the tile only shares work between its cells.
    fn tile(
        &self,
        sc: &mut Scratch,
        cells: &[(Cell, Vec<Member>)],
    ) -> (Vec<(usize, PixelResult)>, Counts) {
        let opts = self.opts;
        let mut counts = Counts::default();
        let radius = opts.radius_steps * opts.sub_steps;
        let stride = opts.coarse_stride;
        let centres: Vec<Vec<(usize, usize)>> =
            cells.iter().map(|(c, _)| self.centres(*c)).collect();
        let members = cells.iter().flat_map(|(_, m)| m);
        let pixels: Vec<(usize, usize)> = members.clone().map(|m| m.1).collect();
        let cell_of: Vec<usize> = cells
            .iter()
            .enumerate()
            .flat_map(|(c, (_, m))| std::iter::repeat_n(c, m.len()))
            .collect();
        let stats: Vec<RefStats> = pixels.iter().map(|&(c, r)| self.ref_stats(c, r)).collect();
        let mut results = vec![PixelResult::INVALID; pixels.len()];
        if stride > 1 {
            let grids: Vec<Vec<u32>> = centres
                .iter()
                .map(|c| self.lattice.grid_windows(c, stride))
                .collect();
            self.coarse_to_fine(sc, &pixels, &stats, &grids, &cell_of, &mut results);
        } else {
            let windows: Vec<Vec<u32>> = centres.iter().map(|c| self.lattice.windows(c)).collect();
            let mut lists = Lists::default();
            for &c in &cell_of {
                lists.push(windows[c].iter().copied());
            }
            let costs = self.costs_lists(sc, &pixels, &stats, &lists);
            // a cell without centres has empty lists: its pixels stay invalid
            results = self.decide_lists(sc, &lists, &costs);
        }
        // a well-matched minimum at the end of its window: re-centre the window on it (the
        // minimum may lie just outside), at most `max_recentre` times
        for _ in 0..opts.max_recentre {
            let idx: Vec<usize> = (0..pixels.len())
                .filter(|&i| {
                    let r = &results[i];
                    r.at_window_end && r.cost.is_finite() && r.cost <= opts.wide_search_threshold
                })
                .collect();
            if idx.is_empty() {
                break;
            }
            counts.recentred += idx.len();
            let px: Vec<(usize, usize)> = idx.iter().map(|&i| pixels[i]).collect();
            let st: Vec<RefStats> = idx.iter().map(|&i| stats[i]).collect();
            let wins: Vec<(u32, u32)> = idx
                .iter()
                .map(|&i| self.window_around(results[i].k, radius))
                .collect();
            let rs = self.search_windows(sc, &px, &st, &wins);
            for (&i, r) in idx.iter().zip(rs) {
                if r.better_than(&results[i]) {
                    results[i] = r;
                } else {
                    // the window end is a genuine (boundary) minimum: stop walking
                    results[i].at_window_end = false;
                }
            }
        }
        // wide search for the pixels whose local best is genuinely poor (or that have none:
        // their cell had no usable coarse depth)
        let min_var = opts.wide_search_min_std * opts.wide_search_min_std;
        let poor: Vec<usize> = (0..pixels.len())
            .filter(|&i| {
                (opts.wide_search_threshold < 2.0 || centres[cell_of[i]].is_empty())
                    && (results[i].cost.is_nan() || results[i].cost > opts.wide_search_threshold)
                    && stats[i].variance() >= min_var
            })
            .collect();
        if !poor.is_empty() {
            counts.wide += poor.len();
            let px: Vec<(usize, usize)> = poor.iter().map(|&i| pixels[i]).collect();
            let st: Vec<RefStats> = poor.iter().map(|&i| stats[i]).collect();
            // every poor pixel needs the same planes: one kernel call for all of them
            let coarse_set = self.lattice.coarse(opts.wide_stride);
            self.costs(sc, &px, &st, &coarse_set);
            let nc = coarse_set.len();
            // each poor pixel's best coarse plane, then a local search around it
            let mut wins = Vec::with_capacity(px.len());
            let mut which = Vec::with_capacity(px.len());
            for (pi, &i) in poor.iter().enumerate() {
                let c = &sc.costs[pi * nc..(pi + 1) * nc];
                if let Some((bi, _)) = c
                    .iter()
                    .enumerate()
                    .filter(|x| x.1.is_finite())
                    .min_by(|x, y| x.1.total_cmp(y.1))
                {
                    let r = (opts.sub_steps * opts.wide_stride).max(radius);
                    wins.push(self.window_around(coarse_set[bi], r));
                    which.push((pi, i));
                }
            }
            if !wins.is_empty() {
                let px2: Vec<(usize, usize)> = which.iter().map(|&(pi, _)| px[pi]).collect();
                let st2: Vec<RefStats> = which.iter().map(|&(pi, _)| st[pi]).collect();
                let rs = self.search_windows(sc, &px2, &st2, &wins);
                for (&(_, i), r) in which.iter().zip(rs) {
                    if r.better_than(&results[i]) {
                        results[i] = r;
                    }
                }
            }
        }
        (members.map(|m| m.0).zip(results).collect(), counts)
    }
}

/// Per-pixel candidate lists: pixel `p`'s sorted lattice indices are
/// `cands[off[p]..off[p + 1]]`.
#[derive(Debug, Clone)]
struct Lists {
    off: Vec<usize>,
    cands: Vec<u32>,
}

impl Default for Lists {
    fn default() -> Self {
        Self {
            off: vec![0],
            cands: Vec::new(),
        }
    }
}

impl Lists {
    /// Appends the next pixel's list (sorted).
    fn push(&mut self, cands: impl IntoIterator<Item = u32>) {
        self.cands.extend(cands);
        self.off.push(self.cands.len());
    }
    fn len(&self) -> usize {
        self.off.len() - 1
    }
    fn range(&self, p: usize) -> std::ops::Range<usize> {
        self.off[p]..self.off[p + 1]
    }
    fn get(&self, p: usize) -> &[u32] {
        &self.cands[self.range(p)]
    }
}

/// Warps the inside part (`rows` × `cols`, patch coordinates) of the patch whose top-left
/// pixel is `origin` (reference pixel indices) at inverse depth `rho` into `val` / `valid`
/// (row stride `pw`). The map is evaluated at absolute reference coordinates, so a pixel's
/// sample does not depend on the patch. Returns true when every warped pixel is valid (the
/// corners map well inside the source, so by convexity every pixel does).
#[allow(clippy::too_many_arguments)]
#[inline]
fn warp_patch(
    warp: &FrontoParallelWarp,
    src: &Map2<f32>,
    rho: f64,
    origin: (isize, isize),
    pw: usize,
    rows: (usize, usize),
    cols: (usize, usize),
    val: &mut [f32],
    valid: &mut [f32],
) -> bool {
    let (sw, sh) = (src.width(), src.height());
    let (i0, i1) = rows;
    let (j0, j1) = cols;
    if i0 >= i1 || j0 >= j1 {
        return true;
    }
    if sw < 2 || sh < 2 {
        for i in i0..i1 {
            val[i * pw + j0..i * pw + j1].fill(0.0);
            valid[i * pw + j0..i * pw + j1].fill(0.0);
        }
        return false;
    }
    let data = src.as_slice();
    let a = &warp.a;
    let (wf, hf) = (sw as f32, sh as f32);
    let (xmax, ymax) = ((sw - 1) as f32, (sh - 1) as f32);
    let (s0, s1, s2) = (a[0][0] as f32, a[1][0] as f32, a[2][0] as f32);
    // per row: the map at absolute column 0 (continuous x = 0.5), in f64, then f32 steps
    let row_base = |r: isize| {
        let y = r as f64 + 0.5;
        let b = |k: usize| (a[k][0] * 0.5 + a[k][1] * y + a[k][2] + rho * warp.b[k]) as f32;
        (b(0), b(1), b(2))
    };
    let at = |base: (f32, f32, f32), c: f32| {
        let h2 = base.2 + c * s2;
        let inv = 1.0 / h2;
        (h2, (base.0 + c * s0) * inv, (base.1 + c * s1) * inv)
    };
    // corner test with a one-pixel margin (f32 rounding cannot cross it)
    let (cl, cr) = (
        (origin.0 + j0 as isize) as f32,
        (origin.0 + j1 as isize - 1) as f32,
    );
    let mut all = true;
    for r in [origin.1 + i0 as isize, origin.1 + i1 as isize - 1] {
        let base = row_base(r);
        for c in [cl, cr] {
            let (h2, u, w) = at(base, c);
            all &= h2 > 1e-6 && u >= 1.0 && w >= 1.0 && u <= wf - 1.0 && w <= hf - 1.0;
        }
    }
    for i in i0..i1 {
        let base = row_base(origin.1 + i as isize);
        let vrow = &mut val[i * pw + j0..i * pw + j1];
        let mrow = &mut valid[i * pw + j0..i * pw + j1];
        let cstart = (origin.0 + j0 as isize) as f32;
        if all {
            // every sample maps at least a pixel inside the source (corner test): the clamps of
            // the general path below are no-ops, so this gives the same bits
            for (j, (v, m)) in vrow.iter_mut().zip(mrow.iter_mut()).enumerate() {
                let (_, u, w) = at(base, cstart + j as f32);
                let (sx, sy) = (u - 0.5, w - 0.5);
                let (x0, y0) = (sx as usize, sy as usize);
                let (fx, fy) = (sx - x0 as f32, sy - y0 as f32);
                let r0 = y0 * sw + x0;
                let r1 = r0 + sw;
                let top = data[r0] + fx * (data[r0 + 1] - data[r0]);
                let bot = data[r1] + fx * (data[r1 + 1] - data[r1]);
                *v = top + fy * (bot - top);
                *m = 1.0;
            }
            continue;
        }
        for (j, (v, m)) in vrow.iter_mut().zip(mrow.iter_mut()).enumerate() {
            let (h2, u, w) = at(base, cstart + j as f32);
            let inside = h2 > 0.0 && u >= 0.0 && w >= 0.0 && u <= wf && w <= hf;
            if inside {
                let sx = (u - 0.5).clamp(0.0, xmax);
                let sy = (w - 0.5).clamp(0.0, ymax);
                *v = bilinear(data, sw, sh, sx, sy);
                *m = 1.0;
            } else {
                *v = 0.0;
                *m = 0.0;
            }
        }
    }
    all
}

/// Bilinear interpolation at array coordinates clamped to `[0, w − 1] × [0, h − 1]`, w, h ≥ 2.
#[inline]
fn bilinear(data: &[f32], w: usize, h: usize, sx: f32, sy: f32) -> f32 {
    let x0 = (sx as usize).min(w - 2);
    let y0 = (sy as usize).min(h - 2);
    let fx = (sx - x0 as f32).clamp(0.0, 1.0);
    let fy = (sy - y0 as f32).clamp(0.0, 1.0);
    let r0 = y0 * w + x0;
    let r1 = r0 + w;
    let top = data[r0] + fx * (data[r0 + 1] - data[r0]);
    let bot = data[r1] + fx * (data[r1 + 1] - data[r1]);
    top + fy * (bot - top)
}

/// Mean of the `k` smallest finite values of `v` (fewer if fewer are finite), summed in
/// ascending order; NaN if none. Reorders `v`.
fn mean_best_k(v: &mut [f32], k: usize) -> f32 {
    let mut n = 0;
    for i in 0..v.len() {
        let x = v[i];
        if x.is_finite() {
            // insertion into the sorted prefix v[..n]
            let mut j = n;
            while j > 0 && v[j - 1] > x {
                v[j] = v[j - 1];
                j -= 1;
            }
            v[j] = x;
            n += 1;
        }
    }
    if n == 0 {
        return f32::NAN;
    }
    let k = k.min(n);
    v[..k].iter().sum::<f32>() / k as f32
}

fn parabola_offset(cm: f32, c0: f32, cp: f32) -> f32 {
    if !(cm.is_finite() && cp.is_finite()) {
        return 0.0;
    }
    let den = cm - 2.0 * c0 + cp;
    if den <= 1e-9 {
        return 0.0;
    }
    (0.5 * (cm - cp) / den).clamp(-0.5, 0.5)
}

fn check_view(what: &str, v: &RefineView) -> Result<(), RefineError> {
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
    if input.sources.is_empty() {
        return Err(RefineError::NoSources);
    }
    check_view("reference", &input.reference)?;
    for (i, s) in input.sources.iter().enumerate() {
        check_view(&format!("source {i}"), s)?;
    }
    let (near, far) = input.depth_range;
    if !(near.is_finite() && far.is_finite() && near > 0.0 && far > near) {
        return Err(RefineError::InvalidInput(format!(
            "depth range ({near}, {far}) is invalid"
        )));
    }
    if input.num_coarse_planes < 2 {
        return Err(RefineError::InvalidInput(format!(
            "num_coarse_planes = {} must be at least 2",
            input.num_coarse_planes
        )));
    }
    let coarse = &input.coarse.depth;
    if coarse.is_empty() {
        return Err(RefineError::InvalidInput(
            "the coarse depth map is empty".into(),
        ));
    }
    let (w, h) = (input.reference.gray.width(), input.reference.gray.height());
    for &(c, r) in input.selected {
        if c as usize >= w || r as usize >= h {
            return Err(RefineError::PixelOutOfBounds {
                col: c,
                row: r,
                width: w,
                height: h,
            });
        }
    }
    let sub = opts.sub_steps;
    let len = (input.num_coarse_planes - 1) * sub + 1;
    let (rho0, rho1) = (1.0 / near, 1.0 / far);
    let lattice = Lattice {
        rho0,
        step: (rho1 - rho0) / (len - 1) as f64,
        len,
        sub,
    };
    let warps = input
        .sources
        .iter()
        .map(|s| {
            FrontoParallelWarp::new(
                input.reference.camera,
                input.reference.cam_from_world,
                s.camera,
                s.cam_from_world,
            )
        })
        .collect();
    let refiner = Refiner {
        input,
        opts,
        warps,
        lattice,
        half: opts.window / 2,
        w,
        h,
    };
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
    };
    for (i, r) in results.into_iter().flat_map(|r| r.0) {
        out.depth[i] = r.depth;
        out.entropy[i] = r.entropy;
        out.confidence[i] = r.confidence;
        out.best_cost[i] = r.cost;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lattice_windows_and_indices() {
        let l = Lattice {
            rho0: 0.5,
            step: -0.01,
            len: 41,
            sub: 4,
        };
        assert_eq!(l.index_of_depth(1.0 / 0.4), Some(10));
        assert_eq!(l.index_of_depth(100.0), Some(40));
        assert_eq!(l.index_of_depth(f64::NAN), None);
        assert_eq!(l.windows(&[(1, 2), (3, 2)]), vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(l.windows(&[(40, 1)]), vec![39, 40]);
        // a radius per centre
        assert_eq!(
            l.windows(&[(10, 2), (20, 1)]),
            vec![8, 9, 10, 11, 12, 19, 20, 21]
        );
        assert_eq!(
            l.grid_windows(&[(10, 2), (20, 1)], 2),
            vec![8, 10, 12, 18, 20, 22]
        );
        assert_eq!(l.coarse(1).len(), 11);
        assert_eq!(l.coarse(2), vec![0, 8, 16, 24, 32, 40]);
    }

    #[test]
    fn options_validation() {
        assert!(RefineOptions::default().validate().is_ok());
        for o in [
            RefineOptions {
                window: 4,
                ..Default::default()
            },
            RefineOptions {
                sub_steps: 0,
                ..Default::default()
            },
            RefineOptions {
                neighbour_radius_steps: 3,
                ..Default::default()
            },
            RefineOptions {
                wide_stride: 0,
                ..Default::default()
            },
            RefineOptions {
                tile_cells: 0,
                ..Default::default()
            },
            RefineOptions {
                tile_cells: 9,
                ..Default::default()
            },
            RefineOptions {
                best_k: 0,
                ..Default::default()
            },
            RefineOptions {
                temperature: f32::NAN,
                ..Default::default()
            },
            RefineOptions {
                wide_search_threshold: f32::NAN,
                ..Default::default()
            },
        ] {
            assert!(o.validate().is_err(), "{o:?}");
        }
    }
}
