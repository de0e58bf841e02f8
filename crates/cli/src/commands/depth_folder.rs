//! The depth folder of `reconstruct --depth-dir` and `fuse` (layout: `retrofit_io::depthdir`).
//!
//! - **What a view's maps depend on.** Every sidecar stores the depth-affecting flags of the run
//!   (`options`, by their long names: `mode`, `backbone-resolution`, …; not the fusion flags
//!   `--voxel`, `--min-consistent-views`, `--fuse-max-depth-error` and
//!   `--fuse-max-reproj-error`, nor `--dump`) and a fingerprint of the inputs:
//!   the calibration files' bytes, every image's name, size and modification time, the ONNX model's
//!   and the `--weights` files' size and modification time, the resolved pipeline options and the
//!   retrofit version. A folder whose sidecars differ is refused, naming what differs.
//! - **Resume.** A run skips every view whose sidecar matches and whose checksums hold,
//!   recomputes truncated or corrupted ones, and refuses a folder made for other options or
//!   another scene.
//! - **Shards.** `--shard I/N` computes the views that the greedy LPT assignment of
//!   `retrofit_bench::assign` gives shard I: views weighted by their pixel count (width × height
//!   of the output maps), heaviest first, each to the least-loaded shard (ties: the view name,
//!   then the lowest shard index). Every shard computes the same assignment from the scene.
//! - **Fusion** reads the maps back from the folder (`retrofit_pipeline::fuse_stored`), so a run
//!   with the folder and `retrofit fuse` give the same bits.

use crate::args::PipelineArgs;
use crate::exit::BadInput;
use anyhow::{Context as _, Result};
use retrofit_core::{Image, Map2};
use retrofit_io::coarse_cache::CachedPrediction;
use retrofit_io::depthdir::{self, DepthDirError, DepthDirErrorKind, Expected, Fingerprint};
use retrofit_io::eth3d::Eth3dScene;
use retrofit_pipeline::{BackboneKind, Mode, ReconstructOptions, StoreError};
use serde_json::{Value, json};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// `--depth-dir`, `--shard`, `--shard-count`, `--no-fuse` of `reconstruct`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct DepthArgs {
    /// Folder for every view's final depth and confidence maps, written as soon as the view is
    /// done; a rerun with the same arguments skips the views already there (default: a
    /// temporary folder next to --out, removed at the end).
    #[arg(long)]
    pub depth_dir: Option<PathBuf>,
    /// Compute only this share of the views: I/N (0-based index I of N shards; views assigned
    /// by pixel count, see the README), or auto (a Slurm array job's or a Kubernetes Indexed
    /// Job's index). Needs --depth-dir.
    #[arg(long, requires = "depth_dir")]
    pub shard: Option<String>,
    /// The number of shards, for --shard auto in a Kubernetes Indexed Job (its completions).
    #[arg(long, requires = "shard")]
    pub shard_count: Option<usize>,
    /// Stop after the per-view stage: the depth folder is the result (fuse it with
    /// `retrofit fuse`). Needs --depth-dir.
    #[arg(long, requires = "depth_dir")]
    pub no_fuse: bool,
    /// Memory budget in GiB (default: 75 % of physical memory, or less where `ulimit` or the
    /// cgroup allow less). A view that cannot be worked within it is refused before any work,
    /// with the estimate; the run holds a few views' images, never all (see the README).
    #[arg(
        long = "max-memory-gib",
        visible_alias = "max-memory",
        value_name = "GIB"
    )]
    pub max_memory_gib: Option<f64>,
}

