//! Per-pixel low-resolution features of a backbone view.

use crate::SelectError;
use retrofit_core::{BackboneView, Map2};

/// Number of per-pixel features.
pub const NUM_FEATURES: usize = 8;

/// The per-pixel features, in the order of [`PixelFeatures::at`] and of
/// [`SelectorSample::features`](crate::SelectorSample).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Feature {
    /// `BackboneView.entropy`: normalised softmax entropy H(p)/log C in [0, 1].
    Entropy = 0,
    /// Extra `"mixture_entropy"`: entropy of the 3×3-neighbourhood mixture of distributions.
    MixtureEntropy = 1,
    /// Relative coarse-depth gradient: the largest `|ln d(q) − ln d(p)|` over the 8
    /// neighbours `q` of `p` with a valid depth (see [`depth_gradient`]).
    DepthGradient = 2,
    /// Extra `"peak_ratio"` (as the backbone defines it).
    PeakRatio = 3,
    /// Extra `"best_cost"`: the lowest aggregated matching cost.
    BestCost = 4,
    /// Gradient magnitude of the low-res gray image (see [`image_gradient`]).
    ImageGradient = 5,
    /// Cross-view consistency: relative disagreement with the neighbours' coarse depths
    /// (see [`cross_view_consistency`](crate::cross_view_consistency)).
    Consistency = 6,
    /// `BackboneView.confidence`: peak probability.
    Confidence = 7,
}

impl Feature {
    /// Every feature, in index order.
    pub const ALL: [Feature; NUM_FEATURES] = [
        Feature::Entropy,
        Feature::MixtureEntropy,
        Feature::DepthGradient,
        Feature::PeakRatio,
        Feature::BestCost,
        Feature::ImageGradient,
        Feature::Consistency,
        Feature::Confidence,
    ];

    /// The snake-case name (also the `BackboneView.extras` name for the extras).
    pub fn name(self) -> &'static str {
        match self {
            Feature::Entropy => "entropy",
            Feature::MixtureEntropy => "mixture_entropy",
            Feature::DepthGradient => "depth_gradient",
            Feature::PeakRatio => "peak_ratio",
            Feature::BestCost => "best_cost",
            Feature::ImageGradient => "image_gradient",
            Feature::Consistency => "consistency",
            Feature::Confidence => "confidence",
        }
    }

    #[inline]
    pub fn index(self) -> usize {
        self as usize
    }
}

/// Low-resolution per-pixel features of one view. A feature the inputs did not provide is
/// *absent* ([`PixelFeatures::get`] returns `None`, [`PixelFeatures::at`] gives NaN); single
/// pixels may also be NaN (e.g. the depth gradient where the coarse depth is invalid).
#[derive(Debug, Clone, PartialEq)]
pub struct PixelFeatures {
    width: usize,
    height: usize,
    maps: Vec<Option<Map2<f32>>>,
}

impl PixelFeatures {
    /// Build from explicit maps (indexed by [`Feature::index`]); every present map must be
    /// `width × height`.
    pub fn from_maps(
        width: usize,
        height: usize,
        maps: [Option<Map2<f32>>; NUM_FEATURES],
    ) -> Result<Self, SelectError> {
        for m in maps.iter().flatten() {
            m.check_size(width, height)?;
        }
        Ok(Self {
            width,
            height,
            maps: maps.into_iter().collect(),
        })
    }

    /// `(width, height)` of every feature map.
    #[inline]
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
    /// Number of pixels.
    #[inline]
    pub fn len(&self) -> usize {
        self.width * self.height
    }
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The map of one feature, if present.
    pub fn get(&self, f: Feature) -> Option<&Map2<f32>> {
        self.maps.get(f.index()).and_then(Option::as_ref)
    }

    /// Whether a feature is present.
    pub fn has(&self, f: Feature) -> bool {
        self.get(f).is_some()
    }

    /// Replace (or add) one feature map; it must be `width × height`.
    pub fn set(&mut self, f: Feature, map: Option<Map2<f32>>) -> Result<(), SelectError> {
        if let Some(m) = &map {
            m.check_size(self.width, self.height)?;
        }
        self.maps[f.index()] = map;
        Ok(())
    }

    /// The raw feature vector of pixel `index` (row-major); NaN for absent features.
    #[inline]
    pub fn at_index(&self, index: usize) -> [f32; NUM_FEATURES] {
        let mut v = [f32::NAN; NUM_FEATURES];
        for (slot, m) in v.iter_mut().zip(&self.maps) {
            if let Some(m) = m {
                *slot = m.as_slice()[index];
            }
        }
        v
    }

    /// The raw feature vector of pixel `(col, row)`; NaN for absent features.
    #[inline]
    pub fn at(&self, col: usize, row: usize) -> [f32; NUM_FEATURES] {
        self.at_index(row * self.width + col)
    }
}

/// `map` brought to `width × height`: `None` if empty, resampled (nearest) if its size differs.
fn fit_to(map: &Map2<f32>, width: usize, height: usize, what: &str) -> Option<Map2<f32>> {
    if map.is_empty() {
        return None;
    }
    if map.width() == width && map.height() == height {
        Some(map.clone())
    } else {
        tracing::debug!(
            "{what}: {}x{} resampled to the depth map's {width}x{height}",
            map.width(),
            map.height()
        );
        Some(map.resize_nearest(width, height))
    }
}

