//! The tiled matching kernel: per low-resolution cell, the candidate planes' patches are warped
//! once per source and summed per pixel at its own candidates (see the crate docs).

use crate::lattice::Lattice;
use crate::{RefineError, RefineInput, RefineOptions, check_view};
use retrofit_core::prob::{normalized_entropy, softmax_in_place};
use retrofit_stereo::{FrontoParallelWarp, mean_best_k, parabola_offset, zncc_from_sums};

#[derive(Debug, Clone, Copy)]
pub(crate) struct PixelResult {
    pub(crate) depth: f32,
    pub(crate) entropy: f32,
    pub(crate) confidence: f32,
    pub(crate) cost: f32,
    /// The best candidate lies at the end of a candidate window (the cost may still fall
    /// outside it).
    pub(crate) at_window_end: bool,
    /// Lattice index of the best candidate.
    pub(crate) k: u32,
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
    pub(crate) fn better_than(&self, other: &Self) -> bool {
        self.cost.is_finite() && (other.cost.is_nan() || self.cost < other.cost)
    }
}

/// A family of candidate planes indexed by `k ∈ 0..len`: the inverse depth of plane `k` at the
/// reference continuous coordinate `(x, y)` is `rho0 + (k − bias) · step + slope · (x, y)`. The
/// lattice is the family with zero slope and bias (fronto-parallel planes); a slanted family
/// shares one slope, and its bias keeps the indices of the pixels it is used for positive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Planes {
    pub(crate) rho0: f64,
    pub(crate) step: f64,
    pub(crate) bias: f64,
    /// Inverse depth per full-resolution pixel, `(∂ρ/∂x, ∂ρ/∂y)`.
    pub(crate) slope: (f64, f64),
    pub(crate) len: usize,
}

impl Planes {
    /// The family's inverse depth at the (fractional) index `k`, at `x = y = 0`.
    pub(crate) fn rho(&self, k: f64) -> f64 {
        self.rho0 + (k - self.bias) * self.step
    }
    /// The inverse depth of the (fractional) plane `k` at the reference continuous coordinate
    /// `(x, y)`.
    pub(crate) fn rho_at(&self, k: f64, (x, y): (f64, f64)) -> f64 {
        let r = self.rho(k);
        if self.slope == (0.0, 0.0) {
            r
        } else {
            r + self.slope.0 * x + self.slope.1 * y
        }
    }
    /// The window `k ± r`, clipped to the family.
    pub(crate) fn window_around(&self, k: u32, r: usize) -> (u32, u32) {
        let lo = (k as usize).saturating_sub(r);
        let hi = (k as usize + r).min(self.len - 1);
        (lo as u32, hi as u32)
    }
}

/// The continuous coordinate of a pixel's centre.
pub(crate) fn centre_of((c, r): (usize, usize)) -> (f64, f64) {
    (c as f64 + 0.5, r as f64 + 0.5)
}

/// A low-resolution cell `(col, row)`.
pub(crate) type Cell = (usize, usize);
/// A selected pixel: its index in `selected` and its full-resolution `(col, row)`.
pub(crate) type Member = (usize, (usize, usize));

/// Most source views the kernel aggregates per pixel without allocating.
pub(crate) const MAX_STACK_SOURCES: usize = 16;

pub(crate) struct Refiner<'a> {
    pub(crate) input: &'a RefineInput<'a>,
    pub(crate) opts: &'a RefineOptions,
    pub(crate) warps: Vec<FrontoParallelWarp>,
    pub(crate) lattice: Lattice,
    /// The lattice as a (fronto-parallel) plane family.
    pub(crate) fronto: Planes,
    pub(crate) half: usize,
    pub(crate) w: usize,
    pub(crate) h: usize,
}

/// Ref-side window statistics of one pixel.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RefStats {
    pub(crate) n: f32,
    pub(crate) sum: f32,
    pub(crate) sum_sq: f32,
}

