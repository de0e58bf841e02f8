//! Training data for the learned selector and the fusion gate (`retrofit train-gate`): the
//! pipeline's own features and refinements on scenes with GT depth, labelled with the GT.

use crate::run::refine_view;
use crate::{PipelineError, ReconstructOptions};
use retrofit_core::Map2;
use retrofit_core::ViewSource;
use retrofit_select::{GateSample, SelectorSample};

/// Samples gathered from one or more scenes.
#[derive(Debug, Clone, Default)]
pub struct TrainingSamples {
    pub selector: Vec<SelectorSample>,
    pub gate: Vec<GateSample>,
}

/// A deterministic hash in [0, 1) of `(seed, a, b)` (SplitMix64), for seeded subsampling.
fn unit_hash(seed: u64, a: u64, b: u64) -> f64 {
    let mut z =
        seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// Collect samples from `scene`, whose GT depth maps `gt` are given in `scene.views()` order at
/// the images' resolution. `per_view` bounds the selector samples drawn from each view (a
/// seeded subsample of its pixels); every refined pixel with GT becomes a gate sample.
pub fn collect_training_samples(
    scene: &dyn ViewSource,
    gt: &[Map2<f32>],
    opts: &ReconstructOptions,
    per_view: usize,
    seed: u64,
) -> Result<TrainingSamples, PipelineError> {
    opts.validate()?;
    let images = scene.views();
    if images.len() != gt.len() {
        return Err(PipelineError::InvalidOptions(format!(
            "{} GT depth maps for {} views",
            gt.len(),
            images.len()
        )));
    }
    let mut o = opts.clone();
    o.mode = crate::Mode::Sparse;
    let prepared = crate::run::prepare(scene, &o, &crate::NoProgress)?;
    if prepared.len() != images.len() {
        return Err(PipelineError::NoUsableView(format!(
            "{} of {} views failed to load",
            images.len() - prepared.len(),
            images.len()
        )));
    }
    let views = &prepared.views;
    let sources = &prepared.sources;
    let selector = opts
        .selector_with(opts.select.clone())
        .map_err(PipelineError::Select)?;
    let mut out = TrainingSamples::default();
    for (i, v) in views.iter().enumerate() {
        let bv = prepared
            .prediction(i)?
            .map_err(|e| PipelineError::NoUsableView(format!("{}: {e}", v.image.name)))?;
        let bv = bv.as_ref();
        let (w, h) = (v.camera.width as usize, v.camera.height as usize);
        let gt_v = &gt[i];
        gt_v.check_size(w, h).map_err(|e| {
            PipelineError::InvalidOptions(format!("GT depth of {}: {e}", v.image.name))
        })?;
        let (wl, hl) = (bv.depth.width(), bv.depth.height());
        let features = prepared
            .features(i)?
            .ok_or(PipelineError::Internal("a prepared view without features"))?;
        let coarse_full = bv.depth.resize_nearest(w, h);

        // Selector samples: a seeded subsample of the full-resolution pixels with GT.
        let p_keep = (per_view as f64 / (w * h) as f64).min(1.0);
        for r in 0..h {
            let rl = (((r as f64 + 0.5) * hl as f64 / h as f64) as usize).min(hl - 1);
            for c in 0..w {
                if unit_hash(seed, i as u64, (r * w + c) as u64) >= p_keep {
                    continue;
                }
                let g = *gt_v.get(c, r);
                if !(g.is_finite() && g > 0.0) {
                    continue;
                }
                let cl = (((c as f64 + 0.5) * wl as f64 / w as f64) as usize).min(wl - 1);
                let d = *coarse_full.get(c, r);
                let err = if d.is_finite() && d > 0.0 {
                    (d - g).abs() / g
                } else {
                    f32::INFINITY
                };
                out.selector.push(SelectorSample {
                    features: features.at(cl, rl),
                    coarse_rel_error: err.min(10.0),
                });
            }
        }

        // Gate samples: the pixels the configured selector picks, refined.
        let score = selector.score(&features).resize_nearest(w, h);
        let selected = selector.select(&score);
        if selected.is_empty() || sources[i].is_empty() {
            continue;
        }
        let refined = refine_view(&prepared, i, &sources[i], bv, &selected, opts)?;
        let entropy_full = bv.entropy.resize_nearest(w, h);
        for (k, &(c, r)) in selected.iter().enumerate() {
            let (c, r) = (c as usize, r as usize);
            let g = *gt_v.get(c, r);
            let (yc, yr) = (*coarse_full.get(c, r), refined.depth[k]);
            if !(g.is_finite()
                && g > 0.0
                && yc.is_finite()
                && yc > 0.0
                && yr.is_finite()
                && yr > 0.0)
            {
                continue;
            }
            out.gate.push(GateSample {
                coarse: yc,
                refined: yr,
                h_coarse: *entropy_full.get(c, r),
                h_refined: refined.entropy[k],
                gt: g,
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::unit_hash;

    #[test]
    fn unit_hash_is_uniform_enough_and_seeded() {
        let n = 100_000u64;
        let mean: f64 = (0..n).map(|i| unit_hash(7, 0, i)).sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        assert_ne!(unit_hash(1, 0, 5), unit_hash(2, 0, 5));
        assert_eq!(unit_hash(1, 0, 5), unit_hash(1, 0, 5));
    }
}
