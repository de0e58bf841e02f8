//! Training options and the JSON weights files.

use crate::SelectError;
use serde::{Serialize, de::DeserializeOwned};

/// Options of [`fit_gate`](crate::fit_gate) and [`fit_selector`](crate::fit_selector).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainOptions {
    /// Seed of the gate's initial weights and mini-batch order.
    pub seed: u64,
    /// Gate: passes over the samples (Adam). Selector: most Newton (IRLS) iterations.
    pub epochs: usize,
    /// Gate: Adam learning rate.
    pub lr: f32,
    /// Gate: hidden units of the two-layer MLP.
    pub hidden: usize,
    /// Gate: mini-batch size (≥ the sample count gives full-batch descent).
    pub batch_size: usize,
    /// L2 penalty on the weights (not the biases): gate and selector.
    pub l2: f32,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            epochs: 200,
            lr: 0.01,
            hidden: 8,
            batch_size: 1024,
            l2: 1e-4,
        }
    }
}

impl TrainOptions {
    pub fn validate(&self) -> Result<(), SelectError> {
        let bad = |m: String| Err(SelectError::InvalidOptions(m));
        if self.epochs == 0 {
            return bad("epochs must be at least 1".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("learning rate {} must be finite and > 0", self.lr));
        }
        if !(1..=256).contains(&self.hidden) {
            return bad(format!("hidden units {} must be in 1..=256", self.hidden));
        }
        if self.batch_size == 0 {
            return bad("batch size must be at least 1".into());
        }
        if !(self.l2.is_finite() && self.l2 >= 0.0) {
            return bad(format!("l2 {} must be finite and >= 0", self.l2));
        }
        Ok(())
    }
}

/// A weights file: serialisable and self-validating.
pub trait WeightsFile: Serialize + DeserializeOwned {
    fn validate(&self) -> Result<(), SelectError>;
}

/// Weights as pretty JSON (validated first). The CLI writes the string to a file.
pub fn save_weights_json<W: WeightsFile>(weights: &W) -> Result<String, SelectError> {
    weights.validate()?;
    Ok(serde_json::to_string_pretty(weights)?)
}

/// Parse and validate weights JSON.
pub fn load_weights_json<W: WeightsFile>(json: &str) -> Result<W, SelectError> {
    let w: W = serde_json::from_str(json)?;
    w.validate()?;
    Ok(w)
}
