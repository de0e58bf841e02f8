//! Chunked inference over many views (VGGT-Long style).
//!
//! Pure functions, testable without ONNX Runtime:
//! - [`plan_windows`]: overlapping windows of at most `chunk` views;
//! - [`align_windows`]: each window `i+1` is aligned to window `i` by a weighted Sim(3) on the
//!   points of the views they share (weights `√(c₁c₂)`, only pixels above `conf_fraction ×`
//!   the median confidence, then Huber IRLS), and the transforms are chained so that every
//!   window is expressed in window 0's frame;
//!
//! The Sim(3) that takes the whole prediction to the calibrated frame is not here: every
//! up-to-scale backbone needs it, so it is `retrofit_align::align_to_calibration`, called by the
//! pipeline.

use crate::OnnxError;
use retrofit_align::{AlignReport, HuberOptions, umeyama_huber};
use retrofit_core::Sim3;
use std::ops::Range;

/// Overlapping windows covering `0..n`, each of `chunk` views (or `n` when `n <= chunk`),
/// consecutive windows sharing at least `overlap` views. The last window is shifted back to end
/// at `n`, so it may share more. `chunk` is clamped to `>= 1` and `overlap` to `< chunk`
/// (validate the options first; see [`crate::OnnxOptions::validate`]). `n = 0` gives no window.
pub fn plan_windows(n: usize, chunk: usize, overlap: usize) -> Vec<Range<usize>> {
    let chunk = chunk.max(1);
    let overlap = overlap.min(chunk - 1);
    if n == 0 {
        return Vec::new();
    }
    if n <= chunk {
        return std::iter::once(0..n).collect();
    }
    let step = chunk - overlap;
    let mut out = Vec::new();
    let mut start = 0;
    while start + chunk < n {
        out.push(start..start + chunk);
        start += step;
    }
    out.push(n - chunk..n);
    out
}

/// The geometry of one window, as predicted in that window's own frame.
#[derive(Debug, Clone)]
pub struct WindowGeometry {
    /// The scene views of this window.
    pub views: Range<usize>,
    /// Per view of the window (in order), its point map (same pixel grid for every window's
    /// copy of a view); NaN where invalid.
    pub points: Vec<Vec<[f32; 3]>>,
    /// Per view, the confidence of each point (larger is more confident).
    pub confidence: Vec<Vec<f32>>,
}

/// Options of [`align_windows`].
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkAlignOptions {
    /// Keep only pixels whose confidence is above this fraction of the median confidence (in
    /// each window). Default 0.1.
    pub conf_fraction: f64,
    /// Huber IRLS: `delta` in the (normalised) units of the earlier window, and the number of
    /// re-weightings. Default δ = 0.1, 5 iterations.
    pub huber: HuberOptions,
    /// At most this many shared pixels per window pair are considered (an even, deterministic
    /// subsample of the shared views' pixels, taken before the confidence filter; the medians
    /// are over it too). 7 parameters need far fewer; more only costs time. Default 50 000.
    pub max_points: usize,
    /// Estimate the scale too (VGGT-style models normalise each window's scale). Default true.
    pub with_scale: bool,
}

impl Default for ChunkAlignOptions {
    fn default() -> Self {
        Self {
            conf_fraction: 0.1,
            huber: HuberOptions::default(),
            max_points: 50_000,
            with_scale: true,
        }
    }
}

impl ChunkAlignOptions {
    pub fn validate(&self) -> Result<(), OnnxError> {
        if !(self.conf_fraction.is_finite() && self.conf_fraction >= 0.0) {
            return Err(OnnxError::Options(format!(
                "conf_fraction must be finite and >= 0, got {}",
                self.conf_fraction
            )));
        }
        if self.max_points < 3 {
            return Err(OnnxError::Options(format!(
                "max_points must be >= 3, got {}",
                self.max_points
            )));
        }
        self.huber.validate()?;
        Ok(())
    }
}

/// The alignment of one window.
#[derive(Debug, Clone)]
pub struct WindowAlignment {
    /// `world_from_window`, where the world is window 0's frame.
    pub world_from_window: Sim3,
    /// `previous_window_from_window` (identity for window 0).
    pub prev_from_window: Sim3,
    /// Residuals of the fit to the previous window (`None` for window 0), in the previous
    /// window's units.
    pub report: Option<AlignReport>,
}

