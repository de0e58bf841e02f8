//! Depth-map metrics: AbsRel, RMSE and δ-accuracies, per view and pooled over all views.

use crate::EvalError;
use rayon::prelude::*;
use retrofit_core::Map2;

/// Options of [`evaluate_depth`].
#[derive(Debug, Clone, PartialEq)]
pub struct DepthOptions {
    /// δ thresholds: a pixel counts when `max(p/g, g/p) < τ`. Each must be > 1.
    /// Default `1.25^0.5, 1.25, 1.25², 1.25³`.
    pub taus: Vec<f64>,
}

impl Default for DepthOptions {
    fn default() -> Self {
        Self {
            taus: vec![1.25f64.sqrt(), 1.25, 1.25 * 1.25, 1.25 * 1.25 * 1.25],
        }
    }
}

impl DepthOptions {
    pub fn validate(&self) -> Result<(), EvalError> {
        if let Some(t) = self.taus.iter().find(|t| !(t.is_finite() && **t > 1.0)) {
            return Err(EvalError::InvalidOptions(format!(
                "every tau must be finite and > 1, got {t}"
            )));
        }
        Ok(())
    }
}

/// Metrics over a set of valid pixels (finite and > 0 in both maps). A pixel whose GT is valid
/// but whose prediction is not (NaN, 0, negative: nothing predicted) is *missing*: it fails
/// every δ test (the δ fractions are over valid + missing pixels), so predicting nothing never
/// improves a score; AbsRel and RMSE are over the valid pixels only. With no valid pixel
/// AbsRel and RMSE are NaN, and the δ fractions are 0 if pixels are missing (a failed view),
/// NaN if the GT has no valid pixel either.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMetrics {
    /// Mean of `|p − g| / g`.
    pub abs_rel: f64,
    /// `sqrt(mean((p − g)²))`, metres.
    pub rmse: f64,
    /// Fraction with `max(p/g, g/p) < τ`, per τ.
    pub delta: Vec<f64>,
    pub num_valid: usize,
    /// GT-valid pixels without a valid prediction.
    pub num_missing: usize,
}

/// Per-view metrics and the metrics pooled over every valid pixel of every view.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthResult {
    pub per_view: Vec<DepthMetrics>,
    pub overall: DepthMetrics,
}

#[derive(Clone)]
struct Sums {
    abs_rel: f64,
    sq: f64,
    delta: Vec<usize>,
    n: usize,
    missing: usize,
}

impl Sums {
    fn new(k: usize) -> Self {
        Self {
            abs_rel: 0.0,
            sq: 0.0,
            delta: vec![0; k],
            n: 0,
            missing: 0,
        }
    }
    fn merge(mut self, o: &Sums) -> Self {
        self.abs_rel += o.abs_rel;
        self.sq += o.sq;
        self.n += o.n;
        self.missing += o.missing;
        for (a, b) in self.delta.iter_mut().zip(&o.delta) {
            *a += b;
        }
        self
    }
    fn metrics(&self) -> DepthMetrics {
        let n = self.n as f64;
        let all = (self.n + self.missing) as f64;
        let delta = if self.n + self.missing == 0 {
            vec![f64::NAN; self.delta.len()]
        } else {
            self.delta.iter().map(|&c| c as f64 / all).collect()
        };
        if self.n == 0 {
            return DepthMetrics {
                abs_rel: f64::NAN,
                rmse: f64::NAN,
                delta,
                num_valid: 0,
                num_missing: self.missing,
            };
        }
        DepthMetrics {
            abs_rel: self.abs_rel / n,
            rmse: (self.sq / n).sqrt(),
            delta,
            num_valid: self.n,
            num_missing: self.missing,
        }
    }
}

fn view_sums(p: &[f32], g: &[f32], taus: &[f64]) -> Sums {
    let mut s = Sums::new(taus.len());
    for (&pv, &gv) in p.iter().zip(g) {
        if !(gv.is_finite() && gv > 0.0) {
            continue;
        }
        if !(pv.is_finite() && pv > 0.0) {
            s.missing += 1;
            continue;
        }
        let (pv, gv) = (pv as f64, gv as f64);
        let e = pv - gv;
        s.abs_rel += e.abs() / gv;
        s.sq += e * e;
        let ratio = (pv / gv).max(gv / pv);
        for (c, &t) in s.delta.iter_mut().zip(taus) {
            if ratio < t {
                *c += 1;
            }
        }
        s.n += 1;
    }
    s
}

/// Compare predicted depth maps with GT maps view by view. A pixel is valid when it is finite
/// and > 0 in both; the maps of a view must have the same size (else an error naming the view).
pub fn evaluate_depth(
    pred: &[Map2<f32>],
    gt: &[Map2<f32>],
    opts: &DepthOptions,
) -> Result<DepthResult, EvalError> {
    opts.validate()?;
    if pred.len() != gt.len() {
        return Err(EvalError::ViewCountMismatch {
            pred: pred.len(),
            gt: gt.len(),
        });
    }
    for (view, (p, g)) in pred.iter().zip(gt).enumerate() {
        if p.width() != g.width() || p.height() != g.height() {
            return Err(EvalError::SizeMismatch {
                view,
                pred_w: p.width(),
                pred_h: p.height(),
                gt_w: g.width(),
                gt_h: g.height(),
            });
        }
    }
    let sums: Vec<Sums> = pred
        .par_iter()
        .zip(gt.par_iter())
        .map(|(p, g)| view_sums(p.as_slice(), g.as_slice(), &opts.taus))
        .collect();
    let total = sums
        .iter()
        .fold(Sums::new(opts.taus.len()), |a, b| a.merge(b));
    Ok(DepthResult {
        per_view: sums.iter().map(Sums::metrics).collect(),
        overall: total.metrics(),
    })
}
