//! Zero-mean normalised cross-correlation over square windows, with box filters.
//!
//! Windows are clipped to the image: a window of pixel `p` contains the in-image pixels within
//! `window / 2` of `p` (Chebyshev distance). The cost is `1 − ZNCC ∈ [0, 2]`. A window whose
//! variance (per pixel) is below [`MIN_VARIANCE`] in either image has no defined correlation:
//! its ZNCC is taken as 0 (cost 1), so an untextured region gives a flat, uninformative cost.

use retrofit_core::Map2;

/// Minimum per-pixel variance (gray in [0, 1]) of a window for its ZNCC to be defined
/// (σ ≈ 0.8 grey levels of 255).
pub const MIN_VARIANCE: f32 = 1e-5;

/// ZNCC from the window sums of `a`, `a²`, `b`, `b²` and `a·b` over `n` pixels; 0 when either
/// window is (nearly) constant; clamped to [−1, 1].
#[inline]
pub fn zncc_from_sums(n: f32, sa: f32, saa: f32, sb: f32, sbb: f32, sab: f32) -> f32 {
    let inv_n = 1.0 / n;
    let va = saa - sa * sa * inv_n;
    let vb = sbb - sb * sb * inv_n;
    let min_v = MIN_VARIANCE * n;
    if !(va > min_v && vb > min_v) {
        return 0.0;
    }
    let cov = sab - sa * sb * inv_n;
    (cov / (va * vb).sqrt()).clamp(-1.0, 1.0)
}

/// Per-pixel window sums of one image: the pixel count `n`, `Σ a` and `Σ a²` over the clipped
/// window.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowSums {
    pub window: usize,
    pub n: Map2<f32>,
    pub sum: Map2<f32>,
    pub sum_sq: Map2<f32>,
}

/// Summed-area table of `f(col, row)` in f64, `(w + 1) × (h + 1)`.
fn integral(w: usize, h: usize, f: impl Fn(usize, usize) -> f64) -> Vec<f64> {
    let mut s = vec![0.0f64; (w + 1) * (h + 1)];
    for r in 0..h {
        let mut row_sum = 0.0;
        for c in 0..w {
            row_sum += f(c, r);
            s[(r + 1) * (w + 1) + c + 1] = s[r * (w + 1) + c + 1] + row_sum;
        }
    }
    s
}

/// The clipped window `[c0, c1) × [r0, r1)` of pixel `(c, r)`.
#[inline]
fn window_of(c: usize, r: usize, half: usize, w: usize, h: usize) -> (usize, usize, usize, usize) {
    (
        c.saturating_sub(half),
        (c + half + 1).min(w),
        r.saturating_sub(half),
        (r + half + 1).min(h),
    )
}

#[inline]
fn box_sum(s: &[f64], w: usize, (c0, c1, r0, r1): (usize, usize, usize, usize)) -> f64 {
    let ws = w + 1;
    s[r1 * ws + c1] - s[r0 * ws + c1] - s[r1 * ws + c0] + s[r0 * ws + c0]
}

/// Window sums of `img` over the clipped `window × window` windows (`window` odd; an even one
/// is rounded up).
pub fn window_sums(img: &Map2<f32>, window: usize) -> WindowSums {
    let (w, h) = (img.width(), img.height());
    let half = window / 2;
    let s1 = integral(w, h, |c, r| f64::from(*img.get(c, r)));
    let s2 = integral(w, h, |c, r| f64::from(*img.get(c, r)).powi(2));
    let mut n = Map2::filled(w, h, 0.0f32);
    let mut sum = Map2::filled(w, h, 0.0f32);
    let mut sum_sq = Map2::filled(w, h, 0.0f32);
    for r in 0..h {
        for c in 0..w {
            let win = window_of(c, r, half, w, h);
            *n.get_mut(c, r) = ((win.1 - win.0) * (win.3 - win.2)) as f32;
            *sum.get_mut(c, r) = box_sum(&s1, w, win) as f32;
            *sum_sq.get_mut(c, r) = box_sum(&s2, w, win) as f32;
        }
    }
    WindowSums {
        window: 2 * half + 1,
        n,
        sum,
        sum_sq,
    }
}

