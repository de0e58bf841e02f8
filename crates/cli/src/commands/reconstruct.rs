//! `retrofit reconstruct SCENE --out cloud.ply`

use super::depth_folder::{self, DepthArgs, State};
use super::{Context, out, print_json};
use crate::args::PipelineArgs;
use crate::exit::BadInput;
use crate::progress::Bars;
use anyhow::{Context as _, Result};
use retrofit_pipeline::{BackboneKind, ReconstructOptions, Reconstruction};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene root in ETH3D layout.
    pub scene: PathBuf,
    /// Output point cloud (binary little-endian float32 PLY with colour and confidence).
    #[arg(long, required_unless_present = "no_fuse")]
    pub out: Option<PathBuf>,
    /// Calibration folder, if not dslr_calibration_undistorted/ or rig_calibration_undistorted/.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    #[command(flatten)]
    pub opts: PipelineArgs,
    #[command(flatten, next_help_heading = "Depth folder")]
    pub depth: DepthArgs,
    #[command(flatten)]
    pub viz: super::viz::VizArgs,
}

/// Run the pipeline, write the cloud and the dump; returns the result for the caller's report.
/// The per-view maps go through a temporary depth folder (see [`reconstruct_scene_with`]).
pub fn reconstruct_scene(
    scene_dir: &Path,
    calibration: Option<&Path>,
    args: &PipelineArgs,
    out_ply: &Path,
) -> Result<(retrofit_io::eth3d::Eth3dScene, Reconstruction)> {
    reconstruct_scene_with(
        scene_dir,
        calibration,
        args,
        Some(out_ply),
        &DepthArgs::default(),
        false,
    )
}

/// The shard of `--shard` (`None`: every view).
fn resolve_shard(depth: &DepthArgs) -> Result<Option<(usize, usize)>> {
    let Some(spec) = &depth.shard else {
        return Ok(None);
    };
    let bad = |e: retrofit_bench::BenchError| anyhow::Error::new(BadInput(e.to_string()));
    let spec: retrofit_bench::ShardSpec = spec.parse().map_err(bad)?;
    let env: retrofit_bench::Env = std::env::vars().collect();
    let (shard, source) = spec.resolve(&env, depth.shard_count).map_err(bad)?;
    tracing::info!("shard {shard} ({source})");
    Ok(Some((shard.index(), shard.count())))
}

/// The memory plan of the run (`retrofit_pipeline::plan_memory`) within `--max-memory-gib`
/// or the default budget: 75 % of physical memory, or the process's limit where it is lower.
fn memory_plan(
    scene: &retrofit_io::eth3d::Eth3dScene,
    opts: &ReconstructOptions,
    max_gib: Option<f64>,
) -> Result<retrofit_pipeline::MemoryPlan> {
    let (budget, source) = match max_gib {
        Some(g) => (
            retrofit_io::sysmem::gib_to_bytes(g)
                .map_err(|m| anyhow::Error::new(BadInput(format!("--max-memory-gib: {m}"))))?,
            "--max-memory-gib".to_string(),
        ),
        None => match retrofit_io::sysmem::default_budget() {
            Some(l) => (l.bytes, l.source.to_string()),
            None => (u64::MAX, "no limit known".to_string()),
        },
    };
    let plan = retrofit_pipeline::plan_memory(&scene.model, opts, budget).map_err(|e| {
        let hint = format!(
            "the budget is {source}; give a larger --max-memory-gib or a lower --resolution"
        );
        anyhow::Error::new(e).context(BadInput(hint))
    })?;
    tracing::debug!(
        "memory: the largest view {} needs about {:.2} GiB of the budget's {:.2} GiB ({source}); \
         {} views' images held",
        plan.largest_view,
        plan.peak_bytes as f64 / (1u64 << 30) as f64,
        plan.budget_bytes as f64 / (1u64 << 30) as f64,
        plan.images_in_memory
    );
    Ok(plan)
}

