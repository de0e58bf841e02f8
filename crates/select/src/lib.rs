//! Pixel selection and gated fusion for 2K Retrofit (paper §3.3 (i) and (iii)).
//!
//! - [`compute_features`] turns a [`BackboneView`](retrofit_core::BackboneView) (plus the low-res
//!   gray image and an optional [`cross_view_consistency`] map) into per-pixel
//!   [`PixelFeatures`].
//! - A [`Selector`] scores every low-res pixel with one [`SelectorKind`] and returns a
//!   **calibrated** score: an estimate of P(the pixel's coarse relative depth error > 1 %), so
//!   that a threshold α has the same meaning whatever the backbone's softmax temperature. Each
//!   raw selector is calibrated with a monotone (interpolated isotonic) map fitted on synthetic
//!   ground truth ([`fit_selector`]) and stored in `weights/selector.json`.
//! - [`Selector::select`] picks full-resolution pixels: the top-k % by score, or score > α.
//! - [`Gate`] is the paper's gated ensembler `Y = w·Ŷ + (1 − w)·ΔY`,
//!   `w = σ(MLP([Ŷ; ΔY; H(Ŷ); H(ΔY)]))` with scale-free inputs, trained by [`fit_gate`]
//!   (hand-written Adam) and stored in `weights/gate.json`.
//! - [`selector_recall`] / [`recall_curve`] are the benchmark's metrics.
//!
//! The crate is pure: no I/O. The committed weights are embedded with `include_str!`.

mod calibration;
mod consistency;
mod features;
mod gate;
mod learned;
mod metrics;
mod selector;
mod weights;

pub use calibration::Calibration;
pub use consistency::cross_view_consistency;
pub use features::{
    Feature, NUM_FEATURES, PixelFeatures, compute_features, depth_gradient, image_gradient,
};
pub use gate::{FusionMode, GATE_INPUTS, Gate, GatePixel, GateSample, fit_gate};
pub use learned::{Calibrations, LearnedModel, Logistic, SelectorSample, fit_selector};
pub use metrics::{RECALL_ERROR_SHARE, recall_curve, selector_recall};
pub use selector::{SelectOptions, Selector, SelectorKind, fraction_selected};
pub use weights::{TrainOptions, WeightsFile, load_weights_json, save_weights_json};

use thiserror::Error;

/// Errors of this crate.
#[derive(Debug, Error)]
pub enum SelectError {
    #[error("invalid options: {0}")]
    InvalidOptions(String),
    #[error("invalid weights: {0}")]
    InvalidWeights(String),
    #[error("weights JSON")]
    Json(#[from] serde_json::Error),
    #[error("training: {0}")]
    Training(String),
    #[error("map size {got_w}x{got_h} does not match {want_w}x{want_h}")]
    SizeMismatch {
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
    #[error(transparent)]
    Core(#[from] retrofit_core::CoreError),
}

/// The logistic sigmoid `$name` for `$t`, in the form that does not overflow for either sign.
macro_rules! logistic {
    ($(#[$doc:meta])* $name:ident, $t:ty) => {
        $(#[$doc])*
        #[inline]
        pub(crate) fn $name(z: $t) -> $t {
            if z >= 0.0 {
                1.0 / (1.0 + (-z).exp())
            } else {
                let e = z.exp();
                e / (1.0 + e)
            }
        }
    };
}

logistic!(
    /// Logistic sigmoid.
    sigmoid,
    f32
);
logistic!(
    /// Logistic sigmoid in `f64`.
    sigmoid64,
    f64
);

/// SplitMix64: a seeded, stateless hash used for per-pixel random keys (Random selector), so a
/// pixel's key depends only on `(seed, index)`.
#[inline]
pub(crate) fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in [0, 1) from `(seed, index)`.
#[inline]
pub(crate) fn unit_random(seed: u64, index: u64) -> f32 {
    let h = splitmix64(seed ^ splitmix64(index));
    // 24 random bits: exactly representable in f32
    (h >> 40) as f32 / (1u64 << 24) as f32
}
