//! Small reductions over matching costs that the plane sweep and the refiner share.

/// Mean of the `k` smallest finite values of `v` (fewer if fewer are finite), summed in
/// ascending order; NaN if none. Reorders `v` (its finite values end up sorted at the front).
///
/// `v` holds one cost per source view, so it is short and an insertion sort is the fastest.
#[inline]
pub fn mean_best_k(v: &mut [f32], k: usize) -> f32 {
    let mut n = 0;
    for i in 0..v.len() {
        let x = v[i];
        if x.is_finite() {
            // insertion into the sorted prefix v[..n]
            let mut j = n;
            while j > 0 && v[j - 1] > x {
                v[j] = v[j - 1];
                j -= 1;
            }
            v[j] = x;
            n += 1;
        }
    }
    if n == 0 {
        return f32::NAN;
    }
    let k = k.min(n);
    v[..k].iter().sum::<f32>() / k as f32
}

/// Sub-sample offset in [−0.5, 0.5] of the minimum of the parabola through the costs at
/// `best − 1`, `best` and `best + 1`; 0 when a neighbour is missing or the curvature is not
/// positive.
#[inline]
pub fn parabola_offset(cm: f32, c0: f32, cp: f32) -> f32 {
    if !(cm.is_finite() && cp.is_finite()) {
        return 0.0;
    }
    let den = cm - 2.0 * c0 + cp;
    if den <= 1e-9 {
        return 0.0;
    }
    (0.5 * (cm - cp) / den).clamp(-0.5, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_best_k_skips_non_finite_costs() {
        assert_eq!(mean_best_k(&mut [0.5, f32::NAN, 0.1, 0.3], 2), 0.2);
        assert_eq!(mean_best_k(&mut [f32::NAN, 0.4], 2), 0.4);
        assert_eq!(mean_best_k(&mut [0.3, f32::INFINITY, 0.2, 0.1], 9), 0.2);
        assert!(mean_best_k(&mut [f32::NAN, f32::NAN], 2).is_nan());
        assert!(mean_best_k(&mut [], 2).is_nan());
    }

    #[test]
    fn parabola_offset_finds_the_vertex() {
        // costs of (x − 0.25)² at −1, 0, 1
        let f = |x: f32| (x - 0.25) * (x - 0.25);
        assert!((parabola_offset(f(-1.0), f(0.0), f(1.0)) - 0.25).abs() < 1e-6);
        assert_eq!(parabola_offset(f32::NAN, 0.0, 1.0), 0.0);
        // flat or concave: no vertex to take
        assert_eq!(parabola_offset(1.0, 1.0, 1.0), 0.0);
        assert_eq!(parabola_offset(0.0, 1.0, 0.0), 0.0);
        // the vertex beyond a neighbour (at −0.51 here) is clamped
        assert_eq!(parabola_offset(0.0, 0.1, 10.0), -0.5);
    }
}
