//! The learned selector (logistic regression over per-pixel features) and the calibration maps
//! of every raw selector, fitted together on synthetic ground truth.

use crate::features::{Feature, NUM_FEATURES};
use crate::{Calibration, SelectError, TrainOptions, WeightsFile, sigmoid64};
use rayon::prelude::*;
use retrofit_core::nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// Relative coarse-depth error above which a pixel counts as wrong (1 %).
pub const ERROR_THRESHOLD: f32 = 0.01;

/// Format tag of `weights/selector.json`.
pub const SELECTOR_FORMAT: &str = "retrofit-select/selector/v1";

/// One training pixel: its raw features (in [`Feature`] order, NaN where absent) and its coarse
/// relative depth error `|d_coarse − d_gt| / d_gt` (NaN where the GT is unknown: skipped).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SelectorSample {
    pub features: [f32; NUM_FEATURES],
    pub coarse_rel_error: f32,
}

/// The fixed per-feature transform applied before standardisation ("v1"): heavy-tailed,
/// non-negative features are log-compressed.
///
/// | feature | transform |
/// |---|---|
/// | entropy, mixture entropy, best cost, confidence | identity |
/// | depth gradient, consistency | `ln(1 + 100·|x|)` |
/// | image gradient | `ln(1 + 10·|x|)` |
/// | peak ratio | `sign(x)·ln(1 + |x|)` |
#[inline]
pub fn transform_feature(f: Feature, x: f32) -> f32 {
    match f {
        Feature::Entropy | Feature::MixtureEntropy | Feature::BestCost | Feature::Confidence => x,
        Feature::DepthGradient | Feature::Consistency => (100.0 * x.abs()).ln_1p(),
        Feature::ImageGradient => (10.0 * x.abs()).ln_1p(),
        Feature::PeakRatio => x.signum() * x.abs().ln_1p(),
    }
}

/// Logistic regression on standardised, transformed features:
/// `P = σ(bias + Σ weights[i]·(t_i(x_i) − mean[i]) / std[i])`. A NaN feature contributes 0
/// (imputed with the training mean).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Logistic {
    pub mean: [f32; NUM_FEATURES],
    pub std: [f32; NUM_FEATURES],
    pub weights: [f32; NUM_FEATURES],
    pub bias: f32,
}

impl Logistic {
    /// The standardised feature vector (NaN → 0).
    #[inline]
    pub fn standardise(&self, raw: &[f32; NUM_FEATURES]) -> [f32; NUM_FEATURES] {
        let mut z = [0.0f32; NUM_FEATURES];
        for (i, f) in Feature::ALL.iter().enumerate() {
            let t = transform_feature(*f, raw[i]);
            let v = (t - self.mean[i]) / self.std[i];
            z[i] = if v.is_finite() { v } else { 0.0 };
        }
        z
    }

    /// The linear logit.
    #[inline]
    pub fn logit(&self, raw: &[f32; NUM_FEATURES]) -> f32 {
        let z = self.standardise(raw);
        self.bias + z.iter().zip(&self.weights).map(|(a, b)| a * b).sum::<f32>()
    }

    /// P(error > 1 %).
    #[inline]
    pub fn predict(&self, raw: &[f32; NUM_FEATURES]) -> f32 {
        crate::sigmoid(self.logit(raw))
    }

    fn validate(&self) -> Result<(), SelectError> {
        let finite = self
            .mean
            .iter()
            .chain(&self.weights)
            .chain(std::iter::once(&self.bias))
            .all(|v| v.is_finite());
        if !finite {
            return Err(SelectError::InvalidWeights(
                "logistic weights must be finite".into(),
            ));
        }
        if self.std.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(SelectError::InvalidWeights(
                "logistic standard deviations must be finite and > 0".into(),
            ));
        }
        Ok(())
    }
}

/// The calibration map of each raw selector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibrations {
    /// Of `BackboneView.entropy`.
    pub entropy: Calibration,
    /// Of the mixture entropy.
    pub mixture_entropy: Calibration,
    /// Of the relative depth gradient.
    pub edge: Calibration,
    /// Of the logistic model's output.
    pub learned: Calibration,
}

/// Everything a [`Selector`](crate::Selector) needs besides its options: the logistic model of
/// the Learned selector and the calibration of every raw selector. Stored as
/// `weights/selector.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnedModel {
    /// [`SELECTOR_FORMAT`].
    pub format: String,
    /// Where the numbers come from (hand-set, or trained on what).
    pub note: String,
    /// The feature names in order (must equal [`Feature::ALL`]'s names).
    pub features: Vec<String>,
    pub logistic: Logistic,
    pub calibration: Calibrations,
}

