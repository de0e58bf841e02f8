//! Selectors: calibrated per-pixel scores and the choice of full-resolution pixels to refine.

use crate::features::{Feature, PixelFeatures};
use crate::{LearnedModel, SelectError, WeightsFile, unit_random};
use rayon::prelude::*;
use retrofit_core::Map2;
use serde::{Deserialize, Serialize};

/// Which per-pixel signal ranks the pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SelectorKind {
    /// The backbone's normalised softmax entropy H(p) (the paper's selector).
    Entropy,
    /// Entropy of the 3×3-neighbourhood mixture of distributions (extra `"mixture_entropy"`;
    /// falls back to the entropy if the backbone gave none).
    MixtureEntropy,
    /// Relative gradient of the coarse depth, `max |Δ ln d|` over the 8 neighbours.
    Edge,
    /// Logistic regression over every [`Feature`] (the paper's "learnable selector").
    Learned,
    /// Seeded uniform random scores (the ablation's baseline).
    Random,
    /// Every pixel.
    All,
}

impl SelectorKind {
    pub const ALL: [SelectorKind; 6] = [
        SelectorKind::Entropy,
        SelectorKind::MixtureEntropy,
        SelectorKind::Edge,
        SelectorKind::Learned,
        SelectorKind::Random,
        SelectorKind::All,
    ];

    pub fn name(self) -> &'static str {
        match self {
            SelectorKind::Entropy => "entropy",
            SelectorKind::MixtureEntropy => "mixture-entropy",
            SelectorKind::Edge => "edge",
            SelectorKind::Learned => "learned",
            SelectorKind::Random => "random",
            SelectorKind::All => "all",
        }
    }
}

impl std::fmt::Display for SelectorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for SelectorKind {
    type Err = SelectError;
    fn from_str(s: &str) -> Result<Self, SelectError> {
        Self::ALL
            .iter()
            .copied()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                SelectError::InvalidOptions(format!(
                    "unknown selector {s:?} (entropy, mixture-entropy, edge, learned, random, all)"
                ))
            })
    }
}

/// Options of the pixel selection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectOptions {
    /// The selector. Default: `Learned`, the winner of the synthetic benchmark
    /// (benchmarks/RESULTS.md, "Reconstruction"): recall 0.61 of the 10 % worst pixels at 10 %
    /// selection, against 0.39 for `Edge` and 0.22 for the paper's `Entropy` on a plane sweep.
    pub kind: SelectorKind,
    /// Select the top `fraction` of the pixels by score (`round(fraction·N)` pixels, ties broken
    /// by the lower row-major index). Default `Some(0.15)`. Takes precedence over `alpha`.
    pub fraction: Option<f64>,
    /// Used when `fraction` is `None`: select pixels whose **calibrated** score exceeds `alpha`,
    /// i.e. whose estimated P(coarse relative error > 1 %) exceeds it. Paper default 0.3.
    pub alpha: Option<f32>,
    /// Seed of the Random selector.
    pub seed: u64,
}

impl Default for SelectOptions {
    fn default() -> Self {
        Self {
            kind: SelectorKind::Learned,
            fraction: Some(0.15),
            alpha: Some(0.3),
            seed: 0,
        }
    }
}

impl SelectOptions {
    /// `fraction` in [0, 1], `alpha` in [0, 1], and at least one of them set.
    pub fn validate(&self) -> Result<(), SelectError> {
        if let Some(f) = self.fraction
            && !(f.is_finite() && (0.0..=1.0).contains(&f))
        {
            return Err(SelectError::InvalidOptions(format!(
                "selection fraction {f} must lie in [0, 1]"
            )));
        }
        if let Some(a) = self.alpha
            && !(a.is_finite() && (0.0..=1.0).contains(&a))
        {
            return Err(SelectError::InvalidOptions(format!(
                "threshold alpha {a} must lie in [0, 1]"
            )));
        }
        if self.fraction.is_none() && self.alpha.is_none() {
            return Err(SelectError::InvalidOptions(
                "set a selection fraction or a threshold alpha".into(),
            ));
        }
        Ok(())
    }
}

/// Salt so that the full-resolution random keys differ from the low-res random scores.
const FULL_RES_SALT: u64 = 0x5e1e_c7ed_f011_4e50;

