use crate::{Mode, PipelineError, Progress, ReconstructOptions};
use rayon::prelude::*;
use retrofit_core::{
    BackboneInput, BackboneView, Camera, Image, Map2, SparseModel, UncertaintySource,
};
use retrofit_fuse::{FuseView, FusedCloud};
use retrofit_io::eth3d::Eth3dScene;
use std::time::Instant;

/// Wall-clock seconds per stage.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StageTimes {
    pub load_s: f64,
    pub backbone_s: f64,
    pub select_s: f64,
    pub refine_s: f64,
    pub gate_s: f64,
    pub fuse_s: f64,
    pub total_s: f64,
}

/// What happened to one view.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ViewReport {
    pub name: String,
    /// Why the view was skipped, if it was.
    pub skipped: Option<String>,
    pub width: u32,
    pub height: u32,
    pub selected_pixels: usize,
    pub selected_fraction: f64,
    pub source_views: Vec<String>,
}

/// Per-view maps, kept when `keep_maps` is set.
#[derive(Debug, Clone)]
pub struct ViewMaps {
    pub name: String,
    pub image: Image,
    /// Output-resolution camera.
    pub camera: Camera,
    pub rgb: Map2<[u8; 3]>,
    pub coarse_depth: Map2<f32>,
    pub entropy: Map2<f32>,
    /// Selector score at backbone resolution (empty for coarse/dense).
    pub score: Option<Map2<f32>>,
    /// Selected pixels at output resolution.
    pub selected: Option<Map2<bool>>,
    /// Refined depth at the selected pixels (NaN elsewhere).
    pub refined: Option<Map2<f32>>,
    /// The final depth map that is fused (output resolution; backbone resolution in coarse mode).
    pub depth: Map2<f32>,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct Reconstruction {
    pub cloud: FusedCloud,
    pub views: Vec<ViewReport>,
    pub maps: Vec<ViewMaps>,
    pub times: StageTimes,
    pub backbone: String,
    pub uncertainty: Option<UncertaintySource>,
    /// Selected pixels over all used views' pixels.
    pub selected_fraction: f64,
    pub sim3_residual_rms: Option<f64>,
}

/// One loaded view.
pub(crate) struct Loaded<'a> {
    pub(crate) image: &'a Image,
    /// Output-resolution camera and RGB.
    pub(crate) camera: Camera,
    pub(crate) rgb: Map2<[u8; 3]>,
    pub(crate) gray: Map2<f32>,
    pub(crate) depth_range: Option<(f64, f64)>,
}

/// Per-view working state once the backbone has run.
struct Work {
    depth: Map2<f32>,
    confidence: Map2<f32>,
    camera: Camera,
    colors_low: Option<Map2<[u8; 3]>>,
}

fn rgb_to_f32(rgb: &Map2<[u8; 3]>) -> Map2<[f32; 3]> {
    rgb.map(|p| {
        [
            f32::from(p[0]) / 255.0,
            f32::from(p[1]) / 255.0,
            f32::from(p[2]) / 255.0,
        ]
    })
}

/// Area-resample an RGB image channel by channel.
fn resize_rgb(rgb: &Map2<[u8; 3]>, w: usize, h: usize) -> Map2<[u8; 3]> {
    if rgb.width() == w && rgb.height() == h {
        return rgb.clone();
    }
    let chans: Vec<Map2<f32>> = (0..3)
        .map(|c| retrofit_stereo::resize_area(&rgb.map(|p| f32::from(p[c])), w, h))
        .collect();
    Map2::from_fn(w, h, |x, y| {
        let v = |c: usize| chans[c].get(x, y).round().clamp(0.0, 255.0) as u8;
        [v(0), v(1), v(2)]
    })
}

/// The scene loaded and the backbone run once: everything the later stages need. Build it with
/// [`prepare`], then run the rest of the pipeline with [`finish`] as many times as wanted (the
/// benchmark harness evaluates many selector / fusion variants on one backbone pass).
pub struct Prepared<'s> {
    pub(crate) views: Vec<Loaded<'s>>,
    /// Reports of the views that failed to load.
    pub(crate) skipped: Vec<ViewReport>,
    pub(crate) sources: Vec<Vec<usize>>,
    pub(crate) predictions: Vec<Result<BackboneView, String>>,
    /// Whether the backbone ran at full resolution (dense mode).
    pub(crate) full_resolution: bool,
    pub(crate) backbone_name: String,
    pub(crate) uncertainty: Option<UncertaintySource>,
    pub(crate) sim3_rms: Option<f64>,
    pub(crate) load_s: f64,
    pub(crate) backbone_s: f64,
}

impl std::fmt::Debug for Prepared<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Prepared")
            .field("views", &self.views.len())
            .field("skipped", &self.skipped.len())
            .field("full_resolution", &self.full_resolution)
            .field("backbone", &self.backbone_name)
            .finish_non_exhaustive()
    }
}

