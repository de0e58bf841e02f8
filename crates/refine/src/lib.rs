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
//!   the coarse depth of its low-resolution cell **and** of the cell's neighbours within
//!   `neighbourhood` cells (so a pixel whose cell was fattened across a depth edge still sees
//!   the other side's depth);
//! - if the best local cost is still above `wide_search_threshold`, the best candidate is at
//!   the end of its window (the cost still falls outside it), or there is no valid candidate,
//!   the pixel is searched again over all coarse planes and then locally around the
//!   best of those, and the better of the two results is kept (fixes gross mismatches).
//!
//! Per pixel: depth from the best candidate with a parabolic fit (when both lattice neighbours
//! are candidates), confidence = peak probability and entropy = normalised entropy of the
//! softmax of `−cost / T` over the candidate set (`H / log |C|`), best cost.
//!
//! **Tiled kernel.** All selected pixels of one low-resolution cell share the same candidate set,
//! so per candidate plane and source view the cell's selected pixels share one warped patch (the
//! bounding box of those pixels grown by half a window) and separable box sums over it. The cost
//! grows with the number of selected pixels (and cells touched), not with the image area.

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
    /// ZNCC window side at full resolution (odd, 3..=31).
    pub window: usize,
    /// Aggregate as the mean of the best `best_k` source costs, ≥ 1.
    pub best_k: usize,
    /// Pixels whose best local cost (1 − ZNCC) is above this, or whose best candidate is at the
    /// end of its candidate window, are searched over all coarse planes too; ≥ 2 disables the
    /// wide search.
    pub wide_search_threshold: f32,
    /// Softmax temperature over `−cost`, > 0.
    pub temperature: f32,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            radius_steps: 2,
            sub_steps: 4,
            neighbourhood: 1,
            window: 7,
            best_k: 2,
            wide_search_threshold: 0.3,
            temperature: 0.05,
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
        if self.window.is_multiple_of(2) || !(3..=31).contains(&self.window) {
            return bad(format!("window = {} must be odd in 3..=31", self.window));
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
}

impl PixelResult {
    const INVALID: Self = Self {
        depth: f32::NAN,
        entropy: 1.0,
        confidence: 0.0,
        cost: f32::NAN,
        at_window_end: false,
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
    /// Sorted, de-duplicated `[k − r, k + r]` windows around `centres`, clipped.
    fn windows(&self, centres: &[usize], r: usize) -> Vec<u32> {
        let mut v: Vec<u32> = Vec::new();
        for &k in centres {
            let lo = k.saturating_sub(r);
            let hi = (k + r).min(self.len - 1);
            v.extend((lo..=hi).map(|x| x as u32));
        }
        v.sort_unstable();
        v.dedup();
        v
    }
    /// Every coarse plane.
    fn coarse(&self) -> Vec<u32> {
        (0..self.len).step_by(self.sub).map(|x| x as u32).collect()
    }
}

/// A low-resolution cell `(col, row)`.
type Cell = (usize, usize);
/// A selected pixel: its index in `selected` and its full-resolution `(col, row)`.
type Member = (usize, (usize, usize));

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