impl RefStats {
    /// The window's intensity variance.
    pub(crate) fn variance(&self) -> f32 {
        let m = self.sum / self.n;
        (self.sum_sq / self.n - m * m).max(0.0)
    }
}

/// Per-thread working memory of the kernel, reused across cells (no per-pixel allocation).
#[derive(Default)]
pub(crate) struct Scratch {
    /// Reference patch (0 outside the image).
    pub(crate) a: Vec<f32>,
    /// Warped source patch and its validity (0 / 1); 0 outside the reference image.
    pub(crate) val: Vec<f32>,
    pub(crate) valid: Vec<f32>,
    /// Horizontal window sums of b, b², a·b and valid, one plane each (`[plane][row][col]`).
    pub(crate) hs: Vec<f32>,
    /// The window sums of the same four (the horizontal sums added over `win` rows), laid out
    /// like `hs`.
    pub(crate) vs: Vec<f32>,
    /// Per-pixel source costs of the current candidate, `[pixel][source]`.
    pub(crate) src: Vec<f32>,
    /// Aggregated costs `[pixel][candidate]`.
    pub(crate) costs: Vec<f32>,
    /// Softmax buffer.
    pub(crate) q: Vec<f32>,
    /// One pixel's merged candidates and costs of the coarse-to-fine search.
    pub(crate) merged_cands: Vec<u32>,
    pub(crate) merged_costs: Vec<f32>,
}

/// Counters of one refinement.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Counts {
    pub(crate) wide: usize,
    pub(crate) recentred: usize,
}

impl<'a> Refiner<'a> {
    /// Checks `input` (sources, views, depth range, plane count, pixels inside the reference)
    /// and builds the kernel: the lattice of `opts.sub_steps` planes per coarse step over the
    /// depth range and one warp per source.
    pub(crate) fn new(
        input: &'a RefineInput<'a>,
        opts: &'a RefineOptions,
    ) -> Result<Self, RefineError> {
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
        let fronto = Planes {
            rho0: lattice.rho0,
            step: lattice.step,
            bias: 0.0,
            slope: (0.0, 0.0),
            len: lattice.len,
        };
        Ok(Self {
            input,
            opts,
            warps,
            lattice,
            fronto,
            half: opts.window / 2,
            w,
            h,
        })
    }
}

