//! Weighted Umeyama (1991) similarity / rigid estimation and a Huber IRLS wrapper.

use crate::{AlignError, Point3};
use faer::Mat;
use rayon::prelude::*;
use retrofit_core::Sim3;
use retrofit_core::nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Pairs per accumulation chunk. The chunks are fixed by the input length alone and their
/// partial sums are merged in index order, so the result is bit-identical whatever the number
/// of threads (and whether the chunks ran in parallel or not).
const CHUNK: usize = 65_536;
/// Inputs with more chunks than this are accumulated in parallel.
const PAR_MIN_CHUNKS: usize = 2;
/// Residuals of inputs longer than this are computed in parallel.
const PAR_THRESHOLD: usize = 131_072;

/// One-pass weighted accumulators, relative to reference points `x0`, `y0` (the first pair with
/// a positive weight) to limit cancellation: `a = x - x0`, `b = y - y0`.
#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    w: f64,
    sa: [f64; 3],
    sb: [f64; 3],
    saa: f64,
    /// `Σ w b aᵀ`, row-major (row = dst axis).
    sba: [f64; 9],
    /// Number of negative / non-finite weights seen.
    bad_w: usize,
}

impl Acc {
    /// Add one pair with weight `w` (`w = 1` for unweighted input: the multiplications by 1
    /// fold away and the inner loop has no weight load).
    #[inline(always)]
    fn add(&mut self, a: [f64; 3], b: [f64; 3], w: f64) {
        self.w += w;
        let wa = [w * a[0], w * a[1], w * a[2]];
        for k in 0..3 {
            self.sa[k] += wa[k];
            self.sb[k] += w * b[k];
        }
        self.saa += wa[0] * a[0] + wa[1] * a[1] + wa[2] * a[2];
        for (r, br) in b.iter().enumerate() {
            for (c, wac) in wa.iter().enumerate() {
                self.sba[3 * r + c] += br * wac;
            }
        }
    }

    fn merge(mut self, o: &Acc) -> Acc {
        self.w += o.w;
        for k in 0..3 {
            self.sa[k] += o.sa[k];
            self.sb[k] += o.sb[k];
        }
        self.saa += o.saa;
        for k in 0..9 {
            self.sba[k] += o.sba[k];
        }
        self.bad_w += o.bad_w;
        self
    }

    fn is_finite(&self) -> bool {
        self.w.is_finite()
            && self.saa.is_finite()
            && self
                .sa
                .iter()
                .chain(self.sb.iter())
                .chain(self.sba.iter())
                .all(|v| v.is_finite())
    }
}

#[inline(always)]
fn sub(p: [f64; 3], o: [f64; 3]) -> [f64; 3] {
    [p[0] - o[0], p[1] - o[1], p[2] - o[2]]
}

/// Pairs accumulated into independent accumulators in turn (breaks the add-latency chains).
const LANES: usize = 4;