/// Gather the features of one view at its depth map's resolution.
///
/// - entropy and confidence come from the view; the extras `"mixture_entropy"`, `"peak_ratio"`
///   and `"best_cost"` from `view.extras` (absent if the backbone did not provide them);
/// - the depth gradient from `view.depth` ([`depth_gradient`]);
/// - the image gradient from `gray_lowres` ([`image_gradient`]);
/// - the cross-view consistency is `consistency` if given.
///
/// Inputs whose size differs from the depth map's are resampled to it (nearest); empty inputs
/// count as absent.
pub fn compute_features(
    view: &BackboneView,
    gray_lowres: &Map2<f32>,
    consistency: Option<&Map2<f32>>,
) -> PixelFeatures {
    let (w, h) = (view.depth.width(), view.depth.height());
    let extra = |name: &str| {
        view.extras
            .iter()
            .find(|(n, _)| n == name)
            .and_then(|(_, m)| fit_to(m, w, h, name))
    };
    let mut maps: Vec<Option<Map2<f32>>> = vec![None; NUM_FEATURES];
    maps[Feature::Entropy.index()] = fit_to(&view.entropy, w, h, "entropy");
    maps[Feature::MixtureEntropy.index()] = extra("mixture_entropy");
    maps[Feature::DepthGradient.index()] =
        (!view.depth.is_empty()).then(|| depth_gradient(&view.depth));
    maps[Feature::PeakRatio.index()] = extra("peak_ratio");
    maps[Feature::BestCost.index()] = extra("best_cost");
    maps[Feature::ImageGradient.index()] =
        fit_to(gray_lowres, w, h, "gray").map(|g| image_gradient(&g));
    maps[Feature::Consistency.index()] = consistency.and_then(|c| fit_to(c, w, h, "consistency"));
    maps[Feature::Confidence.index()] = fit_to(&view.confidence, w, h, "confidence");
    PixelFeatures {
        width: w,
        height: h,
        maps,
    }
}

#[inline]
fn log_depth(d: f32) -> Option<f32> {
    (d.is_finite() && d > 0.0).then(|| d.ln())
}

/// Relative gradient of a depth map: for each pixel `p` with a valid depth (finite, > 0), the
/// largest `|ln d(q) − ln d(p)|` over its 8 neighbours `q` with a valid depth (0 if none);
/// NaN where `d(p)` is invalid. Scale-free, and it marks both sides of a depth edge, which is
/// where nearest upsampling of a coarse map puts wrong depths.
pub fn depth_gradient(depth: &Map2<f32>) -> Map2<f32> {
    let (w, h) = (depth.width(), depth.height());
    let logd: Vec<Option<f32>> = depth.as_slice().iter().map(|&d| log_depth(d)).collect();
    Map2::from_fn(w, h, |c, r| {
        let Some(l0) = logd[r * w + c] else {
            return f32::NAN;
        };
        let mut g = 0.0f32;
        for rr in r.saturating_sub(1)..(r + 2).min(h) {
            for cc in c.saturating_sub(1)..(c + 2).min(w) {
                if let Some(l) = logd[rr * w + cc] {
                    g = g.max((l - l0).abs());
                }
            }
        }
        g
    })
}

/// Gradient magnitude of a gray image by central differences (one-sided at the border):
/// `sqrt(gx² + gy²)` with `gx = (I(c+1) − I(c−1)) / 2`. Non-finite inputs give NaN.
pub fn image_gradient(gray: &Map2<f32>) -> Map2<f32> {
    let (w, h) = (gray.width(), gray.height());
    let g = gray.as_slice();
    let diff = |a: usize, b: usize, span: usize| {
        if span == 0 {
            0.0
        } else {
            (g[a] - g[b]) / span as f32
        }
    };
    Map2::from_fn(w, h, |c, r| {
        let (c0, c1) = (c.saturating_sub(1), (c + 1).min(w - 1));
        let (r0, r1) = (r.saturating_sub(1), (r + 1).min(h - 1));
        let gx = diff(r * w + c1, r * w + c0, c1 - c0);
        let gy = diff(r1 * w + c, r0 * w + c, r1 - r0);
        (gx * gx + gy * gy).sqrt()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_gradient_known_values() {
        // a step from 2 m to 4 m between columns 1 and 2: |ln 4 − ln 2| = ln 2 on both sides
        let d = Map2::from_fn(4, 3, |c, _| if c < 2 { 2.0f32 } else { 4.0 });
        let g = depth_gradient(&d);
        for r in 0..3 {
            assert_eq!(*g.get(0, r), 0.0);
            assert!((g.get(1, r) - std::f32::consts::LN_2).abs() < 1e-6);
            assert!((g.get(2, r) - std::f32::consts::LN_2).abs() < 1e-6);
            assert_eq!(*g.get(3, r), 0.0);
        }
        // scale-free
        let g10 = depth_gradient(&d.map(|v| v * 10.0));
        for (a, b) in g.as_slice().iter().zip(g10.as_slice()) {
            assert!((a - b).abs() < 1e-5);
        }
        // invalid centre → NaN; invalid neighbours are skipped
        let mut d2 = d.clone();
        *d2.get_mut(2, 1) = f32::NAN;
        let g2 = depth_gradient(&d2);
        assert!(g2.get(2, 1).is_nan());
        assert!((g2.get(3, 1) - 0.0).abs() < 1e-7);
    }

    #[test]
    fn image_gradient_of_a_ramp() {
        let img = Map2::from_fn(5, 4, |c, r| 0.1 * c as f32 + 0.2 * r as f32);
        let g = image_gradient(&img);
        let want = (0.1f32 * 0.1 + 0.2 * 0.2).sqrt();
        for v in g.as_slice() {
            assert!((v - want).abs() < 1e-5, "{v} vs {want}");
        }
    }
}
