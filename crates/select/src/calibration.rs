//! Monotone calibration of a raw selector value into P(coarse relative error > 1 %).

use crate::SelectError;
use serde::{Deserialize, Serialize};

/// Share of the score given to a strictly increasing squash of the raw value, so that ranking by
/// score (top-k) follows the raw value exactly even where the calibration is flat. The
/// calibrated probability is therefore exact to within ±`RANK_BLEND`.
pub const RANK_BLEND: f32 = 0.01;

/// Most knots an isotonic fit keeps (the samples are pooled into this many quantile bins first).
const MAX_BINS: usize = 256;

/// A monotone map from a raw selector value to the probability that the pixel's coarse relative
/// depth error exceeds 1 %: piecewise-linear interpolation through knots `(x[i], y[i])`, constant
/// beyond the end knots. Fitted by interpolated isotonic regression ([`Calibration::fit`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Raw values of the knots, strictly increasing.
    pub x: Vec<f32>,
    /// Probabilities at the knots, non-decreasing, in [0, 1].
    pub y: Vec<f32>,
    /// Scale `s > 0` of the ranking squash `½ + ½·raw / (|raw| + s)` (about the median raw value).
    pub scale: f32,
}

impl Calibration {
    /// The identity on [0, 1] (for raw values that already are probabilities).
    pub fn identity() -> Self {
        Self {
            x: vec![0.0, 1.0],
            y: vec![0.0, 1.0],
            scale: 0.5,
        }
    }

