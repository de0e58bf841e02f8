//! The oracle backbone: it "predicts" the scene's GT depth (a synthetic scene has exact GT
//! depth maps). It is metric and needs no image, so it isolates what the stages after the
//! backbone do: with `--backbone oracle` an ablation measures selection, refinement and fusion
//! on perfect coarse geometry. It also proves that a backbone is a plug-in: the pipeline knows
//! it only as `dyn Backbone`.

use retrofit_core::{
    Backbone, BackboneInput, BackboneView, Done, Map2, Partial, Predictions, UncertaintySource,
    Vec2, ViewPrediction, predict_each,
};
use std::collections::HashMap;

/// Each view's GT depth along the optical axis (metres, NaN or 0 where there is none), at the
/// view's calibrated resolution, keyed by the view's name. Filled by the caller (the CLI reads
/// the scene's `ground_truth_depth/`); the backbone does no I/O.
#[derive(Clone, Default)]
pub struct GtDepths(pub HashMap<String, Map2<f32>>);

impl std::fmt::Debug for GtDepths {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GtDepths({} views)", self.0.len())
    }
}

/// The GT depth of every view at the backbone's resolution (nearest GT pixel to each pixel
/// centre), unprojected with the calibrated camera; confidence 1 and entropy 0 where the GT
/// is valid, NaN depth and confidence 0 elsewhere.
#[derive(Debug, Clone)]
pub struct OracleBackbone {
    depths: GtDepths,
}

impl OracleBackbone {
    pub fn new(depths: GtDepths) -> Self {
        Self { depths }
    }

    fn predict_view(&self, v: &BackboneInput) -> ViewPrediction {
        let gt = self
            .depths
            .0
            .get(&v.name)
            .ok_or("the scene has no GT depth map for it")?;
        let camera = v.camera.clone().ok_or("it has no calibrated camera")?;
        let cam_from_world = v.cam_from_world.ok_or("it has no calibrated pose")?;
        let (w, h) = (v.rgb.width(), v.rgb.height());
        let (gw, gh) = (gt.width(), gt.height());
        if gw == 0 || gh == 0 {
            return Err("its GT depth map is empty".into());
        }
        let world_from_cam = cam_from_world.inverse();
        let mut depth = Map2::filled(w, h, f32::NAN);
        let mut points = Map2::filled(w, h, [f32::NAN; 3]);
        let mut confidence = Map2::filled(w, h, 0.0f32);
        for y in 0..h {
            // the GT pixel whose area holds this pixel's centre
            let gy = (((y as f64 + 0.5) * gh as f64 / h as f64) as usize).min(gh - 1);
            for x in 0..w {
                let gx = (((x as f64 + 0.5) * gw as f64 / w as f64) as usize).min(gw - 1);
                let z = *gt.get(gx, gy);
                if !(z.is_finite() && z > 0.0) {
                    continue;
                }
                let p_in_cam =
                    camera.unproject(&Vec2::new(x as f64 + 0.5, y as f64 + 0.5), f64::from(z));
                let p_in_world = world_from_cam.transform_point(&p_in_cam);
                *depth.get_mut(x, y) = z;
                *points.get_mut(x, y) = [
                    p_in_world.x as f32,
                    p_in_world.y as f32,
                    p_in_world.z as f32,
                ];
                *confidence.get_mut(x, y) = 1.0;
            }
        }
        Ok(BackboneView {
            index: v.index,
            depth,
            points,
            confidence,
            entropy: Map2::filled(w, h, 0.0),
            uncertainty_source: UncertaintySource::Confidence,
            camera,
            cam_from_world,
            extras: Vec::new(),
        })
    }
}

impl Backbone for OracleBackbone {
    fn name(&self) -> &str {
        "oracle (GT depth)"
    }

    fn is_metric(&self) -> bool {
        true
    }

    fn predict(&mut self, views: &[BackboneInput], done: &Done) -> Predictions {
        let every = vec![true; views.len()];
        Ok(self
            .predict_some(views, &every, done)?
            .into_iter()
            .flatten()
            .collect())
    }

    /// Each view is its own GT: only the wanted ones are read.
    fn predict_some(&mut self, views: &[BackboneInput], wanted: &[bool], done: &Done) -> Partial {
        if self.depths.0.is_empty() {
            return Err("the oracle backbone was given no GT depth maps".into());
        }
        Ok(predict_each(views.len(), Some(wanted), done, |i| {
            self.predict_view(&views[i])
        }))
    }
}
