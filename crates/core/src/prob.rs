//! Softmax and normalised entropy over per-pixel logits.

/// In-place numerically stable softmax of `logits` at temperature `temperature`
/// (`q_c ∝ exp(l_c / T)`). Non-finite logits get probability 0; if none is finite the result
/// is uniform.
pub fn softmax_in_place(logits: &mut [f32], temperature: f32) {
    let inv_t = 1.0 / temperature;
    let max = logits
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(f32::NEG_INFINITY, f32::max);
    if !max.is_finite() {
        let u = 1.0 / logits.len() as f32;
        logits.iter_mut().for_each(|v| *v = u);
        return;
    }
    let mut sum = 0.0f32;
    for v in logits.iter_mut() {
        *v = if v.is_finite() {
            ((*v - max) * inv_t).exp()
        } else {
            0.0
        };
        sum += *v;
    }
    let inv = 1.0 / sum;
    logits.iter_mut().for_each(|v| *v *= inv);
}

/// The entropy `−Σ q log q` of a probability vector, divided by `log C`, so that it lies in
/// [0, 1]: 0 for a one-hot vector, 1 for the uniform one. `C = 1` gives 0.
pub fn normalized_entropy(q: &[f32]) -> f32 {
    if q.len() <= 1 {
        return 0.0;
    }
    let h: f32 = q.iter().filter(|&&p| p > 0.0).map(|&p| -p * p.ln()).sum();
    (h / (q.len() as f32).ln()).clamp(0.0, 1.0)
}

/// Normalised entropy of the softmax of `logits` at temperature `temperature`, computed without
/// allocating: `H = log Z − Σ q l / T` where `Z = Σ exp(l/T − m)` (shifted by the max `m`).
pub fn softmax_entropy(logits: &[f32], temperature: f32) -> f32 {
    let c = logits.len();
    if c <= 1 {
        return 0.0;
    }
    let inv_t = 1.0 / temperature;
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    if !max.is_finite() {
        return 1.0;
    }
    let (mut z, mut zl) = (0.0f64, 0.0f64);
    for &l in logits.iter().filter(|l| l.is_finite()) {
        let x = f64::from((l - max) * inv_t);
        let e = x.exp();
        z += e;
        zl += e * x;
    }
    let h = z.ln() - zl / z;
    ((h / (c as f64).ln()) as f32).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn known_values() {
        assert_eq!(normalized_entropy(&[1.0, 0.0, 0.0, 0.0]), 0.0);
        assert!((normalized_entropy(&[0.25; 4]) - 1.0).abs() < 1e-6);
        // two equal of four: log 2 / log 4 = 0.5
        assert!((normalized_entropy(&[0.5, 0.5, 0.0, 0.0]) - 0.5).abs() < 1e-6);
        assert!(
            (softmax_entropy(&[3.0, 3.0, f32::NEG_INFINITY, f32::NEG_INFINITY], 1.0) - 0.5).abs()
                < 1e-6
        );
        assert!((softmax_entropy(&[0.0; 8], 1.0) - 1.0).abs() < 1e-6);
    }

    proptest! {
        #![proptest_config(retrofit_testkit::proptest_config(256))]
        #[test]
        fn softmax_entropy_matches_two_step(logits in proptest::collection::vec(-20.0f32..20.0, 2..64), t in 0.05f32..5.0) {
            let mut q = logits.clone();
            softmax_in_place(&mut q, t);
            let s: f32 = q.iter().sum();
            prop_assert!((s - 1.0).abs() < 1e-4);
            let a = normalized_entropy(&q);
            let b = softmax_entropy(&logits, t);
            prop_assert!((a - b).abs() < 1e-3, "{a} vs {b}");
            prop_assert!((0.0..=1.0).contains(&b));
        }
    }
}