/// The flags a view's maps depend on, by their long names (`null`: not given). `fuse` replays
/// them ([`replay_options`]); the fingerprint's resolved options catch a flag missing here.
pub fn depth_options_json(a: &PipelineArgs) -> Value {
    fn s<T: std::fmt::Display>(v: Option<T>) -> Value {
        v.map_or(Value::Null, |v| Value::String(v.to_string()))
    }
    let (b, sel, r, o) = (&a.backbone, &a.select, &a.refine, &a.output);
    let backbone = match b.backbone {
        crate::args::BackboneArg::PlaneSweep => "plane-sweep",
        crate::args::BackboneArg::Onnx => "onnx",
        crate::args::BackboneArg::Oracle => "oracle",
    };
    #[cfg_attr(not(feature = "onnx"), allow(unused_mut))]
    let mut flags = json!({
        "mode": b.mode.to_string(),
        "backbone": backbone,
        "model": s(b.model.as_ref().map(|p| p.display())),
        "backbone-resolution": b.backbone_resolution.to_string(),
        "num-depths": b.num_depths.to_string(),
        "dense-window": s(b.dense_window),
        "depth-range": s(b.depth_range.map(|(n, f)| format!("{n},{f}"))),
        "align-centres-only": b.align_centres_only,
        "selector": sel.selector.to_string(),
        "fraction": s(sel.fraction),
        "alpha": s(sel.alpha),
        "weights": s(sel.weights.as_ref().map(|p| p.display())),
        "refine-radius": r.refine_radius.to_string(),
        "refine-neighbour-radius": s(r.refine_neighbour_radius),
        "refine-window": r.refine_window.to_string(),
        "refine-stride": r.refine_stride.to_string(),
        "wide-search-threshold": r.wide_search_threshold.to_string(),
        "wide-search-min-std": r.wide_search_min_std.to_string(),
        "wide-stride": r.wide_stride.to_string(),
        "refine-tile": r.refine_tile.to_string(),
        "coarse-smooth": s(r.coarse_smooth),
        "no-polish": r.no_polish,
        "polish-sub-steps": s(r.polish_sub_steps),
        "polish-radius": s(r.polish_radius),
        "polish-window": s(r.polish_window),
        "polish-max-cost": s(r.polish_max_cost),
        "polish-keep-rejected": r.polish_keep_rejected,
        "polish-recentre": s(r.polish_recentre),
        "refine-planes": s(r.refine_planes.map(planes_name)),
        "polish-planes": s(r.polish_planes.map(planes_name)),
        "polish-slope-quantum": s(r.polish_slope_quantum),
        "polish-max-slant": s(r.polish_max_slant),
        "polish-fit-tolerance": s(r.polish_fit_tolerance),
        "polish-keep-margin": s(r.polish_keep_margin),
        "polish-edge-max-cost": s(r.polish_edge_max_cost),
        "polish-edge-tolerance": s(r.polish_edge_tolerance),
        "polish-edge-neighbours": s(r.polish_edge_neighbours),
        "fusion": a.fuse.fusion.to_string(),
        "resolution": s(o.resolution),
    });
    #[cfg(feature = "onnx")]
    {
        flags["onnx-provider"] = Value::String(b.onnx_provider.to_string());
    }
    flags
}

/// The value of `--polish-planes` / `--refine-planes`.
fn planes_name(p: crate::args::PlanesArg) -> &'static str {
    match p {
        crate::args::PlanesArg::Fronto => "fronto",
        crate::args::PlanesArg::Slanted => "slanted",
    }
}

/// The pipeline flags of a folder's `options` (as [`depth_options_json`] wrote them), parsed
/// as the command line would be.
pub fn replay_options(options: &Value, path: &Path) -> Result<PipelineArgs> {
    #[derive(clap::Parser)]
    struct Replay {
        #[command(flatten)]
        opts: PipelineArgs,
    }
    let bad = |m: String| anyhow::Error::new(BadInput(format!("{}: {m}", path.display())));
    let obj = options
        .as_object()
        .ok_or_else(|| bad("the sidecar's options are not an object".into()))?;
    let mut argv = vec!["retrofit".to_string()];
    for (k, v) in obj {
        match v {
            Value::Null | Value::Bool(false) => {}
            Value::Bool(true) => argv.push(format!("--{k}")),
            Value::String(s) => {
                argv.push(format!("--{k}"));
                argv.push(s.clone());
            }
            other => return Err(bad(format!("option {k:?} has the value {other}"))),
        }
    }
    let r = <Replay as clap::Parser>::try_parse_from(&argv)
        .map_err(|e| bad(format!("the sidecar's options do not parse: {e}")))?;
    Ok(r.opts)
}

