//! `retrofit reconstruct SCENE --out cloud.ply`

use super::{Context, out, print_json};
use crate::exit::BadInput;
use crate::progress::Bars;
use anyhow::{Context as _, Result};
use retrofit_core::Map2;
use retrofit_pipeline::{BackboneKind, Mode, ReconstructOptions, Reconstruction};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene root in ETH3D layout.
    pub scene: PathBuf,
    /// Output point cloud (binary little-endian float32 PLY with colour and confidence).
    #[arg(long)]
    pub out: PathBuf,
    /// Calibration folder, if not dslr_calibration_undistorted/ or rig_calibration_undistorted/.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    #[command(flatten)]
    pub opts: PipelineArgs,
}

/// Pipeline options shared by `reconstruct` and `demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct PipelineArgs {
    /// sparse (backbone + sparse refinement, default), coarse (backbone only) or dense (full-resolution sweep).
    #[arg(long, default_value = "sparse")]
    pub mode: String,
    /// plane-sweep (embedded default) or onnx (needs --model).
    #[arg(long, default_value = "plane-sweep")]
    pub backbone: String,
    /// ONNX model with the VGGT contract (for --backbone onnx).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Longer image side of the backbone's input.
    #[arg(long, default_value_t = 512)]
    pub backbone_resolution: u32,
    /// Longer side of the output depth maps (default: the images' own resolution).
    #[arg(long)]
    pub resolution: Option<u32>,
    /// Depth range NEAR,FAR in metres (default: from the sparse points).
    #[arg(long, value_parser = parse_range)]
    pub depth_range: Option<(f64, f64)>,
    /// Selector: entropy, mixture-entropy, edge, learned, random, all.
    #[arg(long)]
    pub selector: Option<String>,
    /// Fraction of pixels to refine (top-k by score), e.g. 0.15.
    #[arg(long)]
    pub fraction: Option<f64>,
    /// Threshold α on the calibrated score instead of a fraction (the paper's H > α).
    #[arg(long, conflicts_with = "fraction")]
    pub alpha: Option<f32>,
    /// Fusion of coarse and refined depth: gated (default), direct, entropy.
    #[arg(long)]
    pub fusion: Option<String>,
    /// Depth hypotheses of the backbone's plane sweep.
    #[arg(long)]
    pub num_depths: Option<usize>,
    /// ZNCC window side of --mode dense (default: the backbone's window in pixels).
    #[arg(long)]
    pub dense_window: Option<usize>,
    /// The sparse refiner's search radius around each candidate depth, in coarse planes.
    #[arg(long)]
    pub refine_radius: Option<usize>,
    /// ... and around the neighbouring cells' depths (at most --refine-radius).
    #[arg(long)]
    pub refine_neighbour_radius: Option<usize>,
    /// The sparse refiner's ZNCC window side at full resolution (odd).
    #[arg(long)]
    pub refine_window: Option<usize>,
    /// The sparse refiner's coarse-to-fine stride in lattice steps (1 = every step).
    #[arg(long)]
    pub refine_stride: Option<usize>,
    /// The sparse refiner's wide search: pixels whose best local cost (1 − ZNCC) stays above
    /// this are searched over every coarse plane too (≥ 2 disables it).
    #[arg(long)]
    pub wide_search_threshold: Option<f32>,
    /// ... and only where the reference window's intensity std is at least this (grey in [0, 1]).
    #[arg(long)]
    pub wide_search_min_std: Option<f32>,
    /// The wide search scores every n-th coarse plane, then searches around the best.
    #[arg(long)]
    pub wide_stride: Option<usize>,
    /// The sparse refiner's work tiles, in low-resolution cells per side: a tile's cells share
    /// the warps of their common candidate planes (speed only, results are unchanged).
    #[arg(long)]
    pub refine_tile: Option<usize>,
    /// Voxel size in metres for downsampling the fused cloud.
    #[arg(long)]
    pub voxel: Option<f64>,
    /// Write per-view PNGs (image, coarse depth, entropy, selection, refined depth, error vs GT) and PFMs here.
    #[arg(long)]
    pub dump: Option<PathBuf>,
    /// With --backbone onnx, align the prediction to the calibration on the camera centres
    /// only (by default the sparse keypoints' points3D are used as well).
    #[arg(long)]
    pub align_centres_only: bool,
    /// Folder with selector.json and gate.json to use instead of the committed weights (e.g.
    /// the output of `retrofit train-gate --out DIR`).
    #[arg(long)]
    pub weights: Option<PathBuf>,
}