fn median(mut v: Vec<f32>) -> f32 {
    if v.is_empty() {
        return f32::NAN;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    *m
}

fn window_view(w: &WindowGeometry, v: usize) -> Result<(&[[f32; 3]], &[f32]), OnnxError> {
    let i = v - w.views.start;
    match (w.points.get(i), w.confidence.get(i)) {
        (Some(p), Some(c)) if p.len() == c.len() => Ok((p, c)),
        _ => Err(OnnxError::Input(format!(
            "window {:?} lacks points/confidences of the same length for view {v}",
            w.views
        ))),
    }
}

/// `(src, dst, weights)` point pairs.
type Pairs = (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<f64>);

/// Point pairs `(src in window b, dst in window a, weight)` on the views `a` and `b` share.
fn overlap_pairs(
    a: &WindowGeometry,
    b: &WindowGeometry,
    opts: &ChunkAlignOptions,
) -> Result<Pairs, OnnxError> {
    let shared = a.views.start.max(b.views.start)..a.views.end.min(b.views.end);
    if shared.is_empty() {
        return Err(OnnxError::Degenerate(format!(
            "windows {:?} and {:?} share no view",
            a.views, b.views
        )));
    }
    let valid = |p: &[f32; 3], c: f32| c.is_finite() && p.iter().all(|x| x.is_finite());
    let mut views = Vec::with_capacity(shared.len());
    for v in shared {
        let (pa, a_c) = window_view(a, v)?;
        let (pb, b_c) = window_view(b, v)?;
        if pa.len() != pb.len() {
            return Err(OnnxError::Input(format!(
                "view {v} has {} points in window {:?} but {} in window {:?}",
                pa.len(),
                a.views,
                pb.len(),
                b.views
            )));
        }
        views.push((pa, a_c, pb, b_c));
    }
    // an even, deterministic subsample of the shared pixels, taken before anything else:
    // every `stride`-th pixel of the shared views (in order), at most `max_points`
    let total: usize = views.iter().map(|v| v.0.len()).sum();
    let stride = total.div_ceil(opts.max_points).max(1);
    let sample = |f: &mut dyn FnMut(usize, usize)| {
        let mut g0 = 0usize; // global index of the view's first pixel
        for (k, v) in views.iter().enumerate() {
            let first = (stride - g0 % stride) % stride;
            for i in (first..v.0.len()).step_by(stride) {
                f(k, i);
            }
            g0 += v.0.len();
        }
    };
    // medians of each window's confidence over the sampled valid pixels
    let mut ca = Vec::with_capacity(opts.max_points);
    let mut cb = Vec::with_capacity(opts.max_points);
    sample(&mut |k, i| {
        let (pa, a_c, pb, b_c) = views[k];
        if valid(&pa[i], a_c[i]) {
            ca.push(a_c[i]);
        }
        if valid(&pb[i], b_c[i]) {
            cb.push(b_c[i]);
        }
    });
    let (ta, tb) = (
        opts.conf_fraction as f32 * median(ca),
        opts.conf_fraction as f32 * median(cb),
    );
    let mut src = Vec::with_capacity(opts.max_points);
    let mut dst = Vec::with_capacity(opts.max_points);
    let mut w = Vec::with_capacity(opts.max_points);
    sample(&mut |k, i| {
        let (pa, a_c, pb, b_c) = views[k];
        let (c1, c2) = (a_c[i], b_c[i]);
        if valid(&pa[i], c1) && valid(&pb[i], c2) && c1 > ta && c2 > tb && c1 >= 0.0 && c2 >= 0.0 {
            src.push(pb[i]);
            dst.push(pa[i]);
            w.push((f64::from(c1) * f64::from(c2)).sqrt());
        }
    });
    Ok((src, dst, w))
}

/// Align every window to window 0 (see the module docs). Window `i+1` must share at least one
/// view with window `i`. Returns one [`WindowAlignment`] per window.
pub fn align_windows(
    windows: &[WindowGeometry],
    opts: &ChunkAlignOptions,
) -> Result<Vec<WindowAlignment>, OnnxError> {
    opts.validate()?;
    let mut out = Vec::with_capacity(windows.len());
    if windows.is_empty() {
        return Ok(out);
    }
    out.push(WindowAlignment {
        world_from_window: Sim3::identity(),
        prev_from_window: Sim3::identity(),
        report: None,
    });
    for i in 1..windows.len() {
        let (src, dst, w) = overlap_pairs(&windows[i - 1], &windows[i], opts)?;
        if src.len() < 3 {
            return Err(OnnxError::Degenerate(format!(
                "windows {:?} and {:?} share only {} confident valid points",
                windows[i - 1].views,
                windows[i].views,
                src.len()
            )));
        }
        let (prev_from_this, report) =
            umeyama_huber(&src, &dst, Some(&w), opts.with_scale, &opts.huber).map_err(|e| {
                OnnxError::Degenerate(format!(
                    "aligning window {:?} to {:?} on {} points: {e}",
                    windows[i].views,
                    windows[i - 1].views,
                    src.len()
                ))
            })?;
        let world_from_prev = out[i - 1].world_from_window;
        tracing::debug!(
            "window {:?} → {:?}: scale {:.4}, rms {:.3e}, inliers {:.1} % of {}",
            windows[i].views,
            windows[i - 1].views,
            prev_from_this.scale,
            report.rms_residual,
            report.inlier_fraction * 100.0,
            report.num_points
        );
        out.push(WindowAlignment {
            world_from_window: world_from_prev.compose(&prev_from_this),
            prev_from_window: prev_from_this,
            report: Some(report),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use retrofit_core::Vec3;
    use retrofit_core::nalgebra::UnitQuaternion;

    #[test]
    fn windows_cover_with_overlap() {
        assert_eq!(plan_windows(0, 4, 2), Vec::<Range<usize>>::new());
        assert_eq!(plan_windows(3, 4, 2), vec![0..3]);
        assert_eq!(plan_windows(4, 4, 2), vec![0..4]);
        assert_eq!(plan_windows(10, 4, 2), vec![0..4, 2..6, 4..8, 6..10]);
        assert_eq!(plan_windows(9, 4, 2), vec![0..4, 2..6, 4..8, 5..9]);
        // clamped arguments
        assert_eq!(plan_windows(3, 0, 0), vec![0..1, 1..2, 2..3]);
        assert_eq!(plan_windows(5, 2, 7), vec![0..2, 1..3, 2..4, 3..5]);
        for n in 1..40 {
            for chunk in 1..9 {
                for overlap in 0..chunk {
                    let w = plan_windows(n, chunk, overlap);
                    assert_eq!(w[0].start, 0);
                    assert_eq!(w.last().map(|r| r.end), Some(n));
                    for r in &w {
                        assert_eq!(r.len(), chunk.min(n));
                    }
                    for p in w.windows(2) {
                        assert!(p[1].start > p[0].start);
                        assert!(
                            p[0].end >= p[1].start + overlap.min(chunk - 1),
                            "{n} {chunk} {overlap}: {w:?}"
                        );
                    }
                }
            }
        }
    }

    fn random_sim3_scaled(rng: &mut ChaCha8Rng, scales: Range<f64>) -> Sim3 {
        let axis = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        Sim3::new(
            rng.random_range(scales),
            UnitQuaternion::from_scaled_axis(axis * 1.2),
            Vec3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
            ),
        )
    }

    fn apply(t: &Sim3, p: [f32; 3]) -> [f32; 3] {
        let q = t.transform_point(&Vec3::new(
            f64::from(p[0]),
            f64::from(p[1]),
            f64::from(p[2]),
        ));
        [q.x as f32, q.y as f32, q.z as f32]
    }

    fn sim3_close(a: &Sim3, b: &Sim3, tol: f64) -> bool {
        (a.scale / b.scale - 1.0).abs() < tol
            && a.rotation.angle_to(&b.rotation) < tol
            && (a.translation - b.translation).norm() < tol * (1.0 + b.translation.norm())
    }

    /// A scene of `n` views, each a 12×10 point map of a wavy surface, seen by windows that
    /// each express it in their own frame: `window_from_world` known per window (scales drawn
    /// from 0.3..3 when `noise == 0`, else from 0.7..1.4, as for scale-normalised windows).
    /// Noise and outliers (+1 along z) are in the window's units.
    fn scene(
        n: usize,
        chunk: usize,
        overlap: usize,
        noise: f32,
        outliers: f64,
        seed: u64,
    ) -> (Vec<WindowGeometry>, Vec<Sim3>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let views: Vec<Vec<[f32; 3]>> = (0..n)
            .map(|v| {
                (0..120)
                    .map(|i| {
                        let (x, y) = (
                            (i % 12) as f32 * 0.1 + v as f32 * 0.3,
                            (i / 12) as f32 * 0.1,
                        );
                        [x, y, 2.0 + 0.2 * (3.0 * x).sin() * (2.0 * y).cos()]
                    })
                    .collect()
            })
            .collect();
        let windows = plan_windows(n, chunk, overlap);
        let mut truth = Vec::new();
        let mut geo = Vec::new();
        for (wi, r) in windows.iter().enumerate() {
            let scales = if noise == 0.0 { 0.3..3.0 } else { 0.7..1.4 };
            let window_from_world = if wi == 0 {
                Sim3::identity()
            } else {
                random_sim3_scaled(&mut rng, scales)
            };
            truth.push(window_from_world);
            let mut points = Vec::new();
            let mut confidence = Vec::new();
            for v in r.clone() {
                let mut pts = Vec::new();
                let mut conf = Vec::new();
                for (i, p) in views[v].iter().enumerate() {
                    let mut q = apply(&window_from_world, *p);
                    for c in &mut q {
                        *c += rng.random_range(-noise..=noise);
                    }
                    let mut c = 1.0 + rng.random_range(0.0..5.0f32);
                    if rng.random_bool(outliers) {
                        q[2] += 1.0;
                    }
                    if i == 5 {
                        q[0] = f32::NAN; // invalid pixel
                    }
                    if i == 6 {
                        c = 0.01; // below 0.1 × median: dropped
                        q[1] += 100.0;
                    }
                    pts.push(q);
                    conf.push(c);
                }
                points.push(pts);
                confidence.push(conf);
            }
            geo.push(WindowGeometry {
                views: r.clone(),
                points,
                confidence,
            });
        }
        (geo, truth)
    }

    #[test]
    fn recovers_known_window_transforms_exactly() {
        let (geo, truth) = scene(10, 4, 2, 0.0, 0.0, 1);
        let al = align_windows(&geo, &ChunkAlignOptions::default()).expect("align");
        assert_eq!(al.len(), 4);
        for (a, t) in al.iter().zip(&truth) {
            // world_from_window = inverse(window_from_world)
            assert!(
                sim3_close(&a.world_from_window, &t.inverse(), 1e-4),
                "{:?} vs {:?}",
                a.world_from_window,
                t.inverse()
            );
        }
        assert!(
            al[1]
                .report
                .as_ref()
                .is_some_and(|r| r.rms_residual < 1e-5 && r.num_points == 2 * 118)
        );
    }

    fn pair_errors(al: &[WindowAlignment], truth: &[Sim3]) -> Vec<(f64, f64)> {
        // prev_from_window = window_{i-1}_from_world ∘ world_from_window_i
        al.iter()
            .enumerate()
            .skip(1)
            .map(|(i, a)| {
                let t = truth[i - 1].compose(&truth[i].inverse());
                (
                    (a.prev_from_window.scale / t.scale - 1.0).abs(),
                    a.prev_from_window.rotation.angle_to(&t.rotation),
                )
            })
            .collect()
    }

    #[test]
    fn accurate_under_noise() {
        let (geo, truth) = scene(9, 4, 2, 0.002, 0.0, 2);
        let al = align_windows(&geo, &ChunkAlignOptions::default()).expect("align");
        for (a, t) in al.iter().zip(&truth) {
            assert!(
                sim3_close(&a.world_from_window, &t.inverse(), 5e-3),
                "{:?} vs {:?}",
                a.world_from_window,
                t.inverse()
            );
        }
    }

    #[test]
    fn huber_limits_the_damage_of_outliers() {
        // 5 % of each copy of a view displaced by 1 unit (10 δ): ~10 % bad pairs
        let (geo, truth) = scene(9, 4, 2, 0.002, 0.05, 2);
        let al = align_windows(&geo, &ChunkAlignOptions::default()).expect("align");
        let plain = ChunkAlignOptions {
            huber: HuberOptions {
                delta: 1e6,
                iterations: 1,
            },
            ..Default::default()
        };
        let al_plain = align_windows(&geo, &plain).expect("align");
        let (e, ep) = (pair_errors(&al, &truth), pair_errors(&al_plain, &truth));
        for ((s, r), (sp, rp)) in e.iter().zip(&ep) {
            assert!(
                *s < 0.04 && *r < 0.02,
                "huber: scale error {s}, rotation error {r}"
            );
            assert!(s * 4.0 < *sp, "huber scale error {s} vs plain {sp}");
            assert!(*rp > 0.02, "plain rotation error {rp}");
        }
    }

    #[test]
    fn window_errors() {
        let (mut geo, _) = scene(6, 4, 2, 0.0, 0.0, 3);
        assert!(align_windows(&geo[..1], &ChunkAlignOptions::default()).is_ok());
        geo[1].views = 4..8; // no longer overlaps 0..4
        assert!(matches!(
            align_windows(&geo, &ChunkAlignOptions::default()),
            Err(OnnxError::Degenerate(_))
        ));
        let (mut geo, _) = scene(6, 4, 2, 0.0, 0.0, 3);
        for c in geo[1].confidence.iter_mut() {
            c.iter_mut().for_each(|v| *v = f32::NAN);
        }
        assert!(matches!(
            align_windows(&geo, &ChunkAlignOptions::default()),
            Err(OnnxError::Degenerate(_))
        ));
        let bad = ChunkAlignOptions {
            conf_fraction: -1.0,
            ..Default::default()
        };
        assert!(matches!(
            align_windows(&geo, &bad),
            Err(OnnxError::Options(_))
        ));
    }
}
