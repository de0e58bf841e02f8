//! Full-resolution "polish" of depths that the refiner did not touch.
//!
//! In sparse mode most pixels keep the backbone's coarse depth (one plane step of 128 planes is
//! centimetres at a few metres, and the upsampling adds a staircase). The polish re-matches each
//! such pixel at full resolution over a handful of planes around its current depth only: the
//! nearest plane of a lattice with `sub_steps` planes per coarse step, and `radius` lattice steps
//! either side (no neighbourhood, no wide search). It uses the refiner's kernel
//! ([`crate::refine_sparse`]'s ZNCC, warps shared by the pixels of a tile), and keeps a pixel's
//! polished depth only when the minimum is a clear one: inside the window (both neighbours
//! evaluated, so the parabola is fitted) and with a cost of at most `max_cost`. Elsewhere the
//! pixel's depth is NaN in the output (the caller keeps its own).
//!
//! **Slanted support planes** (`slanted`). The fronto-parallel window is exact only on surfaces
//! facing the camera. With `slanted`, each pixel's hypothesis is a plane: a plane of the
//! reference camera has an inverse depth affine in the pixel coordinates, so a least-squares
//! fit of `ρ = c + a·u + b·v` to the coarse inverse depth of the 3×3 low-resolution cells
//! around the pixel's cell gives both the slope (`∇ρ` per full-resolution pixel) and the
//! pixel's centre depth (the plane at the pixel, without the nearest upsampling's staircase).
//! The window is warped by that plane's homography, and the candidates are the planes of the
//! same slope shifted by lattice steps. Slopes are rounded to `slope_quantum` lattice steps
//! per pixel, so the pixels of a tile with the same rounded slope share their warps (a zero
//! slope is the fronto-parallel lattice). A fit is degenerate, and the pixel falls back to
//! the fronto-parallel window around the caller's centre, when a cell of the 3×3 has no
//! valid depth (or lies outside the map), when a residual of the fit is above
//! `fit_tolerance` coarse steps (the cells straddle a depth edge), or when the plane is seen at
//! more than `max_slant_deg` from its normal (grazing).
//!
//! **Keeping the centre** (`keep_margin`). With `Some(m)`, a pixel whose centre candidate (the
//! lattice plane nearest its centre depth) costs at most `max_cost` and at most `m` more than
//! the best candidate keeps its centre depth: the match must be clearly better to move it.
//!
//! **Depth edges** (`edge_neighbours`). The search around the pixel's own depth never reaches
//! the background where the coarse depth is "fattened" (the foreground's depth spilled over
//! it). With `n > 0` (default 1), a pixel whose cell's `(2n + 1)²` neighbourhood is a depth
//! edge also searches its neighbour cells' hypotheses that lie behind its own (each cell's
//! plane extended to the pixel, or its coarse depth), those more than a window apart, and keeps
//! the lowest cost: PatchMatch's propagation in its simplest form, in the one direction that
//! fattening needs (a window straddling an edge matches the nearer surface's texture, so the
//! coarse depth errs towards the foreground).
//!
//! **Filling in front** (`fill_radius`, [`fill_candidates`]). A structure thinner than the
//! coarse cells (a 5 mm cable 2 px wide at 2048 px) is missing from the coarse depth, so the
//! polish searches the background behind it, rejects the match, and drops the pixel. Its
//! neighbours on the structure that the polish or the refiner did match hold its depth. After
//! the view's bands, each pixel left without depth is polished once more (fronto-parallel,
//! without neighbour hypotheses) around the depth of its nearest pixel within `fill_radius` px
//! that lies in front of its own coarse depth, for `fill_rounds` rounds: each round reads the
//! depths the previous one left, so the fill runs along the structure. Its window is small
//! (`fill_window`, 3 × 3): a pixel beside the structure's edge whose window straddles the edge
//! would match at the structure's depth in the polish's 7 × 7 window (fattening it), but in a
//! 3 × 3 one only if the pixel shows the structure. A pixel *between* two such pixels (on
//! opposite sides of it) is a hole in the structure, and is held to the edge pixels' cost
//! limit; any other lies beside the structure's edge, and is held to `fill_extend_max_cost`
//! (by default the same). PatchMatch's propagation again, into the pixels that have no depth
//! and only from in front.
//!
//! As in the refiner, a pixel's result depends only on the pixel, its centre depth, its cell's
//! neighbourhood of the coarse depth and the sources, not on the tile or on which other pixels
//! are polished, so the output is the same at any thread count and tile size.

use crate::kernel::{Lists, PixelResult, Planes, RefStats, Refiner, Scratch, centre_of};
use crate::{RefineError, RefineInput, RefineOptions};
use rayon::prelude::*;
use retrofit_core::{Map2, valid_depth};

/// A pixel's hypothesis to polish: its tile `(row, col)`, its `(row, col)`, its index in the
/// input and the hypothesis' index among the pixel's (0: its own, then its neighbours').
type Entry = ((u32, u32), (u32, u32), u32, u32);

/// The [`Entry`] of the pixel `(col, row)` (index `i` in the input) in tiles of `tile` pixels,
/// for its hypothesis `j`.
fn entry(tile: usize, (col, row): (usize, usize), i: usize, j: usize) -> Entry {
    let u = |x: usize| x as u32;
    ((u(row / tile), u(col / tile)), (u(row), u(col)), u(i), u(j))
}

