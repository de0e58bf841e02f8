//! The plane-sweep backbone: calibrated multi-view stereo at backbone resolution, implementing
//! [`retrofit_core::Backbone`].
//!
//! For each reference view, `D` fronto-parallel planes uniform in inverse depth over the view's
//! depth range ([`depth_hypotheses`]) are swept; each source view is warped onto the reference
//! grid per plane (bilinear), matched with `window × window` ZNCC (cost `1 − ZNCC`, box
//! filters), and the per-plane costs of the sources are aggregated as the mean of the best
//! `best_k`. Per pixel, the logits `−cost` at temperature `T` give a softmax over depth; the
//! outputs are
//! - `depth`: the best plane (lowest cost = highest probability) with a parabolic sub-plane fit
//!   of the cost in plane-index (inverse-depth) space;
//! - `confidence`: the peak probability;
//! - `entropy`: the normalised entropy `H(q) / log D` (computed like
//!   [`retrofit_core::prob::softmax_entropy`], without a log per plane);
//! - `points`: the depth unprojected into the world frame;
//! - `extras`: `"best_cost"` (aggregated cost at the best plane), `"peak_ratio"` (the lowest
//!   cost among planes at least 2 indices away from the best, divided by the best cost, with the
//!   best cost floored at 1e-3: ≥ 1, larger = more distinctive), `"mixture_entropy"`
//!   (normalised entropy of the mean of the 3×3 neighbourhood's distributions, clipped at the
//!   image border) and `"depth_index"` (best plane index as f32; NaN where invalid).
//!
//! Memory: the image is processed in horizontal bands (parallel with rayon); a band keeps its
//! own `D × rows × width` cost volume (about 32 MB, plus one halo row above and below for the
//! mixture entropy), so no full cost volume is ever materialised. [`sweep_view`] at full
//! resolution is the `dense` baseline: at 3072×2048 with D = 128 it needs a few hundred MB.

mod oracle;

pub use oracle::{GtDepths, OracleBackbone};
use rayon::prelude::*;
use retrofit_core::{
    Backbone, BackboneInput, BackboneView, Camera, Done, Map2, Partial, Predictions, Rigid3,
    UncertaintySource, ViewPrediction, predict_each,
};
use retrofit_stereo::{
    FrontoParallelWarp, mean_best_k, parabola_offset, rgb_f32_to_gray, window_sums, zncc_from_sums,
};
use thiserror::Error;

/// Errors of the plane-sweep backbone. View errors name the view, so that a caller can warn and
/// skip it.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum BackboneError {
    #[error("invalid plane-sweep options: {0}")]
    InvalidOptions(String),
    #[error("view {view}: no usable source views")]
    NoSourceViews { view: String },
    #[error("view {view}: no depth range (no sparse points and none given)")]
    NoDepthRange { view: String },
    #[error("view {view}: invalid depth range ({near}, {far})")]
    InvalidDepthRange { view: String, near: f64, far: f64 },
    #[error("view {view}: camera or pose missing (the plane sweep needs calibrated views)")]
    MissingCalibration { view: String },
    #[error("view {view}: empty image")]
    EmptyImage { view: String },
    #[error("view index {index} out of range ({len} views)")]
    BadViewIndex { index: usize, len: usize },
}

/// Options of the plane sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneSweepOptions {
    /// The backbone resolution the pipeline downsamples to (longer side, pixels). The sweep
    /// itself honours the size of the images it is given; this is documentation for callers
    /// and is validated (16..=16384).
    pub longer_side: u32,
    /// Number of depth hypotheses D (uniform in inverse depth), 2..=1024; 96–128 works.
    pub num_depths: usize,
    /// ZNCC window side (odd, 3..=31).
    pub window: usize,
    /// Use at most this many source views (the first ones of `source_views`), ≥ 1.
    pub num_sources: usize,
    /// Aggregate the per-plane cost as the mean of the best `best_k` source costs
    /// (1..=num_sources).
    pub best_k: usize,
    /// Softmax temperature T over `−cost` (cost = 1 − ZNCC ∈ [0, 2]), > 0.
    pub temperature: f32,
    /// Parabolic sub-plane refinement of the best plane.
    pub subpixel: bool,
    /// Compute the 3×3 mixture entropy (costs one extra cost-volume row above and below each
    /// band). When false, `"mixture_entropy"` equals `entropy`.
    pub mixture_entropy: bool,
}