/// The resolved options the maps depend on (every field but fusion, output and weights,
/// which are covered by the flags and the files' identities).
fn resolved_depth_options(o: &ReconstructOptions) -> String {
    // where the ONNX model runs changes its bits, the strictness of that choice does not
    #[cfg(feature = "onnx")]
    let onnx = {
        let mut onnx = o.onnx.clone();
        onnx.provider_strict = false;
        format!("{onnx:?}")
    };
    #[cfg(not(feature = "onnx"))]
    let onnx = "no onnx";
    format!(
        "{:?} {:?}",
        (
            o.mode,
            &o.backbone,
            o.backbone_longer_side,
            o.output_longer_side,
            o.depth_range,
            o.num_sources,
            &o.plane_sweep,
            o.dense_num_depths,
        ),
        (
            o.dense_window,
            &onnx,
            o.align_keypoints,
            &o.select,
            &o.refine,
            o.fusion,
            o.coarse_smooth_tolerance,
            &o.polish,
        )
    )
}

/// The size of view `image`'s stored maps: the output resolution, or the backbone's in coarse
/// mode.
fn map_size(
    scene: &Eth3dScene,
    image: &Image,
    opts: &ReconstructOptions,
) -> Option<(usize, usize)> {
    let cam = scene.model.camera_of(image)?;
    let cam = match opts.output_longer_side {
        Some(side) if side != cam.width.max(cam.height) => {
            let (w, h) = cam.size_with_longer_side(side);
            cam.rescaled(w, h)
        }
        _ => cam.clone(),
    };
    let (w, h) = match opts.mode {
        Mode::Coarse => cam.size_with_longer_side(opts.backbone_longer_side),
        Mode::Sparse | Mode::Dense => (cam.width, cam.height),
    };
    Some((w as usize, h as usize))
}

/// What a view of the folder is.
#[derive(Debug)]
pub enum State {
    /// Complete and valid.
    Done,
    /// Tried: it produced no depth map (why).
    Failed(String),
    Missing,
    /// Truncated, corrupted or unreadable (the error names the file).
    Damaged(DepthDirError),
}

/// A depth folder for one scene and one set of options.
pub struct Folder {
    pub dir: PathBuf,
    fingerprint: Fingerprint,
    options: Value,
    /// Every view of the scene with a camera, in the scene's order: name and map size.
    pub views: Vec<(String, (usize, usize))>,
    /// The fingerprint's digest, for the coarse-depth cache.
    digest: String,
    run_id: String,
    /// Removed when dropped (the temporary folder of a run without --depth-dir).
    temporary: bool,
}

impl Drop for Folder {
    fn drop(&mut self) {
        if self.temporary
            && let Err(e) = std::fs::remove_dir_all(&self.dir)
        {
            tracing::warn!(
                "removing the temporary depth folder {}: {e}",
                self.dir.display()
            );
        }
    }
}

impl Folder {
    /// The folder `dir` for `scene` reconstructed with `args` (resolved into `opts`).
    pub fn new(
        dir: PathBuf,
        temporary: bool,
        scene: &Eth3dScene,
        args: &PipelineArgs,
        opts: &ReconstructOptions,
    ) -> Result<Self> {
        let mut fp = Fingerprint::new();
        for f in [
            "cameras.txt",
            "images.txt",
            "points3D.txt",
            "cameras.bin",
            "images.bin",
            "points3D.bin",
        ] {
            let p = scene.calibration_dir.join(f);
            if p.is_file() {
                let bytes =
                    std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
                fp.add("calibration", f.as_bytes());
                fp.add("calibration", &bytes);
            }
        }
        let mut views = Vec::new();
        for image in scene.views() {
            fp.add("images", image.name.as_bytes());
            let p = scene.image_path(image);
            if p.exists() {
                fp.add_file_identity("images", &p)?;
            }
            if let Some(size) = map_size(scene, image, opts) {
                views.push((image.name.clone(), size));
            }
        }
        if let BackboneKind::Onnx { model } = &opts.backbone {
            fp.add_file_identity("model", model)?;
        }
        if let Some(w) = &args.select.weights {
            for f in ["selector.json", "gate.json"] {
                fp.add_file_identity("weights", &w.join(f))?;
            }
        }
        fp.add("pipeline", resolved_depth_options(opts).as_bytes());
        fp.add("version", env!("CARGO_PKG_VERSION").as_bytes());
        Ok(Self {
            dir,
            digest: fp.digest(),
            fingerprint: fp,
            options: depth_options_json(args),
            views,
            run_id: depthdir::WrittenBy::new_run_id(),
            temporary,
        })
    }