/// Options of [`polish_sparse`].
#[derive(Debug, Clone, PartialEq)]
pub struct PolishOptions {
    /// Lattice planes per coarse plane step, 1..=16.
    pub sub_steps: usize,
    /// Lattice steps searched on either side of the pixel's depth, 1..=16.
    pub radius: usize,
    /// ZNCC window side at full resolution (odd, 3..=31).
    pub window: usize,
    /// Aggregate as the mean of the best `best_k` source costs, ≥ 1.
    pub best_k: usize,
    /// Keep the polished depth only where its cost (1 − ZNCC) is at most this; in (0, 2].
    pub max_cost: f32,
    /// Work tiles of `tile × tile` full-resolution pixels (speed only, never a result), 4..=128.
    pub tile: usize,
    /// A minimum at the end of the window (the cost may fall further outside it) gets the
    /// window re-centred on it at most this many times, 0..=8.
    pub max_recentre: usize,
    /// What the caller does with a pixel whose polish was not accepted: true (default) drops it
    /// (no depth, so fusion never sees it), false keeps its depth. Not used by
    /// [`polish_sparse`].
    pub drop_rejected: bool,
    /// Slanted support planes fitted to the coarse depth (see the module docs) instead of
    /// fronto-parallel windows. Default on: on `synth --preset thin` at 2048×1365 it raises
    /// accuracy at 1 cm by 2 points on each of three seeds, and completeness, for about 1.1× the
    /// sparse CPU of the fronto-parallel polish; fountain-P11's points3D recall stays far above
    /// the pre-polish default's (issue 13, `benchmarks/RESULTS.md`).
    pub slanted: bool,
    /// Slanted planes: slopes are rounded to multiples of this many lattice steps (of inverse
    /// depth) per full-resolution pixel, so that pixels with similar planes share warps; in
    /// (0, 1].
    pub slope_quantum: f64,
    /// Slanted planes: a plane seen at more than this angle (degrees) between the viewing ray
    /// and its normal falls back to fronto-parallel; in (0, 90).
    pub max_slant_deg: f64,
    /// Slanted planes: the most a coarse cell's inverse depth may deviate from the plane fitted
    /// to its 3×3 neighbourhood, in coarse plane steps, for the fit to be used; > 0.
    pub fit_tolerance: f64,
    /// Keep the centre depth unless the best candidate costs more than this less than the
    /// centre candidate (`None`: always the best); finite, ≥ 0.
    pub keep_margin: Option<f32>,
    /// Depth edges: a pixel whose low-resolution cell has, in its 3×3 coarse neighbourhood, a
    /// depth more than `edge_tolerance` (relative) off another, or no valid depth, is an edge
    /// pixel; with `Some(c)` its polished depth is accepted only at a cost of at most `c` (a
    /// window straddling the edge matches the foreground's texture at a middling cost: the
    /// "fattened" foreground). `Some(0.0)` rejects every edge pixel; `None` (or `max_cost`):
    /// edge pixels are treated as the others. Default `Some(0.2)`: with slanted planes it
    /// raises accuracy by 0.5–0.7 points at every tolerance on three seeds of the thin scene
    /// (issue 13, `benchmarks/RESULTS.md`). In [0, `max_cost`].
    pub edge_max_cost: Option<f32>,
    /// What makes a cell an edge cell for `edge_max_cost` (relative depth range of its 3×3
    /// neighbourhood) and for `edge_neighbours` (of its `(2n + 1)²` neighbourhood); > 0.
    pub edge_tolerance: f64,
    /// Depth edges: `n > 0` gives an edge pixel (its cell's `(2n + 1)²` coarse neighbourhood
    /// is an edge in the sense of `edge_tolerance`) its neighbour cells' hypotheses too: each
    /// such cell's fitted plane (slanted, where not degenerate) or coarse depth, taken where it
    /// lies behind the pixel's own hypothesis (a deeper centre depth) and its lattice index is
    /// more than a window (`2 · radius` steps) from the pixel's own and the ones already taken,
    /// is searched ±`radius` like the pixel's own, and the pixel keeps the lowest cost of the
    /// interior minima. Where the coarse depth is "fattened" (the foreground's depth spills over
    /// the background), the background's depth is then a candidate, and the full-resolution
    /// window, mostly on the pixel's side of the edge, prefers it. 0 searches the pixel's own
    /// hypothesis only; 0..=2. Default 1: on `synth --preset thin` at 2048×1365 it raises
    /// completeness by 0.4–0.7 points and F1 @2 cm by 0.3 points on each of three seeds (above
    /// the full-resolution dense sweep's), for about 1.1× the CPU of the whole run; the
    /// hypotheses in front of the pixel's own, searched too until 2026-12-24, cost as much
    /// again and only lowered accuracy (issue 13, `benchmarks/RESULTS.md`).
    pub edge_neighbours: usize,
    /// Filling in front (see the module docs): a pixel left without depth is polished once
    /// more around the depth of its nearest pixel within this many pixels (the `(2r + 1)²`
    /// square) that lies more than `edge_tolerance` in front of its coarse depth; 0 turns the
    /// fill off, 0..=8. The caller runs it ([`fill_depth`]). Default 3, with `fill_rounds` 2,
    /// `fill_window` 3 and `fill_extend_max_cost` 0.2: on `synth --preset thin` at 2048×1365
    /// (seed 1) it takes the thin structures' completeness from 0.9723 / 0.9934 / 0.9959 to
    /// 0.9907 / 0.9966 / 0.9980 at 1 / 2 / 5 cm (issue 13, `benchmarks/RESULTS.md`). A larger
    /// radius and more rounds give more (5 and 3: 0.9931 / 0.9982 / 0.9996), for more CPU than
    /// the budget left.
    pub fill_radius: usize,
    /// Rounds of the fill, each from the depths the previous one left; 1..=4. Default 2.
    pub fill_rounds: usize,
    /// The ZNCC window side of the fill's polish (odd, 3..=31). Default 3: a pixel beside a
    /// structure's edge matches at the structure's depth in a 7 × 7 window that straddles the
    /// edge (the fattening that the polish removed), but in a 3 × 3 one only if it shows the
    /// structure itself. At the polish's 7 the fill had to hold those pixels to 0.1 (the edge
    /// limit cost seed 3's accuracy target); at 3 the edge limit for every candidate is as
    /// accurate and gives more of the thin structures (issue 13, `benchmarks/RESULTS.md`).
    pub fill_window: usize,
    /// The fill's cost limit for a pixel that is not between two depths in front of it (beside
    /// a structure's edge, where the match may be the fattened structure's); the pixels between
    /// two have the edge pixels' limit (`edge_max_cost`, else `max_cost`). `None` (or 0) fills
    /// only the pixels between two; in [0, `max_cost`]. Default `Some(0.2)`, the edge limit:
    /// with the fill's 3 × 3 window (`fill_window`) a stricter limit beside edges gains no
    /// accuracy and loses thin structures.
    pub fill_extend_max_cost: Option<f32>,
}

impl Default for PolishOptions {
    fn default() -> Self {
        Self {
            sub_steps: 2,
            radius: 2,
            window: 7,
            best_k: 2,
            max_cost: 0.5,
            tile: 16,
            max_recentre: 2,
            drop_rejected: true,
            slanted: true,
            slope_quantum: 0.0625,
            max_slant_deg: 85.0,
            fit_tolerance: 1.0,
            keep_margin: None,
            edge_max_cost: Some(0.2),
            edge_tolerance: 0.05,
            edge_neighbours: 1,
            fill_radius: 3,
            fill_rounds: 2,
            fill_window: 3,
            fill_extend_max_cost: Some(0.2),
        }
    }
}

impl PolishOptions {
    pub fn validate(&self) -> Result<(), RefineError> {
        let bad = |m: String| Err(RefineError::InvalidOptions(m));
        if !(1..=16).contains(&self.sub_steps) {
            return bad(format!(
                "polish sub_steps = {} not in 1..=16",
                self.sub_steps
            ));
        }
        if !(1..=16).contains(&self.radius) {
            return bad(format!("polish radius = {} not in 1..=16", self.radius));
        }
        if self.window.is_multiple_of(2) || !(3..=31).contains(&self.window) {
            return bad(format!(
                "polish window = {} must be odd in 3..=31",
                self.window
            ));
        }
        if self.best_k == 0 {
            return bad("polish best_k must be at least 1".into());
        }
        if !(self.max_cost > 0.0 && self.max_cost <= 2.0) {
            return bad(format!(
                "polish max_cost = {} must be in (0, 2]",
                self.max_cost
            ));
        }
        if self.max_recentre > 8 {
            return bad(format!("polish max_recentre = {} > 8", self.max_recentre));
        }
        if !(4..=128).contains(&self.tile) {
            return bad(format!("polish tile = {} not in 4..=128", self.tile));
        }
        if !(self.slope_quantum > 0.0 && self.slope_quantum <= 1.0) {
            return bad(format!(
                "polish slope_quantum = {} must be in (0, 1]",
                self.slope_quantum
            ));
        }
        if !(self.max_slant_deg > 0.0 && self.max_slant_deg < 90.0) {
            return bad(format!(
                "polish max_slant_deg = {} must be in (0, 90)",
                self.max_slant_deg
            ));
        }
        if !(self.fit_tolerance.is_finite() && self.fit_tolerance > 0.0) {
            return bad(format!(
                "polish fit_tolerance = {} must be finite and > 0",
                self.fit_tolerance
            ));
        }
        if let Some(m) = self.keep_margin
            && !(m.is_finite() && m >= 0.0)
        {
            return bad(format!("polish keep_margin = {m} must be finite and ≥ 0"));
        }
        if let Some(c) = self.edge_max_cost
            && !(c >= 0.0 && c <= self.max_cost)
        {
            return bad(format!(
                "polish edge_max_cost = {c} must be in [0, max_cost = {}]",
                self.max_cost
            ));
        }
        if !(self.edge_tolerance.is_finite() && self.edge_tolerance > 0.0) {
            return bad(format!(
                "polish edge_tolerance = {} must be finite and > 0",
                self.edge_tolerance
            ));
        }
        if self.edge_neighbours > 2 {
            return bad(format!(
                "polish edge_neighbours = {} not in 0..=2",
                self.edge_neighbours
            ));
        }
        if self.fill_radius > 8 {
            return bad(format!(
                "polish fill_radius = {} not in 0..=8",
                self.fill_radius
            ));
        }
        if !(1..=4).contains(&self.fill_rounds) {
            return bad(format!(
                "polish fill_rounds = {} not in 1..=4",
                self.fill_rounds
            ));
        }
        if self.fill_window.is_multiple_of(2) || !(3..=31).contains(&self.fill_window) {
            return bad(format!(
                "polish fill_window = {} must be odd in 3..=31",
                self.fill_window
            ));
        }
        if let Some(c) = self.fill_extend_max_cost
            && !(c >= 0.0 && c <= self.max_cost)
        {
            return bad(format!(
                "polish fill_extend_max_cost = {c} must be in [0, max_cost = {}]",
                self.max_cost
            ));
        }
        Ok(())
    }

    /// The options of the fill's polish for its candidates `between` two depths in front or
    /// not: these, with the `fill_window`, fronto-parallel (the candidate is a neighbour's
    /// depth, not a plane fitted to the coarse depth), without re-centring (a minimum at the
    /// end of the window is not the neighbour's surface), without neighbour hypotheses and
    /// without a fill of its own, and with the edge pixels' cost limit (a pixel with a depth
    /// in front of its own a few pixels away is at a depth edge) or, beside the edge,
    /// `fill_extend_max_cost`. `None` where that limit is 0 or unset: those candidates are not
    /// polished.
    pub fn for_fill(&self, between: bool) -> Option<Self> {
        let limit = match between {
            true => self.edge_max_cost.unwrap_or(self.max_cost),
            false => self
                .fill_extend_max_cost?
                .min(self.edge_max_cost.unwrap_or(f32::INFINITY)),
        };
        if limit.is_nan() || limit <= 0.0 {
            return None;
        }
        Some(Self {
            window: self.fill_window,
            max_recentre: 0,
            slanted: false,
            edge_neighbours: 0,
            fill_radius: 0,
            max_cost: limit,
            edge_max_cost: self.edge_max_cost.map(|c| c.min(limit)),
            ..self.clone()
        })
    }

