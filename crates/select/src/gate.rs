//! Gated fusion of the coarse and the refined depth (paper §3.3 (iii)).

use crate::{SelectError, TrainOptions, WeightsFile, sigmoid};
use rand::{RngExt, SeedableRng};
use retrofit_core::valid_depth;
use serde::{Deserialize, Serialize};

/// Number of gate inputs.
pub const GATE_INPUTS: usize = 4;

/// Format tag of `weights/gate.json`.
pub const GATE_FORMAT: &str = "retrofit-select/gate/v1";

/// Smoothing width of the pseudo-Huber relative-error loss of [`fit_gate`] (0.1 %).
const HUBER_DELTA: f64 = 1e-3;

/// How a refined value is combined with the coarse one at a refined pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FusionMode {
    /// Replace the coarse value with the refined one (`w = 0`).
    Direct,
    /// Weight by the entropies: `w = H(ΔY) / (H(Ŷ) + H(ΔY))` (½ if both are 0), so the less
    /// uncertain value gets the larger weight.
    Entropy,
    /// The learned gate `w = σ(MLP(…))` (default).
    Gated,
}

impl std::fmt::Display for FusionMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            FusionMode::Direct => "direct",
            FusionMode::Entropy => "entropy",
            FusionMode::Gated => "gated",
        })
    }
}

impl std::str::FromStr for FusionMode {
    type Err = SelectError;
    fn from_str(s: &str) -> Result<Self, SelectError> {
        match s {
            "direct" => Ok(FusionMode::Direct),
            "entropy" => Ok(FusionMode::Entropy),
            "gated" => Ok(FusionMode::Gated),
            _ => Err(SelectError::InvalidOptions(format!(
                "unknown fusion mode {s:?} (direct, entropy, gated)"
            ))),
        }
    }
}

/// One training sample of the gate: coarse depth Ŷ, refined depth ΔY, their normalised
/// entropies, and the ground-truth depth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GateSample {
    pub coarse: f32,
    pub refined: f32,
    pub h_coarse: f32,
    pub h_refined: f32,
    pub gt: f32,
}

impl GateSample {
    /// The sample's depths and entropies, as the gate reads them.
    pub fn pixel(&self) -> GatePixel {
        GatePixel::new(self.coarse, self.refined, self.h_coarse, self.h_refined)
    }
}

/// What the gate reads of one pixel: the coarse depth `Ŷ`, the refined depth `ΔY` and their
/// normalised entropies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GatePixel {
    pub coarse: f32,
    pub refined: f32,
    pub h_coarse: f32,
    pub h_refined: f32,
}

impl GatePixel {
    #[inline]
    pub fn new(coarse: f32, refined: f32, h_coarse: f32, h_refined: f32) -> Self {
        Self {
            coarse,
            refined,
            h_coarse,
            h_refined,
        }
    }
}

/// An entropy as the gate reads it: clamped to [0, 1], NaN counting as 1 (unknown).
#[inline]
fn clamp_entropy(v: f32) -> f32 {
    if v.is_nan() { 1.0 } else { v.clamp(0.0, 1.0) }
}

/// The gated ensembler: `Y = w·Ŷ + (1 − w)·ΔY` with the **coarse** weight
/// `w = σ(w2 · tanh(W1·x + b1) + b2)`, a two-layer perceptron.
///
/// Depths are scene-scale dependent, so the MLP sees scale-free inputs ([`Gate::inputs`]):
/// with `ρ = 100·ln(ΔY / Ŷ)` (the refined-vs-coarse disagreement in percent),
/// `x = [sign(ρ)·ln(1 + |ρ|), ln(1 + |ρ|), H(Ŷ), H(ΔY)]`. The entropies are clamped to
/// [0, 1]; a NaN entropy counts as 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gate {
    /// [`GATE_FORMAT`].
    pub format: String,
    /// Where the numbers come from (hand-set, or trained on what).
    pub note: String,
    /// Hidden-layer weights, one row of [`GATE_INPUTS`] per hidden unit.
    pub w1: Vec<[f32; GATE_INPUTS]>,
    pub b1: Vec<f32>,
    /// Output weights, one per hidden unit.
    pub w2: Vec<f32>,
    pub b2: f32,
}