fn pipeline_error(e: retrofit_pipeline::PipelineError) -> anyhow::Error {
    let what = match flag_hint(&e) {
        Some(hint) => format!("reconstruction failed ({hint})"),
        None => "reconstruction failed".to_string(),
    };
    anyhow::Error::new(e).context(what)
}

/// [`reconstruct_scene`] with the depth folder's flags: each view's final maps are written
/// into the folder as soon as the view is done (`--depth-dir`, or a temporary folder next to
/// the output, removed at the end); views already complete there are skipped; `--shard`
/// computes one share of the views; fusion reads the maps back from the folder, unless
/// `--no-fuse` (then `out_ply` may be `None`).
pub fn reconstruct_scene_with(
    scene_dir: &Path,
    calibration: Option<&Path>,
    args: &PipelineArgs,
    out_ply: Option<&Path>,
    depth: &DepthArgs,
    stream: bool,
) -> Result<(retrofit_io::eth3d::Eth3dScene, Reconstruction)> {
    let mut opts = args.to_options()?;
    // the shard first: it is the cheapest to get wrong
    let shard = resolve_shard(depth)?;
    let scene = retrofit_io::eth3d::open_scene(scene_dir, calibration)?;
    with_oracle_depths(&scene, &mut opts)?;
    check_before_work(&scene, &opts, args, out_ply)?;
    opts.images_in_memory =
        Some(memory_plan(&scene, &opts, depth.max_memory_gib)?.images_in_memory);
    let (dir, temporary) = match (&depth.depth_dir, out_ply) {
        (Some(d), _) => (d.clone(), false),
        (None, Some(out)) => (depth_folder::temporary_dir(out), true),
        (None, None) => {
            return Err(BadInput("--no-fuse needs --depth-dir".into()).into());
        }
    };
    let folder = depth_folder::Folder::new(dir, temporary, &scene, args, &opts)?;
    let mine = depth_folder::shard_views(&folder, shard)?;
    let mut todo = std::collections::BTreeSet::new();
    let mut earlier = 0usize;
    if temporary {
        todo = mine;
    } else {
        for ((name, _), state) in folder.views.iter().zip(folder.scan()?) {
            if !mine.contains(name) {
                continue;
            }
            match state {
                State::Done | State::Failed(_) => earlier += 1,
                State::Missing => {
                    todo.insert(name.clone());
                }
                State::Damaged(e) => {
                    tracing::warn!(
                        "{}; computing view {name} again",
                        retrofit_core::error_chain(&e)
                    );
                    todo.insert(name.clone());
                }
            }
        }
    }
    tracing::info!(
        "reconstructing {} of {} views of {} ({} mode){}",
        todo.len(),
        scene.model.images.len(),
        scene_dir.display(),
        opts.mode,
        if earlier > 0 {
            format!("; {earlier} already in {}", folder.dir.display())
        } else {
            String::new()
        }
    );
    let bars = Bars::default();
    let mut rec = if todo.is_empty() {
        Reconstruction {
            cloud: retrofit_fuse::FusedCloud::default(),
            views: Vec::new(),
            maps: Vec::new(),
            times: retrofit_pipeline::StageTimes::default(),
            backbone: "(depth maps from the depth folder)".into(),
            uncertainty: None,
            selected_fraction: 0.0,
            sim3_residual_rms: None,
        }
    } else {
        // the backbone runs only where these views need it (a shard's, a resumed run's); the
        // source views' coarse depth comes from the folder's cache where another run left it,
        // and each prediction goes there as soon as it is made, so that the run holds a few
        let cache: Option<&dyn retrofit_pipeline::CoarseCache> = Some(&folder);
        let prepared =
            retrofit_pipeline::prepare_for(&scene, &opts, &bars, &|n| todo.contains(n), cache)
                .map_err(pipeline_error)?;
        let mut sink = depth_folder::Sink {
            folder: &folder,
            todo,
        };
        retrofit_pipeline::finish_to_sink(&prepared, &opts, &bars, &mut sink)
            .map_err(pipeline_error)?
    };
    if let Some(dir) = &args.output.dump {
        dump(&scene, &rec, dir)?;
    }
    let Some(out_ply) = out_ply.filter(|_| !depth.no_fuse) else {
        return Ok((scene, rec));
    };
    if shard.is_some() {
        // other shards' views may not be there yet
        let missing: Vec<&str> = folder
            .views
            .iter()
            .zip(folder.scan()?)
            .filter(|(_, s)| !matches!(s, State::Done | State::Failed(_)))
            .map(|((n, _), _)| n.as_str())
            .collect();
        if !missing.is_empty() {
            return Err(BadInput(format!(
                "cannot fuse: {} views are not in {} yet ({}); run the other shards, then \
                 `retrofit fuse`, or give --no-fuse",
                missing.len(),
                folder.dir.display(),
                missing.join(", ")
            ))
            .into());
        }
    }
    let t = std::time::Instant::now();
    let source = depth_folder::Source {
        folder: &folder,
        absent: std::collections::BTreeSet::new(),
    };
    if stream {
        rec.cloud.stats = fuse_to_ply(&scene, &opts, &source, &bars, out_ply)?;
    } else {
        rec.cloud = retrofit_pipeline::fuse_stored(&scene, &opts, &source, &bars)
            .map_err(pipeline_error)?;
    }
    rec.times.fuse_s = t.elapsed().as_secs_f64();
    rec.times.total_s += rec.times.fuse_s;
    if !stream {
        write_cloud(&rec.cloud, out_ply)?;
    }
    drop(folder);
    Ok((scene, rec))
}

