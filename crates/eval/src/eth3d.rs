//! The ETH3D multi-view evaluation, re-implemented to give the official binary's numbers.
//!
//! Semantics and arithmetic follow `ETH3D/multi-view-evaluation` (2021-10, `src/main.cc`,
//! `src/completeness.cc`, `src/accuracy.cc`), described in `shared/docs/eth3d-evaluation.md`:
//!
//! - **Arithmetic:** float32 everywhere the official tool uses `float`: tolerances, squared
//!   tolerances, `1/voxel_size`, the scan transforms, the scan-frame point coordinates, beam
//!   radii, ray distances, NN squared distances and the `floor(p/voxel + shift)` cell indices.
//!   Transcendental functions (`atan2`, `acos`, `asin`, `tan`) are evaluated in double and
//!   rounded to float, as the C++ calls resolve to the `double` C functions. 3-vector dot
//!   products and squared norms use Eigen's summation order `a0 + (a1 + a2)`; NN squared
//!   distances use nanoflann's `(d0² + d1²) + d2²`. Cell ratios of completeness are double,
//!   those of accuracy float, both summed in double; F1 is computed in float.
//! - **Completeness:** every GT point (scans moved to the global frame) is complete for `t`
//!   iff its nearest reconstruction point has `d² <= t²`; averaged per occupied cell of two
//!   voxel grids (shift 0 and ½), every cell weighted equally, cells of both grids pooled.
//! - **Accuracy:** the beam / free-space model per scan on a 2048 × 1024 azimuth-inclination
//!   grid; accurate in any scan → accurate, else inaccurate in any → inaccurate, else
//!   unobserved; per-cell `accurate / (accurate + inaccurate)` over cells with a classified
//!   point, a separate valid-cell set per tolerance.
//!
//! Differences from the binary: non-finite points are skipped and counted (the binary would
//! propagate NaNs), scan points exactly at the scanner origin are ignored for accuracy (the
//! binary's cell index is undefined behaviour there), and an empty GT is an error.

use crate::EvalError;
use crate::format::cpp_cout_f32;
use crate::kdtree::{KdTree, bounds};
use rayon::prelude::*;
use retrofit_core::Rigid3;

const CELLS_INCLINATION: i32 = 1024;
const CELLS_AZIMUTH: i32 = 2 * CELLS_INCLINATION;
const GRID_SHIFTS: [f32; 2] = [0.0, 0.5];
const CHUNK: usize = 4096;

/// One ground-truth laser scan: points in the scanner's local frame (scanner at the origin) and
/// the scan's pose `global_from_scan` (the `.mlp` matrix).
#[derive(Debug, Clone, PartialEq)]
pub struct GtScan {
    pub global_from_scan: Rigid3,
    pub points_in_scan: Vec<[f32; 3]>,
}

/// Options of [`evaluate_eth3d`]; the defaults are the official binary's.
#[derive(Debug, Clone, PartialEq)]
pub struct Eth3dOptions {
    /// Evaluation tolerances in metres, strictly increasing. Default `0.01,0.02,0.05,0.1,0.2,0.5`.
    pub tolerances: Vec<f64>,
    /// Voxel size of the two weighting grids, metres. Default 0.01.
    pub voxel_size: f64,
    /// Laser beam radius at the scanner, metres. Default 0.001125.
    pub beam_start_radius_meters: f64,
    /// Laser beam divergence half-angle, degrees. Default 0.011.
    pub beam_divergence_halfangle_deg: f64,
}

impl Default for Eth3dOptions {
    fn default() -> Self {
        Self {
            tolerances: vec![0.01, 0.02, 0.05, 0.1, 0.2, 0.5],
            voxel_size: 0.01,
            beam_start_radius_meters: 0.5 * 0.00225,
            beam_divergence_halfangle_deg: 0.011,
        }
    }
}

impl Eth3dOptions {
    pub fn validate(&self) -> Result<(), EvalError> {
        let t = &self.tolerances;
        if t.is_empty() {
            return Err(EvalError::InvalidOptions(
                "the tolerance list is empty".into(),
            ));
        }
        if t.len() > 120 {
            return Err(EvalError::InvalidOptions(format!(
                "at most 120 tolerances, got {}",
                t.len()
            )));
        }
        // positive as the float32 the official code computes in: 1e-50 rounds to 0
        if let Some(v) = t
            .iter()
            .find(|v| !(v.is_finite() && **v > 0.0 && (**v as f32) > 0.0))
        {
            return Err(EvalError::InvalidOptions(format!(
                "tolerances must be finite and positive (also as float32), got {v}"
            )));
        }
        if let Some(w) = t.windows(2).find(|w| (w[1] as f32) <= (w[0] as f32)) {
            return Err(EvalError::InvalidOptions(format!(
                "tolerances must be strictly increasing (as float32), got {} then {}",
                w[0], w[1]
            )));
        }
        if !(self.voxel_size.is_finite() && self.voxel_size > 0.0 && (self.voxel_size as f32) > 0.0)
        {
            return Err(EvalError::InvalidOptions(format!(
                "voxel_size must be positive, got {}",
                self.voxel_size
            )));
        }
        if !(self.beam_start_radius_meters.is_finite() && self.beam_start_radius_meters >= 0.0) {
            return Err(EvalError::InvalidOptions(format!(
                "beam_start_radius_meters must be finite and >= 0, got {}",
                self.beam_start_radius_meters
            )));
        }
        if !(self.beam_divergence_halfangle_deg.is_finite()
            && (0.0..90.0).contains(&self.beam_divergence_halfangle_deg))
        {
            return Err(EvalError::InvalidOptions(format!(
                "beam_divergence_halfangle_deg must be in [0, 90), got {}",
                self.beam_divergence_halfangle_deg
            )));
        }
        Ok(())
    }
}

/// Per-point accuracy class (same numbering as the official `AccuracyResult`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum AccuracyClass {
    Unobserved = 0,
    Accurate = 1,
    Inaccurate = 2,
}