    fn expected(&self, size: (usize, usize)) -> Expected<'_> {
        Expected {
            width: size.0,
            height: size.1,
            fingerprint: &self.fingerprint,
            options: &self.options,
        }
    }

    fn size_of(&self, name: &str) -> Option<(usize, usize)> {
        self.views.iter().find(|(n, _)| n == name).map(|v| v.1)
    }

    /// The state of every view (in [`Self::views`]' order). A view made for other inputs or
    /// options, or in another format version, is an error: the folder is not this run's.
    pub fn scan(&self) -> Result<Vec<State>> {
        let list: Vec<(&str, Expected<'_>)> = self
            .views
            .iter()
            .map(|(n, s)| (n.as_str(), self.expected(*s)))
            .collect();
        let scanned = depthdir::scan_dir(&self.dir, &list);
        let mut out = Vec::with_capacity(list.len());
        let fatal = |e: &DepthDirError| {
            matches!(
                e.kind(),
                DepthDirErrorKind::Mismatch | DepthDirErrorKind::FormatVersion
            )
        };
        let refuse = |e: DepthDirError| {
            anyhow::Error::new(e).context(BadInput(format!(
                "the depth folder {} was made for another scene, other options or another \
                 format version (use another folder)",
                self.dir.display()
            )))
        };
        for ((name, expect), (_, status)) in list.iter().zip(scanned) {
            let state = match status {
                depthdir::ViewStatus::Complete(_) => State::Done,
                depthdir::ViewStatus::Missing => {
                    match depthdir::read_failed(&self.dir, name, expect) {
                        Ok(Some(why)) => State::Failed(why),
                        Ok(None) => State::Missing,
                        Err(e) if fatal(&e) => return Err(refuse(e)),
                        Err(e) => State::Damaged(e),
                    }
                }
                depthdir::ViewStatus::Invalid(e) if fatal(&e) => return Err(refuse(e)),
                depthdir::ViewStatus::Invalid(e) => State::Damaged(e),
            };
            out.push(state);
        }
        Ok(out)
    }

    /// Write view `name`'s maps.
    fn store(
        &self,
        name: &str,
        depth: &Map2<f32>,
        confidence: &Map2<f32>,
    ) -> Result<(), StoreError> {
        let maps = depthdir::ViewMaps {
            depth: depth.clone(),
            confidence: confidence.clone(),
            normal: None,
        };
        depthdir::write_view(
            &self.dir,
            name,
            &maps,
            &self.fingerprint,
            &self.options,
            &depthdir::WrittenBy::now(self.run_id.clone()),
        )?;
        Ok(())
    }

    fn store_failed(&self, name: &str, why: &str) -> Result<(), StoreError> {
        depthdir::write_failed(
            &self.dir,
            name,
            &self.fingerprint,
            &self.options,
            why,
            &depthdir::WrittenBy::now(self.run_id.clone()),
        )?;
        Ok(())
    }
}