impl Refiner<'_> {
    pub(crate) fn ref_stats(&self, col: usize, row: usize) -> RefStats {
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
    /// (col, row)) over the indices `cands` of the plane family `planes`, sharing one warped
    /// patch (the pixels' bounding box grown by half a window) per candidate and source.
    ///
    /// A pixel's cost depends only on the pixel, the candidate and the sources, not on the other
    /// pixels of the tile: the warp is evaluated at absolute coordinates and the window sums
    /// are added in the same order whatever the tile, so refining a subset gives bit-identical
    /// results to refining everything.
    #[allow(clippy::needless_range_loop)]
    pub(crate) fn costs(
        &self,
        sc: &mut Scratch,
        pixels: &[(usize, usize)],
        stats: &[RefStats],
        cands: &[u32],
        planes: &Planes,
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
        // the grid's sums are laid out like the patch (row stride `pw`), so that each plane is
        // one long loop over the patch's rows end to end (`len` sums: every row's `bw` outputs,
        // and between rows `pw - bw` unused ones); a loop per row would be mostly its scalar
        // remainder, the polish's rows being a few pixels wide
        let plane = pw * ph;
        let len = (ph - 1) * pw + bw;
        // the window sums start at the output rows (`bh` of them), with the same stride
        let bh = rmax - rmin + 1;
        let vplane = bh * pw;
        let vlen = (bh - 1) * pw + bw;
        if grid {
            sc.hs.clear();
            sc.hs.resize(4 * plane, 0.0);
            sc.vs.clear();
            sc.vs.resize(4 * vplane, 0.0);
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
            let rho = planes.rho(f64::from(k));
            for (si, warp) in self.warps.iter().enumerate() {
                let all_valid = warp.warp_patch(
                    self.input.sources[si].gray,
                    planes.slope,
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
                    // the same additions as `hsum`, in the same order, over the whole patch at
                    // once (so that they vectorise); the validity sums only where a sample may
                    // be invalid
                    let (h0, rest) = sc.hs.split_at_mut(plane);
                    let (h1, rest) = rest.split_at_mut(plane);
                    let (h2, h3) = rest.split_at_mut(plane);
                    let (s0, s1, s2) = (&mut h0[..len], &mut h1[..len], &mut h2[..len]);
                    s0.fill(0.0);
                    s1.fill(0.0);
                    s2.fill(0.0);
                    for t in 0..win {
                        let x = t..t + len;
                        for (((s0, s1), s2), (&b, &a)) in s0
                            .iter_mut()
                            .zip(s1.iter_mut())
                            .zip(s2.iter_mut())
                            .zip(val[x.clone()].iter().zip(&a[x]))
                        {
                            *s0 += b;
                            *s1 += b * b;
                            *s2 += a * b;
                        }
                    }
                    if !all_valid {
                        let s3 = &mut h3[..len];
                        s3.fill(0.0);
                        for t in 0..win {
                            for (s3, &v) in s3.iter_mut().zip(&valid[t..t + len]) {
                                *s3 += v;
                            }
                        }
                    }
                    // and the rows added as each pixel adds them, for all output positions at
                    // once
                    let planes = if all_valid { 3 } else { 4 };
                    for q in 0..planes {
                        let h = &sc.hs[q * plane..q * plane + len];
                        let v = &mut sc.vs[q * vplane..q * vplane + vlen];
                        v.fill(0.0);
                        for t in 0..win {
                            for (v, &h) in v.iter_mut().zip(&h[t * pw..t * pw + vlen]) {
                                *v += h;
                            }
                        }
                    }
                }
                for (pi, (&(col, row), st)) in pixels.iter().zip(stats).enumerate() {
                    let (j, iy) = (col - cmin, row - rmin);
                    let acc = if grid {
                        let x = iy * pw + j;
                        let v = &sc.vs;
                        [
                            v[x],
                            v[vplane + x],
                            v[2 * vplane + x],
                            if all_valid { 0.0 } else { v[3 * vplane + x] },
                        ]
                    } else {
                        let mut acc = [0.0f32; 4];
                        for t in 0..win {
                            let s = hsum(iy + t, j);
                            acc[0] += s[0];
                            acc[1] += s[1];
                            acc[2] += s[2];
                            acc[3] += s[3];
                        }
                        acc
                    };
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

    /// Whether `pixels`' box (grown by half a window) holds more than four times the samples of
    /// their own windows: then warping each window alone is cheaper than warping the box.
    fn sparse(&self, pixels: &[(usize, usize)]) -> bool {
        if pixels.len() < 2 {
            return false;
        }
        let win = 2 * self.half + 1;
        let (mut c0, mut c1, mut r0, mut r1) = (usize::MAX, 0, usize::MAX, 0);
        for &(c, r) in pixels {
            (c0, c1, r0, r1) = (c0.min(c), c1.max(c), r0.min(r), r1.max(r));
        }
        let area = (c1 - c0 + win) * (r1 - r0 + win);
        area > 4 * pixels.len() * win * win
    }

    /// The per-pixel result from its costs over `cands` (sorted indices of `planes`) at the
    /// full-resolution pixel `at`.
    pub(crate) fn decide(
        &self,
        q: &mut Vec<f32>,
        costs: &[f32],
        cands: &[u32],
        planes: &Planes,
        at: (usize, usize),
    ) -> PixelResult {
        let Some((best, mut res)) = self.minimum_at(costs, cands, planes, at) else {
            return PixelResult::INVALID;
        };
        q.clear();
        q.extend(costs.iter().map(|c| -c));
        softmax_in_place(q, self.opts.temperature);
        res.entropy = normalized_entropy(q);
        res.confidence = q[best];
        res
    }

    /// [`Self::decide`] without the softmax: the minimum, its depth and whether it lies at the
    /// window's end; `entropy` and `confidence` are not computed (those of
    /// [`PixelResult::INVALID`]), the polish using neither.
    pub(crate) fn minimum(
        &self,
        costs: &[f32],
        cands: &[u32],
        planes: &Planes,
        at: (usize, usize),
    ) -> PixelResult {
        self.minimum_at(costs, cands, planes, at)
            .map_or(PixelResult::INVALID, |(_, res)| res)
    }

    /// The index of the best candidate in `cands` and the result without the softmax (`entropy`
    /// and `confidence` as in [`PixelResult::INVALID`]); `None` without a finite cost.
    fn minimum_at(
        &self,
        costs: &[f32],
        cands: &[u32],
        planes: &Planes,
        at: (usize, usize),
    ) -> Option<(usize, PixelResult)> {
        let mut best = usize::MAX;
        let mut best_c = f32::INFINITY;
        for (i, &c) in costs.iter().enumerate() {
            if c < best_c {
                best_c = c;
                best = i;
            }
        }
        if best == usize::MAX {
            return None;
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
        let rho = planes.rho_at(f64::from(k) + f64::from(off), centre_of(at));
        let has = |x: u32| cands.binary_search(&x).is_ok();
        let at_window_end =
            (k > 0 && !has(k - 1)) || ((k as usize) + 1 < planes.len && !has(k + 1));
        Some((
            best,
            PixelResult {
                // a slanted plane may pass behind the camera at the pixel
                depth: if rho > 0.0 {
                    (1.0 / rho) as f32
                } else {
                    f32::NAN
                },
                cost: best_c,
                at_window_end,
                k,
                ..PixelResult::INVALID
            },
        ))
    }

    /// The aggregated cost of every pixel at every candidate of its own list, aligned with
    /// `lists.cands`.
    ///
    /// The candidates needed by the same pixels go through one [`Self::costs`] call: per
    /// candidate and source one warped patch over those pixels' box. So the cells of a tile
    /// that need the same plane warp it once, and a pixel is only summed at its own
    /// candidates. A pixel's costs do not depend on the other pixels (see [`Self::costs`]).
    pub(crate) fn costs_lists(
        &self,
        sc: &mut Scratch,
        pixels: &[(usize, usize)],
        stats: &[RefStats],
        lists: &Lists,
        planes: &Planes,
    ) -> Vec<f32> {
        let mut out = vec![f32::NAN; lists.cands.len()];
        // (candidate, pixel, slot in `out`), by candidate then pixel: a counting sort over the
        // lattice, filled in pixel order (a slanted family is not a short lattice: sorted)
        let mut entries = vec![(0u32, 0u32, 0u32); lists.cands.len()];
        if planes.len <= self.lattice.len {
            let mut start = vec![0u32; planes.len + 1];
            for &k in &lists.cands {
                start[k as usize + 1] += 1;
            }
            for k in 0..planes.len {
                start[k + 1] += start[k];
            }
            for p in 0..lists.len() {
                for slot in lists.range(p) {
                    let k = lists.cands[slot];
                    let at = &mut start[k as usize];
                    entries[*at as usize] = (k, p as u32, slot as u32);
                    *at += 1;
                }
            }
        } else {
            let mut i = 0;
            for p in 0..lists.len() {
                for slot in lists.range(p) {
                    entries[i] = (lists.cands[slot], p as u32, slot as u32);
                    i += 1;
                }
            }
            entries.sort_unstable();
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
            let nk = ks.len();
            if self.sparse(&gp) {
                // a few pixels scattered over a large box (the edge pixels' neighbour
                // hypotheses): each warps its own window, not the box (the same bits)
                for (pi, (&p, &st)) in gp.iter().zip(&gs).enumerate() {
                    self.costs(sc, &[p], &[st], &ks, planes);
                    for (ki, r) in runs[g0..g1].iter().enumerate() {
                        out[entries[r.start + pi].2 as usize] = sc.costs[ki];
                    }
                }
            } else {
                self.costs(sc, &gp, &gs, &ks, planes);
                for (ki, r) in runs[g0..g1].iter().enumerate() {
                    for (pi, e) in entries[r.clone()].iter().enumerate() {
                        out[e.2 as usize] = sc.costs[pi * nk + ki];
                    }
                }
            }
            g0 = g1;
        }
        out
    }

    /// Decides every pixel `pixels[p]` over its own list and costs.
    pub(crate) fn decide_lists(
        &self,
        sc: &mut Scratch,
        pixels: &[(usize, usize)],
        lists: &Lists,
        costs: &[f32],
        planes: &Planes,
    ) -> Vec<PixelResult> {
        let mut q = std::mem::take(&mut sc.q);
        let out = (0..lists.len())
            .map(|p| {
                let (c, k) = (&costs[lists.range(p)], lists.get(p));
                self.decide(&mut q, c, k, planes, pixels[p])
            })
            .collect();
        sc.q = q;
        out
    }

    /// Searches each pixel `pixels[i]` over its own window `windows[i] = [lo, hi]` of indices
    /// of `planes` and returns the per-pixel results (each as if the pixel had been searched
    /// alone).
    pub(crate) fn search_windows(
        &self,
        sc: &mut Scratch,
        pixels: &[(usize, usize)],
        stats: &[RefStats],
        windows: &[(u32, u32)],
        planes: &Planes,
    ) -> Vec<PixelResult> {
        let mut lists = Lists::default();
        for &(lo, hi) in windows {
            lists.push(lo..=hi);
        }
        let costs = self.costs_lists(sc, pixels, stats, &lists, planes);
        self.decide_lists(sc, pixels, &lists, &costs, planes)
    }

    /// The coarse-to-fine local search: each pixel's grid candidates (`grids[cell_of[i]]`,
    /// every `coarse_stride` steps over its cell's centre windows, shared by the cell), then
    /// the steps between its best and the next grid candidates. Each pixel decides over the
    /// union of the two (sorted), so its result depends only on the pixel and its cell's
    /// centres.
    pub(crate) fn coarse_to_fine(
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
        let fronto = self.fronto;
        let c1 = self.costs_lists(sc, pixels, stats, &l1, &fronto);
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
        let c2 = self.costs_lists(sc, pixels, stats, &l2, &fronto);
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
            *res = self.decide(&mut q, &mc, &mk, &fronto, pixels[p]);
        }
        sc.q = q;
        sc.merged_cands = mk;
        sc.merged_costs = mc;
    }

    /// The window `k ± r`, clipped to the lattice.
    pub(crate) fn window_around(&self, k: u32, r: usize) -> (u32, u32) {
        self.fronto.window_around(k, r)
    }

    /// `(lattice index, search radius)` of the cell's own coarse depth and its neighbours'.
    pub(crate) fn centres(&self, cell: Cell) -> Vec<(usize, usize)> {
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
    pub(crate) fn tile(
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
            let costs = self.costs_lists(sc, &pixels, &stats, &lists, &self.fronto);
            // a cell without centres has empty lists: its pixels stay invalid
            results = self.decide_lists(sc, &pixels, &lists, &costs, &self.fronto);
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
            let rs = self.search_windows(sc, &px, &st, &wins, &self.fronto);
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
            self.costs(sc, &px, &st, &coarse_set, &self.fronto);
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
                let rs = self.search_windows(sc, &px2, &st2, &wins, &self.fronto);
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
pub(crate) struct Lists {
    pub(crate) off: Vec<usize>,
    pub(crate) cands: Vec<u32>,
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
    pub(crate) fn push(&mut self, cands: impl IntoIterator<Item = u32>) {
        self.cands.extend(cands);
        self.off.push(self.cands.len());
    }
    pub(crate) fn len(&self) -> usize {
        self.off.len() - 1
    }
    pub(crate) fn range(&self, p: usize) -> std::ops::Range<usize> {
        self.off[p]..self.off[p + 1]
    }
    pub(crate) fn get(&self, p: usize) -> &[u32] {
        &self.cands[self.range(p)]
    }
}