impl WeightsFile for LearnedModel {
    fn validate(&self) -> Result<(), SelectError> {
        if self.format != SELECTOR_FORMAT {
            return Err(SelectError::InvalidWeights(format!(
                "selector weights format {:?}, expected {SELECTOR_FORMAT:?}",
                self.format
            )));
        }
        let want: Vec<&str> = Feature::ALL.iter().map(|f| f.name()).collect();
        if self
            .features
            .iter()
            .map(String::as_str)
            .ne(want.iter().copied())
        {
            return Err(SelectError::InvalidWeights(format!(
                "selector features {:?}, expected {want:?}",
                self.features
            )));
        }
        self.logistic.validate()?;
        let c = &self.calibration;
        for cal in [&c.entropy, &c.mixture_entropy, &c.edge, &c.learned] {
            cal.validate()?;
        }
        Ok(())
    }
}

const DEFAULT_SELECTOR_JSON: &str = include_str!("../weights/selector.json");

impl LearnedModel {
    /// The committed `weights/selector.json`.
    pub fn default_weights() -> Result<Self, SelectError> {
        crate::load_weights_json(DEFAULT_SELECTOR_JSON)
    }

    /// The feature names in order.
    pub fn feature_names() -> Vec<String> {
        Feature::ALL.iter().map(|f| f.name().to_string()).collect()
    }
}