/// The backbone-prediction cache of the folder (`DIR/.coarse/`, see
/// `retrofit_io::coarse_cache`): a damaged or foreign entry is predicted again (with a
/// warning), a failed write only warned about (the cache saves time; no map depends on it).
impl retrofit_pipeline::CoarseCache for Folder {
    fn get(&self, name: &str) -> Option<CachedPrediction> {
        match retrofit_io::coarse_cache::read_coarse(&self.dir, name, &self.digest) {
            Ok(m) => m,
            Err(e) => {
                tracing::warn!(
                    "{}; running the backbone on view {name} again",
                    retrofit_core::error_chain(&e)
                );
                None
            }
        }
    }
    fn put(&self, name: &str, prediction: &CachedPrediction) {
        if let Err(e) =
            retrofit_io::coarse_cache::write_coarse(&self.dir, name, prediction, &self.digest)
        {
            tracing::warn!(
                "caching the backbone's prediction of view {name}: {}",
                retrofit_core::error_chain(&e)
            );
        }
    }
}

/// The views of `folder` that shard `index` of `count` computes (all for `None`).
pub fn shard_views(folder: &Folder, shard: Option<(usize, usize)>) -> Result<BTreeSet<String>> {
    let Some((index, count)) = shard else {
        return Ok(folder.views.iter().map(|v| v.0.clone()).collect());
    };
    let items: Vec<retrofit_bench::Item> = folder
        .views
        .iter()
        .map(|(n, (w, h))| retrofit_bench::Item::new(n.clone(), (*w as u64) * (*h as u64)))
        .collect();
    let mine = retrofit_bench::items_of(&items, index, count)
        .map_err(|e| anyhow::Error::new(BadInput(e.to_string())))?;
    Ok(mine
        .into_iter()
        .map(|i| folder.views[i].0.clone())
        .collect())
}

/// The pipeline's sink: writes each wanted view into the folder.
pub struct Sink<'f> {
    pub folder: &'f Folder,
    pub todo: BTreeSet<String>,
}

impl retrofit_pipeline::ViewSink for Sink<'_> {
    fn wants(&self, name: &str) -> bool {
        self.todo.contains(name)
    }
    fn done(
        &mut self,
        name: &str,
        depth: &Map2<f32>,
        confidence: &Map2<f32>,
    ) -> Result<(), StoreError> {
        self.folder.store(name, depth, confidence)
    }
    fn failed(&mut self, name: &str, why: &str) -> Result<(), StoreError> {
        self.folder.store_failed(name, why)
    }
}

/// The pipeline's map source: reads views back from the folder; `absent` views (missing,
/// allowed by `fuse --allow-missing`) and failed ones have no maps.
pub struct Source<'f> {
    pub folder: &'f Folder,
    pub absent: BTreeSet<String>,
}

impl retrofit_pipeline::MapSource for Source<'_> {
    fn maps(&self, name: &str) -> Result<Option<retrofit_pipeline::StoredMaps>, StoreError> {
        if self.absent.contains(name) {
            return Ok(None);
        }
        let Some(size) = self.folder.size_of(name) else {
            return Ok(None);
        };
        let expect = self.folder.expected(size);
        if depthdir::read_failed(&self.folder.dir, name, &expect)?.is_some() {
            return Ok(None);
        }
        let m = depthdir::read_view(&self.folder.dir, name, &expect)?;
        Ok(Some((m.depth, m.confidence)))
    }
    /// Without reading the maps: a view of the scene that is not left out and has no failure
    /// marker (its maps are read, and checked, when fusion needs them).
    fn has_maps(&self, name: &str) -> Result<bool, StoreError> {
        if self.absent.contains(name) {
            return Ok(false);
        }
        let Some(size) = self.folder.size_of(name) else {
            return Ok(false);
        };
        let expect = self.folder.expected(size);
        Ok(depthdir::read_failed(&self.folder.dir, name, &expect)?.is_none())
    }
}

/// A fresh temporary depth folder next to `out` (removed when its [`Folder`] is dropped).
pub fn temporary_dir(out: &Path) -> PathBuf {
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    parent.join(format!(
        ".retrofit-depth.{}",
        depthdir::WrittenBy::new_run_id()
    ))
}