/// The sums of one chunk. `w` is the chunk's slice of the weights.
fn accumulate_chunk<P: Point3>(
    src: &[P],
    dst: &[P],
    w: Option<&[f64]>,
    x0: [f64; 3],
    y0: [f64; 3],
) -> Acc {
    let mut lanes = [Acc::default(); LANES];
    let n = src.len().min(dst.len());
    let (src, dst) = (&src[..n], &dst[..n]);
    match w {
        None => {
            let mut s4 = src.chunks_exact(LANES);
            let mut d4 = dst.chunks_exact(LANES);
            for (s, d) in (&mut s4).zip(&mut d4) {
                for (l, acc) in lanes.iter_mut().enumerate() {
                    acc.add(sub(s[l].xyz(), x0), sub(d[l].xyz(), y0), 1.0);
                }
            }
            for (s, d) in s4.remainder().iter().zip(d4.remainder()) {
                lanes[0].add(sub(s.xyz(), x0), sub(d.xyz(), y0), 1.0);
            }
        }
        Some(w) => {
            let w = &w[..n];
            // branch-free: an invalid weight is counted and used as 0; a pair with weight 0
            // is added as zeros (so its coordinates may be anything, even NaN)
            let one = |acc: &mut Acc, s: &P, d: &P, wi: f64| {
                let ok = wi >= 0.0 && wi.is_finite();
                acc.bad_w += usize::from(!ok);
                let keep = ok && wi != 0.0;
                let wi = if keep { wi } else { 0.0 };
                let z = [0.0; 3];
                let a = if keep { sub(s.xyz(), x0) } else { z };
                let b = if keep { sub(d.xyz(), y0) } else { z };
                acc.add(a, b, wi);
            };
            let mut s4 = src.chunks_exact(LANES);
            let mut d4 = dst.chunks_exact(LANES);
            let mut w4 = w.chunks_exact(LANES);
            for ((s, d), ww) in (&mut s4).zip(&mut d4).zip(&mut w4) {
                for (l, acc) in lanes.iter_mut().enumerate() {
                    one(acc, &s[l], &d[l], ww[l]);
                }
            }
            for ((s, d), &wi) in s4
                .remainder()
                .iter()
                .zip(d4.remainder())
                .zip(w4.remainder())
            {
                one(&mut lanes[0], s, d, wi);
            }
        }
    }
    let [l0, l1, l2, l3] = lanes;
    l0.merge(&l1).merge(&l2.merge(&l3))
}

/// All sums, chunk by chunk (in parallel when there are several chunks), merged in chunk
/// order: the same bits whatever the thread count.
fn accumulate<P: Point3>(
    src: &[P],
    dst: &[P],
    weights: Option<&[f64]>,
    x0: [f64; 3],
    y0: [f64; 3],
) -> Acc {
    let chunk_w = |ci: usize| weights.map(|w| &w[ci * CHUNK..(ci * CHUNK + CHUNK).min(w.len())]);
    let parts: Vec<Acc> = if src.len() >= PAR_MIN_CHUNKS * CHUNK {
        src.par_chunks(CHUNK)
            .zip(dst.par_chunks(CHUNK))
            .enumerate()
            .map(|(ci, (s, d))| accumulate_chunk(s, d, chunk_w(ci), x0, y0))
            .collect()
    } else {
        src.chunks(CHUNK)
            .zip(dst.chunks(CHUNK))
            .enumerate()
            .map(|(ci, (s, d))| accumulate_chunk(s, d, chunk_w(ci), x0, y0))
            .collect()
    };
    parts.iter().fold(Acc::default(), |a, b| a.merge(b))
}

fn check_lengths<P>(src: &[P], dst: &[P], weights: Option<&[f64]>) -> Result<(), AlignError> {
    if dst.len() != src.len() {
        return Err(AlignError::LengthMismatch {
            what: "dst",
            got: dst.len(),
            expected: src.len(),
        });
    }
    if let Some(w) = weights
        && w.len() != src.len()
    {
        return Err(AlignError::LengthMismatch {
            what: "weights",
            got: w.len(),
            expected: src.len(),
        });
    }
    if src.len() < 3 {
        return Err(AlignError::TooFewPoints {
            n: src.len(),
            min: 3,
        });
    }
    Ok(())
}

/// Locate the first offending value after the fast pass saw a problem (error path only).
fn find_bad_input<P: Point3>(src: &[P], dst: &[P], weights: Option<&[f64]>) -> AlignError {
    if let Some(w) = weights
        && let Some((i, &v)) = w
            .iter()
            .enumerate()
            .find(|(_, v)| !(**v >= 0.0 && v.is_finite()))
    {
        return AlignError::InvalidWeight { index: i, value: v };
    }
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        if weights.is_some_and(|w| w[i] == 0.0) {
            continue; // a pair with weight 0 is not used
        }
        if s.xyz().iter().any(|v| !v.is_finite()) {
            return AlignError::NonFinite {
                what: "src",
                index: i,
            };
        }
        if d.xyz().iter().any(|v| !v.is_finite()) {
            return AlignError::NonFinite {
                what: "dst",
                index: i,
            };
        }
    }
    AlignError::Degenerate("accumulated moments are not finite (coordinates too large?)".into())
}