impl Default for PlaneSweepOptions {
    fn default() -> Self {
        Self {
            longer_side: 512,
            num_depths: 128,
            window: 7,
            num_sources: 4,
            best_k: 2,
            temperature: 0.05,
            subpixel: true,
            mixture_entropy: true,
        }
    }
}

impl PlaneSweepOptions {
    pub fn validate(&self) -> Result<(), BackboneError> {
        let bad = |m: String| Err(BackboneError::InvalidOptions(m));
        if !(16..=16384).contains(&self.longer_side) {
            return bad(format!(
                "longer_side = {} not in 16..=16384",
                self.longer_side
            ));
        }
        if !(2..=1024).contains(&self.num_depths) {
            return bad(format!("num_depths = {} not in 2..=1024", self.num_depths));
        }
        if self.window.is_multiple_of(2) || !(3..=31).contains(&self.window) {
            return bad(format!("window = {} must be odd in 3..=31", self.window));
        }
        if self.num_sources == 0 {
            return bad("num_sources must be at least 1".into());
        }
        if self.best_k == 0 || self.best_k > self.num_sources {
            return bad(format!(
                "best_k = {} not in 1..=num_sources ({})",
                self.best_k, self.num_sources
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

/// `d` depths uniform in inverse depth from `near` (index 0) to `far` (index d − 1).
/// `d = 1` gives `[near]`, `d = 0` nothing.
pub fn depth_hypotheses(range: (f64, f64), d: usize) -> Vec<f64> {
    let (near, far) = range;
    match d {
        0 => vec![],
        1 => vec![near],
        _ => {
            let (a, b) = (1.0 / near, 1.0 / far);
            (0..d)
                .map(|i| {
                    if i == d - 1 {
                        far
                    } else {
                        1.0 / (a + (b - a) * i as f64 / (d - 1) as f64)
                    }
                })
                .collect()
        }
    }
}

/// A gray view for the sweep: the image, its camera at the image's resolution, its pose.
#[derive(Debug, Clone, Copy)]
pub struct GrayView<'a> {
    pub gray: &'a Map2<f32>,
    pub camera: &'a Camera,
    pub cam_from_world: &'a Rigid3,
}

/// The per-pixel result of [`sweep_gray`].
#[derive(Debug, Clone, PartialEq)]
pub struct SweepMaps {
    pub depth: Map2<f32>,
    pub confidence: Map2<f32>,
    pub entropy: Map2<f32>,
    pub best_cost: Map2<f32>,
    pub peak_ratio: Map2<f32>,
    pub mixture_entropy: Map2<f32>,
    pub depth_index: Map2<f32>,
}

/// Target size of one band's cost volume.
const BAND_BYTES: usize = 32 << 20;

/// Per-pixel outputs of one band (rows `r0..r1`), row-major.
struct BandOut {
    r0: usize,
    depth: Vec<f32>,
    confidence: Vec<f32>,
    entropy: Vec<f32>,
    best_cost: Vec<f32>,
    peak_ratio: Vec<f32>,
    mixture: Vec<f32>,
    index: Vec<f32>,
}

/// Minimum number of row bands of a sweep (parallelism without depending on the thread count).
const MIN_BANDS: usize = 16;

/// Sweeps `reference` against `sources` over the depth `hypotheses` (any order; the
/// parabola assumes neighbouring indices are neighbouring planes, so give them monotone and
/// uniform in inverse depth, e.g. from [`depth_hypotheses`]). `opts.num_sources` and
/// `opts.longer_side` are not used here (all given sources are used).
pub fn sweep_gray(
    reference: &GrayView,
    sources: &[GrayView],
    hypotheses: &[f64],
    opts: &PlaneSweepOptions,
) -> SweepMaps {
    let (w, h) = (reference.gray.width(), reference.gray.height());
    let d = hypotheses.len();
    let half = opts.window / 2;
    let win = 2 * half + 1;
    let stats = window_sums(reference.gray, win);
    let warps: Vec<FrontoParallelWarp> = sources
        .iter()
        .map(|s| {
            FrontoParallelWarp::new(
                reference.camera,
                reference.cam_from_world,
                s.camera,
                s.cam_from_world,
            )
        })
        .collect();
    let rhos: Vec<f64> = hypotheses.iter().map(|z| 1.0 / z).collect();
    let halo = usize::from(opts.mixture_entropy);
    // The band height depends on the image only, never on the thread count: results are
    // bit-identical whatever RAYON_NUM_THREADS is (at least 16 bands keep 16 threads busy).
    let rows = (BAND_BYTES / (w.max(1) * d.max(1) * 4))
        .clamp(4, 32)
        .min(h.div_ceil(MIN_BANDS).max(4));
    let bands: Vec<(usize, usize)> = (0..h.div_ceil(rows))
        .map(|b| (b * rows, ((b + 1) * rows).min(h)))
        .collect();
    let ctx = Ctx {
        a: reference.gray,
        stats_n: stats.n.as_slice(),
        stats_sum: stats.sum.as_slice(),
        stats_sq: stats.sum_sq.as_slice(),
        sources,
        warps: &warps,
        rhos: &rhos,
        w,
        h,
        half,
        halo,
        opts,
    };
    let outs: Vec<BandOut> = bands.par_iter().map(|&(r0, r1)| ctx.band(r0, r1)).collect();
    let stitch = |f: &dyn Fn(&BandOut) -> &Vec<f32>| {
        let mut v = Vec::with_capacity(w * h);
        for o in &outs {
            debug_assert_eq!(o.r0 * w, v.len());
            v.extend_from_slice(f(o));
        }
        Map2::from_vec(w, h, v).unwrap_or_else(|_| Map2::filled(w, h, f32::NAN))
    };
    SweepMaps {
        depth: stitch(&|o| &o.depth),
        confidence: stitch(&|o| &o.confidence),
        entropy: stitch(&|o| &o.entropy),
        best_cost: stitch(&|o| &o.best_cost),
        peak_ratio: stitch(&|o| &o.peak_ratio),
        mixture_entropy: stitch(&|o| &o.mixture),
        depth_index: stitch(&|o| &o.index),
    }
}

struct Ctx<'a> {
    a: &'a Map2<f32>,
    stats_n: &'a [f32],
    stats_sum: &'a [f32],
    stats_sq: &'a [f32],
    sources: &'a [GrayView<'a>],
    warps: &'a [FrontoParallelWarp],
    rhos: &'a [f64],
    w: usize,
    h: usize,
    half: usize,
    halo: usize,
    opts: &'a PlaneSweepOptions,
}

impl Ctx<'_> {
    /// One band: output rows `r0..r1`, cost rows `vr0..vr1` (with the halo).
    #[allow(clippy::needless_range_loop)]
    fn band(&self, r0: usize, r1: usize) -> BandOut {
        let (w, h, half) = (self.w, self.h, self.half);
        let win = 2 * half + 1;
        let d = self.rhos.len();
        let ns = self.sources.len();
        let vr0 = r0.saturating_sub(self.halo);
        let vr1 = (r1 + self.halo).min(h);
        let nv = vr1 - vr0;
        let nw = nv + 2 * half; // warped rows
        let wp = w + 2 * half; // padded width
        let wr0 = vr0 as isize - half as isize;
        // reference values on the padded warp grid (0 outside the image)
        let mut a_pad = vec![0.0f32; nw * wp];
        for i in 0..nw {
            let r = wr0 + i as isize;
            if r >= 0 && (r as usize) < h {
                a_pad[i * wp + half..i * wp + half + w].copy_from_slice(self.a.row(r as usize));
            }
        }
        let mut val = vec![0.0f32; nw * wp];
        let mut valid = vec![0.0f32; nw * wp];
        let mut bb = vec![0.0f32; nw * wp];
        let mut ab = vec![0.0f32; nw * wp];
        // running vertical window sums (b, b², a·b, valid) and their f64 row prefix sums
        let mut cs = [
            vec![0.0f32; wp],
            vec![0.0f32; wp],
            vec![0.0f32; wp],
            vec![0.0f32; wp],
        ];
        let mut pre = [
            vec![0.0f64; wp + 1],
            vec![0.0f64; wp + 1],
            vec![0.0f64; wp + 1],
            vec![0.0f64; wp + 1],
        ];
        let mut src_cost = vec![f32::NAN; ns * nv * w];
        let mut vol = vec![f32::NAN; d * nv * w];
        let mut tmp = vec![0.0f32; ns.max(1)];
        for (di, &rho) in self.rhos.iter().enumerate() {
            for (si, (src, warp)) in self.sources.iter().zip(self.warps).enumerate() {
                warp.warp_block(
                    src.gray,
                    rho,
                    -(half as isize),
                    wr0,
                    wp,
                    nw,
                    wp,
                    &mut val,
                    &mut valid,
                );
                // pixels outside the reference image take no part in any window
                for i in 0..nw {
                    let r = wr0 + i as isize;
                    let row = i * wp;
                    if r < 0 || r as usize >= h {
                        val[row..row + wp].fill(0.0);
                        valid[row..row + wp].fill(0.0);
                    } else {
                        val[row..row + half].fill(0.0);
                        valid[row..row + half].fill(0.0);
                        val[row + half + w..row + wp].fill(0.0);
                        valid[row + half + w..row + wp].fill(0.0);
                    }
                }
                for ((b2, ab), (&b, &a)) in
                    bb.iter_mut().zip(ab.iter_mut()).zip(val.iter().zip(&a_pad))
                {
                    *b2 = b * b;
                    *ab = a * b;
                }
                let planes: [&[f32]; 4] = [&val, &bb, &ab, &valid];
                for i in 0..nv {
                    // vertical sums over warped rows i .. i + win
                    for (csx, px) in cs.iter_mut().zip(planes) {
                        if i == 0 {
                            csx.fill(0.0);
                            for k in 0..win {
                                for (c, v) in csx.iter_mut().zip(&px[k * wp..(k + 1) * wp]) {
                                    *c += v;
                                }
                            }
                        } else {
                            let (old, new) = (
                                &px[(i - 1) * wp..i * wp],
                                &px[(i + win - 1) * wp..(i + win) * wp],
                            );
                            for ((c, o), n) in csx.iter_mut().zip(old).zip(new) {
                                *c += n - o;
                            }
                        }
                    }
                    // horizontal sums through f64 prefix sums (exact enough for the variances)
                    let (mut p0, mut p1, mut p2, mut p3) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
                    {
                        let [q0, q1, q2, q3] = &mut pre;
                        for c in 0..wp {
                            p0 += f64::from(cs[0][c]);
                            p1 += f64::from(cs[1][c]);
                            p2 += f64::from(cs[2][c]);
                            p3 += f64::from(cs[3][c]);
                            q0[c + 1] = p0;
                            q1[c + 1] = p1;
                            q2[c + 1] = p2;
                            q3[c + 1] = p3;
                        }
                    }
                    let gi = (vr0 + i) * w;
                    let out = &mut src_cost[(si * nv + i) * w..(si * nv + i + 1) * w];
                    let [q0, q1, q2, q3] = &pre;
                    for c in 0..w {
                        let n = self.stats_n[gi + c];
                        let sv = (q3[c + win] - q3[c]) as f32;
                        out[c] = if sv + 0.5 >= n {
                            let sb = (q0[c + win] - q0[c]) as f32;
                            let sbb = (q1[c + win] - q1[c]) as f32;
                            let sab = (q2[c + win] - q2[c]) as f32;
                            1.0 - zncc_from_sums(
                                n,
                                self.stats_sum[gi + c],
                                self.stats_sq[gi + c],
                                sb,
                                sbb,
                                sab,
                            )
                        } else {
                            f32::NAN
                        };
                    }
                }
            }
            // aggregate the sources: mean of the best k
            let plane = &mut vol[di * nv * w..(di + 1) * nv * w];
            for (p, out) in plane.iter_mut().enumerate() {
                for si in 0..ns {
                    tmp[si] = src_cost[si * nv * w + p];
                }
                *out = mean_best_k(&mut tmp[..ns], self.opts.best_k);
            }
        }
        self.finish(r0, r1, vr0, nv, &mut vol)
    }

    /// Per-pixel statistics from the band's cost volume; turns `vol` into probabilities.
    #[allow(clippy::needless_range_loop)]
    fn finish(&self, r0: usize, r1: usize, vr0: usize, nv: usize, vol: &mut [f32]) -> BandOut {
        let w = self.w;
        let d = self.rhos.len();
        let stride = nv * w;
        let n_out = (r1 - r0) * w;
        let mut out = BandOut {
            r0,
            depth: vec![f32::NAN; n_out],
            confidence: vec![0.0; n_out],
            entropy: vec![1.0; n_out],
            best_cost: vec![f32::NAN; n_out],
            peak_ratio: vec![f32::NAN; n_out],
            mixture: vec![1.0; n_out],
            index: vec![f32::NAN; n_out],
        };
        let inv_t = 1.0 / self.opts.temperature;
        let inv_log_d = if d > 1 { 1.0 / (d as f32).ln() } else { 0.0 };
        let mut q = vec![0.0f32; d];
        let (rho0, rho_last) = (self.rhos[0], self.rhos[d - 1]);
        let step = if d > 1 {
            (rho_last - rho0) / (d - 1) as f64
        } else {
            0.0
        };
        // pixels in chunks: gather the chunk's costs contiguously (the volume is plane-major)
        const CH: usize = 16;
        let mut block = vec![0.0f32; d * CH];
        for p0 in (0..stride).step_by(CH) {
            let nch = CH.min(stride - p0);
            for k in 0..d {
                block[k * CH..k * CH + nch]
                    .copy_from_slice(&vol[k * stride + p0..k * stride + p0 + nch]);
            }
            for j in 0..nch {
                let p = p0 + j;
                let row = vr0 + p / w;
                for (k, qk) in q.iter_mut().enumerate() {
                    *qk = block[k * CH + j];
                }
                // best and second-best (non-adjacent) planes
                let mut best = usize::MAX;
                let mut best_c = f32::INFINITY;
                for (k, &c) in q.iter().enumerate() {
                    if c < best_c {
                        best_c = c;
                        best = k;
                    }
                }
                let inner = row >= r0 && row < r1;
                let o = if inner { (row - r0) * w + p % w } else { 0 };
                if inner && best != usize::MAX {
                    let second = q
                        .iter()
                        .enumerate()
                        .filter(|&(k, c)| k.abs_diff(best) >= 2 && c.is_finite())
                        .map(|(_, &c)| c)
                        .fold(f32::INFINITY, f32::min);
                    let off = if self.opts.subpixel && best > 0 && best + 1 < d {
                        parabola_offset(q[best - 1], best_c, q[best + 1])
                    } else {
                        0.0
                    };
                    let rho = rho0 + step * (best as f64 + f64::from(off));
                    out.depth[o] = (1.0 / rho) as f32;
                    out.best_cost[o] = best_c;
                    out.peak_ratio[o] = if second.is_finite() {
                        second / best_c.max(1e-3)
                    } else {
                        f32::NAN
                    };
                    out.index[o] = best as f32;
                }
                // softmax of −cost / T (invalid planes get 0; none valid: uniform) and its
                // normalised entropy H = log Z − Σ e·x / Z with x = (l − max) / T
                if best == usize::MAX {
                    q.fill(1.0 / d as f32);
                    if inner {
                        out.entropy[o] = 1.0;
                        out.confidence[o] = 0.0;
                    }
                } else {
                    let (mut z, mut zx) = (0.0f32, 0.0f32);
                    for v in q.iter_mut() {
                        if v.is_finite() {
                            let x = (best_c - *v) * inv_t;
                            let e = x.exp();
                            z += e;
                            zx += e * x;
                            *v = e;
                        } else {
                            *v = 0.0;
                        }
                    }
                    let inv_z = 1.0 / z;
                    q.iter_mut().for_each(|v| *v *= inv_z);
                    if inner {
                        out.entropy[o] = ((z.ln() - zx * inv_z) * inv_log_d).clamp(0.0, 1.0);
                        out.confidence[o] = q[best];
                    }
                }
                for (k, &qk) in q.iter().enumerate() {
                    block[k * CH + j] = qk;
                }
            }
            for k in 0..d {
                vol[k * stride + p0..k * stride + p0 + nch]
                    .copy_from_slice(&block[k * CH..k * CH + nch]);
            }
        }
        if self.halo == 0 {
            out.mixture.clone_from(&out.entropy);
            return out;
        }
        // entropy of the mean distribution of the clipped 3×3 neighbourhood, a row at a time
        // with contiguous accesses: acc[col] = Σ_k −m_k ln m_k
        let vr1 = vr0 + nv;
        let mut m = vec![0.0f32; w];
        let mut acc = vec![0.0f32; w];
        let mut cnt = vec![0.0f32; w];
        for row in r0..r1 {
            let rows = row.saturating_sub(1)..(row + 2).min(vr1);
            let nr = rows.len() as f32;
            for (c, n) in cnt.iter_mut().enumerate() {
                let nc = (c + 2).min(w) - c.saturating_sub(1);
                *n = 1.0 / (nr * nc as f32);
            }
            acc.fill(0.0);
            for k in 0..d {
                m.fill(0.0);
                for rr in rows.clone() {
                    let src = &vol[k * stride + (rr - vr0) * w..k * stride + (rr - vr0 + 1) * w];
                    for c in 0..w {
                        let mut s = src[c];
                        if c > 0 {
                            s += src[c - 1];
                        }
                        if c + 1 < w {
                            s += src[c + 1];
                        }
                        m[c] += s;
                    }
                }
                for c in 0..w {
                    let pk = m[c] * cnt[c];
                    if pk > 0.0 {
                        acc[c] -= pk * pk.ln();
                    }
                }
            }
            for c in 0..w {
                out.mixture[(row - r0) * w + c] = (acc[c] * inv_log_d).clamp(0.0, 1.0);
            }
        }
        out
    }
}

/// Sweeps view `ref_idx` of `views` (the plane-sweep backbone for one view). Uses the first
/// `opts.num_sources` of its `source_views` that are calibrated (others are skipped with a
/// warning), its `depth_range` and [`depth_hypotheses`]. Images are used at the size they are
/// given; a camera of another size is rescaled to the image. At full resolution this is the
/// `dense` baseline.
pub fn sweep_view(
    ref_idx: usize,
    views: &[BackboneInput],
    opts: &PlaneSweepOptions,
) -> Result<BackboneView, BackboneError> {
    opts.validate()?;
    let view = views.get(ref_idx).ok_or(BackboneError::BadViewIndex {
        index: ref_idx,
        len: views.len(),
    })?;
    let name = || view.name.clone();
    let (Some(cam), Some(pose)) = (&view.camera, &view.cam_from_world) else {
        return Err(BackboneError::MissingCalibration { view: name() });
    };
    let (w, h) = (view.rgb.width(), view.rgb.height());
    if w == 0 || h == 0 {
        return Err(BackboneError::EmptyImage { view: name() });
    }
    let (near, far) = view
        .depth_range
        .ok_or_else(|| BackboneError::NoDepthRange { view: name() })?;
    if !(near.is_finite() && far.is_finite() && near > 0.0 && far > near) {
        return Err(BackboneError::InvalidDepthRange {
            view: name(),
            near,
            far,
        });
    }
    let fit = |c: &Camera, w: usize, h: usize| {
        if c.width as usize == w && c.height as usize == h {
            c.clone()
        } else {
            c.rescaled(w as u32, h as u32)
        }
    };
    let ref_cam = fit(cam, w, h);
    let ref_gray = rgb_f32_to_gray(&view.rgb);
    let mut src_data: Vec<(Map2<f32>, Camera, Rigid3)> = Vec::new();
    for &si in &view.source_views {
        if src_data.len() >= opts.num_sources {
            break;
        }
        let Some(src) = views.get(si) else {
            return Err(BackboneError::BadViewIndex {
                index: si,
                len: views.len(),
            });
        };
        if si == ref_idx {
            continue;
        }
        let (Some(sc), Some(sp)) = (&src.camera, &src.cam_from_world) else {
            tracing::warn!(view = %view.name, source = %src.name, "source view without calibration skipped");
            continue;
        };
        if src.rgb.is_empty() {
            continue;
        }
        src_data.push((
            rgb_f32_to_gray(&src.rgb),
            fit(sc, src.rgb.width(), src.rgb.height()),
            *sp,
        ));
    }
    if src_data.is_empty() {
        return Err(BackboneError::NoSourceViews { view: name() });
    }
    let hyps = depth_hypotheses((near, far), opts.num_depths);
    let reference = GrayView {
        gray: &ref_gray,
        camera: &ref_cam,
        cam_from_world: pose,
    };
    let sources: Vec<GrayView> = src_data
        .iter()
        .map(|(g, c, p)| GrayView {
            gray: g,
            camera: c,
            cam_from_world: p,
        })
        .collect();
    let t0 = std::time::Instant::now();
    let maps = sweep_gray(&reference, &sources, &hyps, opts);
    tracing::debug!(view = %view.name, width = w, height = h, planes = hyps.len(), sources = sources.len(),
        seconds = t0.elapsed().as_secs_f64(), "plane sweep");
    let world_from_cam = pose.inverse();
    let points = Map2::from_fn(w, h, |c, r| {
        let z = *maps.depth.get(c, r);
        if !z.is_finite() {
            return [f32::NAN; 3];
        }
        let p = world_from_cam
            .transform_point(&ref_cam.unproject(&Camera::pixel_center(c, r), f64::from(z)));
        [p.x as f32, p.y as f32, p.z as f32]
    });
    Ok(BackboneView {
        index: view.index,
        depth: maps.depth,
        points,
        confidence: maps.confidence,
        entropy: maps.entropy,
        uncertainty_source: UncertaintySource::LogitEntropy {
            channels: hyps.len(),
        },
        camera: ref_cam,
        cam_from_world: *pose,
        extras: vec![
            ("best_cost".to_string(), maps.best_cost),
            ("peak_ratio".to_string(), maps.peak_ratio),
            ("mixture_entropy".to_string(), maps.mixture_entropy),
            ("depth_index".to_string(), maps.depth_index),
        ],
    })
}

/// The calibrated plane-sweep backbone (metric): at the backbone's resolution, or at full
/// resolution as the dense baseline (the same sweep, other options and another name).
#[derive(Debug, Clone)]
pub struct PlaneSweep {
    opts: PlaneSweepOptions,
    name: String,
}

impl PlaneSweep {
    pub fn new(opts: PlaneSweepOptions) -> Result<Self, BackboneError> {
        Self::named(opts, "plane-sweep")
    }

