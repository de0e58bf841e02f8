use crate::images::ImageCache;
use crate::predictions::{Frame, Predictions, Slot, from_cached, to_cached};
use crate::{Mode, PipelineError, Progress, ReconstructOptions};
use rayon::prelude::*;
use retrofit_core::{
    BackboneInput, BackboneView, Camera, Image, Map2, SparseModel, UncertaintySource, ViewSource,
};
use retrofit_fuse::{FuseView, FusedCloud};
use retrofit_io::coarse_cache::CachedPrediction;
use retrofit_select::GatePixel;
use std::sync::Arc;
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

/// One loaded view: what the run keeps of it for the whole run. Its full-resolution pixels
/// are [`Prepared::pixels`], loaded again when they are no longer held.
pub(crate) struct Loaded<'a> {
    pub(crate) image: &'a Image,
    /// Output-resolution camera.
    pub(crate) camera: Camera,
    /// The size of its RGB at the backbone's resolution (the output resolution in dense mode):
    /// the backbone's input, held for a few views ([`ImageCache::low`]) and made again from the
    /// image for the others. `(0, 0)` where no backbone runs (fusion of stored maps).
    pub(crate) low_size: (u32, u32),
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
    /// The views' full-resolution pixels, a bounded number of them held at once.
    pub(crate) images: ImageCache<'s>,
    /// The output resolution the pixels are loaded at (`ReconstructOptions::output_longer_side`).
    pub(crate) output_longer_side: Option<u32>,
    /// Reports of the views that failed to load.
    pub(crate) skipped: Vec<ViewReport>,
    pub(crate) sources: Vec<Vec<usize>>,
    pub(crate) predictions: Predictions<'s>,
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
    /// The backbone's prediction for view `i`, or why it has none; an error where a
    /// prediction stored earlier in the run cannot be read back.
    pub fn prediction(&self, i: usize) -> Result<Result<Arc<BackboneView>, &str>, PipelineError> {
        self.predictions.get(i)
    }
    /// Source views of view `i` (indices of loaded views).
    pub fn sources(&self, i: usize) -> &[usize] {
        &self.sources[i]
    }
    /// Seconds spent loading and in the backbone.
    pub fn times(&self) -> (f64, f64) {
        (self.load_s, self.backbone_s)
    }

    /// Loaded view `i`'s full-resolution grey image: held, or loaded again (bit-identical).
    pub(crate) fn gray(&self, i: usize) -> Result<Arc<Map2<f32>>, PipelineError> {
        let id = self.views[i].image.id;
        self.images.held.get_or_load(id, || {
            self.rgb(i).map(|rgb| retrofit_stereo::rgb_to_gray(&rgb))
        })
    }

    /// Loaded view `i`'s full-resolution colours, loaded again (they are not held: only
    /// fusion and the kept maps read them).
    pub(crate) fn rgb(&self, i: usize) -> Result<Map2<[u8; 3]>, PipelineError> {
        reload_rgb(
            self.images.source,
            self.views[i].image,
            self.output_longer_side,
        )
    }

    /// The full-resolution grey images of view `i` and of its source views, in order.
    fn grays_with_sources(&self, i: usize, sources: &[usize]) -> Result<Grays, PipelineError> {
        let own = self.gray(i)?;
        let src = sources
            .iter()
            .map(|&j| self.gray(j))
            .collect::<Result<_, _>>()?;
        Ok((own, src))
    }

    /// The selector features of view `i` at backbone resolution: the backbone's maps, the
    /// image gradient and the cross-view consistency with its source views' predictions.
    /// `None` where the view has no prediction.
    pub fn features(
        &self,
        i: usize,
    ) -> Result<Option<retrofit_select::PixelFeatures>, PipelineError> {
        let Ok(bv) = self.predictions.get(i)? else {
            return Ok(None);
        };
        let gray = self.gray(i)?;
        let gray_low = retrofit_stereo::resize_area(&gray, bv.depth.width(), bv.depth.height());
        let mut nbs: Vec<Arc<BackboneView>> = Vec::new();
        for &j in &self.sources[i] {
            if let Ok(p) = self.predictions.get(j)? {
                nbs.push(p);
            }
        }
        let nbs: Vec<&BackboneView> = nbs.iter().map(|p| p.as_ref()).collect();
        let consistency =
            (!nbs.is_empty()).then(|| retrofit_select::cross_view_consistency(&bv, &nbs));
        Ok(Some(retrofit_select::compute_features(
            &bv,
            &gray_low,
            consistency.as_ref(),
        )))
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
            let out = match self.predictions.get(i)? {
                Ok(bv) if !self.sources[i].is_empty() => {
                    let (w, h) = (v.camera.width, v.camera.height);
                    let all: Vec<(u32, u32)> =
                        (0..h).flat_map(|r| (0..w).map(move |c| (c, r))).collect();
                    Some(refine_view(self, i, &self.sources[i], &bv, &all, opts)?)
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
    scene: &dyn ViewSource,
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
    scene: &'s dyn ViewSource,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<Prepared<'s>, PipelineError> {
    prepare_for(scene, opts, progress, &|_| true, None)
}

/// A store of views' backbone predictions, shared by the runs over one depth folder: a shard
/// puts every prediction it makes there and reads the ones it needs from it instead of running
/// the backbone again (see [`prepare_for`]). Failures are the store's to report; a view it
/// cannot give is computed.
pub trait CoarseCache: Sync {
    /// View `name`'s stored prediction, if there is one (and it is valid).
    fn get(&self, name: &str) -> Option<CachedPrediction>;
    /// Store view `name`'s prediction.
    fn put(&self, name: &str, prediction: &CachedPrediction);
}

/// [`prepare`] for a run that computes only the views `computes(name)` says (a shard, or a
/// resumed run): the backbone predicts just the views whose predictions those views' per-view
/// stage reads (the views themselves, and in sparse mode their source views, for the
/// selector's cross-view consistency), where the backbone predicts views independently (the
/// plane sweep, the oracle; not a joint, up-to-scale model, which predicts every view).
///
/// With `cache` (metric backbones, sparse mode), the views are predicted one at a time and
/// every prediction made is put into it as soon as it is made, then read back from it when a
/// stage needs it (a few are held): so the run's memory does not grow with the number of
/// views. A needed view that the cache holds is read from it instead of predicted: this run's
/// own views first, then (so that shards running side by side find each other's) their source
/// views. Shards run one after the other thus sweep every view once in all. The computed views'
/// results are bit-identical to [`prepare`]'s; [`finish_to_sink`] with a sink that wants only
/// them is the caller's part.
pub fn prepare_for<'s>(
    scene: &'s dyn ViewSource,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
    computes: &dyn Fn(&str) -> bool,
    cache: Option<&'s dyn CoarseCache>,
) -> Result<Prepared<'s>, PipelineError> {
    opts.validate()?;
    let model = scene.model();
    let images = scene.views();
    if images.is_empty() {
        return Err(PipelineError::NoUsableView(
            "the scene has no images".into(),
        ));
    }

    // 1. Load: every view once, for its calibration, its depth range and its backbone input;
    // the pixels of the last few stay held for the per-view stage.
    let t = Instant::now();
    let full_resolution = opts.mode == Mode::Dense;
    let held = ImageCache::new(scene, opts.images_held());
    let loaded = load_views(scene, &images, opts, progress, &|v, rgb| {
        let low = backbone_rgb(v, &rgb, opts, full_resolution);
        v.low_size = (low.width() as u32, low.height() as u32);
        held.low.insert(v.image.id, Arc::new(low));
        let gray = retrofit_stereo::rgb_to_gray(&rgb);
        drop(rgb);
        held.held.insert(v.image.id, Arc::new(gray));
    });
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
    let own: Vec<bool> = views.iter().map(|v| computes(&v.image.name)).collect();
    let wanted = predictions_needed(&own, &sources, opts.mode);
    let mut backbone = crate::make_backbone(opts)?;
    let frames: Vec<Frame> = views.iter().map(frame_of).collect();
    let capacity = opts.images_held();
    let store = cache.filter(|_| backbone.is_metric() && opts.mode == Mode::Sparse);
    let (predictions, backbone_name, uncertainty, sim3_rms) = match store {
        None => {
            let inputs: Vec<BackboneInput> = views
                .iter()
                .enumerate()
                .map(|(i, v)| {
                    let rgb = held.backbone_rgb(v, opts)?;
                    Ok(backbone_input(i, v, &sources[i], Some(&rgb)))
                })
                .collect::<Result<_, PipelineError>>()?;
            let (preds, name, uncertainty, rms) = crate::backbones::run_backbone(
                backbone.as_mut(),
                model,
                &views,
                &inputs,
                Some(&wanted),
                opts,
                progress,
            )?;
            let slots = preds.into_iter().map(Slot::from).collect();
            let preds = Predictions::new(slots, frames, None, capacity);
            (preds, name, uncertainty, rms)
        }
        Some(store) => {
            let (preds, uncertainty) = predict_into_store(
                backbone.as_mut(),
                (&views, &held, opts),
                &sources,
                &own,
                &wanted,
                frames,
                (store, capacity),
                progress,
            )?;
            let uncertainty = crate::backbones::reported_uncertainty(opts, uncertainty);
            (preds, backbone.name().to_string(), uncertainty, None)
        }
    };
    Ok(Prepared {
        views,
        images: held,
        output_longer_side: opts.output_longer_side,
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

/// A metric backbone's predictions of the `wanted` views, one view at a time, each put into
/// `store` as soon as it is made, at most `capacity` of them held: this run's own views
/// first, then their source views, each read from the store instead where it is there (a
/// shard running beside this one may have put it there). Only the inputs of the view
/// predicted and of its source views are built (a backbone that predicts views independently
/// reads no others; see `Backbone::predict_some`). Returns the predictions and the first
/// uncertainty source seen.
#[allow(clippy::too_many_arguments)]
fn predict_into_store<'s>(
    backbone: &mut dyn retrofit_core::Backbone,
    (views, held, opts): (&[Loaded<'_>], &ImageCache<'_>, &ReconstructOptions),
    sources: &[Vec<usize>],
    own: &[bool],
    wanted: &[bool],
    frames: Vec<Frame>,
    (store, capacity): (&'s dyn CoarseCache, usize),
    progress: &dyn Progress,
) -> Result<(Predictions<'s>, Option<UncertaintySource>), PipelineError> {
    let n = views.len();
    let slots = (0..n)
        .map(|_| Slot::Failed(crate::backbones::NOT_PREDICTED.to_string()))
        .collect();
    let mut preds = Predictions::new(slots, frames, Some(store), capacity);
    let mut uncertainty = None;
    let order = (0..n)
        .filter(|&i| own[i])
        .chain((0..n).filter(|&i| wanted[i] && !own[i]));
    let (mut hits, mut made) = (0usize, 0usize);
    progress.stage("backbone", wanted.iter().filter(|&&w| w).count() as u64);
    for i in order {
        let frame = &preds.frames[i];
        if let Some(bv) = store
            .get(&frame.name)
            .and_then(|c| from_cached(c, frame, i))
        {
            uncertainty = uncertainty.or(Some(bv.uncertainty_source));
            preds.slots[i] = Slot::Stored;
            // read (and checked) now: held, so that a view read soon is not read twice
            preds.hold(i, Arc::new(bv));
            hits += 1;
            progress.advance(1);
            continue;
        }
        // this view's input and its source views'; the others' pixels are left empty
        let inputs: Vec<BackboneInput> = views
            .iter()
            .enumerate()
            .map(|(j, v)| {
                let rgb = match j == i || sources[i].contains(&j) {
                    true => Some(held.backbone_rgb(v, opts)?),
                    false => None,
                };
                Ok(backbone_input(j, v, &sources[j], rgb.as_deref()))
            })
            .collect::<Result<_, PipelineError>>()?;
        let mut mask = vec![false; n];
        mask[i] = true;
        let mut out = backbone
            .predict_some(&inputs, &mask, &|k| progress.advance(k))
            .map_err(PipelineError::Backbone)?;
        let p = out
            .get_mut(i)
            .and_then(Option::take)
            .ok_or(PipelineError::Internal(
                "a backbone left out a view it was asked for",
            ))?;
        made += 1;
        preds.slots[i] = match p {
            Err(why) => Slot::Failed(why),
            Ok(bv) => {
                uncertainty = uncertainty.or(Some(bv.uncertainty_source));
                match to_cached(&bv, &preds.frames[i]) {
                    Some(c) => {
                        store.put(&preds.frames[i].name, &c);
                        preds.hold(i, Arc::new(bv));
                        Slot::Stored
                    }
                    // not storable (another frame, an odd channel name): held
                    None => Slot::Held(Arc::new(bv)),
                }
            }
        };
    }
    progress.finish();
    tracing::debug!("backbone: {hits} views from the depth folder's cache, {made} predicted");
    Ok((preds, uncertainty))
}

/// The frame of view `v`'s prediction: its camera at the backbone's resolution (the size of
/// its backbone input) and its calibrated pose.
fn frame_of(v: &Loaded<'_>) -> Frame {
    let (w, h) = v.low_size;
    Frame {
        name: v.image.name.clone(),
        camera: v.camera.rescaled(w, h),
        cam_from_world: v.image.cam_from_world,
    }
}

/// The views whose backbone predictions the per-view stage of the `own` views reads: those
/// views, and in sparse mode their source views (see [`Prepared::features`]).
fn predictions_needed(own: &[bool], sources: &[Vec<usize>], mode: Mode) -> Vec<bool> {
    let mut wanted = own.to_vec();
    for (i, _) in own.iter().enumerate().filter(|(_, o)| **o) {
        if mode == Mode::Sparse {
            for &j in &sources[i] {
                wanted[j] = true;
            }
        }
    }
    wanted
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
    /// Whether view `name` has maps (without reading them, where the source can tell):
    /// [`fuse_stored_to`] asks every view first, then reads the maps when fusion needs them.
    fn has_maps(&self, name: &str) -> Result<bool, StoreError> {
        Ok(self.maps(name)?.is_some())
    }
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
    let why_none = || {
        pv.reports
            .iter()
            .chain(&prepared.skipped)
            .filter_map(|r| r.skipped.as_ref().map(|w| format!("{}: {w}", r.name)))
            .collect::<Vec<_>>()
            .join("; ")
    };
    let cloud = fuse_works(
        prepared,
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
    for (i, v) in views.iter().enumerate() {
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
        let bv = match prepared.predictions.get(i)? {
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
                    Some(why.to_string()),
                    0,
                    v.camera.width,
                    v.camera.height,
                ));
                pv.works.push(None);
                continue;
            }
        };
        let out = match (opts.mode, &sparse) {
            (Mode::Coarse, _) => coarse_view(v, prepared.rgb(i)?, &bv, opts.keep_maps),
            (Mode::Dense, _) => dense_view(prepared, i, &bv, opts, &mut pv.times)?,
            (Mode::Sparse, Some(stage)) => {
                let out = stage.view(prepared, i, &bv, opts, cache, &mut pv.times)?;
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
fn coarse_view(v: &Loaded<'_>, rgb: Map2<[u8; 3]>, bv: &BackboneView, keep_maps: bool) -> ViewOut {
    let (w, h) = (bv.depth.width(), bv.depth.height());
    let colors_low = resize_rgb(&rgb, w, h);
    ViewOut {
        work: Work {
            depth: bv.depth.clone(),
            confidence: bv.confidence.clone(),
            camera: bv.camera.clone(),
            colors_low: Some(colors_low),
        },
        width: w as u32,
        height: h as u32,
        selected: 0,
        maps: keep_maps.then(|| view_maps(v, rgb, bv, None, None, None, bv.depth.clone())),
    }
}

/// Dense mode: the full-resolution sweep's maps, every pixel polished as sparse mode polishes
/// its unrefined ones ([`ReconstructOptions::polish`]: slanted windows fitted to the sweep's
/// own depth, the same acceptance; `None` keeps the sweep's depth as it is), so that the
/// baseline gets the same support planes as the default.
fn dense_view(
    prepared: &Prepared<'_>,
    i: usize,
    bv: &BackboneView,
    opts: &ReconstructOptions,
    times: &mut StageTimes,
) -> Result<ViewOut, PipelineError> {
    let v = &prepared.views[i];
    let (w, h) = (v.camera.width as usize, v.camera.height as usize);
    let mut depth = bv.depth.clone();
    let sources = &prepared.sources[i];
    if let Some(popts) = &opts.polish
        && !sources.is_empty()
    {
        if (depth.width(), depth.height()) != (w, h) {
            return Err(PipelineError::Internal(
                "a dense prediction not at the output resolution",
            ));
        }
        let t = Instant::now();
        let grays = prepared.grays_with_sources(i, sources)?;
        let rows = opts.strip_rows_for(w);
        let (mut polished, mut accepted) = (0, 0);
        for r0 in (0..h).step_by(rows) {
            let band = Band {
                rows: r0..(r0 + rows).min(h),
                selected: &[],
            };
            let span = r0 * w..band.rows.end * w;
            let (p, a) = polish_band(
                prepared,
                i,
                bv,
                &grays,
                &band,
                &mut depth.as_mut_slice()[span],
                popts,
                opts,
            )?;
            polished += p;
            accepted += a;
        }
        let filled = fill_view(prepared, i, bv, &grays, &mut depth, popts, opts)?;
        tracing::debug!(
            "{}: polished {accepted} of {polished} px, filled {filled}",
            v.image.name
        );
        times.refine_s += t.elapsed().as_secs_f64();
    }
    let maps = match opts.keep_maps {
        true => Some(view_maps(
            v,
            prepared.rgb(i)?,
            bv,
            None,
            None,
            None,
            depth.clone(),
        )),
        false => None,
    };
    Ok(ViewOut {
        work: Work {
            depth,
            confidence: bv.confidence.clone(),
            camera: bv.camera.clone(),
            colors_low: None,
        },
        width: v.camera.width,
        height: v.camera.height,
        selected: 0,
        maps,
    })
}

/// Sparse mode's selector and gate.
struct SparseStage {
    selector: retrofit_select::Selector,
    gate: retrofit_select::Gate,
}

impl SparseStage {
    /// Sparse mode: select the uncertain pixels, refine them at full resolution and gate the
    /// coarse and refined depths. The selection is the view's; the rest works on bands of
    /// [`ReconstructOptions::strip_rows_for`] rows at a time ([`SparseStage::band`]), writing
    /// into the view's final maps, so that only those and a band's lists are held at full
    /// resolution (every pixel's result is the same at any band height).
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
            .features(i)?
            .ok_or(PipelineError::Internal("a prepared view without features"))?;
        let score_low = self.selector.score(&features);
        drop(features);
        let score_full = score_low.resize_nearest(w, h);
        let mut selected = self.selector.select(&score_full);
        drop(score_full);
        // by row, then column: each band's pixels are then one run of them
        if !selected.is_sorted_by_key(|&(c, r)| (r, c)) {
            selected.sort_unstable_by_key(|&(c, r)| (r, c));
        }
        times.select_s += t.elapsed().as_secs_f64();

        let mut out = BandMaps {
            depth: Map2::filled(w, h, f32::NAN),
            confidence: Map2::filled(w, h, 0.0),
            refined: opts.keep_maps.then(|| Map2::filled(w, h, f32::NAN)),
            selected: opts.keep_maps.then(|| Map2::filled(w, h, false)),
            polished: 0,
            accepted: 0,
        };
        // the grey images the polish and the refiner read, held for every band
        let grays = match sources.is_empty() {
            true => None,
            false => Some(prepared.grays_with_sources(i, sources)?),
        };
        let rows = opts.strip_rows_for(w);
        for r0 in (0..h).step_by(rows) {
            let r1 = (r0 + rows).min(h);
            let lo = selected.partition_point(|&(_, r)| (r as usize) < r0);
            let hi = selected.partition_point(|&(_, r)| (r as usize) < r1);
            let band = Band {
                rows: r0..r1,
                selected: &selected[lo..hi],
            };
            self.band(
                prepared,
                i,
                bv,
                grays.as_ref(),
                &band,
                opts,
                cache,
                times,
                &mut out,
            )?;
        }
        if let (Some(popts), Some(grays)) = (&opts.polish, &grays) {
            let t = Instant::now();
            let filled = fill_view(prepared, i, bv, grays, &mut out.depth, popts, opts)?;
            times.refine_s += t.elapsed().as_secs_f64();
            tracing::debug!(
                "{}: polished {} of {} unrefined px, filled {filled}",
                v.image.name,
                out.accepted,
                out.polished
            );
        }
        let maps = match opts.keep_maps {
            true => Some(view_maps(
                v,
                prepared.rgb(i)?,
                bv,
                Some(score_low),
                out.selected,
                out.refined,
                out.depth.clone(),
            )),
            false => None,
        };
        Ok(ViewOut {
            work: Work {
                depth: out.depth,
                confidence: out.confidence,
                camera: v.camera.clone(),
                colors_low: None,
            },
            width: w as u32,
            height: h as u32,
            selected: selected.len(),
            maps,
        })
    }

    /// One band of [`SparseStage::view`]: the coarse depth, entropy and confidence of its rows
    /// upsampled, its unselected pixels polished, its selected ones refined (or looked up in
    /// `cache`) and gated, written into `out`'s rows.
    #[allow(clippy::too_many_arguments)]
    fn band(
        &self,
        prepared: &Prepared<'_>,
        i: usize,
        bv: &BackboneView,
        grays: Option<&Grays>,
        band: &Band<'_>,
        opts: &ReconstructOptions,
        cache: Option<&RefineCache>,
        times: &mut StageTimes,
        out: &mut BandMaps,
    ) -> Result<(), PipelineError> {
        let t = Instant::now();
        let (w, h) = (out.depth.width(), out.depth.height());
        let r0 = band.rows.start;
        let span = r0 * w..band.rows.end * w;
        let n = span.len();
        let at = |c: u32, r: u32| (r as usize - r0) * w + c as usize;
        let mut coarse = vec![0.0f32; n];
        bv.depth
            .resize_nearest_rows((w, h), band.rows.clone(), &mut coarse);
        let mut entropy = vec![0.0f32; n];
        bv.entropy
            .resize_nearest_rows((w, h), band.rows.clone(), &mut entropy);
        let confidence = &mut out.confidence.as_mut_slice()[span.clone()];
        bv.confidence
            .resize_nearest_rows((w, h), band.rows.clone(), confidence);
        let depth = &mut out.depth.as_mut_slice()[span];
        match opts.coarse_smooth_tolerance {
            Some(tol) => {
                crate::upsample_depth_smooth_rows(&bv.depth, (w, h), tol, band.rows.clone(), depth)
            }
            None => depth.copy_from_slice(&coarse),
        }
        let Some(grays) = grays else {
            times.refine_s += t.elapsed().as_secs_f64();
            return Ok(());
        };
        if let Some(popts) = &opts.polish {
            let (polished, accepted) =
                polish_band(prepared, i, bv, grays, band, depth, popts, opts)?;
            out.polished += polished;
            out.accepted += accepted;
        }
        if band.selected.is_empty() {
            times.refine_s += t.elapsed().as_secs_f64();
            return Ok(());
        }
        let refined = match cache
            .and_then(|c| c.per_view.get(i))
            .and_then(|o| o.as_ref())
        {
            Some(all) => lookup(all, w, band.selected),
            None => refine_pixels(prepared, i, grays, bv, band.selected, opts)?,
        };
        times.refine_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let confidence = &mut out.confidence.as_mut_slice()[r0 * w..band.rows.end * w];
        for (k, &(c, r)) in band.selected.iter().enumerate() {
            let p = at(c, r);
            let yr = refined.depth[k];
            // the gate keeps the coarse depth where the refined one is invalid, and takes
            // the refined one where the coarse one is
            depth[p] = self.gate.fuse(
                opts.fusion,
                GatePixel::new(coarse[p], yr, entropy[p], refined.entropy[k]),
            );
            if yr.is_finite() {
                confidence[p] = refined.confidence[k];
            }
            if let Some(m) = out.refined.as_mut() {
                *m.get_mut(c as usize, r as usize) = yr;
            }
            if let Some(m) = out.selected.as_mut() {
                *m.get_mut(c as usize, r as usize) = true;
            }
        }
        times.gate_s += t.elapsed().as_secs_f64();
        Ok(())
    }
}

/// A view's and its source views' grey images, in that order.
type Grays = (Arc<Map2<f32>>, Vec<Arc<Map2<f32>>>);

/// Rows `rows` of a view, and its selected pixels in them (by row, then column).
struct Band<'a> {
    rows: std::ops::Range<usize>,
    selected: &'a [(u32, u32)],
}

/// The full-resolution maps [`SparseStage::band`] writes, and the polish's counts.
struct BandMaps {
    depth: Map2<f32>,
    confidence: Map2<f32>,
    refined: Option<Map2<f32>>,
    selected: Option<Map2<bool>>,
    polished: usize,
    accepted: usize,
}

/// Fuse the views that have a depth map (`works[i]` for loaded view `i`) with the source
/// views as neighbours; `why_none` says why no view has one.
fn fuse_works(
    prepared: &Prepared<'_>,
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
    let views = &prepared.views;
    let neighbours = kept_neighbours(&kept, sources);
    // the full-resolution colours of the views fused at full resolution (this fusion holds
    // every view's maps, so their images too)
    let colors: Vec<Option<Map2<[u8; 3]>>> = kept
        .iter()
        .map(|&(i, w)| match w.colors_low {
            Some(_) => Ok(None),
            None => prepared.rgb(i).map(Some),
        })
        .collect::<Result<_, _>>()?;
    let fuse_views: Vec<FuseView<'_>> = kept
        .iter()
        .zip(&neighbours)
        .zip(&colors)
        .map(|((&(i, w), n), rgb)| FuseView {
            name: &views[i].image.name,
            camera: &w.camera,
            cam_from_world: &views[i].image.cam_from_world,
            depth: &w.depth,
            confidence: Some(&w.confidence),
            colors: w.colors_low.as_ref().or(rgb.as_ref()),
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

/// Fuse stored per-view maps (`retrofit fuse`, and `reconstruct` after its per-view stage)
/// into one cloud in memory: [`fuse_stored_to`] collecting the points, then the voxel
/// downsampling if asked for. The cloud is bit-identical to [`finish`]'s when the maps are.
pub fn fuse_stored(
    scene: &dyn ViewSource,
    opts: &ReconstructOptions,
    maps: &dyn MapSource,
    progress: &dyn Progress,
) -> Result<FusedCloud, PipelineError> {
    let mut cloud = FusedCloud::default();
    let stats = fuse_stored_to(
        scene,
        opts,
        maps,
        progress,
        DEFAULT_MAPS_IN_MEMORY,
        &mut |part| {
            cloud.positions.extend_from_slice(&part.positions);
            cloud.colors.extend_from_slice(&part.colors);
            cloud.confidence.extend_from_slice(&part.confidence);
            cloud.support.extend_from_slice(&part.support);
            Ok(())
        },
    )?;
    cloud.stats = stats;
    if let Some(voxel) = opts.fuse.voxel_size
        && opts.fuse_cloud
    {
        cloud = retrofit_fuse::voxel_downsample(&cloud, voxel);
    }
    Ok(cloud)
}

/// How many views' maps (and images) [`fuse_stored`] holds at once, at the least (a seed view
/// and its neighbours are always held together).
pub const DEFAULT_MAPS_IN_MEMORY: usize = 6;

/// Fuse stored per-view maps in bounded memory, handing each seed view's points to `emit` as
/// soon as it is fused (`retrofit_fuse::fuse_stream`): a view's maps are read from `maps`, and
/// its image loaded again for its colours, only while it or a view it is a neighbour of is
/// fused, at most `max_loaded` views at once (more while one seed view's neighbours need it).
/// The views are first loaded as [`prepare`] loads them (then their pixels dropped), so they
/// have the same source views, colours and cameras. The points, in order, are [`finish`]'s
/// before its voxel downsampling, which is the caller's here (`retrofit_fuse::VoxelStream`);
/// with `opts.fuse_cloud` off nothing is fused.
pub fn fuse_stored_to(
    scene: &dyn ViewSource,
    opts: &ReconstructOptions,
    maps: &dyn MapSource,
    progress: &dyn Progress,
    max_loaded: usize,
    emit: &mut dyn FnMut(&FusedCloud) -> Result<(), StoreError>,
) -> Result<retrofit_fuse::FuseStats, PipelineError> {
    opts.validate()?;
    let images = scene.views();
    // every view as `prepare` loads it, without its pixels (they are loaded again on demand)
    progress.stage("load", images.len() as u64);
    let loaded: Vec<Result<Loaded<'_>, String>> = images
        .par_iter()
        .map(|image| {
            let r = load_view(scene, image, opts).map(|(v, _)| v);
            progress.advance(1);
            r
        })
        .collect();
    progress.finish();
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
    let sources = source_indices(scene.model(), &views, opts.num_sources);
    let store = |name: &str| {
        let name = name.to_string();
        move |source| PipelineError::Store { view: name, source }
    };
    // the views with maps, and each one's camera at its maps' size (see `coarse_view`, …)
    let mut kept: Vec<(usize, Camera)> = Vec::new();
    for (i, v) in views.iter().enumerate() {
        let name = &v.image.name;
        if !maps.has_maps(name).map_err(store(name))? {
            why.push(format!("{name}: no depth map"));
            continue;
        }
        let camera = match opts.mode {
            Mode::Sparse => v.camera.clone(),
            Mode::Dense => v.camera.rescaled(v.camera.width, v.camera.height),
            Mode::Coarse => {
                let (w, h) = v.camera.size_with_longer_side(opts.backbone_longer_side);
                v.camera.rescaled(w, h)
            }
        };
        kept.push((i, camera));
    }
    progress.stage("fuse", 1);
    if kept.is_empty() {
        return Err(PipelineError::NoUsableView(format!(
            "no view produced a depth map ({})",
            why.join("; ")
        )));
    }
    if !opts.fuse_cloud {
        progress.advance(1);
        progress.finish();
        return Ok(retrofit_fuse::FuseStats::default());
    }
    let neighbours = kept_neighbours(&kept, &sources);
    let stream_views: Vec<retrofit_fuse::StreamView<'_>> = kept
        .iter()
        .zip(&neighbours)
        .map(|((i, camera), n)| retrofit_fuse::StreamView {
            name: &views[*i].image.name,
            camera,
            cam_from_world: &views[*i].image.cam_from_world,
            neighbours: n,
            has_colors: true,
        })
        .collect();
    let load = |k: usize| -> Result<retrofit_fuse::LoadedMaps, PipelineError> {
        let (i, camera) = &kept[k];
        let v = &views[*i];
        let name = &v.image.name;
        let Some((depth, confidence)) = maps.maps(name).map_err(store(name))? else {
            return Err(PipelineError::Store {
                view: name.clone(),
                source: "its maps are no longer there".into(),
            });
        };
        let (w, h) = (camera.width as usize, camera.height as usize);
        if (depth.width(), depth.height()) != (w, h) {
            return Err(PipelineError::Store {
                view: name.clone(),
                source: format!(
                    "its depth map is {}x{}, the run's maps are {w}x{h}",
                    depth.width(),
                    depth.height()
                )
                .into(),
            });
        }
        let full = reload_rgb(scene, v.image, opts.output_longer_side)?;
        let colors = match opts.mode {
            Mode::Coarse => resize_rgb(&full, w, h),
            Mode::Sparse | Mode::Dense => full,
        };
        Ok(retrofit_fuse::LoadedMaps {
            depth,
            confidence: Some(confidence),
            colors: Some(colors),
        })
    };
    let emit = |part: &FusedCloud| -> Result<(), PipelineError> {
        emit(part).map_err(|source| PipelineError::Store {
            view: "(the fused cloud)".into(),
            source,
        })
    };
    let stats = retrofit_fuse::fuse_stream(&stream_views, &opts.fuse, max_loaded, load, emit)?;
    progress.advance(1);
    progress.finish();
    Ok(stats)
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

/// Polish the depth of every pixel of `band` of view `i` that is not selected (at full
/// resolution, around its current `depth`, the band's rows), in place where the polish accepts
/// it. Returns how many pixels were polished and how many accepted.
#[allow(clippy::too_many_arguments)]
fn polish_band(
    prepared: &Prepared<'_>,
    i: usize,
    coarse: &BackboneView,
    grays: &Grays,
    band: &Band<'_>,
    depth: &mut [f32],
    popts: &retrofit_refine::PolishOptions,
    opts: &ReconstructOptions,
) -> Result<(usize, usize), PipelineError> {
    let v = &prepared.views[i];
    let w = v.camera.width as usize;
    let r0 = band.rows.start;
    let mut is_sel = vec![false; depth.len()];
    for &(c, r) in band.selected {
        is_sel[(r as usize - r0) * w + c as usize] = true;
    }
    // (sized up front: growing a vector of millions of pixels copies it)
    let mut pixels: Vec<(u32, u32)> = Vec::with_capacity(depth.len());
    pixels.extend(
        band.rows
            .clone()
            .flat_map(|r| (0..w).map(move |c| (c as u32, r as u32)))
            .zip(&is_sel)
            .filter(|(_, s)| !**s)
            .map(|(p, _)| p),
    );
    drop(is_sel);
    if pixels.is_empty() {
        return Ok((0, 0));
    }
    let at = |(c, r): (u32, u32)| (r as usize - r0) * w + c as usize;
    let centres: Vec<f32> = pixels.iter().map(|&p| depth[at(p)]).collect();
    let sources = &prepared.sources[i];
    let input = refine_input(prepared, i, sources, grays, coarse, &pixels, opts);
    let out = retrofit_refine::polish_sparse(&input, &centres, popts).map_err(|source| {
        PipelineError::Refine {
            view: v.image.name.clone(),
            source,
        }
    })?;
    for (&p, &d) in pixels.iter().zip(&out.depth) {
        if d.is_finite() && d > 0.0 {
            depth[at(p)] = d;
        } else if popts.drop_rejected {
            depth[at(p)] = f32::NAN;
        }
    }
    Ok((pixels.len(), out.accepted))
}

/// The polish's fill ([`retrofit_refine::fill_depth`]) of view `i`'s final `depth` (full
/// resolution), in place, a band of rows at a time. Returns how many pixels got a depth.
fn fill_view(
    prepared: &Prepared<'_>,
    i: usize,
    coarse: &BackboneView,
    grays: &Grays,
    depth: &mut Map2<f32>,
    popts: &retrofit_refine::PolishOptions,
    opts: &ReconstructOptions,
) -> Result<usize, PipelineError> {
    let sources = &prepared.sources[i];
    if popts.fill_radius == 0 || sources.is_empty() {
        return Ok(0);
    }
    let (w, h) = (depth.width(), depth.height());
    let coarse_full = coarse.depth.resize_nearest(w, h);
    retrofit_refine::fill_depth(
        depth,
        &coarse_full,
        popts,
        opts.strip_rows_for(w),
        |pixels, centres, fopts| {
            let input = refine_input(prepared, i, sources, grays, coarse, pixels, opts);
            Ok(retrofit_refine::polish_sparse(&input, centres, fopts)?.depth)
        },
    )
    .map_err(|source| PipelineError::Refine {
        view: prepared.views[i].image.name.clone(),
        source,
    })
}

/// Refine the `selected` full-resolution pixels of view `i` against its sources.
pub(crate) fn refine_view(
    prepared: &Prepared<'_>,
    i: usize,
    sources: &[usize],
    coarse: &BackboneView,
    selected: &[(u32, u32)],
    opts: &ReconstructOptions,
) -> Result<retrofit_refine::RefineOutput, PipelineError> {
    let grays = prepared.grays_with_sources(i, sources)?;
    refine_pixels(prepared, i, &grays, coarse, selected, opts)
}

/// [`refine_view`] with the grey images of the view and its sources given.
fn refine_pixels(
    prepared: &Prepared<'_>,
    i: usize,
    grays: &Grays,
    coarse: &BackboneView,
    selected: &[(u32, u32)],
    opts: &ReconstructOptions,
) -> Result<retrofit_refine::RefineOutput, PipelineError> {
    let v = &prepared.views[i];
    let sources = &prepared.sources[i];
    let input = refine_input(prepared, i, sources, grays, coarse, selected, opts);
    let out = retrofit_refine::refine_sparse(&input, &opts.refine).map_err(|source| {
        PipelineError::Refine {
            view: v.image.name.clone(),
            source,
        }
    })?;
    tracing::debug!(
        "{}: refined {} px in {} cells; wide search {} px, re-centred {}, slanted {}",
        v.image.name,
        selected.len(),
        out.cells,
        out.wide_searched,
        out.recentred,
        out.slanted
    );
    Ok(out)
}

/// What the refiner and the polish read of view `i`: its and its `sources`' grey images
/// (`grays`, in that order) and calibrations at the output resolution, and its `selected`
/// pixels around the `coarse` prediction.
fn refine_input<'v>(
    prepared: &'v Prepared<'_>,
    i: usize,
    sources: &[usize],
    (own, src): &'v Grays,
    coarse: &'v BackboneView,
    selected: &'v [(u32, u32)],
    opts: &ReconstructOptions,
) -> retrofit_refine::RefineInput<'v> {
    let view = |j: usize, gray: &'v Map2<f32>| {
        let v = &prepared.views[j];
        retrofit_refine::RefineView {
            gray,
            camera: &v.camera,
            cam_from_world: &v.image.cam_from_world,
        }
    };
    let v = &prepared.views[i];
    retrofit_refine::RefineInput {
        reference: view(i, own),
        sources: sources
            .iter()
            .zip(src)
            .map(|(&j, px)| view(j, px))
            .collect(),
        coarse,
        depth_range: v.depth_range.or(opts.depth_range).unwrap_or((0.1, 100.0)),
        // the planes `coarse` was swept over
        num_coarse_planes: match opts.mode {
            Mode::Dense => opts.dense_num_depths,
            _ => opts.plane_sweep.num_depths,
        },
        selected,
    }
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
    rgb: Map2<[u8; 3]>,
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
        rgb,
        coarse_depth: bv.depth.clone(),
        entropy: bv.entropy.clone(),
        score,
        selected,
        refined,
        depth,
    }
}

/// Every view of `images` loaded in parallel (one "load" progress stage), in order; a view
/// that fails to load is its reason. `keep(view, rgb)` gets each loaded view's colours.
fn load_views<'a>(
    scene: &'a dyn ViewSource,
    images: &[&'a Image],
    opts: &ReconstructOptions,
    progress: &dyn Progress,
    keep: &(dyn Fn(&mut Loaded<'a>, Map2<[u8; 3]>) + Sync),
) -> Vec<Result<Loaded<'a>, String>> {
    progress.stage("load", images.len() as u64);
    let loaded = images
        .par_iter()
        .map(|image| {
            let r = load_view(scene, image, opts).map(|(mut v, rgb)| {
                keep(&mut v, rgb);
                v
            });
            progress.advance(1);
            r
        })
        .collect();
    progress.finish();
    loaded
}

/// A view's colours read from `scene` and checked against its calibration, at the output
/// resolution (`output_longer_side`, or the image's own), with the camera at that resolution.
pub(crate) fn load_rgb(
    scene: &dyn ViewSource,
    image: &Image,
    output_longer_side: Option<u32>,
) -> Result<(Camera, Map2<[u8; 3]>), String> {
    let camera = scene
        .model()
        .camera_of(image)
        .ok_or_else(|| format!("camera {} is not in cameras.txt", image.camera_id))?;
    let rgb = scene
        .load_rgb(image)
        .map_err(|e| retrofit_core::error_chain(e.as_ref()).to_string())?;
    if rgb.width() != camera.width as usize || rgb.height() != camera.height as usize {
        return Err(format!(
            "image {} is {}x{} but its calibration says {}x{}",
            image.name,
            rgb.width(),
            rgb.height(),
            camera.width,
            camera.height
        ));
    }
    let (camera, rgb) = match output_longer_side {
        Some(side) if side != camera.width.max(camera.height) => {
            let (w, h) = camera.size_with_longer_side(side);
            (
                camera.rescaled(w, h),
                resize_rgb(&rgb, w as usize, h as usize),
            )
        }
        _ => (camera.clone(), rgb),
    };
    Ok((camera, rgb))
}

/// [`load_rgb`] for a view loaded before (bit-identical), whose failure now is an error of
/// the run.
fn reload_rgb(
    scene: &dyn ViewSource,
    image: &Image,
    output_longer_side: Option<u32>,
) -> Result<Map2<[u8; 3]>, PipelineError> {
    load_rgb(scene, image, output_longer_side)
        .map(|(_, rgb)| rgb)
        .map_err(|why| PipelineError::Reload {
            view: image.name.clone(),
            why,
        })
}

/// A view loaded: what the run keeps of it ([`Loaded`], without a backbone input yet) and its
/// colours.
pub(crate) fn load_view<'a>(
    scene: &'a dyn ViewSource,
    image: &'a Image,
    opts: &ReconstructOptions,
) -> Result<(Loaded<'a>, Map2<[u8; 3]>), String> {
    let (camera, rgb) = load_rgb(scene, image, opts.output_longer_side)?;
    let depth_range = opts
        .depth_range
        .or_else(|| retrofit_stereo::depth_range_from_points(scene.model(), image));
    let v = Loaded {
        image,
        camera,
        low_size: (0, 0),
        depth_range,
    };
    Ok((v, rgb))
}

impl ImageCache<'_> {
    /// View `v`'s RGB at the backbone's resolution: held, or made again from its image
    /// (bit-identical).
    fn backbone_rgb(
        &self,
        v: &Loaded<'_>,
        opts: &ReconstructOptions,
    ) -> Result<Arc<Map2<[u8; 3]>>, PipelineError> {
        self.low.get_or_load(v.image.id, || {
            let rgb = reload_rgb(self.source, v.image, opts.output_longer_side)?;
            Ok(backbone_rgb(v, &rgb, opts, opts.mode == Mode::Dense))
        })
    }
}

/// A view's RGB at the backbone's resolution (`full`: the output resolution).
fn backbone_rgb(
    v: &Loaded<'_>,
    rgb: &Map2<[u8; 3]>,
    opts: &ReconstructOptions,
    full: bool,
) -> Map2<[u8; 3]> {
    let (w, h) = if full {
        (v.camera.width, v.camera.height)
    } else {
        v.camera.size_with_longer_side(opts.backbone_longer_side)
    };
    resize_rgb(rgb, w as usize, h as usize)
}

/// View `v`'s backbone input (loaded view `i`) with its RGB at the backbone's resolution;
/// without it, its image is left empty (a view the backbone is not to read).
pub(crate) fn backbone_input(
    i: usize,
    v: &Loaded<'_>,
    sources: &[usize],
    rgb: Option<&Map2<[u8; 3]>>,
) -> BackboneInput {
    let (w, h) = v.low_size;
    BackboneInput {
        index: i,
        name: v.image.name.clone(),
        rgb: match rgb {
            Some(rgb) => rgb_to_f32(rgb),
            None => Map2::filled(0, 0, [0.0; 3]),
        },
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

/// Each kept view's source views, as indices into `kept` (sources that were not kept dropped).
fn kept_neighbours<T>(kept: &[(usize, T)], sources: &[Vec<usize>]) -> Vec<Vec<usize>> {
    kept.iter()
        .map(|&(i, _)| {
            sources[i]
                .iter()
                .filter_map(|j| kept.iter().position(|(k, _)| k == j))
                .collect()
        })
        .collect()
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