impl Prepared<'_> {
    /// The number of loaded views.
    pub fn len(&self) -> usize {
        self.views.len()
    }
    pub fn is_empty(&self) -> bool {
        self.views.is_empty()
    }
    /// The image of loaded view `i`.
    pub fn image(&self, i: usize) -> &Image {
        self.views[i].image
    }
    /// Output-resolution camera of loaded view `i`.
    pub fn camera(&self, i: usize) -> &Camera {
        &self.views[i].camera
    }
    /// The backbone's prediction for view `i` (or why it failed).
    pub fn prediction(&self, i: usize) -> Result<&BackboneView, &str> {
        self.predictions[i].as_ref().map_err(String::as_str)
    }
    /// Source views of view `i` (indices of loaded views).
    pub fn sources(&self, i: usize) -> &[usize] {
        &self.sources[i]
    }
    /// Seconds spent loading and in the backbone.
    pub fn times(&self) -> (f64, f64) {
        (self.load_s, self.backbone_s)
    }

    /// The selector features of view `i` at backbone resolution: the backbone's maps, the
    /// image gradient and the cross-view consistency with its source views' predictions.
    pub fn features(&self, i: usize) -> Option<retrofit_select::PixelFeatures> {
        let bv = self.predictions[i].as_ref().ok()?;
        let v = &self.views[i];
        let gray_low = retrofit_stereo::resize_area(&v.gray, bv.depth.width(), bv.depth.height());
        let nbs: Vec<&BackboneView> = self.sources[i]
            .iter()
            .filter_map(|&j| self.predictions[j].as_ref().ok())
            .collect();
        let consistency =
            (!nbs.is_empty()).then(|| retrofit_select::cross_view_consistency(bv, &nbs));
        Some(retrofit_select::compute_features(
            bv,
            &gray_low,
            consistency.as_ref(),
        ))
    }

    /// Refine **every** pixel of every view (for benchmarks): because a pixel's refinement does
    /// not depend on the rest of the selection, [`finish`] with this cache gives exactly the
    /// result of refining the selected pixels, for any selection.
    pub fn refine_all(
        &self,
        opts: &ReconstructOptions,
        progress: &dyn Progress,
    ) -> Result<RefineCache, PipelineError> {
        progress.stage("refine every pixel", self.views.len() as u64);
        let mut per_view = Vec::with_capacity(self.views.len());
        for (i, v) in self.views.iter().enumerate() {
            let out = match &self.predictions[i] {
                Ok(bv) if !self.sources[i].is_empty() => {
                    let (w, h) = (v.camera.width, v.camera.height);
                    let all: Vec<(u32, u32)> =
                        (0..h).flat_map(|r| (0..w).map(move |c| (c, r))).collect();
                    Some(refine_view(
                        &self.views,
                        i,
                        &self.sources[i],
                        bv,
                        &all,
                        opts,
                    )?)
                }
                _ => None,
            };
            per_view.push(out);
            progress.advance(1);
        }
        progress.finish();
        Ok(RefineCache { per_view })
    }
}

/// Every pixel refined, per view, row-major (see [`Prepared::refine_all`]).
#[derive(Debug, Clone)]
pub struct RefineCache {
    pub per_view: Vec<Option<retrofit_refine::RefineOutput>>,
}

