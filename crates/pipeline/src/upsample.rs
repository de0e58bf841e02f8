//! Upsampling of the coarse depth map to the output resolution.
//!
//! The unrefined pixels (most of a sparse-mode depth map) keep the backbone's depth. Upsampled
//! nearest, a slanted surface becomes a staircase of fronto-parallel blocks (4×4 pixels for a
//! 512-px backbone under a 2048-px output), and on surfaces seen at grazing angles a block's
//! corner is off the surface by half a block's depth change. [`upsample_depth_smooth`] instead
//! interpolates bilinearly in *inverse* depth between the four surrounding low-resolution pixel
//! centres (exact on a plane, since `1/z` is affine in the pixel coordinates of a plane) where
//! those four agree to within a relative tolerance, and falls back to the nearest pixel across
//! depth discontinuities and next to invalid pixels, so that no depth is invented between a
//! foreground and a background surface.

use retrofit_core::Map2;

/// `depth` (low resolution) at `width × height`: bilinear in inverse depth where the four
/// surrounding low-resolution pixel centres are valid (finite, `> 0`) and
/// `max ≤ min · (1 + tolerance)`, else the nearest pixel (the same pixel as
/// [`Map2::resize_nearest`]). Pixel centres at `(c + 0.5, r + 0.5)` in both grids.
pub fn upsample_depth_smooth(
    depth: &Map2<f32>,
    width: usize,
    height: usize,
    tolerance: f64,
) -> Map2<f32> {
    let mut out = vec![0.0; width * height];
    upsample_depth_smooth_rows(depth, (width, height), tolerance, 0..height, &mut out);
    Map2::from_vec(width, height, out).unwrap_or_else(|_| unreachable!("sized above"))
}

