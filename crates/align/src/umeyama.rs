//! Weighted Umeyama (1991) similarity / rigid estimation and a Huber IRLS wrapper.

use crate::{AlignError, Point3};
use faer::Mat;
use rayon::prelude::*;
use retrofit_core::Sim3;
use retrofit_core::nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Inputs longer than this are accumulated in parallel chunks.
const PAR_THRESHOLD: usize = 131_072;
const CHUNK: usize = 65_536;

/// One-pass weighted accumulators, relative to reference points `x0`, `y0` (the first pair) to
/// limit cancellation: `a = x - x0`, `b = y - y0`.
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
    #[inline(always)]
    fn add(&mut self, a: [f64; 3], b: [f64; 3], w: f64) {
        self.w += w;
        for k in 0..3 {
            self.sa[k] += w * a[k];
            self.sb[k] += w * b[k];
        }
        self.saa += w * (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
        for r in 0..3 {
            let wb = w * b[r];
            for c in 0..3 {
                self.sba[3 * r + c] += wb * a[c];
            }
        }
    }

    fn merge(mut self, o: Acc) -> Acc {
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

fn accumulate_range<P: Point3>(
    src: &[P],
    dst: &[P],
    weights: Option<&[f64]>,
    x0: [f64; 3],
    y0: [f64; 3],
    start: usize,
) -> Acc {
    let mut acc = Acc::default();
    match weights {
        None => {
            for (s, d) in src.iter().zip(dst) {
                acc.add(sub(s.xyz(), x0), sub(d.xyz(), y0), 1.0);
            }
        }
        Some(w) => {
            let w = &w[start..start + src.len()];
            for ((s, d), &wi) in src.iter().zip(dst).zip(w) {
                if !(wi >= 0.0 && wi.is_finite()) {
                    acc.bad_w += 1;
                    continue;
                }
                if wi == 0.0 {
                    continue;
                }
                acc.add(sub(s.xyz(), x0), sub(d.xyz(), y0), wi);
            }
        }
    }
    acc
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
/// Accumulation is one pass in f64 (parallel above 131k pairs), relative to the first pair to
/// limit cancellation. Errors: fewer than 3 pairs, length mismatch, NaN/Inf coordinates or
/// weights, zero total weight, zero variance, collinear (rank < 2) configurations.
pub fn umeyama<P: Point3>(
    src: &[P],
    dst: &[P],
    weights: Option<&[f64]>,
    with_scale: bool,
) -> Result<Sim3, AlignError> {
    check_lengths(src, dst, weights)?;
    let n = src.len();
    let x0 = src[0].xyz();
    let y0 = dst[0].xyz();
    if x0.iter().chain(y0.iter()).any(|v| !v.is_finite()) {
        return Err(find_bad_input(src, dst, weights));
    }
    let acc = if n >= PAR_THRESHOLD {
        src.par_chunks(CHUNK)
            .zip(dst.par_chunks(CHUNK))
            .enumerate()
            .map(|(ci, (s, d))| accumulate_range(s, d, weights, x0, y0, ci * CHUNK))
            .reduce(Acc::default, Acc::merge)
    } else {
        accumulate_range(src, dst, weights, x0, y0, 0)
    };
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
    if !(var_x > 1e-24 * ref_scale.max(1e-300)) || var_x <= 0.0 {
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
    if !(d_max > 0.0) {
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
    check_lengths(src, dst, None)?;
    let mut r = residuals(src, dst, dst_from_src);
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