    /// The refiner options whose kernel the polish runs.
    fn kernel(&self) -> RefineOptions {
        RefineOptions {
            sub_steps: self.sub_steps,
            window: self.window,
            best_k: self.best_k,
            coarse_stride: 1,
            ..RefineOptions::default()
        }
    }
}

/// One entry per polished pixel, in the order of `input.selected`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PolishOutput {
    /// The polished depth where it was accepted, NaN elsewhere.
    pub depth: Vec<f32>,
    /// The cost (1 − ZNCC) at the best candidate (NaN where none could be matched).
    pub best_cost: Vec<f32>,
    /// Pixels whose polished depth was accepted.
    pub accepted: usize,
    /// Pixels matched with a slanted plane (a non-zero rounded slope).
    pub slanted: usize,
    /// Pixels that kept their centre depth (`keep_margin`).
    pub kept: usize,
    /// Edge pixels (only counted with `edge_max_cost`).
    pub edge: usize,
    /// Neighbour hypotheses searched (`edge_neighbours`).
    pub neighbour_hypotheses: usize,
    /// Pixels whose result came from a neighbour's hypothesis (`edge_neighbours`).
    pub from_neighbours: usize,
}

/// The bias of a slanted family's indices (so that they stay positive).
const SLANT_BIAS: f64 = (1u64 << 30) as f64;

/// The plane `ρ = c + a·(u − u₀) + b·(v − v₀)` fitted to the coarse inverse depth of a cell's
/// 3×3 neighbourhood (low-resolution continuous coordinates, `(u₀, v₀)` the cell's centre).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct CellPlane {
    pub(crate) a: f64,
    pub(crate) b: f64,
    pub(crate) c: f64,
}

/// Per-cell values of the cell rows `row0..row0 + cells.len() / width` of a low-resolution map
/// (a band's rows only, so that a full-resolution "coarse" map, as dense mode's, is not worked
/// whole for every band).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct CellRows<T> {
    row0: usize,
    width: usize,
    cells: Vec<T>,
}

impl<T: Copy> CellRows<T> {
    /// The value of cell `(x, y)`; `None` outside the rows held or the map.
    pub(crate) fn get(&self, x: usize, y: usize) -> Option<T> {
        if x >= self.width || y < self.row0 {
            return None;
        }
        self.cells.get((y - self.row0) * self.width + x).copied()
    }
}

/// The cell rows of the pixels `pixels` (full-resolution `(col, row)`).
fn cell_rows(refiner: &Refiner, pixels: &[(u32, u32)]) -> std::ops::Range<usize> {
    let rows = pixels
        .iter()
        .map(|&(c, r)| cell_of(refiner, (c as usize, r as usize)).1);
    match (rows.clone().min(), rows.max()) {
        (Some(lo), Some(hi)) => lo..hi + 1,
        _ => 0..0,
    }
}

/// [`fit_cell_planes`] of the refiner's coarse depth at `tolerance` coarse plane steps.
fn coarse_fits(
    refiner: &Refiner,
    tolerance: f64,
    rows: std::ops::Range<usize>,
) -> CellRows<Option<CellPlane>> {
    let lattice = refiner.lattice;
    let coarse_step = (lattice.step * lattice.sub as f64).abs();
    fit_cell_planes(&refiner.input.coarse.depth, tolerance * coarse_step, rows)
}

/// The plane fitted to the 3×3 cells around every cell of the rows `rows` of `depth` (`None`
/// where degenerate: a neighbour outside the map or without a positive finite depth, or a
/// residual above `tolerance` in inverse depth).
pub(crate) fn fit_cell_planes(
    depth: &Map2<f32>,
    tolerance: f64,
    rows: std::ops::Range<usize>,
) -> CellRows<Option<CellPlane>> {
    let (lw, lh) = (depth.width(), depth.height());
    let rows = rows.start.min(lh)..rows.end.min(lh);
    let mut out = CellRows {
        row0: rows.start,
        width: lw,
        cells: vec![None; lw * rows.len()],
    };
    if lw < 3 || lh < 3 {
        return out;
    }
    let mut rho = [0.0f64; 9];
    for y in rows.start.max(1)..rows.end.min(lh - 1) {
        'cell: for x in 1..lw - 1 {
            for (i, r) in rho.iter_mut().enumerate() {
                let z = *depth.get(x + i % 3 - 1, y + i / 3 - 1);
                if !valid_depth(z) {
                    continue 'cell;
                }
                *r = 1.0 / f64::from(z);
            }
            // the 3×3 design is orthogonal: a = Σ du·ρ / 6, b = Σ dv·ρ / 6, c = mean
            let (mut sa, mut sb, mut sc) = (0.0, 0.0, 0.0);
            for (i, &r) in rho.iter().enumerate() {
                let (du, dv) = ((i % 3) as f64 - 1.0, (i / 3) as f64 - 1.0);
                sa += du * r;
                sb += dv * r;
                sc += r;
            }
            let p = CellPlane {
                a: sa / 6.0,
                b: sb / 6.0,
                c: sc / 9.0,
            };
            let worst = rho.iter().enumerate().fold(0.0f64, |m, (i, &r)| {
                let (du, dv) = ((i % 3) as f64 - 1.0, (i / 3) as f64 - 1.0);
                m.max((r - (p.c + p.a * du + p.b * dv)).abs())
            });
            if worst <= tolerance {
                out.cells[(y - out.row0) * lw + x] = Some(p);
            }
        }
    }
    out
}

/// Whether each cell of the rows `rows` of `depth` is an edge cell: a cell of its `(2n + 1)²`
/// neighbourhood (clamped to the map) without a positive finite depth, or a depth range above
/// `tolerance` (relative).
pub(crate) fn edge_cells(
    depth: &Map2<f32>,
    tolerance: f64,
    n: usize,
    rows: std::ops::Range<usize>,
) -> CellRows<bool> {
    let (lw, lh) = (depth.width(), depth.height());
    let rows = rows.start.min(lh)..rows.end.min(lh);
    let mut out = CellRows {
        row0: rows.start,
        width: lw,
        cells: vec![false; lw * rows.len()],
    };
    for y in rows.clone() {
        for x in 0..lw {
            let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
            let mut hole = false;
            for yy in y.saturating_sub(n)..(y + n + 1).min(lh) {
                for xx in x.saturating_sub(n)..(x + n + 1).min(lw) {
                    let z = *depth.get(xx, yy);
                    hole |= !valid_depth(z);
                    lo = lo.min(f64::from(z));
                    hi = hi.max(f64::from(z));
                }
            }
            out.cells[(y - rows.start) * lw + x] = hole || hi > lo * (1.0 + tolerance);
        }
    }
    out
}

/// A pixel's hypothesis: the rounded slope that keys its plane family ((0, 0) =
/// fronto-parallel; [`family`]), the pixel's centre index in the family, and its centre depth.
/// (Small: a band holds millions of them.)
#[derive(Debug, Clone, Copy)]
struct Hypothesis {
    key: (i32, i32),
    k: u32,
    centre: f32,
}

/// The plane family of the rounded slope `key`: slopes in multiples of `quantum` lattice steps
/// (of inverse depth) per full-resolution pixel; `(0, 0)` is the fronto-parallel lattice.
fn family(refiner: &Refiner, key: (i32, i32), quantum: f64) -> Planes {
    if key == (0, 0) {
        return refiner.fronto;
    }
    let lattice = refiner.lattice;
    let q = quantum * lattice.step;
    Planes {
        rho0: lattice.rho0,
        step: lattice.step,
        bias: SLANT_BIAS,
        slope: (f64::from(key.0) * q, f64::from(key.1) * q),
        len: 1usize << 31,
    }
}

/// The low-resolution cell of the full-resolution pixel `(col, row)`.
fn cell_of(refiner: &Refiner, (col, row): (usize, usize)) -> (usize, usize) {
    let coarse = &refiner.input.coarse.depth;
    let (lw, lh) = (coarse.width(), coarse.height());
    let (sx, sy) = (lw as f64 / refiner.w as f64, lh as f64 / refiner.h as f64);
    let (x, y) = centre_of((col, row));
    (
        ((x * sx) as usize).min(lw - 1),
        ((y * sy) as usize).min(lh - 1),
    )
}