const DEFAULT_GATE_JSON: &str = include_str!("../weights/gate.json");

impl Gate {
    /// The committed `weights/gate.json` (or, should it fail to parse, [`Gate::hand_set`]).
    pub fn default_weights() -> Self {
        match crate::load_weights_json(DEFAULT_GATE_JSON) {
            Ok(g) => g,
            Err(e) => {
                tracing::error!("weights/gate.json: {e}; using the hand-set gate");
                Self::hand_set()
            }
        }
    }

    /// Hand-set initial weights, used until trained ones are committed: one active hidden unit
    /// `tanh(H(ΔY) − H(Ŷ))` with output weight 4 and bias −1.5, so the refined value gets
    /// weight ≈ 0.82 when both entropies are equal, more when it is the less uncertain one,
    /// and less when it is the more uncertain one.
    pub fn hand_set() -> Self {
        let hidden = 8;
        let mut w1 = vec![[0.0f32; GATE_INPUTS]; hidden];
        w1[0] = [0.0, 0.0, -1.0, 1.0];
        let mut w2 = vec![0.0f32; hidden];
        w2[0] = 4.0;
        Self {
            format: GATE_FORMAT.to_string(),
            note: "hand-set initial weights (not trained)".to_string(),
            w1,
            b1: vec![0.0; hidden],
            w2,
            b2: -1.5,
        }
    }

    /// Hidden units.
    pub fn hidden(&self) -> usize {
        self.b1.len()
    }

    /// Checks the format tag, the shapes, and that every weight is finite.
    pub fn validate(&self) -> Result<(), SelectError> {
        let bad = |m: String| Err(SelectError::InvalidWeights(m));
        if self.format != GATE_FORMAT {
            return bad(format!(
                "gate format {:?}, expected {GATE_FORMAT:?}",
                self.format
            ));
        }
        let h = self.b1.len();
        if h == 0 || self.w1.len() != h || self.w2.len() != h {
            return bad(format!(
                "gate shapes: {} hidden rows, {} hidden biases, {} output weights",
                self.w1.len(),
                h,
                self.w2.len()
            ));
        }
        let finite = self
            .w1
            .iter()
            .flatten()
            .chain(&self.b1)
            .chain(&self.w2)
            .chain(std::iter::once(&self.b2));
        if finite.into_iter().any(|v| !v.is_finite()) {
            return bad("gate weights must be finite".into());
        }
        Ok(())
    }

    /// The scale-free MLP input (see the type's documentation). Depths must be finite and > 0.
    #[inline]
    pub fn inputs(px: GatePixel) -> [f32; GATE_INPUTS] {
        let rho = 100.0 * (px.refined / px.coarse).ln();
        let m = rho.abs().ln_1p();
        [
            rho.signum() * m,
            m,
            clamp_entropy(px.h_coarse),
            clamp_entropy(px.h_refined),
        ]
    }

    #[inline]
    fn logit(&self, x: &[f32; GATE_INPUTS]) -> f32 {
        let mut z = self.b2;
        for ((row, b), w2) in self.w1.iter().zip(&self.b1).zip(&self.w2) {
            if *w2 == 0.0 {
                continue; // a unit with no output weight contributes nothing
            }
            let a = b + row.iter().zip(x).map(|(p, q)| p * q).sum::<f32>();
            z += w2 * fast_tanh(a);
        }
        z
    }

    /// The coarse weight `w` in [0, 1]. If the refined depth is not finite and positive, 1
    /// (keep the coarse one); else if the coarse one is not, 0.
    pub fn weight(&self, px: GatePixel) -> f32 {
        self.mode_weight(FusionMode::Gated, px)
    }

    /// The coarse weight of `mode` (invalid depths as in [`Gate::weight`]).
    pub fn mode_weight(&self, mode: FusionMode, px: GatePixel) -> f32 {
        if !valid_depth(px.refined) {
            return 1.0;
        }
        if !valid_depth(px.coarse) {
            return 0.0;
        }
        match mode {
            FusionMode::Direct => 0.0,
            FusionMode::Entropy => {
                let (hc, hr) = (clamp_entropy(px.h_coarse), clamp_entropy(px.h_refined));
                if hc + hr <= 0.0 { 0.5 } else { hr / (hc + hr) }
            }
            FusionMode::Gated => sigmoid(self.logit(&Self::inputs(px))),
        }
    }