/// The number of points of a reconstruction's cloud: the cloud's, or where it was streamed
/// into the PLY and not kept, the count written.
pub fn points_of(cloud: &retrofit_fuse::FusedCloud) -> usize {
    cloud.positions.len().max(cloud.stats.output_points)
}

/// Fuse the stored maps of `source` straight into the PLY `out_ply`, in bounded memory
/// (`retrofit_pipeline::fuse_stored_to`): each seed view's points go into the streaming PLY
/// writer as soon as the view is fused, or with --voxel into the out-of-core voxel grid
/// (spilled to a temporary folder next to `out_ply`), then into the writer. The bytes are
/// those of [`write_cloud`] of the in-memory cloud. Returns the fusion's statistics with
/// `output_points` the count written; an empty cloud is written and then refused (exit 1).
pub(crate) fn fuse_to_ply(
    scene: &retrofit_io::eth3d::Eth3dScene,
    opts: &ReconstructOptions,
    source: &dyn retrofit_pipeline::MapSource,
    bars: &Bars,
    out_ply: &Path,
) -> Result<retrofit_fuse::FuseStats> {
    use retrofit_io::ply_stream::{PlyLayout, PlyStreamWriter, PointBatch};
    // A device (`/dev/null`, `/dev/full`) cannot be seeked back to patch the vertex count: it
    // gets the in-memory cloud, which the atomic writer writes in place (directories and FIFOs
    // were refused before any work).
    if std::fs::metadata(out_ply).is_ok_and(|m| !m.is_file()) {
        let cloud =
            retrofit_pipeline::fuse_stored(scene, opts, source, bars).map_err(pipeline_error)?;
        write_cloud(&cloud, out_ply)?;
        return Ok(cloud.stats);
    }
    let mut writer = PlyStreamWriter::create(out_ply, PlyLayout::FUSED)?;
    let push = |w: &mut PlyStreamWriter, c: &retrofit_fuse::FusedCloud| {
        w.push(PointBatch {
            positions: &c.positions,
            colors: Some(&c.colors),
            confidence: Some(&c.confidence),
            normals: None,
        })
    };
    let mut stats = match opts.fuse.voxel_size.filter(|_| opts.fuse_cloud) {
        None => retrofit_pipeline::fuse_stored_to(
            scene,
            opts,
            source,
            bars,
            retrofit_pipeline::DEFAULT_MAPS_IN_MEMORY,
            &mut |part| Ok(push(&mut writer, part)?),
        )
        .map_err(pipeline_error)?,
        Some(voxel) => {
            let parent = match out_ply.parent() {
                Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
                _ => PathBuf::from("."),
            };
            let spill = retrofit_io::spill::SpillDir::new_in(&parent)?;
            let mut grid = retrofit_fuse::VoxelStream::new(
                retrofit_fuse::VoxelStreamOptions::new(voxel),
                true,
                spill,
            )?;
            let stats = retrofit_pipeline::fuse_stored_to(
                scene,
                opts,
                source,
                bars,
                retrofit_pipeline::DEFAULT_MAPS_IN_MEMORY,
                &mut |part| Ok(grid.push(part)?),
            )
            .map_err(pipeline_error)?;
            grid.finish(|c| push(&mut writer, &c))?;
            stats
        }
    };
    let written = writer.finish()?;
    stats.output_points = written as usize;
    if written == 0 {
        return Err(empty_cloud(out_ply));
    }
    Ok(stats)
}

