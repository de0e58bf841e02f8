//! The Backbone trait: a low-resolution geometric predictor (plane sweep, VGGT-style ONNX, …).

use crate::{Camera, Map2, Rigid3};

/// One view given to a backbone: its image at backbone resolution and, where known, its
/// calibration at that resolution.
#[derive(Debug, Clone)]
pub struct BackboneInput {
    /// Index of the view in the scene (the order the views are given).
    pub index: usize,
    pub name: String,
    /// Linear RGB in [0, 1], row-major, at backbone resolution.
    pub rgb: Map2<[f32; 3]>,
    /// The calibrated camera at backbone resolution, if known.
    pub camera: Option<Camera>,
    /// The calibrated pose, if known.
    pub cam_from_world: Option<Rigid3>,
    /// Depth range `(near, far)` in metres along the optical axis, if known (from the sparse
    /// points or the user's `--depth-range`).
    pub depth_range: Option<(f64, f64)>,
    /// Indices (into the `views` slice) of the source views to match against, best first.
    pub source_views: Vec<usize>,
}

/// Where a view's uncertainty map came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum UncertaintySource {
    /// Normalised softmax entropy of logits over C channels (the paper's H(p)).
    LogitEntropy { channels: usize },
    /// Derived from a confidence output because the model exposes no logits.
    Confidence,
}

/// A backbone's prediction for one view, at backbone resolution.
#[derive(Debug, Clone)]
pub struct BackboneView {
    pub index: usize,
    /// Depth along the optical axis (in the backbone's frame units); NaN where invalid.
    pub depth: Map2<f32>,
    /// Point map in the backbone's world frame; NaN where invalid.
    pub points: Map2<[f32; 3]>,
    /// Confidence, larger is more confident.
    pub confidence: Map2<f32>,
    /// Normalised uncertainty in [0, 1] (entropy H(p) / log C).
    pub entropy: Map2<f32>,
    pub uncertainty_source: UncertaintySource,
    /// The camera at backbone resolution that `depth` is measured with.
    pub camera: Camera,
    /// The pose in the backbone's world frame (the calibrated one, or the predicted one).
    pub cam_from_world: Rigid3,
    /// Extra per-pixel channels a refiner or selector may use (name, map).
    pub extras: Vec<(String, Map2<f32>)>,
}

/// A backbone's error for the whole run (a model that does not load, inputs it refuses).
pub type BackboneError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// One view's prediction, or why the backbone has none for that view alone (no source view, no
/// depth range, …): the run goes on without it.
pub type ViewPrediction = Result<BackboneView, String>;

/// Every view's prediction, in scene order.
pub type Predictions = Result<Vec<ViewPrediction>, BackboneError>;

/// The wanted views' predictions, in scene order, `None` for the views not wanted.
pub type Partial = Result<Vec<Option<ViewPrediction>>, BackboneError>;

/// Progress of a prediction: called with `k` as `k` more views are finished.
pub type Done<'a> = dyn Fn(u64) + Sync + 'a;

/// For a backbone that predicts each view on its own: `predict_view(i)` for every view `i`
/// with `wanted[i]` (every view when `wanted` is `None`), in scene order, each counted with
/// `done(1)` when finished; `None` for the views not wanted.
pub fn predict_each(
    n: usize,
    wanted: Option<&[bool]>,
    done: &Done,
    mut predict_view: impl FnMut(usize) -> ViewPrediction,
) -> Vec<Option<ViewPrediction>> {
    (0..n)
        .map(|i| {
            wanted
                .is_none_or(|w| w.get(i).copied().unwrap_or(false))
                .then(|| {
                    let r = predict_view(i);
                    done(1);
                    r
                })
        })
        .collect()
}

/// A low-resolution geometric predictor: the extension point of the pipeline, which works on
/// `&mut dyn Backbone` built by one factory from its options. Implementations must be
/// deterministic.
pub trait Backbone {
    /// A short name for logs and reports.
    fn name(&self) -> &str;

    /// Whether the predicted geometry is metric in the calibrated world frame (true for a
    /// calibrated plane sweep). If false, the pipeline aligns the prediction to the calibration
    /// by Sim(3) (`retrofit_align::align_to_calibration`) and rescales its depth.
    fn is_metric(&self) -> bool;

    /// Predict every view. `views` are in scene order; the output has one entry per view in the
    /// same order. `done(k)` is called as `k` more views are finished (for progress bars).
    fn predict(&mut self, views: &[BackboneInput], done: &Done) -> Predictions;

    /// Predict only the views with `wanted[i]` (`None` for the others; `wanted` has one entry
    /// per view). The other views' inputs may still be read (a wanted view's source views).
    /// `done(k)` counts wanted views only. A backbone that overrides this reads the pixels of
    /// the wanted views and of their source views only: the pipeline leaves the others' `rgb`
    /// empty (0 × 0) when it predicts one view at a time, so that its memory stays bounded.
    ///
    /// A backbone that predicts each view from its own input and its source views' inputs
    /// alone overrides this, so that a shard of the views (`reconstruct --shard`) runs only
    /// the sweeps it needs, each wanted view's prediction bit-identical to [`Self::predict`]'s.
    /// The default predicts every view, as a backbone that predicts the views jointly must.
    fn predict_some(&mut self, views: &[BackboneInput], wanted: &[bool], done: &Done) -> Partial {
        let _ = wanted;
        Ok(self.predict(views, done)?.into_iter().map(Some).collect())
    }
}