/// The pixel `(col, row)`'s slanted hypothesis from the fitted plane of the cell `(cx, cy)`
/// (its own, or a neighbour's, extended to the pixel), or `None` where it falls back to the
/// fronto-parallel window (no fit, grazing, an index out of range).
fn slanted_hypothesis(
    refiner: &Refiner,
    fits: &CellRows<Option<CellPlane>>,
    (col, row): (usize, usize),
    (cx, cy): (usize, usize),
    opts: &PolishOptions,
) -> Option<Hypothesis> {
    let coarse = &refiner.input.coarse.depth;
    let (lw, lh) = (coarse.width(), coarse.height());
    let (sx, sy) = (lw as f64 / refiner.w as f64, lh as f64 / refiner.h as f64);
    let (x, y) = centre_of((col, row));
    let p = fits.get(cx, cy)??;
    let (du, dv) = (x * sx - (cx as f64 + 0.5), y * sy - (cy as f64 + 0.5));
    let rho = p.c + p.a * du + p.b * dv;
    if !(rho.is_finite() && rho > 0.0) {
        return None;
    }
    let slope = (p.a * sx, p.b * sy);
    // the angle between the viewing ray and the plane's normal: with ρ = mᵀx̃ the plane is
    // (Kᵀm)ᵀX = 1, and the ray K⁻¹x̃ meets it with cos θ = ρ / (|Kᵀm| |K⁻¹x̃|)
    let cam = refiner.input.reference.camera;
    let m = (slope.0, slope.1, rho - slope.0 * x - slope.1 * y);
    let n = (
        cam.fx * m.0,
        cam.fy * m.1,
        cam.cx * m.0 + cam.cy * m.1 + m.2,
    );
    let ray = ((x - cam.cx) / cam.fx, (y - cam.cy) / cam.fy, 1.0);
    let norm = |v: (f64, f64, f64)| (v.0 * v.0 + v.1 * v.1 + v.2 * v.2).sqrt();
    let cos = rho / (norm(n) * norm(ray));
    if cos.is_nan() || cos < opts.max_slant_deg.to_radians().cos() {
        return None;
    }
    let lattice = refiner.lattice;
    let q = opts.slope_quantum * lattice.step;
    let (gx, gy) = ((slope.0 / q).round(), (slope.1 / q).round());
    if !(gx.abs() < 1e6 && gy.abs() < 1e6) {
        return None;
    }
    let key = (gx as i32, gy as i32);
    let centre = (1.0 / rho) as f32;
    if key == (0, 0) {
        let k = lattice.index_of_depth(f64::from(centre))?;
        return Some(Hypothesis {
            key,
            k: k as u32,
            centre,
        });
    }
    let k = index_through(&family(refiner, key, opts.slope_quantum), rho, (x, y), opts)?;
    Some(Hypothesis { key, k, centre })
}

/// The index of the plane of the slanted family `planes` through the inverse depth `rho` at
/// the continuous coordinate `(x, y)`, where the search from it (±`radius`, re-centred at most
/// `max_recentre` times) stays inside the family; `None` elsewhere.
fn index_through(
    planes: &Planes,
    rho: f64,
    (x, y): (f64, f64),
    opts: &PolishOptions,
) -> Option<u32> {
    let k = ((rho - planes.slope.0 * x - planes.slope.1 * y - planes.rho0) / planes.step
        + planes.bias)
        .round();
    let r = opts.radius as f64 * f64::from(opts.max_recentre as u32 + 1);
    (k > r && k + r < planes.len as f64).then_some(k as u32)
}

/// A candidate of the fill ([`fill_candidates`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FillCandidate {
    pub col: u32,
    pub row: u32,
    /// The depth to polish around: the nearest depth in front.
    pub depth: f32,
    /// Whether two depths in front lie on opposite sides of the pixel (a hole in a structure);
    /// else the pixel is beside the structure's edge.
    pub between: bool,
}

/// The fill's candidates ([`PolishOptions::fill_radius`]) in row-major order: each pixel of
/// `depth` without a depth (NaN, or not > 0) whose `coarse` depth (the same size, the
/// backbone's depth at full resolution) is valid, and that has, within `radius` pixels (the
/// `(2·radius + 1)²` square, clamped at the border), a depth more than `tolerance` (relative)
/// in front of that coarse depth. Its depth is the nearest such pixel's (the first in
/// row-major order among the equally near); it is `between` where two of them lie on opposite
/// sides of the pixel, within about 25° of one line (cos < −0.9). A candidate that is in
/// `previous` (the last round's polished candidates, in row-major order) is left out. Without
/// `classify`, `between` is not worked out and is false for every candidate (for a fill that
/// holds both kinds to the same options). Linear in the pixels (at most 289 reads each, and
/// with `classify` pairs of those in front).
pub fn fill_candidates(
    depth: &Map2<f32>,
    coarse: &Map2<f32>,
    tolerance: f64,
    radius: usize,
    previous: &[FillCandidate],
    classify: bool,
) -> Result<Vec<FillCandidate>, RefineError> {
    let (w, h) = (depth.width(), depth.height());
    if (coarse.width(), coarse.height()) != (w, h) {
        return Err(RefineError::InvalidInput(format!(
            "fill: a {}×{} coarse depth for a {w}×{h} depth map",
            coarse.width(),
            coarse.height()
        )));
    }
    let d = depth.as_slice();
    // the square's offsets nearest first, row-major among the equally near: the first one in
    // front is the nearest (the scan stops there unless the candidates are classified)
    let rad = radius as i64;
    let mut by_distance: Vec<(i64, i64)> = (-rad..=rad)
        .flat_map(|dy| (-rad..=rad).map(move |dx| (dx, dy)))
        .collect();
    by_distance.sort_by_key(|&(dx, dy)| (dx * dx + dy * dy, dy, dx));
    let mut mins = RowMins::new(w, h, radius);
    let mut tried = previous.iter().peekable();
    let mut out = Vec::new();
    let mut offsets: Vec<(i64, i64)> = Vec::with_capacity(by_distance.len());
    for r in 0..h {
        mins.advance_to(depth, r);
        for c in 0..w {
            let z0 = *coarse.get(c, r);
            if valid_depth(d[r * w + c]) || !valid_depth(z0) {
                continue;
            }
            let front = f64::from(z0) / (1.0 + tolerance);
            // no depth in the square lies in front: no scan
            if f64::from(mins.square_min(c, r)) >= front {
                continue;
            }
            offsets.clear();
            let mut nearest = None;
            for &(dx, dy) in &by_distance {
                let (cc, rr) = (c as i64 + dx, r as i64 + dy);
                if cc < 0 || rr < 0 || cc >= w as i64 || rr >= h as i64 {
                    continue;
                }
                let z = d[rr as usize * w + cc as usize];
                if valid_depth(z) && f64::from(z) < front {
                    nearest = nearest.or(Some(z));
                    if !classify {
                        break;
                    }
                    offsets.push((dx, dy));
                }
            }
            let Some(z) = nearest else {
                continue;
            };
            let (col, row) = (c as u32, r as u32);
            while tried.next_if(|t| (t.row, t.col) < (row, col)).is_some() {}
            let cand = FillCandidate {
                col,
                row,
                depth: z,
                between: classify && bracketed(&offsets),
            };
            if tried.peek().is_some_and(|&&t| t == cand) {
                continue;
            }
            out.push(cand);
        }
    }
    Ok(out)
}

/// The smallest valid depth (finite, > 0; else `+∞`) of each pixel's `2·radius + 1` columns
/// (clamped at the border), for the `2·radius + 1` rows around the current one: a ring of rows,
/// so that the fill's candidates skip, with `2·radius + 1` reads, the pixels that have no
/// depth in front in their square.
struct RowMins {
    width: usize,
    height: usize,
    radius: usize,
    /// Row `k` of the depth map is at `(k % (2·radius + 1)) · width`.
    ring: Vec<f32>,
    /// Rows below this one are in the ring.
    next: usize,
    /// One padded row (scratch).
    padded: Vec<f32>,
}

impl RowMins {
    fn new(width: usize, height: usize, radius: usize) -> Self {
        Self {
            width,
            height,
            radius,
            ring: vec![f32::INFINITY; width * (2 * radius + 1)],
            next: 0,
            padded: Vec::with_capacity(width + 2 * radius),
        }
    }

    /// Puts rows up to `r + radius` (clamped) of `depth` in the ring.
    fn advance_to(&mut self, depth: &Map2<f32>, r: usize) {
        let (w, k) = (self.width, 2 * self.radius + 1);
        let last = (r + self.radius).min(self.height - 1);
        while self.next <= last {
            // the row with +∞ for invalid depths, padded with `radius` +∞ on each side
            self.padded.clear();
            self.padded.resize(self.radius, f32::INFINITY);
            self.padded
                .extend(depth.row(self.next).iter().map(|&z| match valid_depth(z) {
                    true => z,
                    false => f32::INFINITY,
                }));
            self.padded.resize(w + 2 * self.radius, f32::INFINITY);
            let slot = &mut self.ring[(self.next % k) * w..][..w];
            slot.fill(f32::INFINITY);
            for o in 0..k {
                for (a, &b) in slot.iter_mut().zip(&self.padded[o..o + w]) {
                    *a = a.min(b);
                }
            }
            self.next += 1;
        }
    }