/// Run the pipeline on a scene: [`prepare`] then [`finish`].
pub fn reconstruct(
    scene: &Eth3dScene,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<Reconstruction, PipelineError> {
    let t_total = Instant::now();
    let prepared = prepare(scene, opts, progress)?;
    let mut rec = finish(&prepared, opts, progress, None)?;
    rec.times.total_s = t_total.elapsed().as_secs_f64();
    Ok(rec)
}

/// Load the scene and run the backbone for every view: at low resolution, or at full
/// resolution for `Mode::Dense`.
pub fn prepare<'s>(
    scene: &'s Eth3dScene,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<Prepared<'s>, PipelineError> {
    opts.validate()?;
    let model = &scene.model;
    let images = scene.views();
    if images.is_empty() {
        return Err(PipelineError::NoUsableView(
            "the scene has no images".into(),
        ));
    }

    // 1. Load.
    let t = Instant::now();
    let loaded = load_views(scene, &images, opts, progress);
    let mut views: Vec<Loaded<'_>> = Vec::new();
    let mut skipped = Vec::new();
    for (image, r) in images.iter().zip(loaded) {
        match r {
            Ok(v) => views.push(v),
            Err(why) => {
                tracing::warn!("view {}: {why}; skipped", image.name);
                skipped.push(skipped_report(image, why));
            }
        }
    }
    if views.is_empty() {
        return Err(PipelineError::NoUsableView(
            "every view failed to load".into(),
        ));
    }
    if views.iter().all(|v| v.depth_range.is_none()) {
        return Err(PipelineError::NoDepthRange);
    }
    let load_s = t.elapsed().as_secs_f64();

    let sources = source_indices(model, &views, opts.num_sources);

    // 2. Backbone (or the dense sweep) for every view.
    let t = Instant::now();
    let full_resolution = opts.mode == Mode::Dense;
    let inputs: Vec<BackboneInput> = views
        .iter()
        .enumerate()
        .map(|(i, v)| backbone_input(i, v, &sources[i], opts, full_resolution))
        .collect();
    let mut backbone = crate::make_backbone(opts)?;
    let (predictions, backbone_name, uncertainty, sim3_rms) =
        crate::backbones::run_backbone(backbone.as_mut(), model, &views, &inputs, opts, progress)?;
    Ok(Prepared {
        views,
        skipped,
        sources,
        predictions,
        full_resolution,
        backbone_name,
        uncertainty,
        sim3_rms,
        load_s,
        backbone_s: t.elapsed().as_secs_f64(),
    })
}

/// Errors of a [`ViewSink`] or a [`MapSource`]: the caller's storage (a depth folder).
pub type StoreError = Box<dyn std::error::Error + Send + Sync>;

/// Receives each view's final maps as soon as the view is done (`reconstruct --depth-dir`
/// writes them into the depth folder), and says which views are computed at all.
pub trait ViewSink {
    /// Whether view `name` is computed (views done earlier, or another shard's, are not).
    fn wants(&self, name: &str) -> bool;
    /// View `name`'s final depth and confidence: the maps that fusion uses.
    fn done(
        &mut self,
        name: &str,
        depth: &Map2<f32>,
        confidence: &Map2<f32>,
    ) -> Result<(), StoreError>;
    /// View `name` produced no depth map, for the reason `why`.
    fn failed(&mut self, name: &str, why: &str) -> Result<(), StoreError>;
}

/// A view's stored depth and confidence maps.
pub type StoredMaps = (Map2<f32>, Map2<f32>);

/// Gives views' final maps back for fusion ([`fuse_stored`]).
pub trait MapSource {
    /// View `name`'s depth and confidence; `Ok(None)` when the view has none (its per-view
    /// stage failed, or the caller leaves it out).
    fn maps(&self, name: &str) -> Result<Option<StoredMaps>, StoreError>;
}

/// One view's result of the per-view stage.
struct ViewOut {
    work: Work,
    /// Size of the fused depth map.
    width: u32,
    height: u32,
    selected: usize,
    maps: Option<ViewMaps>,
}

/// The per-view stage's results, in the order of the loaded views.
struct PerView {
    /// `None` for views without a depth map, and for every view when a sink took them.
    works: Vec<Option<Work>>,
    maps: Vec<ViewMaps>,
    reports: Vec<ViewReport>,
    selected: usize,
    pixels: usize,
    times: StageTimes,
}

/// Selection, refinement, gating (sparse mode) and fusion on a [`Prepared`] scene. `opts.mode`
/// must match how it was prepared (dense needs a full-resolution preparation, coarse and sparse
/// a low-resolution one). With `cache`, refinements are looked up instead of computed (bit-
/// identical; the refine time is then the lookup's).
pub fn finish(
    prepared: &Prepared<'_>,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
    cache: Option<&RefineCache>,
) -> Result<Reconstruction, PipelineError> {
    let t_total = Instant::now();
    let pv = per_view_stage(prepared, opts, progress, cache, None)?;
    let t = Instant::now();
    let views = &prepared.views;
    let why_none = || {
        pv.reports
            .iter()
            .chain(&prepared.skipped)
            .filter_map(|r| r.skipped.as_ref().map(|w| format!("{}: {w}", r.name)))
            .collect::<Vec<_>>()
            .join("; ")
    };
    let cloud = fuse_works(
        views,
        &prepared.sources,
        &pv.works,
        why_none,
        opts,
        progress,
    )?;
    let mut rec = into_reconstruction(prepared, pv, cloud);
    rec.times.fuse_s = t.elapsed().as_secs_f64();
    rec.times.total_s = prepared.load_s + prepared.backbone_s + t_total.elapsed().as_secs_f64();
    Ok(rec)
}

/// The per-view stage of [`finish`] with every view's final maps handed to `sink` as soon as
/// the view is done (and then dropped), computing only the views the sink wants; no fusion
/// (the cloud is empty: fuse the stored maps with [`fuse_stored`]). The reports list the
/// computed views only.
pub fn finish_to_sink(
    prepared: &Prepared<'_>,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
    sink: &mut dyn ViewSink,
) -> Result<Reconstruction, PipelineError> {
    let t_total = Instant::now();
    let pv = per_view_stage(prepared, opts, progress, None, Some(sink))?;
    let mut rec = into_reconstruction(prepared, pv, FusedCloud::default());
    rec.times.total_s = prepared.load_s + prepared.backbone_s + t_total.elapsed().as_secs_f64();
    Ok(rec)
}

fn into_reconstruction(prepared: &Prepared<'_>, pv: PerView, cloud: FusedCloud) -> Reconstruction {
    let mut all_reports = pv.reports;
    all_reports.extend(prepared.skipped.iter().cloned());
    Reconstruction {
        cloud,
        views: all_reports,
        maps: pv.maps,
        times: pv.times,
        backbone: prepared.backbone_name.clone(),
        uncertainty: prepared.uncertainty,
        selected_fraction: if pv.pixels > 0 {
            pv.selected as f64 / pv.pixels as f64
        } else {
            0.0
        },
        sim3_residual_rms: prepared.sim3_rms,
    }
}

fn per_view_stage(
    prepared: &Prepared<'_>,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
    cache: Option<&RefineCache>,
    mut sink: Option<&mut dyn ViewSink>,
) -> Result<PerView, PipelineError> {
    opts.validate()?;
    if prepared.full_resolution != (opts.mode == Mode::Dense) {
        return Err(PipelineError::InvalidOptions(format!(
            "mode {} on a scene prepared for {}",
            opts.mode,
            if prepared.full_resolution {
                "the dense (full-resolution) sweep"
            } else {
                "the low-resolution backbone"
            }
        )));
    }
    let views = &prepared.views;
    let sources = &prepared.sources;
    let mut pv = PerView {
        works: Vec::with_capacity(views.len()),
        maps: Vec::new(),
        reports: Vec::new(),
        selected: 0,
        pixels: 0,
        times: StageTimes {
            load_s: prepared.load_s,
            backbone_s: prepared.backbone_s,
            ..StageTimes::default()
        },
    };
    let sparse = match opts.mode {
        Mode::Sparse => Some(SparseStage {
            selector: opts
                .selector_with(opts.select.clone())
                .map_err(PipelineError::Select)?,
            gate: opts
                .gate
                .clone()
                .unwrap_or_else(retrofit_select::Gate::default_weights),
        }),
        _ => None,
    };
    if opts.mode == Mode::Sparse {
        progress.stage("refine", views.len() as u64);
    }
    for (i, (v, pred)) in views.iter().zip(&prepared.predictions).enumerate() {
        let name = &v.image.name;
        if sink.as_ref().is_some_and(|s| !s.wants(name)) {
            pv.works.push(None);
            if opts.mode == Mode::Sparse {
                progress.advance(1);
            }
            continue;
        }
        let report = |skipped: Option<String>, sel: usize, w: u32, h: u32| ViewReport {
            name: name.clone(),
            skipped,
            width: w,
            height: h,
            selected_pixels: sel,
            selected_fraction: sel as f64 / (f64::from(w) * f64::from(h)).max(1.0),
            source_views: sources[i]
                .iter()
                .map(|&j| views[j].image.name.clone())
                .collect(),
        };
        let bv = match pred {
            Ok(bv) => bv,
            Err(why) => {
                tracing::warn!("view {name}: {why}; skipped");
                if let Some(s) = sink.as_mut() {
                    s.failed(name, why).map_err(|source| PipelineError::Store {
                        view: name.clone(),
                        source,
                    })?;
                }
                pv.reports.push(report(
                    Some(why.clone()),
                    0,
                    v.camera.width,
                    v.camera.height,
                ));
                pv.works.push(None);
                continue;
            }
        };
        let out = match (opts.mode, &sparse) {
            (Mode::Coarse, _) => coarse_view(v, bv, opts.keep_maps),
            (Mode::Dense, _) => dense_view(v, bv, opts.keep_maps),
            (Mode::Sparse, Some(stage)) => {
                let out = stage.view(prepared, i, bv, opts, cache, &mut pv.times)?;
                progress.advance(1);
                out
            }
            (Mode::Sparse, None) => {
                return Err(PipelineError::Internal("sparse mode without a selector"));
            }
        };
        if opts.mode == Mode::Sparse {
            pv.selected += out.selected;
            pv.pixels += out.width as usize * out.height as usize;
        }
        pv.reports
            .push(report(None, out.selected, out.width, out.height));
        pv.maps.extend(out.maps);
        match sink.as_mut() {
            Some(s) => {
                s.done(name, &out.work.depth, &out.work.confidence)
                    .map_err(|source| PipelineError::Store {
                        view: name.clone(),
                        source,
                    })?;
                pv.works.push(None);
            }
            None => pv.works.push(Some(out.work)),
        }
    }
    if opts.mode == Mode::Sparse {
        progress.finish();
    }
    Ok(pv)
}

/// Coarse mode: the backbone's maps, fused at the backbone's resolution.
fn coarse_view(v: &Loaded<'_>, bv: &BackboneView, keep_maps: bool) -> ViewOut {
    let (w, h) = (bv.depth.width(), bv.depth.height());
    ViewOut {
        work: Work {
            depth: bv.depth.clone(),
            confidence: bv.confidence.clone(),
            camera: bv.camera.clone(),
            colors_low: Some(resize_rgb(&v.rgb, w, h)),
        },
        width: w as u32,
        height: h as u32,
        selected: 0,
        maps: keep_maps.then(|| view_maps(v, bv, None, None, None, bv.depth.clone())),
    }
}

/// Dense mode: the full-resolution sweep's maps as they are.
fn dense_view(v: &Loaded<'_>, bv: &BackboneView, keep_maps: bool) -> ViewOut {
    ViewOut {
        work: Work {
            depth: bv.depth.clone(),
            confidence: bv.confidence.clone(),
            camera: bv.camera.clone(),
            colors_low: None,
        },
        width: v.camera.width,
        height: v.camera.height,
        selected: 0,
        maps: keep_maps.then(|| view_maps(v, bv, None, None, None, bv.depth.clone())),
    }
}

/// Sparse mode's selector and gate.
struct SparseStage {
    selector: retrofit_select::Selector,
    gate: retrofit_select::Gate,
}

impl SparseStage {
    /// Sparse mode: select the uncertain pixels, refine them at full resolution and gate the
    /// coarse and refined depths.
    fn view(
        &self,
        prepared: &Prepared<'_>,
        i: usize,
        bv: &BackboneView,
        opts: &ReconstructOptions,
        cache: Option<&RefineCache>,
        times: &mut StageTimes,
    ) -> Result<ViewOut, PipelineError> {
        let v = &prepared.views[i];
        let sources = &prepared.sources[i];
        let (w, h) = (v.camera.width as usize, v.camera.height as usize);
        let t = Instant::now();
        let features = prepared
            .features(i)
            .ok_or(PipelineError::Internal("a prepared view without features"))?;
        let score_low = self.selector.score(&features);
        let score_full = score_low.resize_nearest(w, h);
        let selected = self.selector.select(&score_full);
        times.select_s += t.elapsed().as_secs_f64();

        let t = Instant::now();
        let coarse_full = bv.depth.resize_nearest(w, h);
        let entropy_full = bv.entropy.resize_nearest(w, h);
        let mut confidence = bv.confidence.resize_nearest(w, h);
        let mut depth = match opts.coarse_smooth_tolerance {
            Some(tol) => crate::upsample_depth_smooth(&bv.depth, w, h, tol),
            None => coarse_full.clone(),
        };
        let mut refined_map = opts.keep_maps.then(|| Map2::filled(w, h, f32::NAN));
        let mut selected_map = opts.keep_maps.then(|| Map2::filled(w, h, false));
        if let Some(popts) = &opts.polish
            && !sources.is_empty()
        {
            polish_view(prepared, i, bv, &selected, &mut depth, popts, opts)?;
        }
        if !selected.is_empty() && !sources.is_empty() {
            let out = match cache
                .and_then(|c| c.per_view.get(i))
                .and_then(|o| o.as_ref())
            {
                Some(all) => lookup(all, w, &selected),
                None => refine_view(&prepared.views, i, sources, bv, &selected, opts)?,
            };
            times.refine_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            for (k, &(c, r)) in selected.iter().enumerate() {
                let (c, r) = (c as usize, r as usize);
                let yc = *coarse_full.get(c, r);
                let yr = out.depth[k];
                // the gate keeps the coarse depth where the refined one is invalid, and takes
                // the refined one where the coarse one is
                *depth.get_mut(c, r) =
                    self.gate
                        .fuse(opts.fusion, yc, yr, *entropy_full.get(c, r), out.entropy[k]);
                if yr.is_finite() {
                    *confidence.get_mut(c, r) = out.confidence[k];
                }
                if let Some(m) = refined_map.as_mut() {
                    *m.get_mut(c, r) = yr;
                }
                if let Some(m) = selected_map.as_mut() {
                    *m.get_mut(c, r) = true;
                }
            }
            times.gate_s += t.elapsed().as_secs_f64();
        }
        let maps = opts.keep_maps.then(|| {
            view_maps(
                v,
                bv,
                Some(score_low),
                selected_map,
                refined_map,
                depth.clone(),
            )
        });
        Ok(ViewOut {
            work: Work {
                depth,
                confidence,
                camera: v.camera.clone(),
                colors_low: None,
            },
            width: w as u32,
            height: h as u32,
            selected: selected.len(),
            maps,
        })
    }
}

/// Fuse the views that have a depth map (`works[i]` for loaded view `i`) with the source
/// views as neighbours; `why_none` says why no view has one.
fn fuse_works(
    views: &[Loaded<'_>],
    sources: &[Vec<usize>],
    works: &[Option<Work>],
    why_none: impl FnOnce() -> String,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<FusedCloud, PipelineError> {
    progress.stage("fuse", 1);
    // Views that produced a depth map; `sources` index the loaded views, so re-map them to
    // this subset.
    let kept: Vec<(usize, &Work)> = works
        .iter()
        .enumerate()
        .filter_map(|(i, w)| w.as_ref().map(|w| (i, w)))
        .collect();
    if kept.is_empty() {
        return Err(PipelineError::NoUsableView(format!(
            "no view produced a depth map ({})",
            why_none()
        )));
    }
    let neighbours: Vec<Vec<usize>> = kept
        .iter()
        .map(|&(i, _)| {
            sources[i]
                .iter()
                .filter_map(|j| kept.iter().position(|(k, _)| k == j))
                .collect()
        })
        .collect();
    let fuse_views: Vec<FuseView<'_>> = kept
        .iter()
        .zip(&neighbours)
        .map(|(&(i, w), n)| FuseView {
            name: &views[i].image.name,
            camera: &w.camera,
            cam_from_world: &views[i].image.cam_from_world,
            depth: &w.depth,
            confidence: Some(&w.confidence),
            colors: Some(w.colors_low.as_ref().unwrap_or(&views[i].rgb)),
            neighbours: n,
        })
        .collect();
    let cloud = if opts.fuse_cloud {
        retrofit_fuse::fuse(&fuse_views, &opts.fuse).map_err(PipelineError::Fuse)?
    } else {
        FusedCloud::default()
    };
    progress.advance(1);
    progress.finish();
    Ok(cloud)
}

/// Fuse stored per-view maps (`retrofit fuse`, and `reconstruct` after its per-view stage).
/// The views are loaded as [`prepare`] loads them, so they have the same source views,
/// colours and cameras; their maps come from `maps`. The cloud is bit-identical to
/// [`finish`]'s when the maps are.
pub fn fuse_stored(
    scene: &Eth3dScene,
    opts: &ReconstructOptions,
    maps: &dyn MapSource,
    progress: &dyn Progress,
) -> Result<FusedCloud, PipelineError> {
    opts.validate()?;
    let images = scene.views();
    let loaded = load_views(scene, &images, opts, progress);
    let mut views = Vec::new();
    let mut why = Vec::new();
    for (image, r) in images.iter().zip(loaded) {
        match r {
            Ok(v) => views.push(v),
            Err(e) => {
                tracing::warn!("view {}: {e}; skipped", image.name);
                why.push(format!("{}: {e}", image.name));
            }
        }
    }
    let sources = source_indices(&scene.model, &views, opts.num_sources);
    let mut works = Vec::with_capacity(views.len());
    for v in &views {
        let name = &v.image.name;
        let stored = maps.maps(name).map_err(|source| PipelineError::Store {
            view: name.clone(),
            source,
        })?;
        let Some((depth, confidence)) = stored else {
            why.push(format!("{name}: no depth map"));
            works.push(None);
            continue;
        };
        let (w, h) = (depth.width(), depth.height());
        // the cameras and colours the per-view stage fused with (see `coarse_view`, …)
        let (camera, colors_low) = match opts.mode {
            Mode::Sparse => (v.camera.clone(), None),
            Mode::Dense => (v.camera.rescaled(w as u32, h as u32), None),
            Mode::Coarse => (
                v.camera.rescaled(w as u32, h as u32),
                Some(resize_rgb(&v.rgb, w, h)),
            ),
        };
        works.push(Some(Work {
            depth,
            confidence,
            camera,
            colors_low,
        }));
    }
    fuse_works(&views, &sources, &works, || why.join("; "), opts, progress)
}

/// The cached refinement of every pixel (row-major, image width `w`) at `selected`.
fn lookup(
    all: &retrofit_refine::RefineOutput,
    w: usize,
    selected: &[(u32, u32)],
) -> retrofit_refine::RefineOutput {
    let idx = |&(c, r): &(u32, u32)| r as usize * w + c as usize;
    retrofit_refine::RefineOutput {
        depth: selected.iter().map(|p| all.depth[idx(p)]).collect(),
        entropy: selected.iter().map(|p| all.entropy[idx(p)]).collect(),
        confidence: selected.iter().map(|p| all.confidence[idx(p)]).collect(),
        best_cost: selected.iter().map(|p| all.best_cost[idx(p)]).collect(),
        ..Default::default()
    }
}

/// Source views of every view, as indices into `views`, best first.
pub(crate) fn source_indices(
    model: &retrofit_core::SparseModel,
    views: &[Loaded<'_>],
    k: usize,
) -> Vec<Vec<usize>> {
    let ids: Vec<u32> = views.iter().map(|v| v.image.id).collect();
    views
        .iter()
        .map(|v| {
            let others: Vec<u32> = ids.iter().copied().filter(|&i| i != v.image.id).collect();
            retrofit_stereo::select_source_views(model, v.image.id, &others, k)
                .into_iter()
                .filter_map(|id| ids.iter().position(|&i| i == id))
                .collect()
        })
        .collect()
}

/// Polish the depth of every pixel of view `i` that is not `selected` (at full resolution,
/// around its current `depth`), in place where the polish accepts it.
fn polish_view(
    prepared: &Prepared<'_>,
    i: usize,
    coarse: &BackboneView,
    selected: &[(u32, u32)],
    depth: &mut Map2<f32>,
    popts: &retrofit_refine::PolishOptions,
    opts: &ReconstructOptions,
) -> Result<(), PipelineError> {
    let views = &prepared.views;
    let v = &views[i];
    let (w, h) = (depth.width(), depth.height());
    let mut is_sel = vec![false; w * h];
    for &(c, r) in selected {
        is_sel[r as usize * w + c as usize] = true;
    }
    let pixels: Vec<(u32, u32)> = (0..h as u32)
        .flat_map(|r| (0..w as u32).map(move |c| (c, r)))
        .filter(|&(c, r)| !is_sel[r as usize * w + c as usize])
        .collect();
    let centres: Vec<f32> = pixels
        .iter()
        .map(|&(c, r)| *depth.get(c as usize, r as usize))
        .collect();
    fn rv<'v>(v: &'v Loaded<'_>) -> retrofit_refine::RefineView<'v> {
        retrofit_refine::RefineView {
            gray: &v.gray,
            camera: &v.camera,
            cam_from_world: &v.image.cam_from_world,
        }
    }
    let input = retrofit_refine::RefineInput {
        reference: rv(v),
        sources: prepared.sources[i].iter().map(|&j| rv(&views[j])).collect(),
        coarse,
        depth_range: v.depth_range.or(opts.depth_range).unwrap_or((0.1, 100.0)),
        num_coarse_planes: opts.plane_sweep.num_depths,
        selected: &pixels,
    };
    let out = retrofit_refine::polish_sparse(&input, &centres, popts).map_err(|source| {
        PipelineError::Refine {
            view: v.image.name.clone(),
            source,
        }
    })?;
    for (&(c, r), &d) in pixels.iter().zip(&out.depth) {
        if d.is_finite() && d > 0.0 {
            *depth.get_mut(c as usize, r as usize) = d;
        } else if popts.drop_rejected {
            *depth.get_mut(c as usize, r as usize) = f32::NAN;
        }
    }
    tracing::debug!(
        "{}: polished {} of {} unrefined px",
        v.image.name,
        out.accepted,
        pixels.len()
    );
    Ok(())
}

/// Refine the `selected` full-resolution pixels of view `i` against its sources.
pub(crate) fn refine_view(
    views: &[Loaded<'_>],
    i: usize,
    sources: &[usize],
    coarse: &BackboneView,
    selected: &[(u32, u32)],
    opts: &ReconstructOptions,
) -> Result<retrofit_refine::RefineOutput, PipelineError> {
    fn view<'v>(v: &'v Loaded<'_>) -> retrofit_refine::RefineView<'v> {
        retrofit_refine::RefineView {
            gray: &v.gray,
            camera: &v.camera,
            cam_from_world: &v.image.cam_from_world,
        }
    }
    let v = &views[i];
    let input = retrofit_refine::RefineInput {
        reference: view(v),
        sources: sources.iter().map(|&j| view(&views[j])).collect(),
        coarse,
        depth_range: v.depth_range.or(opts.depth_range).unwrap_or((0.1, 100.0)),
        num_coarse_planes: opts.plane_sweep.num_depths,
        selected,
    };
    let out = retrofit_refine::refine_sparse(&input, &opts.refine).map_err(|source| {
        PipelineError::Refine {
            view: v.image.name.clone(),
            source,
        }
    })?;
    tracing::debug!(
        "{}: refined {} px in {} cells; wide search {} px, re-centred {}",
        v.image.name,
        selected.len(),
        out.cells,
        out.wide_searched,
        out.recentred
    );
    Ok(out)
}

fn skipped_report(image: &Image, why: String) -> ViewReport {
    ViewReport {
        name: image.name.clone(),
        skipped: Some(why),
        width: 0,
        height: 0,
        selected_pixels: 0,
        selected_fraction: 0.0,
        source_views: Vec::new(),
    }
}

fn view_maps(
    v: &Loaded<'_>,
    bv: &BackboneView,
    score: Option<Map2<f32>>,
    selected: Option<Map2<bool>>,
    refined: Option<Map2<f32>>,
    depth: Map2<f32>,
) -> ViewMaps {
    ViewMaps {
        name: v.image.name.clone(),
        image: v.image.clone(),
        camera: v.camera.clone(),
        rgb: v.rgb.clone(),
        coarse_depth: bv.depth.clone(),
        entropy: bv.entropy.clone(),
        score,
        selected,
        refined,
        depth,
    }
}

/// Every view of `images` loaded in parallel (one "load" progress stage), in order; a view
/// that fails to load is its reason.
fn load_views<'a>(
    scene: &'a Eth3dScene,
    images: &[&'a Image],
    opts: &ReconstructOptions,
    progress: &dyn Progress,
) -> Vec<Result<Loaded<'a>, String>> {
    progress.stage("load", images.len() as u64);
    let loaded = images
        .par_iter()
        .map(|image| {
            let r = load_view(scene, image, opts);
            progress.advance(1);
            r
        })
        .collect();
    progress.finish();
    loaded
}

pub(crate) fn load_view<'a>(
    scene: &'a Eth3dScene,
    image: &'a Image,
    opts: &ReconstructOptions,
) -> Result<Loaded<'a>, String> {
    let camera = scene
        .model
        .camera_of(image)
        .ok_or_else(|| format!("camera {} is not in cameras.txt", image.camera_id))?;
    let path = scene.image_path(image);
    let rgb = retrofit_io::eth3d::read_image_rgb(&path)
        .map_err(|e| retrofit_core::error_chain(&e).to_string())?;
    if rgb.width() != camera.width as usize || rgb.height() != camera.height as usize {
        return Err(format!(
            "image {} is {}x{} but its calibration says {}x{}",
            path.display(),
            rgb.width(),
            rgb.height(),
            camera.width,
            camera.height
        ));
    }
    let (camera, rgb) = match opts.output_longer_side {
        Some(side) if side != camera.width.max(camera.height) => {
            let (w, h) = camera.size_with_longer_side(side);
            (
                camera.rescaled(w, h),
                resize_rgb(&rgb, w as usize, h as usize),
            )
        }
        _ => (camera.clone(), rgb),
    };
    let gray = retrofit_stereo::rgb_to_gray(&rgb);
    let depth_range = opts
        .depth_range
        .or_else(|| retrofit_stereo::depth_range_from_points(&scene.model, image));
    Ok(Loaded {
        image,
        camera,
        rgb,
        gray,
        depth_range,
    })
}

pub(crate) fn backbone_input(
    i: usize,
    v: &Loaded<'_>,
    sources: &[usize],
    opts: &ReconstructOptions,
    full: bool,
) -> BackboneInput {
    let (w, h) = if full {
        (v.camera.width, v.camera.height)
    } else {
        v.camera.size_with_longer_side(opts.backbone_longer_side)
    };
    let rgb = resize_rgb(&v.rgb, w as usize, h as usize);
    BackboneInput {
        index: i,
        name: v.image.name.clone(),
        rgb: rgb_to_f32(&rgb),
        camera: Some(v.camera.rescaled(w, h)),
        cam_from_world: Some(v.image.cam_from_world),
        depth_range: v.depth_range,
        source_views: sources.to_vec(),
    }
}

/// Predicted points (in the prediction's frame) at the sparse model's keypoints, paired with
/// the triangulated `p_in_world` of each. A keypoint at `xy` (calibration pixels, centres at
/// 0.5) reads the point map's nearest pixel, the map covering the calibration image at its own
/// size. Non-finite predictions and observations without a 3D point are skipped. Above `max`
/// pairs, every k-th is kept (a fixed order: images as given, observations in file order).
pub(crate) fn keypoint_pairs<'a>(
    model: &SparseModel,
    views: impl Iterator<Item = (&'a Image, &'a BackboneView)>,
    max: usize,
) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut pairs: Vec<([f64; 3], [f64; 3])> = Vec::new();
    for (image, pred) in views {
        let Some(cam) = model.camera_of(image) else {
            continue;
        };
        let (mw, mh) = (pred.points.width(), pred.points.height());
        let sx = mw as f64 / f64::from(cam.width);
        let sy = mh as f64 / f64::from(cam.height);
        for p2 in &image.points2d {
            let Some(p3) = p2.point3d_id.and_then(|id| model.points3d.get(&id)) else {
                continue;
            };
            let (x, y) = (p2.xy.x * sx, p2.xy.y * sy);
            if !(x >= 0.0 && y >= 0.0 && x < mw as f64 && y < mh as f64) {
                continue;
            }
            let q = pred.points.get(x as usize, y as usize);
            if q.iter().all(|v| v.is_finite()) {
                let q = [f64::from(q[0]), f64::from(q[1]), f64::from(q[2])];
                pairs.push((q, p3.p_in_world.into()));
            }
        }
    }
    let step = pairs.len().div_ceil(max.max(1)).max(1);
    pairs.into_iter().step_by(step).unzip()
}