/// Write the fused cloud; an empty cloud is written and then refused (exit 1).
pub(crate) fn write_cloud(fused: &retrofit_fuse::FusedCloud, out_ply: &Path) -> Result<()> {
    let cloud = retrofit_io::ply::PointCloud {
        positions: fused.positions.clone(),
        colors: Some(fused.colors.clone()),
        normals: None,
        confidence: Some(fused.confidence.clone()),
    };
    retrofit_io::ply::write_ply(out_ply, &cloud)?;
    if cloud.positions.is_empty() {
        return Err(empty_cloud(out_ply));
    }
    Ok(())
}

/// The error of an empty cloud, once its (empty) PLY is written: COLMAP's fusion warns and fails
/// on an empty cloud too, and the run exits 1 so that a script notices.
fn empty_cloud(out_ply: &Path) -> anyhow::Error {
    tracing::warn!(
        "the reconstruction has no points: {} written empty",
        out_ply.display()
    );
    BadInput(format!(
        "the reconstruction yielded 0 points ({} is empty): check the depth range and the \
         views' overlap",
        out_ply.display()
    ))
    .into()
}

/// For `--backbone oracle`: every view's GT depth from the scene's `ground_truth_depth/`, or a
/// bad-input error naming the first view without one.
pub fn with_oracle_depths(
    scene: &retrofit_io::eth3d::Eth3dScene,
    opts: &mut ReconstructOptions,
) -> Result<()> {
    let BackboneKind::Oracle { depths } = &mut opts.backbone else {
        return Ok(());
    };
    let mut maps = std::collections::HashMap::new();
    for image in scene.views() {
        let Some(d) = scene.read_gt_depth(image)? else {
            return Err(BadInput(format!(
                "--backbone oracle needs GT depth, and {} has none for view {} (only scenes \
                 with ground_truth_depth/, such as `retrofit synth` writes, have it)",
                scene.root.display(),
                image.name
            ))
            .into());
        };
        maps.insert(image.name.clone(), d);
    }
    *depths = std::sync::Arc::new(retrofit_backbone::GtDepths(maps));
    Ok(())
}

/// The flag that addresses a pipeline error, if one does (library messages name no flags).
fn flag_hint(e: &retrofit_pipeline::PipelineError) -> Option<&'static str> {
    #[cfg(feature = "onnx")]
    use retrofit_onnx::OnnxError as O;
    use retrofit_pipeline::PipelineError as P;
    match e {
        P::NoDepthRange => Some("give --depth-range NEAR,FAR"),
        #[cfg(feature = "onnx")]
        P::Backbone(b) => match b.downcast_ref::<O>() {
            Some(O::Model { .. }) => Some("check --model"),
            Some(O::ProviderUnavailable { .. }) => {
                Some("see --onnx-provider; without --onnx-provider-strict it falls back to the CPU")
            }
            _ => None,
        },
        _ => None,
    }
}