/// Weighted Umeyama estimate of `dst_from_src` minimising `Σ wᵢ |dstᵢ − (c R srcᵢ + t)|²`.
///
/// - `weights`: optional, finite and `>= 0` (a zero weight drops a pair); their total must be > 0.
/// - `with_scale = false` gives a rigid transform (scale 1).
/// - The rotation is always proper (det +1): when `det(U)·det(V) < 0` the smallest singular
///   direction is flipped (`S = diag(1, 1, −1)`), and the scale is Umeyama's `tr(DS)/σx²`.
///
/// Accumulation is one pass in f64 over the pairs (means and cross-covariance together), in
/// sums relative to the first pair to limit cancellation; chunks of 65 536 pairs run in
/// parallel and are merged in a fixed order, so the result does not depend on the number of
/// threads. Errors: fewer than 3 pairs, length mismatch, NaN/Inf coordinates or
/// weights, zero total weight, zero variance, collinear (rank < 2) configurations.
pub fn umeyama<P: Point3>(
    src: &[P],
    dst: &[P],
    weights: Option<&[f64]>,
    with_scale: bool,
) -> Result<Sim3, AlignError> {
    check_lengths(src, dst, weights)?;
    // the reference point: the first pair that counts (a zero-weight pair may be far away)
    let i0 = weights
        .and_then(|w| w.iter().position(|&v| v > 0.0 && v.is_finite()))
        .unwrap_or(0);
    let x0 = src[i0].xyz();
    let y0 = dst[i0].xyz();
    if x0.iter().chain(y0.iter()).any(|v| !v.is_finite()) {
        return Err(find_bad_input(src, dst, weights));
    }
    let acc = accumulate(src, dst, weights, x0, y0);
    if acc.bad_w > 0 || !acc.is_finite() {
        return Err(find_bad_input(src, dst, weights));
    }
    solve(&acc, x0, y0, with_scale)
}

fn solve(acc: &Acc, x0: [f64; 3], y0: [f64; 3], with_scale: bool) -> Result<Sim3, AlignError> {
    if acc.w <= 0.0 {
        return Err(AlignError::Degenerate("total weight is zero".into()));
    }
    let inv_w = 1.0 / acc.w;
    let mu_a = Vector3::new(acc.sa[0], acc.sa[1], acc.sa[2]) * inv_w;
    let mu_b = Vector3::new(acc.sb[0], acc.sb[1], acc.sb[2]) * inv_w;
    let var_x = acc.saa * inv_w - mu_a.norm_squared();
    // Scale-aware threshold: relative to the squared extent seen from the reference point.
    let ref_scale = acc.saa * inv_w;
    if var_x.is_nan() || var_x <= 1e-24 * ref_scale.max(1e-300) || var_x <= 0.0 {
        return Err(AlignError::Degenerate(
            "source points have zero variance".into(),
        ));
    }
    let mut cov = Matrix3::<f64>::zeros();
    for r in 0..3 {
        for c in 0..3 {
            cov[(r, c)] = acc.sba[3 * r + c] * inv_w - mu_b[r] * mu_a[c];
        }
    }
    let m = Mat::<f64>::from_fn(3, 3, |i, j| cov[(i, j)]);
    let svd = m.svd().map_err(|e| AlignError::Svd(format!("{e:?}")))?;
    let u_f = svd.U();
    let v_f = svd.V();
    let s_f = svd.S().column_vector();
    let u = Matrix3::from_fn(|i, j| u_f[(i, j)]);
    let v = Matrix3::from_fn(|i, j| v_f[(i, j)]);
    let d = [s_f[0], s_f[1], s_f[2]];
    // Order singular values (faer returns them non-increasing, but do not rely on it).
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| d[b].total_cmp(&d[a]));
    let (d_max, d_mid, i_min) = (d[idx[0]], d[idx[1]], idx[2]);
    if d_max.is_nan() || d_max <= 0.0 {
        return Err(AlignError::Degenerate(
            "zero cross-covariance (destination points coincide?)".into(),
        ));
    }
    if d_mid <= 1e-10 * d_max {
        return Err(AlignError::Degenerate(
            "collinear configuration: the cross-covariance has rank < 2".into(),
        ));
    }
    let mut s_diag = [1.0f64; 3];
    if u.determinant() * v.determinant() < 0.0 {
        s_diag[i_min] = -1.0;
    }
    let s_mat = Matrix3::from_diagonal(&Vector3::new(s_diag[0], s_diag[1], s_diag[2]));
    let r = u * s_mat * v.transpose();
    let scale = if with_scale {
        (d[0] * s_diag[0] + d[1] * s_diag[1] + d[2] * s_diag[2]) / var_x
    } else {
        1.0
    };
    if !(scale.is_finite() && scale > 0.0) {
        return Err(AlignError::Degenerate(format!(
            "estimated scale {scale} is not positive"
        )));
    }
    // Means in absolute coordinates.
    let mu_x = mu_a + Vector3::new(x0[0], x0[1], x0[2]);
    let mu_y = mu_b + Vector3::new(y0[0], y0[1], y0[2]);
    let rot = Rotation3::from_matrix_unchecked(r);
    let q = UnitQuaternion::from_rotation_matrix(&rot);
    let t = mu_y - scale * (q * mu_x);
    if !t.iter().all(|v| v.is_finite()) || !q.coords.iter().all(|v| v.is_finite()) {
        return Err(AlignError::Degenerate("non-finite transform".into()));
    }
    Ok(Sim3::new(scale, q, t))
}