    /// The smallest valid depth in pixel `(c, r)`'s square.
    fn square_min(&self, c: usize, r: usize) -> f32 {
        let k = 2 * self.radius + 1;
        (r.saturating_sub(self.radius)..(r + self.radius + 1).min(self.height))
            .map(|rr| self.ring[(rr % k) * self.width + c])
            .fold(f32::INFINITY, f32::min)
    }
}

/// Whether two of `offsets` (from a pixel) lie on opposite sides of it, within about 25° of
/// one line (cos < −0.9): the pixel is a hole inside a structure, between two of its pixels,
/// not beside its edge (where a fill would fatten it).
fn bracketed(offsets: &[(i64, i64)]) -> bool {
    offsets.iter().enumerate().any(|(k, &(ax, ay))| {
        offsets[k + 1..].iter().any(|&(bx, by)| {
            let dot = ax * bx + ay * by;
            dot < 0 && 100 * dot * dot > 81 * (ax * ax + ay * ay) * (bx * bx + by * by)
        })
    })
}

/// The fill (see the module docs) of a view's final `depth` map, in place: `opts.fill_rounds`
/// rounds, each polishing the [`fill_candidates`] of the depths the round before left (with
/// [`PolishOptions::for_fill`]'s options for their kind), `rows` rows of them at a time
/// (memory only: a pixel's polish depends on no other pixel). `polish(pixels, centres, opts)`
/// is [`polish_sparse`] on the view's input for those pixels, returning its depths. `coarse`
/// is the backbone's depth at `depth`'s size. Returns how many pixels got a depth.
pub fn fill_depth(
    depth: &mut Map2<f32>,
    coarse: &Map2<f32>,
    opts: &PolishOptions,
    rows: usize,
    mut polish: impl FnMut(&[(u32, u32)], &[f32], &PolishOptions) -> Result<Vec<f32>, RefineError>,
) -> Result<usize, RefineError> {
    if opts.fill_radius == 0 {
        return Ok(0);
    }
    let (hole, beside) = (opts.for_fill(true), opts.for_fill(false));
    // where both kinds have the same options the candidates are not told apart (the same
    // results: a pixel's polish does not depend on the others polished with it)
    let classify = hole != beside;
    let kinds = match classify {
        true => vec![(true, hole), (false, beside)],
        false => vec![(false, beside)],
    };
    let rows = rows.max(1);
    let mut previous = Vec::new();
    let mut filled = 0;
    for _ in 0..opts.fill_rounds {
        let mut cands = fill_candidates(
            depth,
            coarse,
            opts.edge_tolerance,
            opts.fill_radius,
            &previous,
            classify,
        )?;
        if cands.is_empty() {
            break;
        }
        let mut got = Vec::new();
        for band in cands.chunk_by(|a, b| a.row as usize / rows == b.row as usize / rows) {
            for (between, fopts) in &kinds {
                let Some(fopts) = fopts else {
                    continue;
                };
                let (pixels, centres): (Vec<(u32, u32)>, Vec<f32>) = band
                    .iter()
                    .filter(|x| x.between == *between)
                    .map(|x| ((x.col, x.row), x.depth))
                    .unzip();
                if pixels.is_empty() {
                    continue;
                }
                let out = polish(&pixels, &centres, fopts)?;
                got.extend(pixels.into_iter().zip(out).filter(|(_, d)| valid_depth(*d)));
            }
        }
        // written after the round: its candidates all read the depths of the round before
        filled += got.len();
        for ((c, r), d) in got {
            *depth.get_mut(c as usize, r as usize) = d;
        }
        // the next round skips the candidates polished (not those of a kind without a limit)
        cands.retain(|x| kinds.iter().any(|(b, o)| *b == x.between && o.is_some()));
        previous = cands;
    }
    Ok(filled)
}

/// Polishes the depths `centres[i]` of the pixels `input.selected[i]` (see the module docs);
/// `input.coarse` gives the slanted planes (`opts.slanted`). Deterministic; parallel over
/// tiles.
pub fn polish_sparse(
    input: &RefineInput,
    centres: &[f32],
    opts: &PolishOptions,
) -> Result<PolishOutput, RefineError> {
    opts.validate()?;
    if centres.len() != input.selected.len() {
        return Err(RefineError::InvalidInput(format!(
            "{} centre depths for {} pixels",
            centres.len(),
            input.selected.len()
        )));
    }
    let kopts = opts.kernel();
    let refiner = Refiner::new(input, &kopts)?;
    let lattice = refiner.lattice;
    // the cell rows of the pixels; the fits also cover their neighbours' rows
    let own_rows = cell_rows(&refiner, input.selected);
    let lh = input.coarse.depth.height();
    let nb = opts.edge_neighbours;
    let fits = (opts.slanted && !input.coarse.depth.is_empty()).then(|| {
        let rows = own_rows.start.saturating_sub(nb)..(own_rows.end + nb).min(lh);
        coarse_fits(&refiner, opts.fit_tolerance, rows)
    });
    // a pixel without a usable centre depth is not polished, slanted or not
    let hypothesis = |i: usize, (c, r): (usize, usize)| -> Option<Hypothesis> {
        let k = lattice.index_of_depth(f64::from(centres[i]))?;
        if let Some(fits) = &fits
            && let Some(h) =
                slanted_hypothesis(&refiner, fits, (c, r), cell_of(&refiner, (c, r)), opts)
        {
            return Some(h);
        }
        Some(Hypothesis {
            key: (0, 0),
            k: k as u32,
            centre: centres[i],
        })
    };
    // the edge pixels' neighbour hypotheses
    let nb_edge = (nb > 0 && !input.coarse.depth.is_empty()).then(|| {
        edge_cells(
            &input.coarse.depth,
            opts.edge_tolerance,
            nb,
            own_rows.clone(),
        )
    });
    let neighbours = |(c, r): (usize, usize), own: &Hypothesis| -> Vec<Hypothesis> {
        let mut out = Vec::new();
        let Some(nb_edge) = &nb_edge else {
            return out;
        };
        let coarse = &input.coarse.depth;
        let (lw, lh) = (coarse.width(), coarse.height());
        let (cx, cy) = cell_of(&refiner, (c, r));
        if nb_edge.get(cx, cy) != Some(true) {
            return out;
        }
        let far = 2 * opts.radius;
        let index = |h: &Hypothesis| lattice.index_of_depth(f64::from(h.centre));
        let mut taken: Vec<usize> = index(own).into_iter().collect();
        for yy in cy.saturating_sub(nb)..(cy + nb + 1).min(lh) {
            for xx in cx.saturating_sub(nb)..(cx + nb + 1).min(lw) {
                if (xx, yy) == (cx, cy) {
                    continue;
                }
                let h = fits
                    .as_ref()
                    .and_then(|f| slanted_hypothesis(&refiner, f, (c, r), (xx, yy), opts));
                let h = h.or_else(|| {
                    let z = *coarse.get(xx, yy);
                    lattice.index_of_depth(f64::from(z)).map(|k| Hypothesis {
                        key: (0, 0),
                        k: k as u32,
                        centre: z,
                    })
                });
                // only the surfaces behind the pixel's own: the fattened foreground hides them
                let Some(h) = h.filter(|h| h.centre > own.centre) else {
                    continue;
                };
                let Some(k) = index(&h) else { continue };
                if taken.iter().all(|&t| t.abs_diff(k) > far) {
                    taken.push(k);
                    out.push(h);
                }
            }
        }
        out
    };
    // pixels with a usable centre (and their neighbour hypotheses), by tile then row then
    // column
    let t = opts.tile;
    // (sized up front: a band holds millions of hypotheses, and growing the vector copies it)
    let mut order: Vec<(Entry, Hypothesis)> = Vec::with_capacity(input.selected.len());
    for (i, &(c, r)) in input.selected.iter().enumerate() {
        let (c, r) = (c as usize, r as usize);
        let Some(h) = hypothesis(i, (c, r)) else {
            continue;
        };
        order.push((entry(t, (c, r), i, 0), h));
        for (j, x) in neighbours((c, r), &h).into_iter().enumerate() {
            order.push((entry(t, (c, r), i, j + 1), x));
        }
    }
    let mut results = polish_tiles(&refiner, &mut order, opts);
    let n = input.selected.len();
    // the edge pixels' cost limit
    let edge: Vec<bool> = match opts.edge_max_cost {
        Some(_) if !input.coarse.depth.is_empty() => {
            let cells = edge_cells(
                &input.coarse.depth,
                opts.edge_tolerance,
                1,
                own_rows.clone(),
            );
            input
                .selected
                .iter()
                .map(|&(c, r)| {
                    let (cx, cy) = cell_of(&refiner, (c as usize, r as usize));
                    cells.get(cx, cy).unwrap_or(false)
                })
                .collect()
        }
        _ => Vec::new(),
    };
    let mut out = PolishOutput {
        depth: vec![f32::NAN; n],
        best_cost: vec![f32::NAN; n],
        slanted: order
            .iter()
            .filter(|e| e.0.3 == 0 && e.1.key != (0, 0))
            .count(),
        edge: edge.iter().filter(|&&e| e).count(),
        neighbour_hypotheses: order.iter().filter(|e| e.0.3 > 0).count(),
        ..PolishOutput::default()
    };
    // per pixel, its own result unless a neighbour hypothesis' interior minimum costs less
    // (the results come by pixel, own first: each tile's are sorted back into hypothesis order)
    let mut chosen: Vec<Option<(usize, PixelResult, bool)>> = vec![None; n];
    results.sort_unstable_by_key(|e| (e.0, e.1));
    for (i, j, res, kept) in results {
        match &mut chosen[i] {
            slot @ None => *slot = Some((j, res, kept)),
            Some((best_j, best, best_kept)) => {
                let eligible = *best_kept || (!best.at_window_end && best.cost.is_finite());
                if !res.at_window_end && res.cost.is_finite() && (!eligible || res.cost < best.cost)
                {
                    (*best_j, *best, *best_kept) = (j, res, false);
                }
            }
        }
    }
    for (i, (j, res, kept)) in chosen
        .into_iter()
        .enumerate()
        .filter_map(|(i, x)| x.map(|x| (i, x)))
    {
        out.from_neighbours += usize::from(j > 0);
        out.best_cost[i] = res.cost;
        let limit = match opts.edge_max_cost {
            Some(c) if edge.get(i).copied().unwrap_or(false) => c,
            _ => opts.max_cost,
        };
        if kept && !(limit < opts.max_cost && res.cost > limit) {
            out.depth[i] = res.depth;
            out.accepted += 1;
            out.kept += 1;
        } else if !kept && !res.at_window_end && res.cost.is_finite() && res.cost <= limit {
            out.depth[i] = res.depth;
            out.accepted += 1;
        }
    }
    Ok(out)
}