/// The selector model and gate of `dir` (selector.json, gate.json).
pub fn read_weights(dir: &Path) -> Result<(retrofit_select::LearnedModel, retrofit_select::Gate)> {
    let read = |name: &str| -> Result<String> {
        let p = dir.join(name);
        std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))
    };
    let model = retrofit_select::load_weights_json(&read("selector.json")?)
        .with_context(|| format!("{}", dir.join("selector.json").display()))?;
    let gate = retrofit_select::load_weights_json(&read("gate.json")?)
        .with_context(|| format!("{}", dir.join("gate.json").display()))?;
    Ok((model, gate))
}

fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or("expected NEAR,FAR")?;
    let a: f64 = a.trim().parse().map_err(|e| format!("{a}: {e}"))?;
    let b: f64 = b.trim().parse().map_err(|e| format!("{b}: {e}"))?;
    Ok((a, b))
}

impl PipelineArgs {
    pub fn to_options(&self) -> Result<ReconstructOptions> {
        let bad = |m: String| anyhow::Error::new(BadInput(m));
        let mut o = ReconstructOptions {
            mode: self.mode.parse::<Mode>().map_err(bad)?,
            backbone_longer_side: self.backbone_resolution,
            output_longer_side: self.resolution,
            depth_range: self.depth_range,
            keep_maps: self.dump.is_some(),
            align_keypoints: !self.align_centres_only,
            ..ReconstructOptions::default()
        };
        o.backbone = match self.backbone.as_str() {
            "plane-sweep" | "planesweep" => BackboneKind::PlaneSweep,
            "onnx" => BackboneKind::Onnx {
                model: self
                    .model
                    .clone()
                    .ok_or_else(|| bad("--backbone onnx needs --model FILE.onnx".into()))?,
            },
            other => {
                return Err(bad(format!(
                    "unknown backbone {other:?} (plane-sweep, onnx)"
                )));
            }
        };
        if let Some(s) = &self.selector {
            o.select.kind = s.parse().map_err(|e| bad(format!("--selector {s}: {e}")))?;
        }
        if let Some(f) = self.fraction {
            o.select.fraction = Some(f);
        }
        if let Some(a) = self.alpha {
            o.select.fraction = None;
            o.select.alpha = Some(a);
        }
        if let Some(f) = &self.fusion {
            o.fusion = f.parse().map_err(|e| bad(format!("--fusion {f}: {e}")))?;
        }
        if let Some(w) = self.dense_window {
            o.dense_window = Some(w);
        }
        if let Some(d) = self.num_depths {
            o.plane_sweep.num_depths = d;
        }
        if let Some(r) = self.refine_radius {
            o.refine.radius_steps = r;
            o.refine.neighbour_radius_steps = o.refine.neighbour_radius_steps.min(r);
        }
        if let Some(r) = self.refine_neighbour_radius {
            o.refine.neighbour_radius_steps = r;
        }
        if let Some(w) = self.refine_window {
            o.refine.window = w;
        }
        if let Some(k) = self.refine_stride {
            o.refine.coarse_stride = k;
        }
        if let Some(t) = self.wide_search_threshold {
            o.refine.wide_search_threshold = t;
        }
        if let Some(t) = self.wide_search_min_std {
            o.refine.wide_search_min_std = t;
        }
        if let Some(k) = self.wide_stride {
            o.refine.wide_stride = k;
        }
        if let Some(t) = self.refine_tile {
            o.refine.tile_cells = t;
        }
        if let Some(v) = self.voxel {
            o.fuse.voxel_size = Some(v);
        }
        if let Some(dir) = &self.weights {
            let (m, g) = read_weights(dir).map_err(|e| bad(format!("--weights: {e:#}")))?;
            o.selector_model = Some(m);
            o.gate = Some(g);
        }
        o.validate().map_err(|e| bad(e.to_string()))?;
        Ok(o)
    }
}

