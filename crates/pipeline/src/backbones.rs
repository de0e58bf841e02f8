//! The backbone as a plug-in: [`make_backbone`] builds one `dyn Backbone` from the options,
//! and [`run_backbone`] runs any of them the same way. A backbone that is not metric
//! (`is_metric()` false: up to scale, in its own frame) is aligned to the calibration here, by
//! one function for all of them (`retrofit_align::align_to_calibration`), and its depth is
//! rescaled to metres along the calibrated camera.

use crate::run::{Loaded, keypoint_pairs};
use crate::{BackboneKind, Mode, PipelineError, Progress, ReconstructOptions};
use retrofit_core::{Backbone, BackboneInput, BackboneView, SparseModel, UncertaintySource};

/// At most this many keypoint correspondences align a prediction to the calibration.
const MAX_ALIGN_KEYPOINTS: usize = 20_000;

/// The backbone that `opts` names, ready to predict.
pub fn make_backbone(opts: &ReconstructOptions) -> Result<Box<dyn Backbone>, PipelineError> {
    Ok(match &opts.backbone {
        BackboneKind::PlaneSweep => {
            let mut ps = opts.plane_sweep.clone();
            let name = if opts.mode == Mode::Dense {
                ps.num_depths = opts.dense_num_depths;
                ps.window = opts.dense_window.unwrap_or(ps.window);
                "plane-sweep (dense, full resolution)"
            } else {
                "plane-sweep"
            };
            Box::new(
                retrofit_backbone::PlaneSweep::named(ps, name)
                    .map_err(|e| PipelineError::Backbone(Box::new(e)))?,
            )
        }
        #[cfg(feature = "onnx")]
        BackboneKind::Onnx { model } => Box::new(
            retrofit_onnx::OnnxBackbone::new(model, opts.onnx.clone())
                .map_err(|e| PipelineError::Backbone(Box::new(e)))?,
        ),
        #[cfg(not(feature = "onnx"))]
        BackboneKind::Onnx { .. } => {
            return Err(PipelineError::InvalidOptions(
                "this build has no ONNX backbone (it was built without the `onnx` feature)".into(),
            ));
        }
        BackboneKind::Oracle { depths } => {
            if depths.0.is_empty() {
                return Err(PipelineError::InvalidOptions(
                    "the oracle backbone needs the scene's GT depth maps, and none were given"
                        .into(),
                ));
            }
            Box::new(retrofit_backbone::OracleBackbone::new(
                depths.as_ref().clone(),
            ))
        }
    })
}

/// Per view the prediction (or why it has none), the backbone's name, the uncertainty's
/// source, and the RMS residual of the Sim(3) alignment where there was one.
pub(crate) type BackboneRun = (
    Vec<Result<BackboneView, String>>,
    String,
    Option<UncertaintySource>,
    Option<f64>,
);

/// What a view that the backbone was not asked for gets instead of a prediction.
pub(crate) const NOT_PREDICTED: &str = "not predicted (a view that this run does not compute)";

