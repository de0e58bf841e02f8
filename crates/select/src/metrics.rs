//! Selector quality metrics for the benchmark.

use crate::SelectError;
use crate::selector::rank_key;
use retrofit_core::Map2;

/// The share of the highest-error pixels that recall is measured on (the top 10 %).
pub const RECALL_ERROR_SHARE: f64 = 0.10;

/// The share of the top-10 %-error pixels that the selector's top-`fraction` pixels catch.
///
/// Only pixels with a finite `error` take part (N of them). The high-error set is the
/// `max(1, round(0.1·N))` largest errors, the selected set the `round(fraction·N)` highest
/// scores (NaN scores lowest); ties are broken by the lower row-major index in both.
/// So a perfect selector reaches 1 at `fraction = 0.1` and random selection ≈ `fraction`.
pub fn selector_recall(
    score: &Map2<f32>,
    error: &Map2<f32>,
    fraction: f64,
) -> Result<f64, SelectError> {
    Ok(recall_curve(score, error, &[fraction])?[0])
}

/// [`selector_recall`] at every fraction in `fractions` (one ranking for all).
pub fn recall_curve(
    score: &Map2<f32>,
    error: &Map2<f32>,
    fractions: &[f64],
) -> Result<Vec<f64>, SelectError> {
    if score.width() != error.width() || score.height() != error.height() {
        return Err(SelectError::SizeMismatch {
            got_w: score.width(),
            got_h: score.height(),
            want_w: error.width(),
            want_h: error.height(),
        });
    }
    for &f in fractions {
        if !(f.is_finite() && (0.0..=1.0).contains(&f)) {
            return Err(SelectError::InvalidOptions(format!(
                "recall fraction {f} must lie in [0, 1]"
            )));
        }
    }
    let valid: Vec<usize> = error
        .as_slice()
        .iter()
        .enumerate()
        .filter(|(_, e)| e.is_finite())
        .map(|(i, _)| i)
        .collect();
    let n = valid.len();
    if n == 0 {
        return Err(SelectError::InvalidOptions(
            "no pixel has a finite error".into(),
        ));
    }
    let (s, e) = (score.as_slice(), error.as_slice());
    let k_err = ((RECALL_ERROR_SHARE * n as f64).round() as usize).clamp(1, n);
    let mut by_err: Vec<u64> = valid.iter().map(|&i| rank_key(e[i], i)).collect();
    by_err.sort_unstable();
    let mut high = vec![false; e.len()];
    for k in &by_err[..k_err] {
        high[(k & 0xFFFF_FFFF) as usize] = true;
    }
    let mut by_score: Vec<u64> = valid.iter().map(|&i| rank_key(s[i], i)).collect();
    by_score.sort_unstable();
    // caught[k] = high-error pixels among the k best scores
    let mut caught = Vec::with_capacity(n + 1);
    caught.push(0usize);
    let mut acc = 0usize;
    for k in &by_score {
        if high[(k & 0xFFFF_FFFF) as usize] {
            acc += 1;
        }
        caught.push(acc);
    }
    Ok(fractions
        .iter()
        .map(|&f| caught[crate::selector::round_count(f, n)] as f64 / k_err as f64)
        .collect())
}