/// The matching cost `1 − ZNCC(a, b)` over clipped `window × window` windows, computed with
/// integral images (f64). `b` is typically a source image warped onto `a`'s grid
/// ([`crate::warp_bilinear`]): a window that contains a NaN in either image gives NaN. The two
/// maps must have the same size; otherwise the result is empty (0 × 0).
pub fn zncc_box(a: &Map2<f32>, b: &Map2<f32>, window: usize) -> Map2<f32> {
    let (w, h) = (a.width(), a.height());
    if b.width() != w || b.height() != h {
        return Map2::filled(0, 0, 0.0);
    }
    let half = window / 2;
    let ok = |c: usize, r: usize| a.get(c, r).is_finite() && b.get(c, r).is_finite();
    let va = |c: usize, r: usize| {
        if ok(c, r) {
            f64::from(*a.get(c, r))
        } else {
            0.0
        }
    };
    let vb = |c: usize, r: usize| {
        if ok(c, r) {
            f64::from(*b.get(c, r))
        } else {
            0.0
        }
    };
    let bad = integral(w, h, |c, r| if ok(c, r) { 0.0 } else { 1.0 });
    let sa = integral(w, h, va);
    let saa = integral(w, h, |c, r| va(c, r).powi(2));
    let sb = integral(w, h, vb);
    let sbb = integral(w, h, |c, r| vb(c, r).powi(2));
    let sab = integral(w, h, |c, r| va(c, r) * vb(c, r));
    Map2::from_fn(w, h, |c, r| {
        let win = window_of(c, r, half, w, h);
        if box_sum(&bad, w, win) > 0.5 {
            return f32::NAN;
        }
        let n = ((win.1 - win.0) * (win.3 - win.2)) as f64;
        let (s_a, s_aa, s_b, s_bb, s_ab) = (
            box_sum(&sa, w, win),
            box_sum(&saa, w, win),
            box_sum(&sb, w, win),
            box_sum(&sbb, w, win),
            box_sum(&sab, w, win),
        );
        let var_a = s_aa - s_a * s_a / n;
        let var_b = s_bb - s_b * s_b / n;
        let min_v = f64::from(MIN_VARIANCE) * n;
        let z = if var_a > min_v && var_b > min_v {
            ((s_ab - s_a * s_b / n) / (var_a * var_b).sqrt()).clamp(-1.0, 1.0)
        } else {
            0.0
        };
        (1.0 - z) as f32
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texture(c: usize, r: usize) -> f32 {
        let (x, y) = (c as f32, r as f32);
        0.5 + 0.2 * (0.7 * x + 0.3 * y).sin() + 0.15 * (0.21 * x - 0.9 * y).cos()
    }

    /// Brute-force ZNCC of the clipped window at (c, r).
    fn brute(a: &Map2<f32>, b: &Map2<f32>, c: usize, r: usize, half: usize) -> f64 {
        let (w, h) = (a.width(), a.height());
        let (c0, c1, r0, r1) = window_of(c, r, half, w, h);
        let mut xs = vec![];
        for rr in r0..r1 {
            for cc in c0..c1 {
                xs.push((f64::from(*a.get(cc, rr)), f64::from(*b.get(cc, rr))));
            }
        }
        let n = xs.len() as f64;
        let ma = xs.iter().map(|p| p.0).sum::<f64>() / n;
        let mb = xs.iter().map(|p| p.1).sum::<f64>() / n;
        let cov: f64 = xs.iter().map(|p| (p.0 - ma) * (p.1 - mb)).sum();
        let va: f64 = xs.iter().map(|p| (p.0 - ma).powi(2)).sum();
        let vb: f64 = xs.iter().map(|p| (p.1 - mb).powi(2)).sum();
        1.0 - cov / (va * vb).sqrt()
    }

    #[test]
    fn identical_and_affine_patches_have_zero_cost() {
        let a = Map2::from_fn(40, 30, texture);
        let b = a.map(|v| 0.3 * v + 0.1); // gain and offset do not change ZNCC
        let cost = zncc_box(&a, &a, 7);
        let cost_b = zncc_box(&a, &b, 7);
        for (x, y) in cost.as_slice().iter().zip(cost_b.as_slice()) {
            assert!(x.abs() < 1e-5, "{x}");
            assert!(y.abs() < 1e-4, "{y}");
        }
        let neg = a.map(|v| 1.0 - v);
        let cost_n = zncc_box(&a, &neg, 5);
        assert!(cost_n.as_slice().iter().all(|x| (x - 2.0).abs() < 1e-4));
    }

    #[test]
    fn matches_brute_force_and_handles_nan_and_flat() {
        let a = Map2::from_fn(25, 20, texture);
        let mut b = Map2::from_fn(25, 20, |c, r| {
            texture(c + 1, r) * 0.8 + 0.05 * ((c * r) % 3) as f32
        });
        let cost = zncc_box(&a, &b, 7);
        for &(c, r) in &[(0usize, 0usize), (12, 10), (24, 19), (3, 17), (20, 2)] {
            let want = brute(&a, &b, c, r, 3);
            assert!(
                (f64::from(*cost.get(c, r)) - want).abs() < 1e-4,
                "({c},{r})"
            );
        }
        *b.get_mut(10, 10) = f32::NAN;
        let cost = zncc_box(&a, &b, 7);
        assert!(cost.get(13, 13).is_nan() && cost.get(7, 7).is_nan());
        assert!(cost.get(14, 10).is_finite() && cost.get(10, 6).is_finite());
        let flat = Map2::filled(25, 20, 0.5f32);
        assert!(zncc_box(&a, &flat, 7).as_slice().iter().all(|&x| x == 1.0));
    }

    #[test]
    fn window_sums_and_from_sums_agree_with_zncc_box() {
        let a = Map2::from_fn(30, 22, texture);
        let b = Map2::from_fn(30, 22, |c, r| texture(c + 2, r + 1));
        let sa = window_sums(&a, 7);
        let sb = window_sums(&b, 7);
        let ab = Map2::from_fn(30, 22, |c, r| a.get(c, r) * b.get(c, r));
        let sab = window_sums(&ab, 7);
        let cost = zncc_box(&a, &b, 7);
        for r in 0..22 {
            for c in 0..30 {
                let z = zncc_from_sums(
                    *sa.n.get(c, r),
                    *sa.sum.get(c, r),
                    *sa.sum_sq.get(c, r),
                    *sb.sum.get(c, r),
                    *sb.sum_sq.get(c, r),
                    *sab.sum.get(c, r),
                );
                assert!(((1.0 - z) - cost.get(c, r)).abs() < 2e-3, "({c},{r})");
            }
        }
        assert_eq!(*sa.n.get(0, 0), 16.0);
        assert_eq!(*sa.n.get(10, 10), 49.0);
    }
}