/// Polishes the hypotheses `order` (sorted here by tile, then pixel), in parallel over tiles;
/// within a tile the pixels of one rounded slope share their warps. The results of
/// [`polish_group`], in no particular order.
fn polish_tiles(
    refiner: &Refiner,
    order: &mut [(Entry, Hypothesis)],
    opts: &PolishOptions,
) -> Vec<(usize, usize, PixelResult, bool)> {
    order.sort_unstable_by_key(|e| e.0);
    let tiles: Vec<&[(Entry, Hypothesis)]> = order.chunk_by(|a, b| a.0.0 == b.0.0).collect();
    let results: Vec<Vec<(usize, usize, PixelResult, bool)>> = tiles
        .par_iter()
        .map_init(Scratch::default, |sc, tile| {
            let mut groups: Vec<&(Entry, Hypothesis)> = tile.iter().collect();
            groups.sort_by_key(|e| e.1.key);
            let mut out = Vec::with_capacity(tile.len());
            for g in groups.chunk_by(|a, b| a.1.key == b.1.key) {
                out.extend(polish_group(refiner, sc, g, opts));
            }
            out
        })
        .collect();
    let mut out = Vec::with_capacity(order.len());
    for r in results {
        out.extend(r);
    }
    out
}

/// The refiner's slanted pass ([`RefineOptions::slanted`]) over its results `depth` and `cost`
/// (per pixel of `refiner.input.selected`), in place. A pixel with a positive finite depth
/// whose cell's fitted plane is slanted is searched in that plane's family on the refiner's
/// lattice, ±`sub_steps` lattice steps (one coarse step) around the plane through its depth,
/// re-centred at most `max_recentre` times where the minimum costs at most the wide-search
/// threshold; an interior minimum that costs less than `cost[i]` replaces `depth[i]` and
/// `cost[i]`. Returns how many were replaced. Per pixel, so independent of the tiling.
pub(crate) fn slanted_pass(refiner: &Refiner, depth: &mut [f32], cost: &mut [f32]) -> usize {
    let input = refiner.input;
    let kopts = refiner.opts;
    if input.coarse.depth.is_empty() {
        return 0;
    }
    let polish = PolishOptions::default();
    // the polish's slope quantum and fit tolerance, in coarse steps
    let per_coarse = kopts.sub_steps as f64 / polish.sub_steps as f64;
    let opts = PolishOptions {
        radius: kopts.sub_steps,
        window: kopts.window,
        best_k: kopts.best_k,
        max_cost: kopts.wide_search_threshold.clamp(f32::MIN_POSITIVE, 2.0),
        max_recentre: kopts.max_recentre,
        slope_quantum: (polish.slope_quantum * per_coarse).min(1.0),
        keep_margin: None,
        ..polish
    };
    let fits = coarse_fits(
        refiner,
        opts.fit_tolerance,
        cell_rows(refiner, input.selected),
    );
    let t = opts.tile;
    let mut order: Vec<(Entry, Hypothesis)> = input
        .selected
        .iter()
        .enumerate()
        .filter_map(|(i, &(c, r))| {
            let (c, r) = (c as usize, r as usize);
            if !valid_depth(depth[i]) {
                return None;
            }
            let z = f64::from(depth[i]);
            let h = slanted_hypothesis(refiner, &fits, (c, r), cell_of(refiner, (c, r)), &opts)?;
            if h.key == (0, 0) {
                return None;
            }
            // the family's plane through the refined depth
            let planes = family(refiner, h.key, opts.slope_quantum);
            let k = index_through(&planes, 1.0 / z, centre_of((c, r)), &opts)?;
            let h = Hypothesis {
                k,
                centre: depth[i],
                ..h
            };
            Some((entry(t, (c, r), i, 0), h))
        })
        .collect();
    let mut replaced = 0;
    for (i, _, res, _) in polish_tiles(refiner, &mut order, &opts) {
        if !res.at_window_end && res.cost.is_finite() && (cost[i].is_nan() || res.cost < cost[i]) {
            depth[i] = res.depth;
            cost[i] = res.cost;
            replaced += 1;
        }
    }
    replaced
}