/// Scores of [`evaluate_eth3d`]. Scores are the official float32 values, widened to f64.
#[derive(Debug, Clone, PartialEq)]
pub struct Eth3dResult {
    pub tolerances: Vec<f64>,
    /// Completeness (recall) per tolerance.
    pub completeness: Vec<f64>,
    /// Accuracy (precision) per tolerance.
    pub accuracy: Vec<f64>,
    /// F1 per tolerance (float arithmetic, 0 when both are 0).
    pub f1: Vec<f64>,
    /// Finite reconstruction points evaluated.
    pub num_recon_points: usize,
    /// Finite GT points (all scans).
    pub num_gt_points: usize,
    /// Non-finite reconstruction points skipped.
    pub num_skipped_nonfinite: usize,
    /// Non-finite GT scan points skipped.
    pub num_skipped_nonfinite_gt: usize,
    /// Reconstruction points classified (accurate or inaccurate) for at least one tolerance.
    pub num_observed_recon_points: usize,
    /// With `keep_per_point`: `[tolerance][recon point]` classes, in input order (skipped
    /// non-finite points are `Unobserved`).
    pub recon_classes: Option<Vec<Vec<AccuracyClass>>>,
    /// With `keep_per_point`: `[tolerance][GT point]` completeness, GT points in scan order
    /// then point order (the order of [`eth3d_gt_points_global`]; skipped points are `false`).
    pub gt_complete: Option<Vec<Vec<bool>>>,
}

/// The float32 parameters, computed as the official binary computes them.
struct Params {
    tol_sq: Vec<f32>,
    voxel_inv: f32,
    beam_start: f32,
    tan_div: f32,
}

impl Params {
    fn new(o: &Eth3dOptions) -> Self {
        let tol: Vec<f32> = o.tolerances.iter().map(|&t| t as f32).collect();
        let voxel = o.voxel_size as f32;
        let deg_to_rad = (std::f64::consts::PI / 180.0) as f32;
        Self {
            tol_sq: tol.iter().map(|t| t * t).collect(),
            voxel_inv: (1.0 / voxel as f64) as f32,
            beam_start: o.beam_start_radius_meters as f32,
            tan_div: ((deg_to_rad * o.beam_divergence_halfangle_deg as f32) as f64).tan() as f32,
        }
    }
}

/// Eigen's order for a 3-term dot product / squared norm.
#[inline(always)]
fn dot3(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    a[0] * b[0] + (a[1] * b[1] + a[2] * b[2])
}

/// A rigid transform in float32 rows: `y_i = dot3(r[i], x) + t[i]`.
#[derive(Clone, Copy)]
struct Affine32 {
    r: [[f32; 3]; 3],
    t: [f32; 3],
}

impl Affine32 {
    fn global_from_scan(g: &Rigid3) -> Self {
        let m = g.to_matrix4();
        let mut r = [[0.0f32; 3]; 3];
        let mut t = [0.0f32; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = m[(i, j)] as f32;
            }
            t[i] = m[(i, 3)] as f32;
        }
        Self { r, t }
    }

    /// `scan_from_global` as the official code forms it: `Rᵀ`, `Rᵀ·(−t)` in float.
    fn inverse(&self) -> Self {
        let mut r = [[0.0f32; 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = self.r[j][i];
            }
        }
        let nt = [-self.t[0], -self.t[1], -self.t[2]];
        let t = [dot3(&r[0], &nt), dot3(&r[1], &nt), dot3(&r[2], &nt)];
        Self { r, t }
    }

    #[inline(always)]
    fn apply(&self, p: &[f32; 3]) -> [f32; 3] {
        [
            dot3(&self.r[0], p) + self.t[0],
            dot3(&self.r[1], p) + self.t[1],
            dot3(&self.r[2], p) + self.t[2],
        ]
    }
}

#[inline(always)]
fn finite3(p: &[f32; 3]) -> bool {
    p[0].is_finite() && p[1].is_finite() && p[2].is_finite()
}