/// Options of [`umeyama_huber`].
#[derive(Debug, Clone, PartialEq)]
pub struct HuberOptions {
    /// Huber threshold on the residual `|dst − T(src)|`, in the units of `dst` (metres). Pairs
    /// with a residual above `delta` get weight `delta / r`. Default 0.1.
    pub delta: f64,
    /// Number of re-weighting iterations after the initial (plain weighted) fit. Default 5.
    pub iterations: usize,
}

impl Default for HuberOptions {
    fn default() -> Self {
        Self {
            delta: 0.1,
            iterations: 5,
        }
    }
}

impl HuberOptions {
    pub fn validate(&self) -> Result<(), AlignError> {
        if !(self.delta.is_finite() && self.delta > 0.0) {
            return Err(AlignError::InvalidOptions(format!(
                "huber delta must be finite and > 0, got {}",
                self.delta
            )));
        }
        if self.iterations == 0 || self.iterations > 1000 {
            return Err(AlignError::InvalidOptions(format!(
                "huber iterations must be in 1..=1000, got {}",
                self.iterations
            )));
        }
        Ok(())
    }
}

/// Residual statistics of a fit.
#[derive(Debug, Clone, PartialEq)]
pub struct AlignReport {
    /// Unweighted RMS of `|dst − T(src)|` over all pairs.
    pub rms_residual: f64,
    /// Median of `|dst − T(src)|`.
    pub median_residual: f64,
    /// Fraction of pairs with residual `<=` the inlier threshold (Huber delta, or the ICP
    /// correspondence distance).
    pub inlier_fraction: f64,
    /// Iterations run (IRLS re-weightings, or ICP iterations).
    pub iterations: usize,
    /// Number of pairs the statistics are over.
    pub num_points: usize,
}

fn residuals<P: Point3>(src: &[P], dst: &[P], t: &Sim3) -> Vec<f64> {
    let r = t.rotation.to_rotation_matrix().into_inner() * t.scale;
    let tr = t.translation;
    let f = |(s, d): (&P, &P)| {
        let s = s.xyz();
        let d = d.xyz();
        let mut e = 0.0;
        for k in 0..3 {
            let v = r[(k, 0)] * s[0] + r[(k, 1)] * s[1] + r[(k, 2)] * s[2] + tr[k] - d[k];
            e += v * v;
        }
        e.sqrt()
    };
    if src.len() >= PAR_THRESHOLD {
        src.par_iter().zip(dst.par_iter()).map(f).collect()
    } else {
        src.iter().zip(dst.iter()).map(f).collect()
    }
}

