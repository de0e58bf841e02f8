//! Depth-error statistics against GT depth maps, for benchmarks and `--dump`.

use retrofit_core::Map2;

/// Relative depth error |d − gt| / gt where both are valid (finite, > 0), NaN elsewhere.
pub fn relative_error(depth: &Map2<f32>, gt: &Map2<f32>) -> Map2<f32> {
    Map2::from_fn(depth.width(), depth.height(), |c, r| {
        let (d, g) = (*depth.get(c, r), *gt.get(c, r));
        if d.is_finite() && d > 0.0 && g.is_finite() && g > 0.0 {
            (d - g).abs() / g
        } else {
            f32::NAN
        }
    })
}

/// The share of GT-valid pixels whose relative error exceeds `threshold` (a pixel without a
/// prediction counts as an error).
pub fn share_above(depth: &Map2<f32>, gt: &Map2<f32>, threshold: f32) -> f64 {
    let mut bad = 0usize;
    let mut n = 0usize;
    for (d, g) in depth.as_slice().iter().zip(gt.as_slice()) {
        if !(g.is_finite() && *g > 0.0) {
            continue;
        }
        n += 1;
        if !(d.is_finite() && *d > 0.0) || (d - g).abs() / g > threshold {
            bad += 1;
        }
    }
    if n == 0 { 0.0 } else { bad as f64 / n as f64 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn share_above_counts_missing_as_errors() {
        let gt = Map2::from_vec(4, 1, vec![1.0, 2.0, f32::INFINITY, 4.0]).expect("size");
        let d = Map2::from_vec(4, 1, vec![1.005, 2.1, 3.0, f32::NAN]).expect("size");
        // pixel 0: 0.5 % ok; pixel 1: 5 % bad; pixel 2: no GT; pixel 3: missing → bad
        assert!((share_above(&d, &gt, 0.01) - 2.0 / 3.0).abs() < 1e-12);
        let e = relative_error(&d, &gt);
        assert!((e.get(1, 0) - 0.05).abs() < 1e-6);
        assert!(e.get(2, 0).is_nan());
    }
}