/// Polishes the hypotheses of one tile that share a plane family; per hypothesis its pixel's
/// index, its index among the pixel's, its result and whether it kept its centre depth (then
/// `result.depth` is that depth).
fn polish_group(
    refiner: &Refiner,
    sc: &mut Scratch,
    group: &[&(Entry, Hypothesis)],
    opts: &PolishOptions,
) -> Vec<(usize, usize, PixelResult, bool)> {
    let planes = family(refiner, group[0].1.key, opts.slope_quantum);
    let r = opts.radius;
    let pixels: Vec<(usize, usize)> = group
        .iter()
        .map(|e| (e.0.1.1 as usize, e.0.1.0 as usize))
        .collect();
    let stats: Vec<RefStats> = pixels
        .iter()
        .map(|&(c, r)| refiner.ref_stats(c, r))
        .collect();
    let mut lists = Lists::default();
    for e in group {
        let (lo, hi) = planes.window_around(e.1.k, r);
        lists.push(lo..=hi);
    }
    let costs = refiner.costs_lists(sc, &pixels, &stats, &lists, &planes);
    // the centre candidate's cost, for `keep_margin`
    let centre_cost: Vec<f32> = group
        .iter()
        .enumerate()
        .map(|(p, e)| {
            let lo = lists.get(p)[0];
            costs[lists.range(p)][(e.1.k - lo) as usize]
        })
        .collect();
    // the polish needs only the minimum (no softmax)
    let mut rs: Vec<PixelResult> = (0..lists.len())
        .map(|p| refiner.minimum(&costs[lists.range(p)], lists.get(p), &planes, pixels[p]))
        .collect();
    // per pixel the costs known so far: its first candidate and the costs of the consecutive
    // candidates from it (a pixel's cost does not depend on the group, so a re-centred window
    // takes the candidates it shares with the previous ones from here: the same bits)
    let mut known: Vec<(u32, Vec<f32>)> = (0..group.len())
        .map(|p| (lists.get(p)[0], costs[lists.range(p)].to_vec()))
        .collect();
    let mut cands = Vec::new();
    // a minimum at the window's end: walk the window towards it (each pixel on its own, so the
    // result does not depend on the tile)
    for _ in 0..opts.max_recentre {
        let idx: Vec<usize> = (0..rs.len())
            .filter(|&i| {
                let x = &rs[i];
                x.at_window_end && x.cost.is_finite() && x.cost <= opts.max_cost
            })
            .collect();
        if idx.is_empty() {
            break;
        }
        let wins: Vec<(u32, u32)> = idx
            .iter()
            .map(|&i| planes.window_around(rs[i].k, r))
            .collect();
        // the candidates of each new window not known yet, on either side of the known ones
        let (mut px, mut st, mut missing, mut of) =
            (Vec::new(), Vec::new(), Lists::default(), Vec::new());
        for (&i, &(lo, hi)) in idx.iter().zip(&wins) {
            let (klo, kc) = &known[i];
            let khi = klo + kc.len() as u32 - 1;
            let (below, above) = (lo..(*klo).max(lo), (khi + 1).max(lo)..hi + 1);
            if below.is_empty() && above.is_empty() {
                continue;
            }
            px.push(pixels[i]);
            st.push(stats[i]);
            missing.push(below.chain(above));
            of.push(i);
        }
        let more = refiner.costs_lists(sc, &px, &st, &missing, &planes);
        for (m, &i) in of.iter().enumerate() {
            // the union of the known candidates and the window: consecutive (the window holds
            // the old best, which is known)
            let (klo, kc) = &known[i];
            let ks = missing.get(m);
            let lo = ks[0].min(*klo);
            let hi = ks[ks.len() - 1].max(klo + kc.len() as u32 - 1);
            let mut span = vec![f32::NAN; (hi - lo + 1) as usize];
            span[(klo - lo) as usize..][..kc.len()].copy_from_slice(kc);
            for (&k, &c) in ks.iter().zip(&more[missing.range(m)]) {
                span[(k - lo) as usize] = c;
            }
            known[i] = (lo, span);
        }
        for (&i, &(lo, hi)) in idx.iter().zip(&wins) {
            let (klo, kc) = &known[i];
            cands.clear();
            cands.extend(lo..=hi);
            let c = &kc[(lo - klo) as usize..=(hi - klo) as usize];
            let x = refiner.minimum(c, &cands, &planes, pixels[i]);
            // the window around the old best holds it, so the new best is as good or better;
            // the same plane is now an interior minimum (with its parabola), and the walk
            // stops there
            if x.better_than(&rs[i]) || x.k == rs[i].k {
                rs[i] = x;
            }
        }
    }
    group
        .iter()
        .zip(rs)
        .zip(centre_cost)
        .map(|((e, mut res), cc)| {
            // a neighbour's hypothesis has no centre to keep
            let keep = e.0.3 == 0
                && opts.keep_margin.is_some_and(|m| {
                    cc.is_finite()
                        && cc <= opts.max_cost
                        && res.cost.is_finite()
                        && cc - res.cost <= m
                });
            if keep {
                res.depth = e.1.centre;
            }
            (e.0.2 as usize, e.0.3 as usize, res, keep)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_validation() {
        assert!(PolishOptions::default().validate().is_ok());
        for o in [
            PolishOptions {
                sub_steps: 0,
                ..Default::default()
            },
            PolishOptions {
                radius: 0,
                ..Default::default()
            },
            PolishOptions {
                radius: 17,
                ..Default::default()
            },
            PolishOptions {
                window: 6,
                ..Default::default()
            },
            PolishOptions {
                best_k: 0,
                ..Default::default()
            },
            PolishOptions {
                max_cost: 0.0,
                ..Default::default()
            },
            PolishOptions {
                max_cost: f32::NAN,
                ..Default::default()
            },
            PolishOptions {
                tile: 2,
                ..Default::default()
            },
            PolishOptions {
                slope_quantum: 0.0,
                ..Default::default()
            },
            PolishOptions {
                slope_quantum: 1.5,
                ..Default::default()
            },
            PolishOptions {
                max_slant_deg: 90.0,
                ..Default::default()
            },
            PolishOptions {
                max_slant_deg: f64::NAN,
                ..Default::default()
            },
            PolishOptions {
                fit_tolerance: 0.0,
                ..Default::default()
            },
            PolishOptions {
                keep_margin: Some(f32::NAN),
                ..Default::default()
            },
            PolishOptions {
                keep_margin: Some(-0.1),
                ..Default::default()
            },
            PolishOptions {
                edge_max_cost: Some(0.51),
                ..Default::default()
            },
            PolishOptions {
                edge_max_cost: Some(f32::NAN),
                ..Default::default()
            },
            PolishOptions {
                edge_tolerance: -1.0,
                ..Default::default()
            },
            PolishOptions {
                edge_neighbours: 3,
                ..Default::default()
            },
            PolishOptions {
                fill_radius: 9,
                ..Default::default()
            },
            PolishOptions {
                fill_rounds: 0,
                ..Default::default()
            },
            PolishOptions {
                fill_rounds: 5,
                ..Default::default()
            },
            PolishOptions {
                fill_window: 4,
                ..Default::default()
            },
            PolishOptions {
                fill_window: 1,
                ..Default::default()
            },
            PolishOptions {
                fill_window: 33,
                ..Default::default()
            },
            PolishOptions {
                fill_extend_max_cost: Some(0.51),
                ..Default::default()
            },
            PolishOptions {
                fill_extend_max_cost: Some(-0.1),
                ..Default::default()
            },
        ] {
            assert!(o.validate().is_err(), "{o:?}");
        }
    }

    #[test]
    fn cell_planes_are_exact_on_planes_and_degenerate_elsewhere() {
        // an inverse depth affine in the cell coordinates: the fit is exact
        let (w, h) = (8usize, 6usize);
        let rho = |x: usize, y: usize| 0.25 + 0.01 * (x as f64 + 0.5) - 0.004 * (y as f64 + 0.5);
        let depth = Map2::from_fn(w, h, |x, y| (1.0 / rho(x, y)) as f32);
        let fits = fit_cell_planes(&depth, 1e-4, 0..h);
        let p = fits.get(3, 2).flatten().expect("a plane");
        assert!(
            (p.a - 0.01).abs() < 1e-6 && (p.b + 0.004).abs() < 1e-6,
            "{p:?}"
        );
        assert!((p.c - rho(3, 2)).abs() < 1e-6);
        // the border cells have no full neighbourhood
        for (x, y) in [(0, 0), (0, 3), (7, 3), (4, 5)] {
            assert_eq!(fits.get(x, y), Some(None), "({x}, {y})");
        }
        // a constant depth: a fronto-parallel plane
        let flat = fit_cell_planes(&Map2::filled(w, h, 4.0), 1e-4, 0..h);
        let p = flat.get(3, 2).flatten().expect("a plane");
        assert_eq!((p.a, p.b), (0.0, 0.0));
        assert!((p.c - 0.25).abs() < 1e-12);
        // a NaN (or non-positive) depth makes the fits of its 3×3 neighbours degenerate
        let mut holes = depth.clone();
        *holes.get_mut(3, 2) = f32::NAN;
        *holes.get_mut(6, 4) = -1.0;
        let fits = fit_cell_planes(&holes, 1e-4, 0..h);
        for (x, y) in [(2, 1), (3, 2), (4, 3), (5, 3), (6, 4)] {
            assert_eq!(fits.get(x, y), Some(None), "({x}, {y})");
        }
        assert!(fits.get(1, 3).flatten().is_some());
        // a depth step inside the neighbourhood: the residual is above the tolerance
        let step = Map2::from_fn(w, h, |x, _| if x < 4 { 3.0 } else { 5.0 });
        let fits = fit_cell_planes(&step, 0.01, 0..h);
        assert_eq!(fits.get(3, 2), Some(None));
        assert_eq!(fits.get(4, 2), Some(None));
        assert!(fits.get(1, 2).flatten().is_some() && fits.get(6, 2).flatten().is_some());
    }

    #[test]
    fn cell_rows_hold_only_their_rows_and_equal_the_whole_map_there() {
        let (w, h) = (8usize, 6usize);
        let depth = Map2::from_fn(w, h, |x, y| {
            3.0 + 0.1 * x as f32 + if y > 2 { 1.0 } else { 0.0 }
        });
        let (all_f, all_e) = (
            fit_cell_planes(&depth, 0.05, 0..h),
            edge_cells(&depth, 0.05, 1, 0..h),
        );
        let (part_f, part_e) = (
            fit_cell_planes(&depth, 0.05, 2..4),
            edge_cells(&depth, 0.05, 1, 2..4),
        );
        assert_eq!(part_f.cells.len(), 2 * w);
        for y in 0..h {
            for x in 0..w {
                let inside = (2..4).contains(&y);
                assert_eq!(
                    part_f.get(x, y),
                    inside.then(|| all_f.get(x, y).flatten()),
                    "({x}, {y})"
                );
                assert_eq!(
                    part_e.get(x, y),
                    inside.then(|| all_e.get(x, y).unwrap_or(false))
                );
            }
        }
        // rows beyond the map are clamped
        assert_eq!(fit_cell_planes(&depth, 0.05, 5..99).cells.len(), w);
    }

    /// A brute-force oracle of [`fill_candidates`] without `previous`: every pixel without a
    /// depth with depths in front within the square; the nearest (first in row-major order),
    /// `between` where two of them lie on opposite sides within about 25° of a line.
    fn fill_oracle(
        depth: &Map2<f32>,
        coarse: &Map2<f32>,
        tol: f64,
        radius: usize,
    ) -> Vec<FillCandidate> {
        let (w, h) = (depth.width() as i64, depth.height() as i64);
        let ok = |z: f32| z > 0.0 && z.is_finite();
        let mut out = Vec::new();
        for r in 0..h {
            for c in 0..w {
                let z0 = *coarse.get(c as usize, r as usize);
                if ok(*depth.get(c as usize, r as usize)) || !ok(z0) {
                    continue;
                }
                let mut found: Vec<(i64, i64, i64, f32)> = Vec::new();
                let rad = radius as i64;
                for rr in (r - rad).max(0)..=(r + rad).min(h - 1) {
                    for cc in (c - rad).max(0)..=(c + rad).min(w - 1) {
                        let z = *depth.get(cc as usize, rr as usize);
                        if ok(z) && f64::from(z) * (1.0 + tol) < f64::from(z0) {
                            found.push(((rr - r).pow(2) + (cc - c).pow(2), rr, cc, z));
                        }
                    }
                }
                let between = found.iter().any(|a| {
                    found.iter().any(|b| {
                        let (ax, ay) = ((a.2 - c) as f64, (a.1 - r) as f64);
                        let (bx, by) = ((b.2 - c) as f64, (b.1 - r) as f64);
                        (ax * bx + ay * by) / (ax.hypot(ay) * bx.hypot(by)) < -0.9
                    })
                });
                found.sort_by_key(|f| (f.0, f.1, f.2));
                if let Some(f) = found.first() {
                    out.push(FillCandidate {
                        col: c as u32,
                        row: r as u32,
                        depth: f.3,
                        between,
                    });
                }
            }
        }
        out
    }

    /// `(row, depth, between)` of candidates in one column.
    fn rows_of(c: &[FillCandidate]) -> Vec<(u32, f32, bool)> {
        c.iter().map(|x| (x.row, x.depth, x.between)).collect()
    }

    #[test]
    fn fill_candidates_are_the_holes_next_to_depths_in_front() {
        // a wall at 4 m with a 1 px bar at 3 m in column 5, the bar's pixels dropped except
        // rows 1, 5 and 8; the coarse depth is the wall everywhere (the bar is too thin for it)
        let (w, h) = (12usize, 9usize);
        let coarse = Map2::filled(w, h, 4.0f32);
        let mut depth = Map2::from_fn(w, h, |x, _| if x == 5 { f32::NAN } else { 4.0 });
        for r in [1, 5, 8] {
            *depth.get_mut(5, r) = 3.0;
        }
        // radius 2: every hole within 2 px of a bar pixel; between two of them: rows 3, 6, 7
        let c = fill_candidates(&depth, &coarse, 0.05, 2, &[], true).expect("same size");
        assert!(c.iter().all(|x| x.col == 5));
        let (t, f) = (true, false);
        assert_eq!(
            rows_of(&c),
            vec![
                (0, 3.0, f),
                (2, 3.0, f),
                (3, 3.0, t),
                (4, 3.0, f),
                (6, 3.0, t),
                (7, 3.0, t)
            ]
        );
        // radius 3: rows 2 and 4 are between too; radius 1: only the holes next to a bar pixel,
        // none between
        let c3 = fill_candidates(&depth, &coarse, 0.05, 3, &[], true).expect("same size");
        let between: Vec<u32> = c3.iter().filter(|x| x.between).map(|x| x.row).collect();
        assert_eq!(between, vec![2, 3, 4, 6, 7]);
        let c1 = fill_candidates(&depth, &coarse, 0.05, 1, &[], true).expect("same size");
        assert_eq!(
            c1.iter().map(|x| x.row).collect::<Vec<_>>(),
            vec![0, 2, 4, 6, 7]
        );
        assert!(c1.iter().all(|x| !x.between), "{c1:?}");
        // beside an edge (a half-plane of depths in front): nothing is between two of them
        let half = Map2::from_fn(w, h, |x, _| if x < 5 { 3.0 } else { f32::NAN });
        let e = fill_candidates(&half, &coarse, 0.05, 3, &[], true).expect("size");
        assert_eq!(e.len(), 3 * h);
        assert!(e.iter().all(|x| !x.between && (5..8).contains(&x.col)));
        // a depth behind the coarse one, or within the tolerance, is no candidate
        for z in [4.1f32, 3.85] {
            let other = Map2::from_fn(w, h, |x, y| if (x, y) == (5, 4) { f32::NAN } else { z });
            assert!(
                fill_candidates(&other, &coarse, 0.05, 2, &[], true)
                    .expect("size")
                    .is_empty()
            );
        }
        // a pixel without a coarse depth gets none
        let mut no_coarse = coarse.clone();
        *no_coarse.get_mut(5, 3) = f32::NAN;
        let got = fill_candidates(&depth, &no_coarse, 0.05, 2, &[], true).expect("size");
        assert!(!got.iter().any(|x| x.row == 3) && got.len() == c.len() - 1);
        // the last round's candidates are not tried again with the same depth, only with a new
        let again = fill_candidates(&depth, &coarse, 0.05, 2, &c, true).expect("size");
        assert!(again.is_empty(), "{again:?}");
        let mut moved = depth.clone();
        *moved.get_mut(4, 3) = 2.8; // (5, 3)'s nearest in front is now (4, 3)
        let again = fill_candidates(&moved, &coarse, 0.05, 2, &c, true).expect("size");
        assert_eq!(rows_of(&again), vec![(3, 2.8, true)]);
        // a size mismatch is an error
        assert!(fill_candidates(&depth, &Map2::filled(w, h + 1, 4.0), 0.05, 1, &[], true).is_err());
    }

    #[test]
    fn fill_candidates_match_a_brute_force_oracle_on_random_maps() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(13);
        let (mut total, mut between) = (0, 0);
        for _ in 0..60 {
            let (w, h) = (rng.random_range(1..24usize), rng.random_range(1..24usize));
            let z = |rng: &mut rand_chacha::ChaCha8Rng| match rng.random_range(0..10) {
                0..=3 => f32::NAN,
                4 => -1.0,
                _ => rng.random_range(1.0..5.0f32),
            };
            let depth = Map2::from_fn(w, h, |_, _| z(&mut rng));
            let coarse = Map2::from_fn(w, h, |_, _| z(&mut rng));
            let radius = rng.random_range(0..=4usize);
            let got = fill_candidates(&depth, &coarse, 0.05, radius, &[], true).expect("size");
            let oracle = fill_oracle(&depth, &coarse, 0.05, radius);
            assert_eq!(got, oracle, "{w}x{h} r {radius}");
            // unclassified: the same pixels and depths, none between
            let plain = fill_candidates(&depth, &coarse, 0.05, radius, &[], false).expect("size");
            let unclassified: Vec<_> = oracle
                .iter()
                .map(|&x| FillCandidate {
                    between: false,
                    ..x
                })
                .collect();
            assert_eq!(plain, unclassified, "{w}x{h} r {radius}");
            total += got.len();
            between += got.iter().filter(|x| x.between).count();
        }
        assert!(
            total > 100 && between > 20,
            "{total} / {between}: the maps test little"
        );
    }

    #[test]
    fn edge_cells_mark_steps_and_holes() {
        let (w, h) = (8usize, 6usize);
        // a 10 % step between columns 3 and 4
        let step = Map2::from_fn(w, h, |x, _| if x < 4 { 3.0 } else { 3.3 });
        let e = edge_cells(&step, 0.05, 1, 0..h);
        for y in 0..h {
            for x in 0..w {
                assert_eq!(e.get(x, y), Some(x == 3 || x == 4), "({x}, {y})");
            }
        }
        // within the tolerance: no edge
        assert!(edge_cells(&step, 0.2, 1, 0..h).cells.iter().all(|&b| !b));
        // a 5×5 neighbourhood marks two cells either side
        let e = edge_cells(&step, 0.05, 2, 0..h);
        assert!((0..w).all(|x| e.get(x, 0) == Some((2..=5).contains(&x))));
        // a hole marks its 3×3 neighbourhood (clamped at the border)
        let mut holes = Map2::filled(w, h, 4.0f32);
        *holes.get_mut(0, 0) = f32::NAN;
        let e = edge_cells(&holes, 0.05, 1, 0..h);
        let marked: Vec<(usize, usize)> = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .filter(|&(x, y)| e.get(x, y) == Some(true))
            .collect();
        assert_eq!(marked, vec![(0, 0), (1, 0), (0, 1), (1, 1)]);
    }
}