    /// Aggregated costs `[pixel][candidate]` of `pixels` (full-res (col, row)) over the lattice
    /// indices `cands`, sharing one warped patch per candidate and source.
    #[allow(clippy::needless_range_loop)]
    fn costs(&self, pixels: &[(usize, usize)], stats: &[RefStats], cands: &[u32]) -> Vec<f32> {
        let half = self.half;
        let win = 2 * half + 1;
        let ns = self.warps.len();
        let np = pixels.len();
        let nc = cands.len();
        let cmin = pixels.iter().map(|p| p.0).min().unwrap_or(0);
        let cmax = pixels.iter().map(|p| p.0).max().unwrap_or(0);
        let rmin = pixels.iter().map(|p| p.1).min().unwrap_or(0);
        let rmax = pixels.iter().map(|p| p.1).max().unwrap_or(0);
        let bw = cmax - cmin + 1; // output columns of the horizontal sums
        let pw = bw + 2 * half;
        let ph = rmax - rmin + 1 + 2 * half;
        let c0 = cmin as isize - half as isize;
        let r0 = rmin as isize - half as isize;
        // reference patch, 0 outside the image; mask of in-image patch pixels
        let g = self.input.reference.gray;
        let mut a = vec![0.0f32; pw * ph];
        let mut inside = vec![0.0f32; pw * ph];
        for i in 0..ph {
            let r = r0 + i as isize;
            if r < 0 || r as usize >= self.h {
                continue;
            }
            for j in 0..pw {
                let c = c0 + j as isize;
                if c >= 0 && (c as usize) < self.w {
                    a[i * pw + j] = *g.get(c as usize, r as usize);
                    inside[i * pw + j] = 1.0;
                }
            }
        }
        let mut val = vec![0.0f32; pw * ph];
        let mut valid = vec![0.0f32; pw * ph];
        let mut hs = vec![[0.0f32; 4]; bw * ph];
        let mut per_src = vec![0.0f32; ns];
        let mut out = vec![f32::NAN; np * nc];
        for (ci, &k) in cands.iter().enumerate() {
            let rho = self.lattice.rho(f64::from(k));
            let mut src_costs = vec![f32::NAN; ns * np];
            for (si, warp) in self.warps.iter().enumerate() {
                warp.warp_block(
                    self.input.sources[si].gray,
                    rho,
                    c0,
                    r0,
                    pw,
                    ph,
                    pw,
                    &mut val,
                    &mut valid,
                );
                for i in 0..pw * ph {
                    val[i] *= inside[i];
                    valid[i] *= inside[i];
                }
                // horizontal sums of b, b², a·b, valid for the bbox columns
                for i in 0..ph {
                    let row = i * pw;
                    for j in 0..bw {
                        let mut acc = [0.0f32; 4];
                        for t in 0..win {
                            let x = row + j + t;
                            let b = val[x];
                            acc[0] += b;
                            acc[1] += b * b;
                            acc[2] += a[x] * b;
                            acc[3] += valid[x];
                        }
                        hs[i * bw + j] = acc;
                    }
                }
                for (pi, (&(col, row), st)) in pixels.iter().zip(stats).enumerate() {
                    let (j, i0) = (col - cmin, row - rmin);
                    let mut acc = [0.0f32; 4];
                    for t in 0..win {
                        let s = hs[(i0 + t) * bw + j];
                        acc[0] += s[0];
                        acc[1] += s[1];
                        acc[2] += s[2];
                        acc[3] += s[3];
                    }
                    src_costs[si * np + pi] = if acc[3] + 0.5 >= st.n {
                        1.0 - zncc_from_sums(st.n, st.sum, st.sum_sq, acc[0], acc[1], acc[2])
                    } else {
                        f32::NAN
                    };
                }
            }
            for pi in 0..np {
                for si in 0..ns {
                    per_src[si] = src_costs[si * np + pi];
                }
                out[pi * nc + ci] = mean_best_k(&mut per_src, self.opts.best_k);
            }
        }
        out
    }

    /// The per-pixel result from its costs over `cands`.
    fn decide(&self, costs: &[f32], cands: &[u32]) -> PixelResult {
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
        let mut q: Vec<f32> = costs.iter().map(|c| -c).collect();
        softmax_in_place(&mut q, self.opts.temperature);
        let rho = self.lattice.rho(f64::from(k) + f64::from(off));
        let has = |x: u32| cands.binary_search(&x).is_ok();
        let at_window_end =
            (k > 0 && !has(k - 1)) || ((k as usize) + 1 < self.lattice.len && !has(k + 1));
        PixelResult {
            depth: (1.0 / rho) as f32,
            entropy: normalized_entropy(&q),
            confidence: q[best],
            cost: best_c,
            at_window_end,
        }
    }