/// Fit the Learned selector and the calibration maps on training pixels.
///
/// - Logistic regression of `coarse_rel_error > 1 %` on the standardised, transformed features
///   ([`transform_feature`]), by Newton's method (IRLS) with backtracking on the mean negative
///   log-likelihood plus `opts.l2/2·|w|²` (the bias is not penalised); at most `opts.epochs`
///   iterations. Deterministic. Features that are constant or never finite get weight 0.
/// - Interpolated isotonic calibration ([`Calibration::fit`]) of the entropy, the mixture
///   entropy (the entropy's if no sample has one), the depth gradient, and the logistic output.
pub fn fit_selector(
    samples: &[SelectorSample],
    opts: &TrainOptions,
) -> Result<LearnedModel, SelectError> {
    opts.validate()?;
    let used: Vec<&SelectorSample> = samples
        .iter()
        .filter(|s| s.coarse_rel_error.is_finite())
        .collect();
    if used.is_empty() {
        return Err(SelectError::Training(
            "no selector sample with a finite coarse error".into(),
        ));
    }
    let labels: Vec<bool> = used
        .iter()
        .map(|s| s.coarse_rel_error > ERROR_THRESHOLD)
        .collect();
    let positives = labels.iter().filter(|&&l| l).count();
    tracing::info!(
        "fit_selector: {} samples, {:.2} % with coarse error > 1 %",
        used.len(),
        100.0 * positives as f64 / used.len() as f64
    );

    // standardisation
    let mut mean = [0.0f32; NUM_FEATURES];
    let mut std = [1.0f32; NUM_FEATURES];
    for (i, f) in Feature::ALL.iter().enumerate() {
        let (mut n, mut s, mut s2) = (0.0f64, 0.0f64, 0.0f64);
        for smp in &used {
            let t = f64::from(transform_feature(*f, smp.features[i]));
            if t.is_finite() {
                n += 1.0;
                s += t;
                s2 += t * t;
            }
        }
        if n > 0.0 {
            let m = s / n;
            let var = (s2 / n - m * m).max(0.0);
            mean[i] = m as f32;
            std[i] = if var.sqrt() > 1e-6 {
                var.sqrt() as f32
            } else {
                1.0
            };
        }
    }
    let proto = Logistic {
        mean,
        std,
        weights: [0.0; NUM_FEATURES],
        bias: 0.0,
    };
    const D: usize = NUM_FEATURES + 1;
    // design rows: standardised features and a trailing 1 for the bias
    let rows: Vec<[f64; D]> = used
        .par_iter()
        .map(|s| {
            let z = proto.standardise(&s.features);
            let mut r = [1.0f64; D];
            for i in 0..NUM_FEATURES {
                r[i] = f64::from(z[i]);
            }
            r
        })
        .collect();
    let y: Vec<f64> = labels.iter().map(|&l| if l { 1.0 } else { 0.0 }).collect();
    let n = rows.len() as f64;
    let lambda = f64::from(opts.l2);

    // constant (all-zero after standardisation) columns are pinned to 0
    let mut active = [true; D];
    for (i, a) in active.iter_mut().enumerate().take(NUM_FEATURES) {
        *a = rows.iter().any(|r| r[i] != 0.0);
    }

    let loss = |theta: &SVector<f64, D>| -> f64 {
        let nll: f64 = rows
            .par_chunks(4096)
            .zip(y.par_chunks(4096))
            .map(|(rc, yc)| {
                rc.iter()
                    .zip(yc)
                    .map(|(r, &yi)| {
                        let z: f64 = r.iter().zip(theta.iter()).map(|(a, b)| a * b).sum();
                        // log(1 + e^z) − y z, stably
                        let sp = if z > 0.0 {
                            z + (-z).exp().ln_1p()
                        } else {
                            z.exp().ln_1p()
                        };
                        sp - yi * z
                    })
                    .sum::<f64>()
            })
            .collect::<Vec<f64>>()
            .iter()
            .sum();
        let reg: f64 = (0..NUM_FEATURES).map(|i| theta[i] * theta[i]).sum();
        nll / n + 0.5 * lambda * reg
    };

    let mut theta = SVector::<f64, D>::zeros();
    // start the bias at the base rate's logit
    let rate = ((positives as f64 + 0.5) / (n + 1.0)).clamp(1e-6, 1.0 - 1e-6);
    theta[NUM_FEATURES] = (rate / (1.0 - rate)).ln();
    let mut cur = loss(&theta);
    for iter in 0..opts.epochs.min(200) {
        // gradient and Hessian, accumulated per fixed chunk then summed in order (deterministic)
        let parts: Vec<(SVector<f64, D>, SMatrix<f64, D, D>)> = rows
            .par_chunks(4096)
            .zip(y.par_chunks(4096))
            .map(|(rc, yc)| {
                let mut g = SVector::<f64, D>::zeros();
                let mut h = SMatrix::<f64, D, D>::zeros();
                for (r, &yi) in rc.iter().zip(yc) {
                    let x = SVector::<f64, D>::from_row_slice(r);
                    let p = sigmoid64(x.dot(&theta));
                    g += x * (p - yi);
                    h += (x * x.transpose()) * (p * (1.0 - p));
                }
                (g, h)
            })
            .collect();
        let mut g = SVector::<f64, D>::zeros();
        let mut h = SMatrix::<f64, D, D>::zeros();
        for (pg, ph) in &parts {
            g += pg;
            h += ph;
        }
        g /= n;
        h /= n;
        for i in 0..NUM_FEATURES {
            g[i] += lambda * theta[i];
            h[(i, i)] += lambda;
        }
        for i in 0..D {
            h[(i, i)] += 1e-9;
            if !active[i] {
                g[i] = 0.0;
                for j in 0..D {
                    h[(i, j)] = if i == j { 1.0 } else { 0.0 };
                    h[(j, i)] = if i == j { 1.0 } else { 0.0 };
                }
            }
        }
        let Some(chol) = h.cholesky() else {
            return Err(SelectError::Training(
                "the logistic Hessian is not positive definite".into(),
            ));
        };
        let step = chol.solve(&g);
        let mut t = 1.0;
        let mut improved = false;
        for _ in 0..30 {
            let cand = theta - step * t;
            let l = loss(&cand);
            if l.is_finite() && l <= cur {
                let gain = cur - l;
                theta = cand;
                cur = l;
                improved = gain > 1e-12;
                break;
            }
            t *= 0.5;
        }
        tracing::debug!("fit_selector: Newton iteration {iter}: loss {cur:.6}");
        if !improved || g.norm() < 1e-10 {
            break;
        }
    }
    let mut weights = [0.0f32; NUM_FEATURES];
    for (i, w) in weights.iter_mut().enumerate() {
        *w = theta[i] as f32;
    }
    let logistic = Logistic {
        mean,
        std,
        weights,
        bias: theta[NUM_FEATURES] as f32,
    };

    // calibrations
    let column = |f: Feature| -> Vec<f32> { used.iter().map(|s| s.features[f.index()]).collect() };
    let entropy = Calibration::fit(&column(Feature::Entropy), &labels);
    let fallback = LearnedModel::default_weights().ok();
    let entropy = match (entropy, &fallback) {
        (Ok(c), _) => c,
        (Err(e), Some(fb)) => {
            tracing::warn!("fit_selector: entropy calibration ({e}); keeping the default one");
            fb.calibration.entropy.clone()
        }
        (Err(e), None) => return Err(e),
    };
    let mixture_entropy = match Calibration::fit(&column(Feature::MixtureEntropy), &labels) {
        Ok(c) => c,
        Err(_) => {
            tracing::warn!(
                "fit_selector: no mixture entropy in the samples; using the entropy calibration"
            );
            entropy.clone()
        }
    };
    let edge = match (
        Calibration::fit(&column(Feature::DepthGradient), &labels),
        &fallback,
    ) {
        (Ok(c), _) => c,
        (Err(e), Some(fb)) => {
            tracing::warn!("fit_selector: edge calibration ({e}); keeping the default one");
            fb.calibration.edge.clone()
        }
        (Err(e), None) => return Err(e),
    };
    let learned_raw: Vec<f32> = used
        .par_iter()
        .map(|s| logistic.predict(&s.features))
        .collect();
    let learned = Calibration::fit(&learned_raw, &labels)?;
    let model = LearnedModel {
        format: SELECTOR_FORMAT.to_string(),
        note: format!(
            "trained by fit_selector on {} samples ({} with coarse error > 1 %)",
            used.len(),
            positives
        ),
        features: LearnedModel::feature_names(),
        logistic,
        calibration: Calibrations {
            entropy,
            mixture_entropy,
            edge,
            learned,
        },
    };
    model.validate()?;
    Ok(model)
}