/// A configured selector with its learned model and calibrations.
#[derive(Debug, Clone)]
pub struct Selector {
    opts: SelectOptions,
    model: LearnedModel,
}

impl Selector {
    /// With the committed default weights (`weights/selector.json`).
    pub fn new(opts: SelectOptions) -> Result<Self, SelectError> {
        Self::with_model(opts, LearnedModel::default_weights()?)
    }

    /// With the given model (e.g. trained by [`fit_selector`](crate::fit_selector)).
    pub fn with_model(opts: SelectOptions, model: LearnedModel) -> Result<Self, SelectError> {
        opts.validate()?;
        model.validate()?;
        Ok(Self { opts, model })
    }

    pub fn options(&self) -> &SelectOptions {
        &self.opts
    }

    pub fn model(&self) -> &LearnedModel {
        &self.model
    }

    /// The raw (uncalibrated) selector value of every pixel; NaN where unknown. Random gives its
    /// seeded uniform values and All gives 1.
    pub fn raw(&self, f: &PixelFeatures) -> Map2<f32> {
        let (w, h) = f.size();
        let nan = || Map2::filled(w, h, f32::NAN);
        match self.opts.kind {
            SelectorKind::Entropy => f.get(Feature::Entropy).cloned().unwrap_or_else(nan),
            SelectorKind::MixtureEntropy => f
                .get(Feature::MixtureEntropy)
                .or_else(|| {
                    tracing::warn!(
                        "no mixture entropy: the mixture-entropy selector uses the entropy"
                    );
                    f.get(Feature::Entropy)
                })
                .cloned()
                .unwrap_or_else(nan),
            SelectorKind::Edge => f.get(Feature::DepthGradient).cloned().unwrap_or_else(nan),
            SelectorKind::Learned => {
                let lg = &self.model.logistic;
                let v: Vec<f32> = (0..f.len())
                    .into_par_iter()
                    .map(|i| lg.predict(&f.at_index(i)))
                    .collect();
                Map2::from_fn(w, h, |c, r| v[r * w + c])
            }
            SelectorKind::Random => {
                let seed = self.opts.seed;
                Map2::from_fn(w, h, |c, r| unit_random(seed, (r * w + c) as u64))
            }
            SelectorKind::All => Map2::filled(w, h, 1.0),
        }
    }

    /// The low-res score in [0, 1]. For Entropy, MixtureEntropy, Edge and Learned it is the
    /// calibrated estimate of P(coarse relative depth error > 1 %) (to within
    /// [`RANK_BLEND`](crate::calibration::RANK_BLEND), see [`Calibration::score`]); unknown raw
    /// values (NaN, e.g. an invalid coarse depth for Edge) score 0. Random gives seeded uniform
    /// values (not a probability) and All gives 1.
    ///
    /// [`Calibration::score`]: crate::Calibration::score
    pub fn score(&self, f: &PixelFeatures) -> Map2<f32> {
        let raw = self.raw(f);
        let cal = &self.model.calibration;
        let c = match self.opts.kind {
            SelectorKind::Entropy => &cal.entropy,
            SelectorKind::MixtureEntropy => {
                if f.has(Feature::MixtureEntropy) {
                    &cal.mixture_entropy
                } else {
                    &cal.entropy
                }
            }
            SelectorKind::Edge => &cal.edge,
            SelectorKind::Learned => &cal.learned,
            SelectorKind::Random | SelectorKind::All => return raw,
        };
        raw.map(|&v| c.score(v))
    }

    /// The full-resolution pixels `(col, row)` to refine, sorted row-major.
    ///
    /// - All: every pixel.
    /// - With `fraction`: the `round(fraction·N)` highest scores (NaN lowest), ties broken by
    ///   the lower row-major index.
    /// - Otherwise: every pixel whose score exceeds `alpha`.
    ///
    /// Random ignores `score_full` and draws a seeded uniform key per full-resolution pixel
    /// (independent across the pixels of one low-res cell): with `fraction` it selects exactly
    /// `round(fraction·N)` random pixels, with `alpha` each pixel with probability `1 − alpha`.
    pub fn select(&self, score_full: &Map2<f32>) -> Vec<(u32, u32)> {
        let w = score_full.width();
        let n = score_full.len();
        let to_xy = |i: usize| ((i % w) as u32, (i / w) as u32);
        if self.opts.kind == SelectorKind::All {
            return (0..n).map(to_xy).collect();
        }
        let random;
        let values: &[f32] = if self.opts.kind == SelectorKind::Random {
            let seed = self.opts.seed ^ FULL_RES_SALT;
            random = (0..n)
                .into_par_iter()
                .map(|i| unit_random(seed, i as u64))
                .collect::<Vec<f32>>();
            &random
        } else {
            score_full.as_slice()
        };
        let idx: Vec<u32> = match (self.opts.fraction, self.opts.alpha) {
            (Some(f), _) => top_k_radix(values, round_count(f, n)),
            (None, Some(a)) => values
                .iter()
                .enumerate()
                .filter(|(_, v)| **v > a)
                .map(|(i, _)| i as u32)
                .collect(),
            (None, None) => Vec::new(), // excluded by validate()
        };
        idx.into_iter().map(|i| to_xy(i as usize)).collect()
    }