    /// Refines the pixels of one low-res cell: `(original index, (col, row))`.
    fn cell(
        &self,
        cell: (usize, usize),
        members: &[(usize, (usize, usize))],
    ) -> Vec<(usize, PixelResult)> {
        let opts = self.opts;
        let coarse = &self.input.coarse.depth;
        let (lw, lh) = (coarse.width(), coarse.height());
        let nb = opts.neighbourhood;
        let mut centres = Vec::new();
        for y in cell.1.saturating_sub(nb)..(cell.1 + nb + 1).min(lh) {
            for x in cell.0.saturating_sub(nb)..(cell.0 + nb + 1).min(lw) {
                if let Some(k) = self.lattice.index_of_depth(f64::from(*coarse.get(x, y))) {
                    centres.push(k);
                }
            }
        }
        let radius = opts.radius_steps * opts.sub_steps;
        let pixels: Vec<(usize, usize)> = members.iter().map(|m| m.1).collect();
        let stats: Vec<RefStats> = pixels.iter().map(|&(c, r)| self.ref_stats(c, r)).collect();
        let mut results = vec![PixelResult::INVALID; pixels.len()];
        if !centres.is_empty() {
            let cands = self.lattice.windows(&centres, radius);
            let costs = self.costs(&pixels, &stats, &cands);
            for (pi, res) in results.iter_mut().enumerate() {
                *res = self.decide(&costs[pi * cands.len()..(pi + 1) * cands.len()], &cands);
            }
        }
        // wide search for the pixels that are still poorly matched, or whose best candidate is
        // at the end of its window (the minimum may lie outside)
        let poor: Vec<usize> = (0..pixels.len())
            .filter(|&i| {
                results[i].cost.is_nan()
                    || results[i].cost > opts.wide_search_threshold
                    || results[i].at_window_end
            })
            .collect();
        if !poor.is_empty() && (opts.wide_search_threshold < 2.0 || centres.is_empty()) {
            let px: Vec<(usize, usize)> = poor.iter().map(|&i| pixels[i]).collect();
            let st: Vec<RefStats> = poor.iter().map(|&i| stats[i]).collect();
            let coarse_set = self.lattice.coarse();
            let costs = self.costs(&px, &st, &coarse_set);
            let nc = coarse_set.len();
            // the best coarse plane of each poor pixel, then a local search around all of them
            let mut best_ks = Vec::new();
            for pi in 0..px.len() {
                let c = &costs[pi * nc..(pi + 1) * nc];
                if let Some((bi, _)) = c
                    .iter()
                    .enumerate()
                    .filter(|x| x.1.is_finite())
                    .min_by(|x, y| x.1.total_cmp(y.1))
                {
                    best_ks.push(coarse_set[bi] as usize);
                }
            }
            if !best_ks.is_empty() {
                best_ks.sort_unstable();
                best_ks.dedup();
                let cands = self.lattice.windows(&best_ks, opts.sub_steps.max(radius));
                let costs = self.costs(&px, &st, &cands);
                for (pi, &i) in poor.iter().enumerate() {
                    let r = self.decide(&costs[pi * cands.len()..(pi + 1) * cands.len()], &cands);
                    if r.better_than(&results[i]) {
                        results[i] = r;
                    }
                }
            }
        }
        members.iter().map(|m| m.0).zip(results).collect()
    }
}

/// Mean of the `k` smallest finite values of `v` (fewer if fewer are finite); NaN if none.
fn mean_best_k(v: &mut [f32], k: usize) -> f32 {
    let mut n = 0;
    for i in 0..v.len() {
        if v[i].is_finite() {
            v[n] = v[i];
            n += 1;
        }
    }
    if n == 0 {
        return f32::NAN;
    }
    let v = &mut v[..n];
    v.sort_unstable_by(f32::total_cmp);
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
    let mut order: Vec<(usize, usize, usize)> = input
        .selected
        .iter()
        .enumerate()
        .map(|(i, &(c, r))| {
            let (x, y) = cell_of(c, r);
            (y * lw + x, i, 0)
        })
        .collect();
    order.sort_unstable();
    let mut groups: Vec<(Cell, Vec<Member>)> = Vec::new();
    for &(cell, i, _) in &order {
        let (c, r) = input.selected[i];
        let key = (cell % lw, cell / lw);
        match groups.last_mut() {
            Some((k, m)) if *k == key => m.push((i, (c as usize, r as usize))),
            _ => groups.push((key, vec![(i, (c as usize, r as usize))])),
        }
    }
    let results: Vec<Vec<(usize, PixelResult)>> = groups
        .par_iter()
        .map(|(cell, m)| refiner.cell(*cell, m))
        .collect();
    let n = input.selected.len();
    let mut out = RefineOutput {
        depth: vec![f32::NAN; n],
        entropy: vec![1.0; n],
        confidence: vec![0.0; n],
        best_cost: vec![f32::NAN; n],
    };
    for (i, r) in results.into_iter().flatten() {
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
        assert_eq!(l.windows(&[1, 3], 2), vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(l.windows(&[40], 1), vec![39, 40]);
        assert_eq!(l.coarse().len(), 11);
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