    /// Checks the knots: at least one, equal lengths, finite, `x` strictly increasing, `y`
    /// non-decreasing in [0, 1], `scale` finite and positive.
    pub fn validate(&self) -> Result<(), SelectError> {
        let bad = |m: String| Err(SelectError::InvalidWeights(m));
        if self.x.is_empty() || self.x.len() != self.y.len() {
            return bad(format!(
                "calibration needs as many y as x knots, at least one (got {} and {})",
                self.x.len(),
                self.y.len()
            ));
        }
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return bad(format!(
                "calibration scale {} must be finite and > 0",
                self.scale
            ));
        }
        if self.x.iter().any(|v| !v.is_finite()) {
            return bad("calibration knots must be finite".into());
        }
        if self.y.iter().any(|v| !(0.0..=1.0).contains(v)) {
            return bad("calibration probabilities must lie in [0, 1]".into());
        }
        if self.x.windows(2).any(|p| p[1] <= p[0]) {
            return bad("calibration knots must be strictly increasing".into());
        }
        if self.y.windows(2).any(|p| p[1] < p[0]) {
            return bad("calibration probabilities must be non-decreasing".into());
        }
        Ok(())
    }

    /// The calibrated probability at `raw` (no ranking blend). NaN gives NaN.
    pub fn probability(&self, raw: f32) -> f32 {
        if raw.is_nan() {
            return f32::NAN;
        }
        let (x, y) = (&self.x, &self.y);
        let n = x.len();
        if n == 0 {
            return f32::NAN;
        }
        if raw <= x[0] {
            return y[0];
        }
        if raw >= x[n - 1] {
            return y[n - 1];
        }
        // first knot > raw
        let i = x.partition_point(|&k| k <= raw);
        let (x0, x1, y0, y1) = (x[i - 1], x[i], y[i - 1], y[i]);
        let t = (raw - x0) / (x1 - x0);
        y0 + t * (y1 - y0)
    }

    /// The score of a raw value: `(1 − RANK_BLEND)·probability(raw) + RANK_BLEND·squash(raw)`,
    /// in [0, 1] and strictly increasing in `raw`. A NaN raw value scores 0.
    #[inline]
    pub fn score(&self, raw: f32) -> f32 {
        if raw.is_nan() {
            return 0.0;
        }
        let squash = 0.5 + 0.5 * raw / (raw.abs() + self.scale);
        let s = (1.0 - RANK_BLEND) * self.probability(raw) + RANK_BLEND * squash;
        if s.is_finite() {
            s.clamp(0.0, 1.0)
        } else {
            // raw = ±inf
            if raw > 0.0 {
                (1.0 - RANK_BLEND) * self.y[self.y.len() - 1] + RANK_BLEND
            } else {
                (1.0 - RANK_BLEND) * self.y[0]
            }
        }
    }

    /// Interpolated isotonic regression of `label` on `raw` (pool-adjacent-violators over at most
    /// 256 quantile bins; equal raw values never straddle a bin edge). Pairs with a NaN raw value
    /// are skipped. Knots sit at the pooled blocks' mean raw values, so the fitted map is strictly
    /// increasing between the first and last knot.
    pub fn fit(raw: &[f32], label: &[bool]) -> Result<Self, SelectError> {
        if raw.len() != label.len() {
            return Err(SelectError::Training(format!(
                "{} raw values but {} labels",
                raw.len(),
                label.len()
            )));
        }
        let mut pairs: Vec<(f32, bool)> = raw
            .iter()
            .zip(label)
            .filter(|(r, _)| r.is_finite())
            .map(|(&r, &l)| (r, l))
            .collect();
        if pairs.is_empty() {
            return Err(SelectError::Training(
                "no finite raw value to calibrate on".into(),
            ));
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let n = pairs.len();
        let target = n.div_ceil(MAX_BINS);
        // (sum x, sum y, count) per bin
        let mut bins: Vec<(f64, f64, f64)> = Vec::with_capacity(MAX_BINS + 1);
        let mut cur = (0.0f64, 0.0f64, 0.0f64);
        for (i, &(x, l)) in pairs.iter().enumerate() {
            cur.0 += f64::from(x);
            cur.1 += if l { 1.0 } else { 0.0 };
            cur.2 += 1.0;
            let last = i + 1 == n;
            if last || (cur.2 >= target as f64 && pairs[i + 1].0 != x) {
                bins.push(cur);
                cur = (0.0, 0.0, 0.0);
            }
        }
        // pool adjacent violators (merging ties too, so block means strictly increase)
        let mut blocks: Vec<(f64, f64, f64)> = Vec::with_capacity(bins.len());
        for b in bins {
            blocks.push(b);
            while blocks.len() >= 2 {
                let k = blocks.len();
                let (p, q) = (blocks[k - 2], blocks[k - 1]);
                if p.1 / p.2 >= q.1 / q.2 {
                    blocks.pop();
                    blocks[k - 2] = (p.0 + q.0, p.1 + q.1, p.2 + q.2);
                } else {
                    break;
                }
            }
        }
        let mut x = Vec::with_capacity(blocks.len());
        let mut y = Vec::with_capacity(blocks.len());
        for b in &blocks {
            let xv = (b.0 / b.2) as f32;
            let yv = ((b.1 / b.2) as f32).clamp(0.0, 1.0);
            // guard against f32 rounding making two knots equal
            if x.last().is_some_and(|&l: &f32| xv <= l) {
                if let Some(ly) = y.last_mut() {
                    *ly = yv.max(*ly);
                }
                continue;
            }
            x.push(xv);
            y.push(yv);
        }
        let mut abs: Vec<f32> = pairs.iter().map(|p| p.0.abs()).collect();
        let mid = abs.len() / 2;
        abs.select_nth_unstable_by(mid, f32::total_cmp);
        let mut scale = abs[mid];
        if !(scale.is_finite() && scale > 1e-12) {
            let mean = abs.iter().map(|&v| f64::from(v)).sum::<f64>() / abs.len() as f64;
            scale = if mean > 1e-12 { mean as f32 } else { 1.0 };
        }
        let c = Self { x, y, scale };
        c.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};

    #[test]
    fn interpolation_and_ends() {
        let c = Calibration {
            x: vec![0.0, 1.0, 3.0],
            y: vec![0.1, 0.5, 0.9],
            scale: 1.0,
        };
        c.validate().expect("valid");
        assert_eq!(c.probability(-5.0), 0.1);
        assert!((c.probability(0.5) - 0.3).abs() < 1e-6);
        assert!((c.probability(2.0) - 0.7).abs() < 1e-6);
        assert_eq!(c.probability(10.0), 0.9);
        assert_eq!(c.score(f32::NAN), 0.0);
        // the score is strictly increasing even on the flat tails, and within RANK_BLEND of p
        assert!(c.score(10.0) < c.score(11.0));
        assert!(c.score(-6.0) < c.score(-5.0));
        for r in [-2.0f32, 0.3, 1.7, 8.0] {
            assert!((c.score(r) - c.probability(r)).abs() <= RANK_BLEND);
        }
    }

    #[test]
    fn fit_recovers_a_known_probability_curve() {
        // P(label | x) = x² on x ~ U(0, 1)
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let n = 40_000;
        let raw: Vec<f32> = (0..n).map(|_| rng.random_range(0.0f32..1.0)).collect();
        let label: Vec<bool> = raw
            .iter()
            .map(|&x| rng.random_range(0.0f32..1.0) < x * x)
            .collect();
        let c = Calibration::fit(&raw, &label).expect("fit");
        for x in [0.2f32, 0.4, 0.5, 0.7, 0.9] {
            let p = c.probability(x);
            assert!((p - x * x).abs() < 0.05, "P({x}) = {p}, want {}", x * x);
        }
        assert!(c.x.len() <= MAX_BINS);
    }

    #[test]
    fn fit_rejects_bad_input() {
        assert!(Calibration::fit(&[], &[]).is_err());
        assert!(Calibration::fit(&[f32::NAN], &[true]).is_err());
        assert!(Calibration::fit(&[1.0], &[true, false]).is_err());
        // constant raw value: one knot at the base rate
        let c = Calibration::fit(&[2.0; 4], &[true, false, false, false]).expect("fit");
        assert_eq!(c.x, vec![2.0]);
        assert!((c.probability(0.0) - 0.25).abs() < 1e-6);
    }

    proptest! {
        #![proptest_config(retrofit_testkit::proptest_config(256))]
        #[test]
        fn fitted_calibration_is_monotone_and_in_unit_interval(
            data in proptest::collection::vec((-50.0f32..50.0, any::<bool>()), 1..600),
            probes in proptest::collection::vec(-100.0f32..100.0, 2..50),
        ) {
            let (raw, label): (Vec<f32>, Vec<bool>) = data.into_iter().unzip();
            let c = Calibration::fit(&raw, &label).expect("fit");
            prop_assert!(c.validate().is_ok());
            let mut probes = probes;
            probes.sort_by(f32::total_cmp);
            for w in probes.windows(2) {
                let (a, b) = (c.score(w[0]), c.score(w[1]));
                prop_assert!((0.0..=1.0).contains(&a) && (0.0..=1.0).contains(&b));
                prop_assert!(c.probability(w[0]) <= c.probability(w[1]));
                if w[0] < w[1] { prop_assert!(a <= b, "score not monotone: {a} > {b}"); }
            }
        }
    }
}