    /// [`Selector::select`] on the low-res score upsampled (nearest) to `width × height`.
    pub fn select_upsampled(
        &self,
        score_low: &Map2<f32>,
        width: usize,
        height: usize,
    ) -> Vec<(u32, u32)> {
        if score_low.is_empty() || width == 0 || height == 0 {
            return Vec::new();
        }
        self.select(&score_low.resize_nearest(width, height))
    }
}

/// `round(fraction·n)`, clamped to `0..=n`.
pub(crate) fn round_count(fraction: f64, n: usize) -> usize {
    ((fraction * n as f64).round().max(0.0) as usize).min(n)
}

/// A u32 key whose ascending order is the descending order of `v` (NaN ranks as −∞; −0 = +0).
#[inline]
fn descending_key(v: f32) -> u32 {
    let v = if v.is_nan() {
        f32::NEG_INFINITY
    } else if v == 0.0 {
        0.0
    } else {
        v
    };
    let b = v.to_bits();
    let asc = if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    };
    !asc
}

/// Ranking keys `(descending value, index)` packed in a u64.
#[inline]
pub(crate) fn rank_key(v: f32, index: usize) -> u64 {
    (u64::from(descending_key(v)) << 32) | index as u64
}

/// The indices of the `k` highest values (ties: lower index first), sorted ascending, by
/// `select_nth_unstable` on packed keys: the oracle of [`top_k_radix`].
#[cfg(test)]
pub(crate) fn top_k_indices(values: &[f32], k: usize) -> Vec<u32> {
    let n = values.len();
    let k = k.min(n);
    if k == 0 {
        return Vec::new();
    }
    let mut keys: Vec<u64> = values
        .par_iter()
        .enumerate()
        .map(|(i, &v)| rank_key(v, i))
        .collect();
    if k < n {
        keys.select_nth_unstable(k - 1);
        keys.truncate(k);
    }
    let mut idx: Vec<u32> = keys.into_iter().map(|k| (k & 0xFFFF_FFFF) as u32).collect();
    idx.par_sort_unstable();
    idx
}

/// The same set as [`top_k_indices`] by a two-pass radix select on the 32-bit descending keys
/// (16-bit histograms; no sort), gathered in index order, so ties at the cut go to the lower
/// indices and the output is already sorted. O(N).
pub(crate) fn top_k_radix(values: &[f32], k: usize) -> Vec<u32> {
    let n = values.len();
    let k = k.min(n);
    if k == 0 {
        return Vec::new();
    }
    if k == n {
        return (0..n as u32).collect();
    }
    let keys: Vec<u32> = values.par_iter().map(|&v| descending_key(v)).collect();
    // the k-th smallest key: its high 16 bits first, then its low 16 bits
    let hist = |pred: &(dyn Fn(u32) -> Option<usize> + Sync)| -> Vec<usize> {
        // few large chunks: one 65536-bin histogram per chunk
        let chunk = n.div_ceil(rayon::current_num_threads().max(1)).max(1 << 18);
        keys.par_chunks(chunk)
            .map(|c| {
                let mut h = vec![0usize; 1 << 16];
                for &key in c {
                    if let Some(b) = pred(key) {
                        h[b] += 1;
                    }
                }
                h
            })
            .reduce(
                || vec![0usize; 1 << 16],
                |mut a, b| {
                    a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                    a
                },
            )
    };
    // returns (bin, count strictly below the bin)
    let find = |h: &[usize], rank: usize| -> (usize, usize) {
        let mut below = 0usize;
        for (b, &c) in h.iter().enumerate() {
            if below + c > rank {
                return (b, below);
            }
            below += c;
        }
        (h.len() - 1, below)
    };
    let h1 = hist(&|key| Some((key >> 16) as usize));
    let (hi, below_hi) = find(&h1, k - 1);
    let h2 = hist(&|key| ((key >> 16) as usize == hi).then_some((key & 0xFFFF) as usize));
    let (lo, below_lo) = find(&h2, k - 1 - below_hi);
    let t = ((hi as u32) << 16) | lo as u32;
    // keys < t are all taken; of the keys == t, the first `need` in index order
    let mut need = k - below_hi - below_lo;
    let mut out = Vec::with_capacity(k);
    for (i, &key) in keys.iter().enumerate() {
        if key < t {
            out.push(i as u32);
        } else if key == t && need > 0 {
            out.push(i as u32);
            need -= 1;
        }
    }
    out
}