/// Everything that can be refused before the reconstruction runs: the output path (its
/// folder exists; it is none of the run's inputs: the calibration, images, GT, the ONNX model,
/// the weights), the resolutions against the images, and the memory the views need against
/// what this process may allocate.
pub(crate) fn check_before_work(
    scene: &retrofit_io::eth3d::Eth3dScene,
    opts: &ReconstructOptions,
    args: &PipelineArgs,
    out_ply: Option<&Path>,
) -> Result<()> {
    let bad = |m: String| anyhow::Error::new(BadInput(m));
    let root = &scene.root;
    let fixed = [
        root.join("images"),
        root.join("ground_truth_depth"),
        root.join("dslr_scan_eval"),
        scene.calibration_dir.clone(),
    ];
    let mut inputs: Vec<&Path> = fixed.iter().map(PathBuf::as_path).collect();
    if let BackboneKind::Onnx { model } = &opts.backbone {
        inputs.push(model);
    }
    if let Some(w) = &args.select.weights {
        inputs.push(w);
    }
    let images: Vec<PathBuf> = scene
        .views()
        .into_iter()
        .map(|i| scene.image_path(i))
        .collect();
    inputs.extend(images.iter().map(PathBuf::as_path));
    if let Some(out_ply) = out_ply {
        retrofit_io::paths::check_output_path(out_ply, &inputs)?;
    }
    let cams: Vec<(u32, u32)> = scene
        .views()
        .into_iter()
        .filter_map(|i| scene.model.camera_of(i))
        .map(|c| (c.width, c.height))
        .collect();
    opts.check_against_images(cams.iter().copied())
        .map_err(|e| bad(e.to_string()))?;
    super::eval::memory_guard(
        None,
        opts.memory_lower_bound(&cams),
        "the reconstruction (at the least)",
    )
}

/// Per-view inspection images.
fn dump(scene: &retrofit_io::eth3d::Eth3dScene, rec: &Reconstruction, dir: &Path) -> Result<()> {
    use retrofit_io::depth::{write_depth_png, write_mask_png, write_pfm, write_scalar_png};
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for m in &rec.maps {
        let stem = Path::new(&m.name).file_stem().map_or_else(
            || m.name.replace('/', "_"),
            |s| s.to_string_lossy().into_owned(),
        );
        let p = |suffix: &str| dir.join(format!("{stem}.{suffix}"));
        // A common colour range for every depth map of the view.
        let range = retrofit_viz::thumbs::depth_range(&m.depth);
        retrofit_io::eth3d::write_image_rgb(&p("image.png"), &m.rgb)?;
        write_depth_png(&p("coarse_depth.png"), &m.coarse_depth, range)?;
        write_scalar_png(&p("entropy.png"), &m.entropy, (0.0, 1.0))?;
        if let Some(s) = &m.score {
            write_scalar_png(&p("score.png"), s, (0.0, 1.0))?;
        }
        if let Some(sel) = &m.selected {
            write_mask_png(&p("selected.png"), sel)?;
        }
        if let Some(r) = &m.refined {
            write_depth_png(&p("refined_depth.png"), r, range)?;
        }
        write_depth_png(&p("depth.png"), &m.depth, range)?;
        write_pfm(&p("depth.pfm"), &m.depth)?;
        if let Some(gt_path) = scene.gt_depth_path(&m.image) {
            let gt = retrofit_io::depth::read_depth_raw(
                &gt_path,
                m.camera.width as usize,
                m.camera.height as usize,
            );
            match gt {
                Ok(gt) if gt.width() == m.depth.width() => {
                    let err = retrofit_pipeline::stats::relative_error(&m.depth, &gt);
                    write_scalar_png(&p("error.png"), &err, (0.0, 0.05))?;
                }
                Ok(_) => tracing::warn!(
                    "{}: GT depth size differs from the output resolution; no error map",
                    m.name
                ),
                Err(e) => tracing::warn!("{e}; no error map"),
            }
        }
    }
    Ok(())
}