fn median_in_place(v: &mut [f64]) -> f64 {
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    let mid = n / 2;
    let (_, &mut hi, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    if n % 2 == 1 {
        hi
    } else {
        let lo = v[..mid].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lo + hi)
    }
}

/// Residual statistics of `dst_from_src` on the pairs: RMS, median, fraction with residual
/// `<= inlier_threshold`. `iterations` is left 0.
pub fn residual_report<P: Point3>(
    src: &[P],
    dst: &[P],
    dst_from_src: &Sim3,
    inlier_threshold: f64,
) -> Result<AlignReport, AlignError> {
    residual_report_weighted(src, dst, None, dst_from_src, inlier_threshold)
}

/// [`residual_report`] of the pairs whose weight is not zero: as in [`umeyama`], a pair of
/// weight 0 does not count and may hold anything (NaN). Lets a caller mask pairs without
/// copying the points.
pub fn residual_report_weighted<P: Point3>(
    src: &[P],
    dst: &[P],
    weights: Option<&[f64]>,
    dst_from_src: &Sim3,
    inlier_threshold: f64,
) -> Result<AlignReport, AlignError> {
    check_lengths(src, dst, weights)?;
    let mut r = residuals(src, dst, dst_from_src);
    if let Some(w) = weights {
        let mut kept = 0;
        for i in 0..r.len() {
            if w[i] != 0.0 {
                r[kept] = r[i];
                kept += 1;
            }
        }
        r.truncate(kept);
    }
    Ok(report_from(&mut r, inlier_threshold, 0))
}

fn report_from(r: &mut [f64], thr: f64, iterations: usize) -> AlignReport {
    let n = r.len();
    let sq: f64 = r.iter().map(|v| v * v).sum();
    let inl = r.iter().filter(|&&v| v <= thr).count();
    let median = median_in_place(r);
    AlignReport {
        rms_residual: (sq / n.max(1) as f64).sqrt(),
        median_residual: median,
        inlier_fraction: inl as f64 / n.max(1) as f64,
        iterations,
        num_points: n,
    }
}

/// Robust Umeyama: iteratively re-weighted least squares with Huber weights
/// `h(r) = min(1, delta / r)` multiplied into the optional base `weights`.
/// Starts from the plain weighted fit, then runs `opts.iterations` re-weightings (stopping
/// early when the transform no longer changes). Returns the final transform and its residual
/// report (inliers: `r <= delta`).
pub fn umeyama_huber<P: Point3>(
    src: &[P],
    dst: &[P],
    weights: Option<&[f64]>,
    with_scale: bool,
    opts: &HuberOptions,
) -> Result<(Sim3, AlignReport), AlignError> {
    opts.validate()?;
    let mut t = umeyama(src, dst, weights, with_scale)?;
    let mut w = vec![0.0f64; src.len()];
    let mut iterations = 0;
    for _ in 0..opts.iterations {
        let r = residuals(src, dst, &t);
        for (i, (wi, ri)) in w.iter_mut().zip(&r).enumerate() {
            let base = weights.map_or(1.0, |b| b[i]);
            *wi = if *ri <= opts.delta {
                base
            } else {
                base * opts.delta / ri
            };
        }
        let t_new = umeyama(src, dst, Some(&w), with_scale)?;
        iterations += 1;
        let change = transform_change(&t, &t_new);
        t = t_new;
        if change < 1e-12 {
            break;
        }
    }
    let mut r = residuals(src, dst, &t);
    Ok((t, report_from(&mut r, opts.delta, iterations)))
}