    /// The fused depth `w·Ŷ + (1 − w)·ΔY` with `w` from `mode`. An invalid refined depth keeps
    /// the coarse one (which may itself be NaN); an invalid coarse depth takes the refined one.
    pub fn fuse(&self, mode: FusionMode, px: GatePixel) -> f32 {
        let w = self.mode_weight(mode, px);
        if w >= 1.0 {
            px.coarse
        } else if w <= 0.0 {
            px.refined
        } else {
            w * px.coarse + (1.0 - w) * px.refined
        }
    }
}

impl WeightsFile for Gate {
    fn validate(&self) -> Result<(), SelectError> {
        Gate::validate(self)
    }
}

/// `tanh(a) = 1 − 2 / (e^{2a} + 1)`: one `exp`, exact to ~1e-7 absolute, saturating correctly.
#[inline]
fn fast_tanh(a: f32) -> f32 {
    1.0 - 2.0 / ((2.0 * a).exp() + 1.0)
}

/// Adam state of one parameter vector.
struct Adam {
    m: Vec<f64>,
    v: Vec<f64>,
}

/// Train the gate on samples by mini-batch Adam (written here; no ML crate).
///
/// Loss: the mean pseudo-Huber relative error `sqrt(e² + δ²) − δ`, `e = (Y − gt) / gt`,
/// `δ = 0.1 %` (robust like `|e|`, smooth at 0), plus `opts.l2/2·|W|²` on the weights.
/// Samples with a non-finite value or a non-positive depth are skipped. Weights start from a
/// seeded Glorot-uniform draw; the mini-batch order is reshuffled each epoch with the same seed.
pub fn fit_gate(samples: &[GateSample], opts: &TrainOptions) -> Result<Gate, SelectError> {
    opts.validate()?;
    struct Row {
        x: [f64; GATE_INPUTS],
        c: f64,
        r: f64,
        gt: f64,
    }
    let rows: Vec<Row> = samples
        .iter()
        .filter(|s| {
            valid_depth(s.coarse)
                && valid_depth(s.refined)
                && valid_depth(s.gt)
                && s.h_coarse.is_finite()
                && s.h_refined.is_finite()
        })
        .map(|s| {
            let x = Gate::inputs(s.pixel());
            Row {
                x: x.map(f64::from),
                c: f64::from(s.coarse),
                r: f64::from(s.refined),
                gt: f64::from(s.gt),
            }
        })
        .collect();
    if rows.len() < 2 {
        return Err(SelectError::Training(format!(
            "fit_gate needs at least 2 valid samples, got {}",
            rows.len()
        )));
    }
    let h = opts.hidden;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed);
    // parameters: w1 (h×4), b1 (h), w2 (h), b2 — flattened
    let n_par = h * GATE_INPUTS + h + h + 1;
    let (o_b1, o_w2, o_b2) = (
        h * GATE_INPUTS,
        h * GATE_INPUTS + h,
        h * GATE_INPUTS + 2 * h,
    );
    let mut p = vec![0.0f64; n_par];
    let a1 = (6.0 / (GATE_INPUTS + h) as f64).sqrt();
    let a2 = (6.0 / (h + 1) as f64).sqrt();
    for v in &mut p[..o_b1] {
        *v = rng.random_range(-a1..a1);
    }
    for v in &mut p[o_w2..o_b2] {
        *v = rng.random_range(-a2..a2);
    }
    let mut adam = Adam {
        m: vec![0.0; n_par],
        v: vec![0.0; n_par],
    };
    let (b1m, b2m, eps) = (0.9f64, 0.999f64, 1e-8f64);
    let lr = f64::from(opts.lr);
    let l2 = f64::from(opts.l2);
    let mut order: Vec<usize> = (0..rows.len()).collect();
    let mut grad = vec![0.0f64; n_par];
    let mut hid = vec![0.0f64; h];
    let mut step = 0i32;
    let mut last_loss = f64::NAN;
    for epoch in 0..opts.epochs {
        // Fisher–Yates with the seeded generator
        for i in (1..order.len()).rev() {
            let j = rng.random_range(0..=i);
            order.swap(i, j);
        }
        let mut epoch_loss = 0.0;
        for batch in order.chunks(opts.batch_size) {
            grad.iter_mut().for_each(|g| *g = 0.0);
            for &i in batch {
                let row = &rows[i];
                let mut z = p[o_b2];
                for (k, hk) in hid.iter_mut().enumerate() {
                    let mut a = p[o_b1 + k];
                    for (j, xj) in row.x.iter().enumerate() {
                        a += p[k * GATE_INPUTS + j] * xj;
                    }
                    *hk = a.tanh();
                    z += p[o_w2 + k] * *hk;
                }
                let w = crate::sigmoid64(z);
                let y = w * row.c + (1.0 - w) * row.r;
                let e = (y - row.gt) / row.gt;
                let s = (e * e + HUBER_DELTA * HUBER_DELTA).sqrt();
                epoch_loss += s - HUBER_DELTA;
                // dL/dz
                let dz = (e / s) * ((row.c - row.r) / row.gt) * w * (1.0 - w);
                grad[o_b2] += dz;
                for (k, hk) in hid.iter().enumerate() {
                    grad[o_w2 + k] += dz * hk;
                    let da = dz * p[o_w2 + k] * (1.0 - hk * hk);
                    grad[o_b1 + k] += da;
                    for (j, xj) in row.x.iter().enumerate() {
                        grad[k * GATE_INPUTS + j] += da * xj;
                    }
                }
            }
            let inv = 1.0 / batch.len() as f64;
            step += 1;
            let (c1, c2) = (1.0 - b1m.powi(step), 1.0 - b2m.powi(step));
            for (k, g) in grad.iter().enumerate() {
                let is_weight = k < o_b1 || (o_w2..o_b2).contains(&k);
                let g = g * inv + if is_weight { l2 * p[k] } else { 0.0 };
                adam.m[k] = b1m * adam.m[k] + (1.0 - b1m) * g;
                adam.v[k] = b2m * adam.v[k] + (1.0 - b2m) * g * g;
                p[k] -= lr * (adam.m[k] / c1) / ((adam.v[k] / c2).sqrt() + eps);
            }
        }
        last_loss = epoch_loss / rows.len() as f64;
        if epoch % 50 == 0 {
            tracing::debug!("fit_gate: epoch {epoch}: loss {last_loss:.6}");
        }
    }
    tracing::info!(
        "fit_gate: {} samples, {} epochs, final mean loss {last_loss:.6}",
        rows.len(),
        opts.epochs
    );
    let w1 = (0..h)
        .map(|k| {
            let mut r = [0.0f32; GATE_INPUTS];
            for (j, v) in r.iter_mut().enumerate() {
                *v = p[k * GATE_INPUTS + j] as f32;
            }
            r
        })
        .collect();
    let gate = Gate {
        format: GATE_FORMAT.to_string(),
        note: format!(
            "trained by fit_gate on {} samples ({} epochs, {} hidden, seed {}, final loss {last_loss:.6})",
            rows.len(),
            opts.epochs,
            h,
            opts.seed
        ),
        w1,
        b1: p[o_b1..o_w2].iter().map(|&v| v as f32).collect(),
        w2: p[o_w2..o_b2].iter().map(|&v| v as f32).collect(),
        b2: p[o_b2] as f32,
    };
    gate.validate()?;
    Ok(gate)
}

#[cfg(test)]
mod tests {
    #[test]
    fn fast_tanh_matches_std() {
        for i in -2000..=2000 {
            let a = i as f32 * 0.01;
            assert!((super::fast_tanh(a) - a.tanh()).abs() < 1e-6, "{a}");
        }
        assert_eq!(super::fast_tanh(100.0), 1.0);
        assert_eq!(super::fast_tanh(-100.0), -1.0);
    }
}