/// The share of a `width × height` image that `n_selected` pixels cover (0 for an empty image).
pub fn fraction_selected(n_selected: usize, width: usize, height: usize) -> f64 {
    let n = width * height;
    if n == 0 {
        0.0
    } else {
        n_selected as f64 / n as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::strategy::Strategy;

    #[test]
    fn kind_names_round_trip() {
        for k in SelectorKind::ALL {
            assert_eq!(k.to_string().parse::<SelectorKind>().expect("parse"), k);
        }
        assert!("entropyy".parse::<SelectorKind>().is_err());
        assert_eq!(
            "mixture-entropy".parse::<SelectorKind>().expect("parse"),
            SelectorKind::MixtureEntropy
        );
    }

    #[test]
    fn options_validation() {
        assert!(SelectOptions::default().validate().is_ok());
        let mut o = SelectOptions {
            fraction: Some(1.5),
            ..Default::default()
        };
        assert!(o.validate().is_err());
        o.fraction = None;
        o.alpha = None;
        assert!(o.validate().is_err());
        o.alpha = Some(f32::NAN);
        assert!(o.validate().is_err());
        o.alpha = Some(0.3);
        assert!(o.validate().is_ok());
        assert!(
            Selector::new(SelectOptions {
                fraction: Some(-0.1),
                ..Default::default()
            })
            .is_err()
        );
    }

    proptest::proptest! {
        #![proptest_config(retrofit_testkit::proptest_config(256))]
        #[test]
        fn radix_top_k_matches_the_sorting_oracle(
            vals in proptest::collection::vec(proptest::prop_oneof![
                (0u8..6).prop_map(|v| f32::from(v) / 4.0),
                -1e6f32..1e6,
                proptest::strategy::Just(f32::NAN),
                proptest::strategy::Just(-0.0f32),
            ], 0..400),
            frac in 0.0f64..=1.0,
        ) {
            let k = round_count(frac, vals.len());
            proptest::prop_assert_eq!(top_k_radix(&vals, k), top_k_indices(&vals, k));
        }
    }

    #[test]
    fn radix_top_k_matches_the_oracle_over_several_chunks() {
        // 700k values, few distinct ones: many ties at the cut, histograms over several chunks
        let vals: Vec<f32> = (0..700_000u64)
            .map(|i| (crate::unit_random(5, i) * 50.0).floor())
            .collect();
        for k in [0, 1, 69_999, 105_000, 699_999, 700_000] {
            assert_eq!(top_k_radix(&vals, k), top_k_indices(&vals, k), "k = {k}");
        }
    }

    #[test]
    fn descending_keys_order_floats() {
        let vals = [
            f32::NAN,
            f32::NEG_INFINITY,
            -3.0,
            -0.0,
            0.0,
            1e-30,
            0.5,
            2.0,
            f32::INFINITY,
        ];
        // ascending keys must be: inf, 2, 0.5, 1e-30, {0, -0}, -3, -inf, NaN (tied with -inf)
        let k: Vec<u32> = vals.iter().map(|&v| descending_key(v)).collect();
        assert!(k[8] < k[7] && k[7] < k[6] && k[6] < k[5] && k[5] < k[4]);
        assert_eq!(k[3], k[4]);
        assert!(k[4] < k[2] && k[2] < k[1]);
        assert!(k[1] <= k[0]);
    }
}