/// Runs `backbone` on every view, or (`wanted`) on those a shard needs where the backbone
/// predicts views independently (the others get [`NOT_PREDICTED`]); aligns its prediction to
/// the calibration unless it is metric. A backbone that is not metric always predicts every
/// view: its alignment uses them all.
pub(crate) fn run_backbone(
    backbone: &mut dyn Backbone,
    sparse: &SparseModel,
    views: &[Loaded<'_>],
    inputs: &[BackboneInput],
    wanted: Option<&[bool]>,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<BackboneRun, PipelineError> {
    let stage = match (opts.mode, backbone.is_metric()) {
        (Mode::Dense, _) => "dense sweep",
        (_, true) => "backbone",
        (_, false) => "backbone (up to scale)",
    };
    let wanted = wanted.filter(|w| backbone.is_metric() && w.iter().any(|&x| !x));
    let count = wanted.map_or(inputs.len(), |w| w.iter().filter(|&&x| x).count());
    progress.stage(stage, count as u64);
    let preds = match wanted {
        None => backbone.predict(inputs, &|k| progress.advance(k)),
        Some(w) => backbone
            .predict_some(inputs, w, &|k| progress.advance(k))
            .map(|p| {
                p.into_iter()
                    .map(|p| p.unwrap_or_else(|| Err(NOT_PREDICTED.to_string())))
                    .collect()
            }),
    }
    .map_err(PipelineError::Backbone)?;
    progress.finish();
    if preds.len() != inputs.len() {
        return Err(PipelineError::Backbone(
            format!(
                "{} returned {} predictions for {} views",
                backbone.name(),
                preds.len(),
                inputs.len()
            )
            .into(),
        ));
    }
    let name = backbone.name().to_string();
    let uncertainty = preds
        .iter()
        .find_map(|p| p.as_ref().ok().map(|p| p.uncertainty_source));
    let uncertainty = reported_uncertainty(opts, uncertainty);
    if backbone.is_metric() {
        return Ok((preds, name, uncertainty, None));
    }
    let (preds, rms) = to_calibrated_frame(sparse, views, preds, opts)?;
    Ok((preds, name, uncertainty, Some(rms)))
}

/// The uncertainty source a run reports: the plane sweep's entropy is over its depth
/// hypotheses (also where views failed); another backbone's is the one its views give (`seen`).
pub(crate) fn reported_uncertainty(
    opts: &ReconstructOptions,
    seen: Option<UncertaintySource>,
) -> Option<UncertaintySource> {
    match &opts.backbone {
        BackboneKind::PlaneSweep => Some(UncertaintySource::LogitEntropy {
            channels: if opts.mode == Mode::Dense {
                opts.dense_num_depths
            } else {
                opts.plane_sweep.num_depths
            },
        }),
        _ => seen,
    }
}

/// An up-to-scale prediction in the model's frame, aligned to the calibrated frame by Sim(3) on
/// the camera centres (and the sparse keypoints, which make two views alignable); every depth
/// map is then expressed in metres along the calibrated camera. Returns the RMS residual.
fn to_calibrated_frame(
    sparse: &SparseModel,
    views: &[Loaded<'_>],
    preds: Vec<Result<BackboneView, String>>,
    opts: &ReconstructOptions,
) -> Result<(Vec<Result<BackboneView, String>>, f64), PipelineError> {
    let ok: Vec<(&Loaded<'_>, &BackboneView)> = views
        .iter()
        .zip(&preds)
        .filter_map(|(v, p)| p.as_ref().ok().map(|p| (v, p)))
        .collect();
    let pred_centres: Vec<[f64; 3]> = ok
        .iter()
        .map(|(_, p)| p.cam_from_world.inverse_translation().into())
        .collect();
    let calib_centres: Vec<[f64; 3]> = ok
        .iter()
        .map(|(v, _)| v.image.center_in_world().into())
        .collect();
    let (pred_points, calib_points) = if opts.align_keypoints {
        keypoint_pairs(
            sparse,
            ok.iter().map(|(v, p)| (v.image, *p)),
            MAX_ALIGN_KEYPOINTS,
        )
    } else {
        (Vec::new(), Vec::new())
    };
    let points = (pred_points.len() >= 3).then_some((&pred_points[..], &calib_points[..]));
    let (world_from_model, report) = retrofit_align::align_to_calibration(
        &pred_centres,
        &calib_centres,
        points.map(|p| p.0),
        points.map(|p| p.1),
        &retrofit_align::CalibAlignOptions::default(),
    )
    .map_err(PipelineError::Align)?;
    tracing::info!(
        "aligned the prediction to the calibration on {} camera centres and {} keypoints: scale {:.4}, rms residual {:.4} m",
        pred_centres.len(),
        points.map_or(0, |p| p.0.len()),
        world_from_model.scale,
        report.rms_residual
    );
    let s = world_from_model.scale as f32;
    let preds = preds
        .into_iter()
        .zip(views)
        .map(|(p, v)| {
            p.map(|mut p| {
                p.depth.as_mut_slice().iter_mut().for_each(|d| *d *= s);
                let (w, h) = (p.depth.width() as u32, p.depth.height() as u32);
                p.camera = v.camera.rescaled(w, h);
                p.cam_from_world = v.image.cam_from_world;
                p
            })
        })
        .collect();
    Ok((preds, report.rms_residual))
}