/// The rows `rows` of [`upsample_depth_smooth`]`(depth, width, height, tolerance)`, row-major
/// into `out` (`width × rows.len()` values): the same values as the whole map's rows.
pub fn upsample_depth_smooth_rows(
    depth: &Map2<f32>,
    (width, height): (usize, usize),
    tolerance: f64,
    rows: std::ops::Range<usize>,
    out: &mut [f32],
) {
    depth.resize_nearest_rows((width, height), rows.clone(), out);
    let (w0, h0) = (depth.width(), depth.height());
    if w0 < 2 || h0 < 2 {
        return;
    }
    let sx = w0 as f64 / width as f64;
    let sy = h0 as f64 / height as f64;
    // per output column: left low-res column and weight of the right one (clamped at borders)
    let axis = |c: usize, n0: usize, s: f64| -> (usize, f64) {
        let u = ((c as f64 + 0.5) * s - 0.5).clamp(0.0, (n0 - 1) as f64);
        let c0 = (u as usize).min(n0 - 2);
        (c0, u - c0 as f64)
    };
    let cols: Vec<(usize, f64)> = (0..width).map(|c| axis(c, w0, sx)).collect();
    let valid = |d: f32| d > 0.0 && d < f32::INFINITY;
    for (k, r) in rows.enumerate() {
        let (r0, ay) = axis(r, h0, sy);
        let top = depth.row(r0);
        let bot = depth.row(r0 + 1);
        let line = &mut out[k * width..(k + 1) * width];
        for (c, &(c0, ax)) in cols.iter().enumerate() {
            let (d00, d01, d10, d11) = (top[c0], top[c0 + 1], bot[c0], bot[c0 + 1]);
            if !(valid(d00) && valid(d01) && valid(d10) && valid(d11)) {
                continue;
            }
            let lo = d00.min(d01).min(d10).min(d11);
            let hi = d00.max(d01).max(d10).max(d11);
            if f64::from(hi) > f64::from(lo) * (1.0 + tolerance) {
                continue;
            }
            let inv = |d: f32| 1.0 / f64::from(d);
            let i = (1.0 - ay) * ((1.0 - ax) * inv(d00) + ax * inv(d01))
                + ay * ((1.0 - ax) * inv(d10) + ax * inv(d11));
            line[c] = (1.0 / i) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Depth of the plane `n·X = 1` at pixel centre `(x, y)` of a camera with focal `f` and
    /// principal point `(cx, cy)`.
    fn plane_depth(x: f64, y: f64, f: f64, cx: f64, cy: f64) -> f64 {
        let n = [0.08, -0.05, 0.3];
        1.0 / (n[0] * (x - cx) / f + n[1] * (y - cy) / f + n[2])
    }

    #[test]
    fn smooth_upsampling_is_exact_on_a_plane_and_keeps_edges() {
        let (w0, h0, k) = (16usize, 12usize, 4usize);
        let (w, h) = (w0 * k, h0 * k);
        // low-res camera: f = 20, centre (8, 6); full-res: scaled by k
        let low = Map2::from_fn(w0, h0, |c, r| {
            plane_depth(c as f64 + 0.5, r as f64 + 0.5, 20.0, 8.0, 6.0) as f32
        });
        let up = upsample_depth_smooth(&low, w, h, 0.05);
        let near = low.resize_nearest(w, h);
        let (mut err_smooth, mut err_near) = (0.0f64, 0.0f64);
        for r in 0..h {
            for c in 0..w {
                let x = (c as f64 + 0.5) / k as f64;
                let y = (r as f64 + 0.5) / k as f64;
                // inside the span of low-res centres the interpolation is exact
                if !(0.5..=(w0 as f64 - 0.5)).contains(&x)
                    || !(0.5..=(h0 as f64 - 0.5)).contains(&y)
                {
                    continue;
                }
                let want = plane_depth(x, y, 20.0, 8.0, 6.0);
                err_smooth = err_smooth.max((f64::from(*up.get(c, r)) - want).abs() / want);
                err_near = err_near.max((f64::from(*near.get(c, r)) - want).abs() / want);
            }
        }
        assert!(err_smooth < 1e-5, "smooth max rel error {err_smooth}");
        assert!(err_near > 5e-3, "nearest is a staircase: {err_near}");

        // a step of 30 % and an invalid pixel: the nearest pixel there, never a blend
        let mut step = low.clone();
        for r in 0..h0 {
            for c in 8..w0 {
                *step.get_mut(c, r) *= 1.3;
            }
        }
        *step.get_mut(3, 3) = f32::NAN;
        let up = upsample_depth_smooth(&step, w, h, 0.05);
        let near = step.resize_nearest(w, h);
        for r in 0..h {
            for c in 0..w {
                let (x, y) = ((c as f64 + 0.5) / k as f64, (r as f64 + 0.5) / k as f64);
                let straddles_step = (7.5..8.5).contains(&x);
                let next_to_hole = (2.5..4.5).contains(&x) && (2.5..4.5).contains(&y);
                let (u, n) = (*up.get(c, r), *near.get(c, r));
                if straddles_step || next_to_hole {
                    assert!(
                        u == n || (u.is_nan() && n.is_nan()),
                        "({c}, {r}): {u} vs {n}"
                    );
                }
            }
        }
        // a tolerance of 0 interpolates only where the four agree exactly: here nowhere
        let up0 = upsample_depth_smooth(&low, w, h, 0.0);
        assert_eq!(up0, low.resize_nearest(w, h));
    }

    /// Any band of rows is the whole map's rows, for both upsamplings, at sizes that are not
    /// multiples of the low resolution.
    #[test]
    fn bands_of_rows_are_the_whole_maps_rows() {
        let low = Map2::from_fn(13, 9, |c, r| {
            if (c * 7 + r * 3) % 11 == 0 {
                f32::NAN
            } else {
                1.0 + ((c * 31 + r * 17) % 23) as f32 * 0.01
            }
        });
        let (w, h) = (50, 37);
        let near = low.resize_nearest(w, h);
        let smooth = upsample_depth_smooth(&low, w, h, 0.5);
        for (r0, r1) in [(0, h), (0, 1), (5, 6), (7, 19), (36, 37)] {
            let mut a = vec![0.0; w * (r1 - r0)];
            low.resize_nearest_rows((w, h), r0..r1, &mut a);
            let mut b = vec![0.0; w * (r1 - r0)];
            upsample_depth_smooth_rows(&low, (w, h), 0.5, r0..r1, &mut b);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&a),
                bits(&near.as_slice()[r0 * w..r1 * w]),
                "{r0}..{r1}"
            );
            assert_eq!(
                bits(&b),
                bits(&smooth.as_slice()[r0 * w..r1 * w]),
                "{r0}..{r1}"
            );
        }
        // the smooth map differs from the nearest one somewhere (the test is not vacuous)
        assert_ne!(
            near.as_slice()
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>(),
            smooth
                .as_slice()
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>()
        );
    }
}