pub fn summary_json(rec: &Reconstruction) -> serde_json::Value {
    json!({
        "backbone": rec.backbone,
        "uncertainty": rec.uncertainty,
        "points": points_of(&rec.cloud),
        "selected_fraction": rec.selected_fraction,
        "selected_pixels": rec.views.iter().map(|v| v.selected_pixels).sum::<usize>(),
        "times_s": rec.times,
        "sim3_residual_rms": rec.sim3_residual_rms,
        "views": rec.views,
    })
}

pub fn print_summary(rec: &Reconstruction) {
    let t = &rec.times;
    out(format!("backbone      {}", rec.backbone));
    if let Some(u) = &rec.uncertainty {
        match u {
            retrofit_core::UncertaintySource::LogitEntropy { channels } => {
                out(format!(
                    "uncertainty   softmax entropy over {channels} channels"
                ));
            }
            retrofit_core::UncertaintySource::Confidence => {
                out("uncertainty   derived from confidence (the model exposes no head features)");
            }
        }
    }
    let used = rec.views.iter().filter(|v| v.skipped.is_none()).count();
    out(format!(
        "views         {used} used, {} skipped",
        rec.views.len() - used
    ));
    for v in rec.views.iter().filter(|v| v.skipped.is_some()) {
        out(format!(
            "  skipped     {}: {}",
            v.name,
            v.skipped.as_deref().unwrap_or("")
        ));
    }
    out(format!(
        "selected      {:.1} % of pixels",
        100.0 * rec.selected_fraction
    ));
    out(format!("points        {}", points_of(&rec.cloud)));
    out(format!(
        "time          {:.1} s (load {:.1}, backbone {:.1}, select {:.1}, refine {:.1}, gate {:.2}, fuse {:.1})",
        t.total_s, t.load_s, t.backbone_s, t.select_s, t.refine_s, t.gate_s, t.fuse_s
    ));
    if let Some(r) = rec.sim3_residual_rms {
        out(format!("sim3 residual {r:.4} m (RMS, camera centres)"));
    }
}

pub fn run(ctx: &Context, mut args: Args) -> Result<()> {
    args.viz.check()?;
    args.opts.output.keep_maps |= args.viz.keeps_maps();
    let out_ply = args.out.as_deref().filter(|_| !args.depth.no_fuse);
    // the cloud is streamed into the PLY unless a recording or report needs it in memory
    let stream = !args.viz.keeps_maps();
    let (scene, rec) = reconstruct_scene_with(
        &args.scene,
        args.calibration.as_deref(),
        &args.opts,
        out_ply,
        &args.depth,
        stream,
    )?;
    let title = format!("retrofit reconstruct {}", args.scene.display());
    let written = super::viz::write_reconstruction(&args.viz, &scene, &rec, &title, Vec::new())?;
    if ctx.json {
        let mut v = summary_json(&rec);
        v["out"] = json!(out_ply);
        v["depth_dir"] = json!(args.depth.depth_dir);
        v["written"] = super::viz::written_json(&written);
        return print_json(&v);
    }
    print_summary(&rec);
    match out_ply {
        Some(p) => out(format!("wrote         {}", p.display())),
        None => out(format!(
            "depth maps    {}",
            args.depth
                .depth_dir
                .as_deref()
                .unwrap_or(Path::new(""))
                .display()
        )),
    }
    super::viz::print_written(&written);
    Ok(())
}