/// A scale-free measure of how much two transforms differ (rotation angle + relative
/// translation + relative scale change).
pub(crate) fn transform_change(a: &Sim3, b: &Sim3) -> f64 {
    let ang = a.rotation.angle_to(&b.rotation);
    let dt = (a.translation - b.translation).norm() / (1.0 + a.translation.norm());
    let ds = ((a.scale - b.scale) / a.scale).abs();
    ang + dt + ds
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use retrofit_core::Vec3;

    fn cloud(n: usize, offset: f64, seed: u64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>, Sim3) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let gt = Sim3::new(
            1.3,
            UnitQuaternion::from_scaled_axis(Vec3::new(0.2, -0.5, 0.9)),
            Vec3::new(offset, -2.0 * offset, 0.5 * offset),
        );
        let src: Vec<[f64; 3]> = (0..n)
            .map(|_| {
                [
                    offset + rng.random_range(-3.0..3.0),
                    offset + rng.random_range(-2.0..2.0),
                    offset + rng.random_range(0.0..4.0),
                ]
            })
            .collect();
        let dst = src
            .iter()
            .map(|p| gt.transform_point(&Vec3::new(p[0], p[1], p[2])).into())
            .collect();
        (src, dst, gt)
    }

    fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(f)
    }

    fn bits(t: &Sim3) -> Vec<u64> {
        std::iter::once(t.scale)
            .chain(t.rotation.coords.iter().copied())
            .chain(t.translation.iter().copied())
            .map(f64::to_bits)
            .collect()
    }

    #[test]
    fn bit_identical_whatever_the_thread_count() {
        // 5.5 chunks, so the parallel path runs and the last chunk is partial
        let n = 5 * CHUNK + CHUNK / 2 + 3;
        let (src, dst, gt) = cloud(n, 0.0, 11);
        let w: Vec<f64> = (0..n).map(|i| 0.25 + (i % 13) as f64 * 0.37).collect();
        for weights in [None, Some(&w[..])] {
            let one = in_pool(1, || umeyama(&src, &dst, weights, true)).expect("fit");
            for threads in [2, 3, 7] {
                let k = in_pool(threads, || umeyama(&src, &dst, weights, true)).expect("fit");
                assert_eq!(bits(&one), bits(&k), "{threads} threads");
            }
            assert!((one.scale - gt.scale).abs() < 1e-9);
            assert!(one.rotation.angle_to(&gt.rotation) < 1e-9);
        }
    }

    #[test]
    fn far_from_the_origin_stays_accurate() {
        // points 1e6 from the origin with a spread of a few units: naive raw sums would lose
        // about 12 digits; the shifted sums keep the fit exact to ~1e-9
        let (src, dst, gt) = cloud(300_000, 1e6, 12);
        let est = umeyama(&src, &dst, None, true).expect("fit");
        assert!((est.scale - gt.scale).abs() < 1e-9, "{}", est.scale);
        assert!(est.rotation.angle_to(&gt.rotation) < 1e-9);
        assert!((est.translation - gt.translation).norm() < 1e-6 * gt.translation.norm());
    }

    #[test]
    fn zero_weight_pairs_are_ignored_even_when_not_finite() {
        let (mut src, mut dst, gt) = cloud(1000, 5.0, 13);
        let mut w = vec![1.0; 1000];
        // the first pair is a far, non-finite outlier with weight 0: neither the reference
        // point nor the sums may use it
        src[0] = [f64::NAN, 1e300, 0.0];
        dst[0] = [f64::INFINITY; 3];
        w[0] = 0.0;
        src[500] = [1e9; 3];
        w[500] = 0.0;
        let est = umeyama(&src, &dst, Some(&w), true).expect("fit");
        assert!((est.scale - gt.scale).abs() < 1e-9);
        assert!(est.rotation.angle_to(&gt.rotation) < 1e-9);
        // with a positive weight the NaN is reported at its index
        w[0] = 1.0;
        assert!(matches!(
            umeyama(&src, &dst, Some(&w), true),
            Err(AlignError::NonFinite {
                what: "src",
                index: 0
            })
        ));
    }
}