/// All GT points in the global frame, in scan order, computed in float32 exactly as the
/// official evaluator does (non-finite input points are kept as they come out). This is the
/// point set of the completeness visualisation clouds.
pub fn eth3d_gt_points_global(scans: &[GtScan]) -> Vec<[f32; 3]> {
    let mut out = Vec::with_capacity(scans.iter().map(|s| s.points_in_scan.len()).sum());
    for s in scans {
        let a = Affine32::global_from_scan(&s.global_from_scan);
        out.extend(s.points_in_scan.iter().map(|p| a.apply(p)));
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Voxel aggregation.

#[inline(always)]
fn cell_coord(v: f32, inv: f32, shift: f32) -> i64 {
    // floor without a libm call (the baseline x86-64 target has no SSE4.1 `roundss`): exact
    // for every finite float, since floats of magnitude >= 2^23 are integers.
    let x = v * inv + shift;
    let t = x as i64;
    t - ((t as f32) > x) as i64
}

/// Points per chunk of the parallel cell reduction. Fixed (not derived from the thread count),
/// so that the summation order, and so the result, is the same on any number of threads.
const CELL_CHUNK: usize = 1 << 16;

/// Folds `visit(acc, values_of_one_cell)` over every occupied cell of grid `shift`, for the
/// points `pts` with per-point values `vals`: the points are sorted by cell, the sorted run is
/// cut into fixed chunks at cell boundaries, chunks are folded in parallel from `init()` and the
/// chunk results merged in chunk order.
#[allow(clippy::too_many_arguments)]
fn fold_cells<A: Send>(
    n: usize,
    point: impl Fn(usize) -> [f32; 3] + Sync,
    vals: &[u8],
    inv: f32,
    shift: f32,
    init: impl Fn() -> A + Sync + Send,
    visit: impl Fn(&mut A, &[u8]) + Sync + Send,
    merge: impl Fn(&mut A, A),
) -> A {
    // The cell coordinate is monotone in each coordinate, so the cell range follows from the
    // coordinate range.
    let (lo_p, hi_p) = bounds((0..n).into_par_iter().map(&point));
    let lo: [i64; 3] = std::array::from_fn(|k| cell_coord(lo_p[k], inv, shift));
    let hi: [i64; 3] = std::array::from_fn(|k| cell_coord(hi_p[k], inv, shift));
    const BITS: u32 = 18;
    if (0..3).all(|k| hi[k] - lo[k] < (1i64 << BITS)) {
        // key = cell (3 × 18 bits) << 8 | value
        let mut keys: Vec<u64> = (0..n)
            .into_par_iter()
            .map(&point)
            .zip(vals.par_iter())
            .map(|(p, &v)| {
                let c: [u64; 3] =
                    std::array::from_fn(|k| (cell_coord(p[k], inv, shift) - lo[k]) as u64);
                (((c[0] << (2 * BITS)) | (c[1] << BITS) | c[2]) << 8) | v as u64
            })
            .collect();
        keys.par_sort_unstable();
        fold_sorted(&keys, |k| k >> 8, |k| (k & 0xff) as u8, init, visit, merge)
    } else {
        let mut keyed: Vec<([i64; 3], u8)> = (0..n)
            .into_par_iter()
            .map(&point)
            .zip(vals.par_iter())
            .map(|(p, &v)| (std::array::from_fn(|k| cell_coord(p[k], inv, shift)), v))
            .collect();
        keyed.par_sort_unstable();
        fold_sorted(&keyed, |k| k.0, |k| k.1, init, visit, merge)
    }
}

/// The chunked fold of [`fold_cells`] over keys sorted by cell.
fn fold_sorted<K: Sync, C: PartialEq, A: Send>(
    keys: &[K],
    cell: impl Fn(&K) -> C + Sync,
    val: impl Fn(&K) -> u8 + Sync,
    init: impl Fn() -> A + Sync + Send,
    visit: impl Fn(&mut A, &[u8]) + Sync + Send,
    merge: impl Fn(&mut A, A),
) -> A {
    let n = keys.len();
    // Chunk c starts at the first cell start at or after c·CELL_CHUNK.
    let starts: Vec<usize> = (0..n.div_ceil(CELL_CHUNK))
        .into_par_iter()
        .map(|c| {
            let mut i = c * CELL_CHUNK;
            while i > 0 && i < n && cell(&keys[i]) == cell(&keys[i - 1]) {
                i += 1;
            }
            i
        })
        .chain(rayon::iter::once(n))
        .collect();
    let parts: Vec<A> = starts
        .par_windows(2)
        .map(|w| {
            let mut acc = init();
            let mut buf = Vec::new();
            let mut i = w[0];
            while i < w[1] {
                let c = cell(&keys[i]);
                buf.clear();
                while i < n && cell(&keys[i]) == c {
                    buf.push(val(&keys[i]));
                    i += 1;
                }
                visit(&mut acc, &buf);
            }
            acc
        })
        .collect();
    let mut total = init();
    for p in parts {
        merge(&mut total, p);
    }
    total
}

/// `first[i]` = index of the smallest tolerance for which GT point `i` is complete (`nt` if
/// none). Returns the official completeness per tolerance.
fn completeness_from_first(
    n: usize,
    point: impl Fn(usize) -> [f32; 3] + Sync,
    first: &[u8],
    nt: usize,
    inv: f32,
) -> Vec<f32> {
    struct Acc {
        sum: Vec<f64>,
        cells: usize,
        hist: Vec<usize>,
    }
    let init = || Acc {
        sum: vec![0.0; nt],
        cells: 0,
        hist: vec![0; nt + 1],
    };
    let visit = |a: &mut Acc, vals: &[u8]| {
        a.cells += 1;
        a.hist.iter_mut().for_each(|c| *c = 0);
        for &k in vals {
            a.hist[k as usize] += 1;
        }
        // complete for t iff first <= t: a running sum over the first-tolerance histogram
        let n = vals.len() as f64;
        let mut c = 0usize;
        for t in 0..nt {
            c += a.hist[t];
            a.sum[t] += c as f64 / (1.0 * n);
        }
    };
    let merge = |a: &mut Acc, b: Acc| {
        a.cells += b.cells;
        for (x, y) in a.sum.iter_mut().zip(b.sum) {
            *x += y;
        }
    };
    let mut total = init();
    for shift in GRID_SHIFTS {
        let part = fold_cells(n, &point, first, inv, shift, init, visit, merge);
        merge(&mut total, part);
    }
    total
        .sum
        .iter()
        .map(|s| {
            if total.cells == 0 {
                0.0
            } else {
                (s / total.cells as f64) as f32
            }
        })
        .collect()
}

const FLAG_INACCURATE: u8 = 0x80;

/// `packed[i]` = first accurate tolerance index (`nt` if none) | `FLAG_INACCURATE` if
/// inaccurate classifications exist. Returns the official accuracy per tolerance.
fn accuracy_from_packed(pts: &[[f32; 3]], packed: &[u8], nt: usize, inv: f32) -> Vec<f32> {
    struct Acc {
        sum: Vec<f64>,
        valid: Vec<usize>,
        /// Per cell: points by first accurate tolerance, and the flagged ones among them.
        first_hist: Vec<usize>,
        flagged_hist: Vec<usize>,
    }
    let init = || Acc {
        sum: vec![0.0; nt],
        valid: vec![0; nt],
        first_hist: vec![0; nt + 1],
        flagged_hist: vec![0; nt + 1],
    };
    let visit = |a: &mut Acc, vals: &[u8]| {
        // accurate for t iff first <= t; inaccurate for t iff flagged and t < first
        a.first_hist.iter_mut().for_each(|c| *c = 0);
        a.flagged_hist.iter_mut().for_each(|c| *c = 0);
        let mut flagged_above = 0usize;
        for &v in vals {
            let k = (v & !FLAG_INACCURATE) as usize;
            a.first_hist[k] += 1;
            if v & FLAG_INACCURATE != 0 {
                a.flagged_hist[k] += 1;
                flagged_above += 1;
            }
        }
        let mut acc = 0usize;
        for t in 0..nt {
            acc += a.first_hist[t];
            flagged_above -= a.flagged_hist[t];
            let n = acc + flagged_above;
            if n > 0 {
                a.sum[t] += (acc as f32 / (1.0f32 * n as f32)) as f64;
                a.valid[t] += 1;
            }
        }
    };
    let merge = |a: &mut Acc, b: Acc| {
        for (x, y) in a.sum.iter_mut().zip(b.sum) {
            *x += y;
        }
        for (x, y) in a.valid.iter_mut().zip(b.valid) {
            *x += y;
        }
    };
    let mut total = init();
    for shift in GRID_SHIFTS {
        let part = fold_cells(
            pts.len(),
            |i| pts[i],
            packed,
            inv,
            shift,
            init,
            visit,
            merge,
        );
        merge(&mut total, part);
    }
    (0..nt)
        .map(|t| {
            if total.valid[t] == 0 {
                0.0
            } else {
                (total.sum[t] / total.valid[t] as f64) as f32
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Completeness: NN classification.

/// nanoflann's float32 squared distance, `(d0² + d1²) + d2²`.
#[inline(always)]
fn d2_f32(q: &[f32; 3], p: &[f32; 3]) -> f32 {
    let (d0, d1, d2) = (q[0] - p[0], q[1] - p[1], q[2] - p[2]);
    (d0 * d0 + d1 * d1) + d2 * d2
}

/// For every query, the smallest tolerance index `t` for which some reconstruction point has
/// float32 `d² <= t²` (the official test on nanoflann's nearest neighbour), or `nt`. Results
/// are in query order.
///
/// Queries run in index order, which callers make spatially coherent. Most GT points lie within the smallest tolerance of the
/// neighbour found for the previous query; that anchor settles them (index 0) without a
/// search. The others search the tree, bounded by the largest tolerance and by the previous
/// anchor's distance.
fn nn_first_tolerance(
    tree: &KdTree,
    n: usize,
    query: impl Fn(usize) -> [f32; 3] + Sync,
    tol_sq: &[f32],
) -> Vec<u8> {
    let nt = tol_sq.len();
    let tmax_sq = tol_sq[nt - 1];
    // f64 search bound with a margin; the final decision is made on the float32 distance.
    let bound = tmax_sq as f64 * (1.0 + 1e-5) + 1e-30;
    let mut first = vec![nt as u8; n];
    first
        .par_chunks_mut(CHUNK)
        .enumerate()
        .for_each(|(c, out)| {
            // The neighbour found for the last searched query.
            let mut anchor: Option<[f32; 3]> = None;
            for (j, o) in out.iter_mut().enumerate() {
                let q = &query(c * CHUNK + j);
                let mut b = bound;
                if let Some(a) = anchor {
                    if d2_f32(q, &a) <= tol_sq[0] {
                        *o = 0;
                        continue;
                    }
                    let ub = dist(&a, q) * (1.0 + 1e-9) + 1e-12;
                    b = b.min(ub * ub);
                }
                match tree.nearest(q, b) {
                    Some(hit) => {
                        let d2f = d2_f32(q, &hit.point);
                        *o = tol_sq.iter().position(|&t| d2f <= t).unwrap_or(nt) as u8;
                        anchor = Some(hit.point);
                    }
                    None => {
                        *o = nt as u8;
                        anchor = None;
                    }
                }
            }
        });
    first
}

#[inline(always)]
fn dist(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    let dx = a[0] as f64 - b[0] as f64;
    let dy = a[1] as f64 - b[1] as f64;
    let dz = a[2] as f64 - b[2] as f64;
    (dx * dx + dy * dy + dz * dz).sqrt()
}

// ---------------------------------------------------------------------------------------------
// Accuracy: the beam model on a spherical grid.

/// A scan point with its range (float32, as the official code).
#[derive(Clone, Copy)]
struct ScanPoint {
    p: [f32; 3],
    radius: f32,
}

impl ScanPoint {
    /// The unit ray direction, `p / |p|` as the official code computes it.
    #[inline(always)]
    fn dir(&self) -> [f32; 3] {
        [
            self.p[0] / self.radius,
            self.p[1] / self.radius,
            self.p[2] / self.radius,
        ]
    }
}

/// One scan's points bucketed on the official azimuth × inclination grid. Points at the
/// scanner origin (no direction) sit in one extra bucket after the grid's cells: they count
/// for completeness but cannot be classified by the beam model.
struct SphericalGrid {
    ext_az: f32,
    ext_inc: f32,
    /// `cell_start[c]..cell_start[c+1]` indexes `points`; `c == NUM_CELLS` is the origin bucket.
    cell_start: Vec<u32>,
    points: Vec<ScanPoint>,
    /// With `keep_index`: each point's index in the scan's input list.
    input_index: Option<Vec<u32>>,
    /// The beam model's view of the cells that hold many coincident points: each such cell's
    /// distinct points (see [`SphericalGrid::collapse_duplicates`]). Empty for most scans.
    distinct: Distinct,
}

/// Cells whose points are mostly coincident, with their distinct points. The accuracy
/// classification is a minimum and an "any" over a cell's points, so a repeated point changes
/// nothing but the work: 1 M copies of one GT point would make every query near it visit 1 M
/// points. Completeness keeps every copy (it counts them); only `classify` reads this.
#[derive(Default)]
struct Distinct {
    /// Per cell, `0` (use the cell as it is) or `1 + k` for `points[start[k]..start[k+1]]`;
    /// empty when no cell collapsed.
    slot: Vec<u32>,
    start: Vec<u32>,
    points: Vec<ScanPoint>,
}

/// A cell is collapsed when it holds at least this many points and at most half of them are
/// distinct: below it the visit is cheap anyway.
const COLLAPSE_MIN_POINTS: usize = 64;

const NUM_CELLS: usize = (CELLS_AZIMUTH * CELLS_INCLINATION) as usize;

#[inline(always)]
fn imod(k: i32, n: i32) -> i32 {
    let r = k % n;
    if r < 0 { r + n } else { r }
}

impl SphericalGrid {
    /// Buckets the finite points of `scan` (consumed: its memory is released before the
    /// grid's own arrays are complete). Returns the grid and the number of non-finite points.
    fn new(scan: Vec<[f32; 3]>, keep_index: bool) -> (Self, usize) {
        let ext_az = (2.0 * std::f64::consts::PI / CELLS_AZIMUTH as f64) as f32;
        let ext_inc = (std::f64::consts::PI / CELLS_INCLINATION as f64) as f32;
        let mut g = Self {
            ext_az,
            ext_inc,
            cell_start: Vec::new(),
            points: Vec::new(),
            input_index: None,
            distinct: Distinct::default(),
        };
        // Bucket of every point; u32::MAX for a non-finite one.
        let cells: Vec<u32> = scan
            .par_iter()
            .map(|p| {
                if !finite3(p) {
                    return u32::MAX;
                }
                let r = dot3(p, p).sqrt();
                if r <= 0.0 {
                    return NUM_CELLS as u32;
                }
                let (az, inc) = angles(p, r);
                let (ca, ci) = g.coords_without_wrap(az, inc);
                (imod(ca, CELLS_AZIMUTH) + CELLS_AZIMUTH * ci) as u32
            })
            .collect();
        let mut start = vec![0u32; NUM_CELLS + 2];
        let mut skipped = 0usize;
        for &c in &cells {
            if c == u32::MAX {
                skipped += 1;
            } else {
                start[c as usize + 1] += 1;
            }
        }
        for c in 0..=NUM_CELLS {
            start[c + 1] += start[c];
        }
        let total = start[NUM_CELLS + 1] as usize;
        let mut fill = start.clone();
        let mut pts = vec![
            ScanPoint {
                p: [0.0; 3],
                radius: 0.0,
            };
            total
        ];
        let mut index = if keep_index {
            vec![0u32; total]
        } else {
            Vec::new()
        };
        for (i, (&c, p)) in cells.iter().zip(&scan).enumerate() {
            if c == u32::MAX {
                continue;
            }
            let slot = &mut fill[c as usize];
            pts[*slot as usize] = ScanPoint {
                p: *p,
                radius: dot3(p, p).sqrt(),
            };
            if keep_index {
                index[*slot as usize] = i as u32;
            }
            *slot += 1;
        }
        drop(scan);
        g.cell_start = start;
        g.points = pts;
        g.input_index = keep_index.then_some(index);
        g.collapse_duplicates();
        (g, skipped)
    }

    /// Fills [`Self::distinct`]: for every cell of at least [`COLLAPSE_MIN_POINTS`] points of
    /// which at most half are distinct (bitwise), its distinct points in a first-seen order.
    fn collapse_duplicates(&mut self) {
        let bits = |s: &ScanPoint| s.p.map(f32::to_bits);
        let heavy: Vec<usize> = (0..NUM_CELLS)
            .filter(|&c| self.cell(c).len() >= COLLAPSE_MIN_POINTS)
            .collect();
        let collapsed: Vec<(usize, Vec<ScanPoint>)> = heavy
            .par_iter()
            .filter_map(|&c| {
                let cell = self.cell(c);
                let mut keys: Vec<([u32; 3], u32)> = cell
                    .iter()
                    .enumerate()
                    .map(|(i, s)| (bits(s), i as u32))
                    .collect();
                keys.sort_unstable();
                keys.dedup_by_key(|k| k.0);
                if keys.len() * 2 > cell.len() {
                    return None;
                }
                let mut first: Vec<u32> = keys.iter().map(|k| k.1).collect();
                first.sort_unstable();
                Some((c, first.iter().map(|&i| cell[i as usize]).collect()))
            })
            .collect();
        if collapsed.is_empty() {
            return;
        }
        let mut d = Distinct {
            slot: vec![0; NUM_CELLS],
            start: vec![0],
            points: Vec::new(),
        };
        for (k, (c, pts)) in collapsed.into_iter().enumerate() {
            d.slot[c] = k as u32 + 1;
            d.points.extend(pts);
            d.start.push(d.points.len() as u32);
        }
        tracing::debug!(
            "ETH3D accuracy: {} cells of coincident scan points collapsed to {} points",
            d.start.len() - 1,
            d.points.len()
        );
        self.distinct = d;
    }

    /// The points of cell `c` that the beam model visits: the cell's distinct points where it
    /// was collapsed, else the whole cell.
    #[inline(always)]
    fn beam_cell(&self, c: usize) -> &[ScanPoint] {
        match self.distinct.slot.get(c) {
            Some(&k) if k > 0 => {
                let k = k as usize - 1;
                &self.distinct.points
                    [self.distinct.start[k] as usize..self.distinct.start[k + 1] as usize]
            }
            _ => self.cell(c),
        }
    }

    /// Heap bytes of a grid over `n` points.
    fn memory_bytes(n: usize, keep_index: bool) -> usize {
        // + the collapsed cells at worst: a slot per cell and half of the points again
        (NUM_CELLS + 2) * 4 * 2 + NUM_CELLS * 4 + n * (16 + 4 + 8 + if keep_index { 4 } else { 0 })
    }

    /// The official `CellCoordinatesWithoutWrap`: azimuth floor-like (truncation, −1 for
    /// negative values), inclination truncated and clamped.
    #[inline(always)]
    fn coords_without_wrap(&self, az: f32, inc: f32) -> (i32, i32) {
        let fa = az / self.ext_az;
        let ca = fa as i32 + if fa < 0.0 { -1 } else { 0 };
        let mut ci = (inc / self.ext_inc) as i32;
        if ci < 0 {
            ci -= 1;
        }
        (ca, ci.clamp(0, CELLS_INCLINATION - 1))
    }

    #[inline(always)]
    fn cell(&self, c: usize) -> &[ScanPoint] {
        &self.points[self.cell_start[c] as usize..self.cell_start[c + 1] as usize]
    }
}

/// `(azimuth, inclination)` in float32 from double `atan2` / `acos`.
#[inline(always)]
fn angles(p: &[f32; 3], r: f32) -> (f32, f32) {
    let az = (p[1] as f64).atan2(p[0] as f64) as f32;
    let inc = ((p[2] / r) as f64).acos() as f32;
    (az, inc)
}

/// The official `ClassifyPoint` for one scan: (first accurate tolerance index or `nt`,
/// inaccurate classifications exist).
fn classify(p: &[f32; 3], grid: &SphericalGrid, par: &Params) -> (usize, bool) {
    let nt = par.tol_sq.len();
    let mut first = nt;
    let mut inaccurate = false;
    let radius = dot3(p, p).sqrt();
    let rh = (p[0] * p[0] + p[1] * p[1]).sqrt();
    let beam = par.beam_start + radius * par.tan_div;
    let beam_sq = beam * beam;
    let pi = std::f32::consts::PI;
    let (ca0, ca1, ci0, ci1);
    if radius > 0.0 {
        let (az, inc) = angles(p, radius);
        let (v, h) = if beam >= radius {
            (pi, pi)
        } else {
            let v = ((beam / radius) as f64).asin() as f32;
            let h = if beam >= rh {
                pi
            } else {
                ((beam / rh) as f64).asin() as f32
            };
            (v, h)
        };
        let (a0, i0) = grid.coords_without_wrap(az - h, inc - v);
        let (a1, i1) = grid.coords_without_wrap(az + h, inc + v);
        ca0 = a0;
        ca1 = a1.min(a0 + CELLS_AZIMUTH - 1);
        ci0 = i0;
        ci1 = i1;
    } else {
        ca0 = 0;
        ca1 = CELLS_AZIMUTH - 1;
        ci0 = 0;
        ci1 = CELLS_INCLINATION - 1;
    }
    for ci in ci0..=ci1 {
        for ca in ca0..=ca1 {
            let c = (imod(ca, CELLS_AZIMUTH) + CELLS_AZIMUTH * ci) as usize;
            for s in grid.beam_cell(c) {
                let dir = s.dir();
                let along = dot3(&dir, p);
                if along < 0.0 {
                    continue;
                }
                let e = [
                    p[0] - along * dir[0],
                    p[1] - along * dir[1],
                    p[2] - along * dir[2],
                ];
                if dot3(&e, &e) <= beam_sq {
                    let f = [s.p[0] - p[0], s.p[1] - p[1], s.p[2] - p[2]];
                    let d2 = dot3(&f, &f);
                    if let Some(t) = par.tol_sq[..first].iter().position(|&t| d2 <= t) {
                        first = t;
                        if t == 0 {
                            return (0, inaccurate);
                        }
                    }
                    if along < s.radius {
                        inaccurate = true;
                    }
                }
            }
        }
    }
    (first, inaccurate)
}

/// Packed accuracy classification of every point (see `accuracy_from_packed`), in the order
/// of `pts` (callers pass a spatially coherent order, which keeps the scan grids in cache).
fn classify_all(pts: &[[f32; 3]], scans: &[(Affine32, &SphericalGrid)], par: &Params) -> Vec<u8> {
    let nt = par.tol_sq.len();
    let mut packed = vec![0u8; pts.len()];
    packed
        .par_chunks_mut(CHUNK)
        .zip(pts.par_chunks(CHUNK))
        .for_each(|(out, pts)| {
            for (o, p) in out.iter_mut().zip(pts) {
                let mut first = nt;
                let mut inacc = false;
                for (scan_from_global, grid) in scans {
                    let q = scan_from_global.apply(p);
                    let (f, fl) = classify(&q, grid, par);
                    inacc |= fl;
                    if f < first {
                        first = f;
                        if first == 0 {
                            break;
                        }
                    }
                }
                *o = first as u8 | if inacc { FLAG_INACCURATE } else { 0 };
            }
        });
    packed
}

// ---------------------------------------------------------------------------------------------

/// Score `recon` (global frame) against the laser `scans` exactly as the official ETH3D
/// evaluator does (see the module docs). `keep_per_point` also returns the per-point classes
/// of the official coloured clouds.
///
/// An empty reconstruction scores 0 everywhere (with a warning); non-finite points are
/// skipped, counted and warned about; an empty ground truth is an error.
///
/// This copies the inputs; [`evaluate_eth3d_owned`] takes them by value and needs no copy.
pub fn evaluate_eth3d(
    recon: &[[f32; 3]],
    scans: &[GtScan],
    opts: &Eth3dOptions,
    keep_per_point: bool,
) -> Result<Eth3dResult, EvalError> {
    evaluate_eth3d_owned(recon.to_vec(), scans.to_vec(), opts, keep_per_point)
}

/// Heap bytes [`evaluate_eth3d_owned`] needs at its peak beyond its inputs, for
/// `num_recon` reconstruction points and `num_gt` GT points (without `keep_per_point`, which
/// adds index and per-point class arrays).
pub fn eth3d_memory_bytes(num_recon: usize, num_gt: usize) -> usize {
    // Grids are built first, while the scans' input points are still held (per scan; this
    // assumes one scan, the worst case), then the tree over the reconstruction (in place),
    // then per-point bytes and the sorted cell keys of the larger cloud.
    let grids = SphericalGrid::memory_bytes(num_gt, false);
    let tree_nodes = KdTree::memory_bytes(num_recon, false) - 12 * num_recon;
    let later = tree_nodes + num_recon.max(num_gt) * (1 + 8) + num_gt;
    (grids).max(later + grids - 4 * num_gt)
}

/// As [`evaluate_eth3d`], consuming the inputs so that no copy of them is made: the
/// reconstruction becomes the k-d tree (reordered in place) and each scan's points become its
/// spherical grid. The peak heap beyond the inputs is [`eth3d_memory_bytes`].
pub fn evaluate_eth3d_owned(
    mut recon: Vec<[f32; 3]>,
    scans: Vec<GtScan>,
    opts: &Eth3dOptions,
    keep_per_point: bool,
) -> Result<Eth3dResult, EvalError> {
    opts.validate()?;
    let par = Params::new(opts);
    let nt = par.tol_sq.len();
    let tstart = std::time::Instant::now();
    let num_recon_input = recon.len();
    let scan_sizes: Vec<usize> = scans.iter().map(|s| s.points_in_scan.len()).collect();
    let num_gt_input: usize = scan_sizes.iter().sum();
    if num_recon_input > u32::MAX as usize {
        return Err(EvalError::TooManyPoints(num_recon_input));
    }
    if scan_sizes.iter().any(|&n| n > u32::MAX as usize) || num_gt_input > u32::MAX as usize {
        return Err(EvalError::TooManyPoints(num_gt_input));
    }

    // Ground truth: each scan's finite points bucketed on its spherical grid (the scan's own
    // vector is consumed). `to_global` is the official float32 transform to the global frame.
    let mut grids: Vec<(Affine32, Affine32, SphericalGrid)> = Vec::with_capacity(scans.len());
    let mut num_skipped_gt = 0usize;
    for s in scans {
        let to_global = Affine32::global_from_scan(&s.global_from_scan);
        let (grid, skipped) = SphericalGrid::new(s.points_in_scan, keep_per_point);
        num_skipped_gt += skipped;
        grids.push((to_global, to_global.inverse(), grid));
    }
    let gt_offsets: Vec<usize> = std::iter::once(0)
        .chain(grids.iter().scan(0, |acc, g| {
            *acc += g.2.points.len();
            Some(*acc)
        }))
        .collect();
    let num_gt = *gt_offsets.last().unwrap_or(&0);
    if num_skipped_gt > 0 {
        tracing::warn!("ETH3D evaluation: skipped {num_skipped_gt} non-finite ground-truth points");
    }
    if num_gt == 0 {
        return Err(EvalError::EmptyInput(
            "the ground truth has no (finite) points".into(),
        ));
    }
    // GT point `i` (in grid order, over all scans) in the global frame.
    let gt_point = |i: usize| -> [f32; 3] {
        let k = gt_offsets.partition_point(|&o| o <= i) - 1;
        let (to_global, _, g) = &grids[k];
        to_global.apply(&g.points[i - gt_offsets[k]].p)
    };
    tracing::debug!("ETH3D evaluation: scan grids at {:?}", tstart.elapsed());

    // Reconstruction, finite points only (`rec_index`: input index of each kept point).
    let rec_index: Option<Vec<u32>> = if recon.par_iter().any(|p| !finite3(p)) {
        let idx = keep_per_point.then(|| {
            (0..recon.len() as u32)
                .filter(|&i| finite3(&recon[i as usize]))
                .collect()
        });
        recon.retain(finite3);
        idx
    } else {
        None
    };
    let num_skipped = num_recon_input - recon.len();
    if num_skipped > 0 {
        tracing::warn!("ETH3D evaluation: skipped {num_skipped} non-finite reconstruction points");
    }

    if recon.is_empty() {
        tracing::warn!("ETH3D evaluation: the reconstruction is empty; all scores are 0");
        return Ok(Eth3dResult {
            tolerances: opts.tolerances.clone(),
            completeness: vec![0.0; nt],
            accuracy: vec![0.0; nt],
            f1: vec![0.0; nt],
            num_recon_points: 0,
            num_gt_points: num_gt,
            num_skipped_nonfinite: num_skipped,
            num_skipped_nonfinite_gt: num_skipped_gt,
            num_observed_recon_points: 0,
            recon_classes: keep_per_point
                .then(|| vec![vec![AccuracyClass::Unobserved; num_recon_input]; nt]),
            gt_complete: keep_per_point.then(|| vec![vec![false; num_gt_input]; nt]),
        });
    }
    let num_rec = recon.len();

    // The tree over the reconstruction; its point order is spatial, and accuracy reuses it.
    let tree = if keep_per_point {
        let t = KdTree::new_with_indices(&recon)?;
        drop(recon);
        t
    } else {
        KdTree::from_points(recon)?
    };
    tracing::debug!(
        "ETH3D evaluation: reconstruction tree at {:?}",
        tstart.elapsed()
    );

    // Accuracy, in tree order: `packed[j]` belongs to tree point `j`.
    let scan_grids: Vec<(Affine32, &SphericalGrid)> = grids
        .iter()
        .map(|(_, from_global, g)| (*from_global, g))
        .collect();
    let packed = classify_all(tree.points(), &scan_grids, &par);
    tracing::debug!(
        "ETH3D evaluation: accuracy classified at {:?}",
        tstart.elapsed()
    );
    let accuracy = accuracy_from_packed(tree.points(), &packed, nt, par.voxel_inv);
    tracing::debug!("ETH3D evaluation: accuracy cells at {:?}", tstart.elapsed());
    let num_observed = packed
        .par_iter()
        .filter(|&&v| ((v & !FLAG_INACCURATE) as usize) < nt || v & FLAG_INACCURATE != 0)
        .count();

    // Completeness, in grid order (spatially coherent along each inclination ring).
    let first_complete = nn_first_tolerance(&tree, num_gt, gt_point, &par.tol_sq);
    tracing::debug!(
        "ETH3D evaluation: completeness NN at {:?}",
        tstart.elapsed()
    );
    let completeness =
        completeness_from_first(num_gt, gt_point, &first_complete, nt, par.voxel_inv);
    tracing::debug!(
        "ETH3D evaluation: completeness cells at {:?}",
        tstart.elapsed()
    );

    let f1 = completeness
        .iter()
        .zip(&accuracy)
        .map(|(&r, &p)| {
            let f: f32 = if p <= 0.0 && r <= 0.0 {
                0.0
            } else {
                2.0 * (p * r) / (p + r)
            };
            f as f64
        })
        .collect();

    let recon_classes = keep_per_point.then(|| {
        let tree_index = tree.indices().unwrap_or(&[]);
        (0..nt)
            .map(|t| {
                let mut v = vec![AccuracyClass::Unobserved; num_recon_input];
                for (&pk, &r) in packed.iter().zip(tree_index) {
                    let r = r as usize;
                    let i = rec_index.as_ref().map_or(r, |ix| ix[r] as usize);
                    let k = (pk & !FLAG_INACCURATE) as usize;
                    v[i] = if t >= k {
                        AccuracyClass::Accurate
                    } else if pk & FLAG_INACCURATE != 0 {
                        AccuracyClass::Inaccurate
                    } else {
                        AccuracyClass::Unobserved
                    };
                }
                v
            })
            .collect()
    });
    let gt_complete = keep_per_point.then(|| {
        // input offset of each scan in the order of `eth3d_gt_points_global`
        let input_offsets: Vec<usize> = std::iter::once(0)
            .chain(scan_sizes.iter().scan(0, |acc, &n| {
                *acc += n;
                Some(*acc)
            }))
            .collect();
        (0..nt)
            .map(|t| {
                let mut v = vec![false; num_gt_input];
                for (k, (_, _, g)) in grids.iter().enumerate() {
                    let idx = g.input_index.as_deref().unwrap_or(&[]);
                    for (j, &i) in idx.iter().enumerate() {
                        let f = first_complete[gt_offsets[k] + j] as usize;
                        v[input_offsets[k] + i as usize] = f <= t;
                    }
                }
                v
            })
            .collect()
    });

    Ok(Eth3dResult {
        tolerances: opts.tolerances.clone(),
        completeness: completeness.iter().map(|&v| v as f64).collect(),
        accuracy: accuracy.iter().map(|&v| v as f64).collect(),
        f1,
        num_recon_points: num_rec,
        num_gt_points: num_gt,
        num_skipped_nonfinite: num_skipped,
        num_skipped_nonfinite_gt: num_skipped_gt,
        num_observed_recon_points: num_observed,
        recon_classes,
        gt_complete,
    })
}

/// The last four lines of the official binary's stdout, formatted like C++ `std::cout`
/// (tolerances and scores are floats there): `Tolerances: …`, `Completenesses: …`,
/// `Accuracies: …`, `F1-scores: …`, each ending in a newline.
pub fn eth3d_official_stdout_tail(r: &Eth3dResult) -> String {
    let line = |name: &str, v: &[f64]| {
        let vals: Vec<String> = v.iter().map(|&x| cpp_cout_f32(x as f32)).collect();
        format!("{name}: {}\n", vals.join(" "))
    };
    let mut s = line("Tolerances", &r.tolerances);
    s += &line("Completenesses", &r.completeness);
    s += &line("Accuracies", &r.accuracy);
    s += &line("F1-scores", &r.f1);
    s
}

/// Vertex colours of the official accuracy cloud (`--accuracy_cloud_output_path`) for one
/// tolerance: green (0,255,0) accurate, red (255,0,0) inaccurate, blue (0,0,255) unobserved.
/// The official file holds the reconstruction points (float x,y,z) plus uchar
/// `diffuse_red`, `diffuse_green`, `diffuse_blue`, one file per tolerance named
/// `<base>` + [`eth3d_cloud_file_suffix`].
pub fn eth3d_accuracy_colors(classes: &[AccuracyClass]) -> Vec<[u8; 3]> {
    classes
        .iter()
        .map(|c| match c {
            AccuracyClass::Accurate => [0, 255, 0],
            AccuracyClass::Inaccurate => [255, 0, 0],
            AccuracyClass::Unobserved => [0, 0, 255],
        })
        .collect()
}

/// Vertex colours of the official completeness cloud (`--completeness_cloud_output_path`) for
/// one tolerance: green complete, red incomplete. Its points are
/// [`eth3d_gt_points_global`]; same properties and naming as the accuracy cloud.
pub fn eth3d_completeness_colors(complete: &[bool]) -> Vec<[u8; 3]> {
    complete
        .iter()
        .map(|&c| if c { [0, 255, 0] } else { [255, 0, 0] })
        .collect()
}

/// The official per-tolerance file suffix: `.tolerance_<t as std::cout prints the float>.ply`.
pub fn eth3d_cloud_file_suffix(tolerance: f64) -> String {
    format!(".tolerance_{}.ply", cpp_cout_f32(tolerance as f32))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coincident_scan_points_collapse_for_the_beam_model_only() {
        let mut scan = vec![[1.0f32, 2.0, 3.0]; 1000];
        scan.extend((0..40).map(|i| [1.0, 2.0, 3.0 + i as f32 * 1e-6]));
        scan.extend(vec![[-4.0f32, 0.5, 0.25]; 63]); // under the threshold: kept as it is
        let n = scan.len();
        let (g, skipped) = SphericalGrid::new(scan, true);
        assert_eq!((skipped, g.points.len()), (0, n));
        let c = |p: [f32; 3]| {
            let r = dot3(&p, &p).sqrt();
            let (az, inc) = angles(&p, r);
            let (ca, ci) = g.coords_without_wrap(az, inc);
            (imod(ca, CELLS_AZIMUTH) + CELLS_AZIMUTH * ci) as usize
        };
        let heavy = c([1.0, 2.0, 3.0]);
        assert_eq!(g.cell(heavy).len(), 1040);
        let distinct = g.beam_cell(heavy);
        assert_eq!(
            distinct.len(),
            40,
            "one copy of the repeated point and 39 others"
        );
        assert_eq!(distinct[0].p, [1.0, 2.0, 3.0]);
        let light = c([-4.0, 0.5, 0.25]);
        assert_eq!(g.beam_cell(light).len(), 63);
    }

    #[test]
    fn cell_coord_is_floor() {
        let vals = [
            0.0f32,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            0.999_999_9,
            -0.999_999_9,
            1e-30,
            -1e-30,
            8_388_607.5,
            -8_388_607.5,
            8_388_608.0,
            -8_388_609.0,
            1e15,
            -1e15,
            123.456,
            -123.456,
        ];
        for &v in &vals {
            for (inv, shift) in [(1.0f32, 0.0f32), (100.0, 0.5), (33.3, 0.5), (1.0, 0.5)] {
                let x = v * inv + shift;
                assert_eq!(
                    cell_coord(v, inv, shift),
                    x.floor() as i64,
                    "{v} {inv} {shift}"
                );
            }
        }
    }
}