/// Run the pipeline, write the cloud and the dump; returns the result for the caller's report.
pub fn reconstruct_scene(
    scene_dir: &Path,
    calibration: Option<&Path>,
    args: &PipelineArgs,
    out_ply: &Path,
) -> Result<(retrofit_io::eth3d::Eth3dScene, Reconstruction)> {
    let opts = args.to_options()?;
    let scene = retrofit_io::eth3d::open_scene(scene_dir, calibration)?;
    check_before_work(&scene, &opts, args, out_ply)?;
    tracing::info!(
        "reconstructing {} views of {} ({} mode)",
        scene.model.images.len(),
        scene_dir.display(),
        opts.mode
    );
    let bars = Bars::default();
    let rec =
        retrofit_pipeline::reconstruct(&scene, &opts, &bars).context("reconstruction failed")?;
    let cloud = retrofit_io::ply::PointCloud {
        positions: rec.cloud.positions.clone(),
        colors: Some(rec.cloud.colors.clone()),
        normals: None,
        confidence: Some(rec.cloud.confidence.clone()),
    };
    retrofit_io::ply::write_ply(out_ply, &cloud)?;
    if let Some(dir) = &args.dump {
        dump(&scene, &rec, dir)?;
    }
    if cloud.positions.is_empty() {
        // COLMAP's fusion warns and fails on an empty cloud too: the (empty) PLY is written,
        // and the run exits 1 so that a script notices.
        tracing::warn!(
            "the reconstruction has no points: {} written empty",
            out_ply.display()
        );
        return Err(BadInput(format!(
            "the reconstruction yielded 0 points ({} is empty): check the depth range and the \
             views' overlap",
            out_ply.display()
        ))
        .into());
    }
    Ok((scene, rec))
}

/// Everything that can be refused before the reconstruction runs: the output path (its
/// folder exists; it is none of the run's inputs: the calibration, images, GT, the ONNX model,
/// the weights), the resolutions against the images, and the memory the views need against
/// what this process may allocate.
fn check_before_work(
    scene: &retrofit_io::eth3d::Eth3dScene,
    opts: &ReconstructOptions,
    args: &PipelineArgs,
    out_ply: &Path,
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
    if let Some(w) = &args.weights {
        inputs.push(w);
    }
    let images: Vec<PathBuf> = scene
        .views()
        .into_iter()
        .map(|i| scene.image_path(i))
        .collect();
    inputs.extend(images.iter().map(PathBuf::as_path));
    retrofit_io::paths::check_output_path(out_ply, &inputs)?;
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
        let range = valid_range(&m.depth);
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

fn valid_range(d: &Map2<f32>) -> Option<(f32, f32)> {
    let v: Vec<f64> = d
        .as_slice()
        .iter()
        .filter(|x| x.is_finite() && **x > 0.0)
        .map(|&x| f64::from(x))
        .collect();
    retrofit_core::scene::percentile_range(&v, 2.0, 98.0).map(|(a, b)| (a as f32, b as f32))
}

pub fn summary_json(rec: &Reconstruction) -> serde_json::Value {
    json!({
        "backbone": rec.backbone,
        "uncertainty": rec.uncertainty,
        "points": rec.cloud.positions.len(),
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
    out(format!("points        {}", rec.cloud.positions.len()));
    out(format!(
        "time          {:.1} s (load {:.1}, backbone {:.1}, select {:.1}, refine {:.1}, gate {:.2}, fuse {:.1})",
        t.total_s, t.load_s, t.backbone_s, t.select_s, t.refine_s, t.gate_s, t.fuse_s
    ));
    if let Some(r) = rec.sim3_residual_rms {
        out(format!("sim3 residual {r:.4} m (RMS, camera centres)"));
    }
}

pub fn run(ctx: &Context, args: Args) -> Result<()> {
    let (_, rec) = reconstruct_scene(
        &args.scene,
        args.calibration.as_deref(),
        &args.opts,
        &args.out,
    )?;
    if ctx.json {
        let mut v = summary_json(&rec);
        v["out"] = json!(args.out);
        return print_json(&v);
    }
    print_summary(&rec);
    out(format!("wrote         {}", args.out.display()));
    Ok(())
}
