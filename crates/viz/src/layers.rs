//! The per-view layers of a reconstruction, for the report and the recording: the pipeline's
//! [`ViewMaps`] plus the error against GT depth where the scene has it.

use crate::VizError;
use crate::report::{Cell, Report, ViewRow};
use crate::thumbs;
use retrofit_core::Map2;
use retrofit_io::eth3d::Eth3dScene;
use retrofit_pipeline::{Reconstruction, ViewMaps};

/// Relative depth errors `|d − g| / g` are coloured over this range.
pub const ERROR_RANGE: (f32, f32) = (0.0, 0.05);

/// Longer side of the report's thumbnails, in pixels.
pub const THUMB_SIDE: usize = 220;

/// The relative depth error of every view against its GT depth, and what was left out and why.
#[derive(Debug, Clone, Default)]
pub struct GtErrors {
    /// One entry per view of `maps`: `None` where there is no usable GT depth.
    pub per_view: Vec<Option<Map2<f32>>>,
    /// Why error layers are missing (empty when every view has one).
    pub notes: Vec<String>,
    /// Per view, the reason its error layer is missing (`None` where it exists).
    pub missing: Vec<Option<String>>,
}

/// Reads each view's GT depth (`Eth3dScene::read_gt_depth`) and computes the relative error of
/// the final depth. A view without GT depth, with GT of another size, or with an unreadable GT
/// file gets no error layer and a note; none of these is a failure.
pub fn gt_errors(scene: &Eth3dScene, maps: &[ViewMaps]) -> GtErrors {
    let mut out = GtErrors::default();
    let mut none = 0usize;
    for m in maps {
        let (err, why) = match scene.read_gt_depth(&m.image) {
            Ok(Some(gt)) if gt.width() == m.depth.width() && gt.height() == m.depth.height() => (
                Some(retrofit_pipeline::stats::relative_error(&m.depth, &gt)),
                None,
            ),
            Ok(Some(gt)) => (
                None,
                Some(format!(
                    "{}: GT depth is {}×{}, the depth map {}×{}: no error layer",
                    m.name,
                    gt.width(),
                    gt.height(),
                    m.depth.width(),
                    m.depth.height()
                )),
            ),
            Ok(None) => {
                none += 1;
                (None, Some("no GT depth".to_string()))
            }
            Err(e) => (None, Some(format!("{e}: no error layer"))),
        };
        if let Some(w) = &why
            && w != "no GT depth"
        {
            tracing::warn!("{w}");
            out.notes.push(w.clone());
        }
        out.per_view.push(err);
        out.missing.push(why);
    }
    if none > 0 {
        let msg = if none == maps.len() {
            "The scene has no GT depth: the error layers are left out.".to_string()
        } else {
            format!(
                "{none} of {} views have no GT depth: their error layers are left out.",
                maps.len()
            )
        };
        out.notes.insert(0, msg);
    }
    out
}

/// The thumbnail grid's columns.
pub fn thumb_columns() -> Vec<String> {
    [
        "image",
        "coarse depth",
        "entropy",
        "selection",
        "final depth",
        "error vs GT",
    ]
    .map(String::from)
    .to_vec()
}

/// One view's thumbnails (each at most `side` pixels on its longer side), in the order of
/// [`thumb_columns`]. Depth maps share the final depth's colour range.
pub fn view_row(
    m: &ViewMaps,
    error: Option<&Map2<f32>>,
    missing_error: Option<&str>,
    side: usize,
) -> Result<ViewRow, VizError> {
    let range = thumbs::depth_range(&m.depth).unwrap_or((0.0, 1.0));
    let depth_ok = |v: f32| v.is_finite() && v > 0.0;
    let png = |rgb: Map2<[u8; 3]>| thumbs::png_rgb(&rgb).map(Cell::Png);
    let scalar = |map: &Map2<f32>, r: (f32, f32), valid: &dyn Fn(f32) -> bool| {
        png(thumbs::colour(&thumbs::shrink(map, side), r, valid))
    };
    let cells = vec![
        png(thumbs::shrink(&m.rgb, side))?,
        scalar(&m.coarse_depth, range, &depth_ok)?,
        scalar(&m.entropy, (0.0, 1.0), &f32::is_finite)?,
        match &m.selected {
            Some(s) => png(thumbs::mask(&thumbs::shrink(s, side)))?,
            None => Cell::Missing("no selection (not sparse mode)".into()),
        },
        scalar(&m.depth, range, &depth_ok)?,
        match error {
            Some(e) => scalar(e, ERROR_RANGE, &f32::is_finite)?,
            None => Cell::Missing(missing_error.unwrap_or("no GT depth").to_string()),
        },
    ];
    Ok(ViewRow {
        name: m.name.clone(),
        cells,
    })
}

/// The report of a reconstruction: summary, timings, the notes of `errors`, and a thumbnail row
/// per view (when the run kept its maps).
pub fn reconstruction_report(
    title: &str,
    rec: &Reconstruction,
    errors: &GtErrors,
) -> Result<Report, VizError> {
    let used: Vec<_> = rec.views.iter().filter(|v| v.skipped.is_none()).collect();
    let mut sizes: Vec<String> = used
        .iter()
        .map(|v| format!("{}×{}", v.width, v.height))
        .collect();
    sizes.dedup();
    let selected: usize = used.iter().map(|v| v.selected_pixels).sum();
    let mut summary = vec![
        ("backbone".to_string(), rec.backbone.clone()),
        (
            "views".to_string(),
            format!(
                "{} used, {} skipped",
                used.len(),
                rec.views.len() - used.len()
            ),
        ),
        ("resolution".to_string(), sizes.join(", ")),
        ("points".to_string(), rec.cloud.positions.len().to_string()),
        (
            "selected".to_string(),
            format!(
                "{:.2} % of pixels ({selected} pixels)",
                100.0 * rec.selected_fraction
            ),
        ),
    ];
    if let Some(r) = rec.sim3_residual_rms {
        summary.push((
            "Sim(3) residual".to_string(),
            format!("{r:.4} m (RMS, camera centres)"),
        ));
    }
    for v in rec.views.iter().filter(|v| v.skipped.is_some()) {
        summary.push((
            format!("skipped {}", v.name),
            v.skipped.clone().unwrap_or_default(),
        ));
    }
    let t = &rec.times;
    let timings = vec![
        ("load".to_string(), t.load_s),
        ("backbone".to_string(), t.backbone_s),
        ("select".to_string(), t.select_s),
        ("refine".to_string(), t.refine_s),
        ("gate".to_string(), t.gate_s),
        ("fuse".to_string(), t.fuse_s),
        ("total".to_string(), t.total_s),
    ];
    let mut views = Vec::with_capacity(rec.maps.len());
    for (i, m) in rec.maps.iter().enumerate() {
        let err = errors.per_view.get(i).and_then(Option::as_ref);
        let why = errors.missing.get(i).and_then(Option::as_deref);
        views.push(view_row(m, err, why, THUMB_SIDE)?);
    }
    Ok(Report {
        title: title.to_string(),
        summary,
        timings,
        curves: Vec::new(),
        notes: errors.notes.clone(),
        thumb_columns: thumb_columns(),
        views,
    })
}