    /// A plane sweep reported under `name` (the dense baseline calls itself
    /// "plane-sweep (dense, full resolution)").
    pub fn named(opts: PlaneSweepOptions, name: &str) -> Result<Self, BackboneError> {
        opts.validate()?;
        Ok(Self {
            opts,
            name: name.to_string(),
        })
    }

    pub fn options(&self) -> &PlaneSweepOptions {
        &self.opts
    }
}

impl Backbone for PlaneSweep {
    fn name(&self) -> &str {
        &self.name
    }

    fn is_metric(&self) -> bool {
        true
    }

    /// Sweeps one reference view at a time (memory streams per view; the sweep itself is
    /// parallel). A view without a source view or a depth range, or whose sweep fails, has no
    /// prediction; the others go on.
    fn predict(&mut self, views: &[BackboneInput], done: &Done) -> Predictions {
        let each = predict_each(views.len(), None, done, |i| self.predict_one(i, views));
        Ok(each.into_iter().flatten().collect())
    }

    /// A view's sweep reads only its own and its source views' inputs: only the wanted views
    /// are swept.
    fn predict_some(&mut self, views: &[BackboneInput], wanted: &[bool], done: &Done) -> Partial {
        Ok(predict_each(views.len(), Some(wanted), done, |i| {
            self.predict_one(i, views)
        }))
    }
}

impl PlaneSweep {
    fn predict_one(&self, i: usize, views: &[BackboneInput]) -> ViewPrediction {
        if views[i].source_views.is_empty() {
            Err("no usable source view".to_string())
        } else if views[i].depth_range.is_none() {
            Err("no sparse points bound its depth (give a depth range)".to_string())
        } else {
            sweep_view(i, views, &self.opts).map_err(|e| retrofit_core::error_chain(&e).to_string())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hypotheses_uniform_in_inverse_depth() {
        let h = depth_hypotheses((2.0, 10.0), 5);
        assert_eq!(h.len(), 5);
        assert!((h[0] - 2.0).abs() < 1e-12 && (h[4] - 10.0).abs() < 1e-12);
        let inv: Vec<f64> = h.iter().map(|z| 1.0 / z).collect();
        for k in 1..4 {
            assert!(((inv[k] - inv[k - 1]) - (inv[k + 1] - inv[k])).abs() < 1e-12);
        }
        assert_eq!(depth_hypotheses((2.0, 10.0), 1), vec![2.0]);
    }

    #[test]
    fn options_validation() {
        assert!(PlaneSweepOptions::default().validate().is_ok());
        for o in [
            PlaneSweepOptions {
                window: 6,
                ..Default::default()
            },
            PlaneSweepOptions {
                best_k: 5,
                ..Default::default()
            },
            PlaneSweepOptions {
                temperature: 0.0,
                ..Default::default()
            },
            PlaneSweepOptions {
                num_depths: 1,
                ..Default::default()
            },
        ] {
            assert!(matches!(
                o.validate(),
                Err(BackboneError::InvalidOptions(_))
            ));
        }
    }
}