#[cfg(test)]
mod keypoint_tests {
    use super::*;
    use retrofit_core::{Point2D, Point3D, Rigid3, Vec2, Vec3};

    /// A prediction whose point map is a known Sim(3) of the truth at the keypoints (and NaN
    /// elsewhere): the pairs found and the transform they give back are exact.
    #[test]
    fn keypoint_pairs_recover_a_known_sim3_from_two_views() {
        let cam = Camera::pinhole(1, 640, 480, 500.0, 500.0, 320.0, 240.0);
        let mut model = SparseModel::default();
        model.cameras.insert(1, cam.clone());
        // model_from_world: scale 0.5, a rotation about z, a shift
        let rot = retrofit_core::nalgebra::UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7);
        let to_model = |p: Vec3| rot * p * 0.5 + Vec3::new(1.0, -2.0, 0.5);
        let mut preds = Vec::new();
        let mut images = Vec::new();
        for v in 0..2u32 {
            let mut points = Map2::filled(160, 120, [f32::NAN; 3]);
            let mut points2d = Vec::new();
            for k in 0..40u64 {
                let id = u64::from(v) * 100 + k;
                let p = Vec3::new(k as f64 * 0.1, (k % 7) as f64 * 0.2, 3.0 + (k % 3) as f64);
                model.points3d.insert(
                    id,
                    Point3D {
                        id,
                        p_in_world: p,
                        rgb: [0; 3],
                        error: 0.0,
                        track: vec![(v + 1, k as u32)],
                    },
                );
                // keypoint at a pixel centre of the 4x-smaller map
                let (c, r) = (3 + (k as usize * 3) % 150, 2 + (k as usize * 5) % 110);
                points2d.push(Point2D {
                    xy: Vec2::new(c as f64 * 4.0 + 2.0, r as f64 * 4.0 + 2.0),
                    point3d_id: Some(id),
                });
                let q = to_model(p);
                *points.get_mut(c, r) = [q.x as f32, q.y as f32, q.z as f32];
            }
            // observations that must be skipped: no 3D point, outside the image, NaN prediction
            points2d.push(Point2D {
                xy: Vec2::new(10.0, 10.0),
                point3d_id: None,
            });
            points2d.push(Point2D {
                xy: Vec2::new(-1.0, 10.0),
                point3d_id: Some(u64::from(v) * 100),
            });
            points2d.push(Point2D {
                xy: Vec2::new(638.0, 478.0),
                point3d_id: Some(u64::from(v) * 100),
            });
            images.push(Image {
                id: v + 1,
                camera_id: 1,
                name: format!("v{v}.png"),
                cam_from_world: Rigid3::identity(),
                points2d,
            });
            preds.push(BackboneView {
                index: v as usize,
                depth: Map2::filled(160, 120, f32::NAN),
                points,
                confidence: Map2::filled(160, 120, 1.0),
                entropy: Map2::filled(160, 120, 0.0),
                uncertainty_source: UncertaintySource::Confidence,
                camera: cam.rescaled(160, 120),
                cam_from_world: Rigid3::identity(),
                extras: Vec::new(),
            });
        }
        let (pred, calib) = keypoint_pairs(&model, images.iter().zip(&preds), 1000);
        assert_eq!(pred.len(), 80);
        for (q, p) in pred.iter().zip(&calib) {
            let want = to_model(Vec3::from(*p));
            assert!((Vec3::from(*q) - want).norm() < 1e-5, "{q:?} vs {want:?}");
        }
        // the cap keeps every k-th pair
        assert_eq!(
            keypoint_pairs(&model, images.iter().zip(&preds), 30)
                .0
                .len(),
            27
        );
        // two centres alone cannot be aligned; with the keypoints they can
        let centres_pred =
            [to_model(Vec3::zeros()), to_model(Vec3::new(1.0, 0.0, 0.0))].map(<[f64; 3]>::from);
        let centres_calib = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        let o = retrofit_align::CalibAlignOptions::default();
        assert!(
            retrofit_align::align_to_calibration(&centres_pred, &centres_calib, None, None, &o)
                .is_err()
        );
        let (t, report) = retrofit_align::align_to_calibration(
            &centres_pred,
            &centres_calib,
            Some(&pred),
            Some(&calib),
            &o,
        )
        .expect("the keypoints fix the Sim(3)");
        assert!((t.scale - 2.0).abs() < 1e-6, "{}", t.scale);
        assert!(report.rms_residual < 1e-5, "{}", report.rms_residual);
    }
}
