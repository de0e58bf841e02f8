//! `retrofit eval`: ETH3D-exact (default), nearest-neighbour, or depth metrics.
//!
//! ETH3D mode takes the official evaluator's flags with the same defaults and ends its output
//! with the same four lines, numbers printed as C++ `std::cout` prints them.

use super::{Context, out, print_json};
use crate::args::{parse_length, parse_number};
use crate::exit::{BadInput, WithCode};
use anyhow::Result;
use retrofit_eval::{Eth3dOptions, Eth3dResult, GtScan};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// What to score.
    #[arg(long, value_enum, default_value_t = Metric::Eth3d)]
    pub metric: Metric,
    /// The reconstruction, in the global frame.
    #[arg(long = "reconstruction_ply_path", alias = "reconstruction-ply-path")]
    pub reconstruction_ply_path: Option<PathBuf>,
    /// MeshLab project of the GT scans (global_from_scan matrices + scanner-local PLYs).
    #[arg(long = "ground_truth_mlp_path", alias = "ground-truth-mlp-path")]
    pub ground_truth_mlp_path: Option<PathBuf>,
    /// GT as a plain PLY in the global frame (nn mode).
    #[arg(long = "ground_truth_ply_path", alias = "ground-truth-ply-path")]
    pub ground_truth_ply_path: Option<PathBuf>,
    /// Comma-separated tolerances in metres, ascending.
    #[arg(
        long,
        value_delimiter = ',',
        default_values_t = [0.01, 0.02, 0.05, 0.1, 0.2, 0.5],
        value_parser = parse_length
    )]
    pub tolerances: Vec<f64>,
    /// Voxel size of the ETH3D cell weighting, in metres.
    #[arg(long = "voxel_size", alias = "voxel-size", default_value_t = 0.01)]
    pub voxel_size: f64,
    /// Laser beam radius at the scanner, in metres.
    #[arg(
        long = "beam_start_radius_meters",
        alias = "beam-start-radius-meters",
        default_value_t = 0.001125
    )]
    pub beam_start_radius_meters: f64,
    /// Laser beam divergence half-angle, in degrees.
    #[arg(
        long = "beam_divergence_halfangle_deg",
        alias = "beam-divergence-halfangle-deg",
        default_value_t = 0.011
    )]
    pub beam_divergence_halfangle_deg: f64,
    /// Write one coloured GT cloud per tolerance: green complete, red incomplete.
    #[arg(
        long = "completeness_cloud_output_path",
        alias = "completeness-cloud-output-path"
    )]
    pub completeness_cloud_output_path: Option<PathBuf>,
    /// Write one coloured reconstruction per tolerance: green accurate, red inaccurate, blue unobserved.
    #[arg(
        long = "accuracy_cloud_output_path",
        alias = "accuracy-cloud-output-path"
    )]
    pub accuracy_cloud_output_path: Option<PathBuf>,
    /// nn mode: align the reconstruction to the GT first.
    #[arg(long, value_enum, default_value_t = Align::None)]
    pub align: Align,
    /// nn mode, --align sim3: a correspondence file, one "xs ys zs xd yd zd [w]" line each (source = reconstruction).
    #[arg(long)]
    pub correspondences: Option<PathBuf>,
    /// nn mode: refine the alignment with point-to-point ICP (as the Pi3 protocol).
    #[arg(long)]
    pub icp: bool,
    /// depth mode: the scene whose GT depth maps are the reference.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// depth mode: folder of predicted depth maps `<image stem>.depth.pfm` (as `reconstruct --dump` writes).
    #[arg(long)]
    pub depth_dir: Option<PathBuf>,
    /// depth mode: comma-separated δ thresholds (default 1.25^0.5,1.25,1.25^2,1.25^3).
    #[arg(long, value_delimiter = ',', value_parser = parse_number)]
    pub taus: Option<Vec<f64>>,
    /// Draw precision / recall / F1 against tolerance into this PNG.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Memory the evaluation may use, in GiB (default: the system's available memory). The
    /// evaluation stops before it starts when its estimate exceeds this.
    #[arg(long = "max-memory-gib")]
    pub max_memory_gib: Option<f64>,
    #[command(flatten)]
    pub viz: super::viz::VizArgs,
}

/// What `eval` scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Metric {
    /// The official ETH3D semantics (beam model, voxel-weighted), the default.
    #[value(name = "eth3d")]
    Eth3d,
    /// Nearest-neighbour distances both ways.
    Nn,
    /// Depth maps against GT depth maps.
    Depth,
}

/// How `eval --metric nn` aligns the reconstruction to the GT first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Align {
    /// No alignment (the clouds share the GT's frame).
    None,
    /// A similarity (scale, rotation, translation) fitted by Umeyama on correspondences.
    #[value(name = "sim3")]
    Sim3,
}

fn read_gt_scans(mlp: &Path) -> Result<Vec<GtScan>> {
    let scans = retrofit_io::mlp::read_scans(mlp)
        .map_err(|e| anyhow::Error::new(e).context(WithCode(1)))?;
    Ok(scans
        .into_iter()
        .map(|(r, pts)| GtScan {
            global_from_scan: r.global_from_scan,
            points_in_scan: pts,
        })
        .collect())
}

/// ETH3D evaluation of in-memory points against a `.mlp`.
pub fn eth3d_on_points(
    points: &[[f32; 3]],
    mlp: &Path,
    tolerances: Vec<f64>,
) -> Result<Eth3dResult> {
    let scans = read_gt_scans(mlp)?;
    let opts = Eth3dOptions {
        tolerances,
        ..Eth3dOptions::default()
    };
    Ok(retrofit_eval::evaluate_eth3d(points, &scans, &opts, false)?)
}

/// The score curves of an ETH3D result, for the plot and the report.
pub fn eth3d_curves(r: &Eth3dResult) -> retrofit_viz::plot::Curves {
    retrofit_viz::plot::Curves {
        title: "ETH3D".into(),
        tolerances: r.tolerances.clone(),
        precision: r.accuracy.clone(),
        recall: r.completeness.clone(),
        f1: r.f1.clone(),
    }
}

pub fn eth3d_json(r: &Eth3dResult) -> serde_json::Value {
    json!({
        "metric": "eth3d",
        "tolerances": r.tolerances,
        "precision": r.accuracy,
        "recall": r.completeness,
        "f1": r.f1,
        "accuracy": r.accuracy,
        "completeness": r.completeness,
        "num_recon_points": r.num_recon_points,
        "num_gt_points": r.num_gt_points,
        "num_skipped_nonfinite": r.num_skipped_nonfinite,
    })
}

pub fn print_eth3d_table(r: &Eth3dResult) {
    out(format!(
        "{:>10}  {:>12}  {:>12}  {:>8}",
        "tolerance", "completeness", "accuracy", "F1"
    ));
    for i in 0..r.tolerances.len() {
        out(format!(
            "{:>8.3} m  {:>12.4}  {:>12.4}  {:>8.4}",
            r.tolerances[i], r.completeness[i], r.accuracy[i], r.f1[i]
        ));
    }
}

pub fn run(ctx: &Context, args: Args) -> Result<()> {
    args.viz.check().map_err(|e| e.context(WithCode(1)))?;
    if args.viz.rrd.is_some() && args.metric != Metric::Eth3d {
        return Err(BadInput("--rrd needs --metric eth3d (its per-point classes)".into()).into());
    }
    if args.viz.report.is_some() && args.metric == Metric::Depth {
        return Err(BadInput("--report is written for --metric eth3d and nn".into()).into());
    }
    if let Some(g) = args.max_memory_gib {
        retrofit_io::sysmem::gib_to_bytes(g)
            .map_err(|m| anyhow::Error::new(BadInput(format!("--max-memory-gib: {m}"))))?;
    }
    match args.metric {
        Metric::Eth3d => run_eth3d(ctx, &args),
        Metric::Nn => run_nn(ctx, &args),
        Metric::Depth => run_depth(ctx, &args),
    }
}

/// Refuses to start an evaluation whose estimated extra memory exceeds `--max-memory-gib` or,
/// by default, the memory the system reports available. The inputs are already loaded.
fn check_memory(args: &Args, extra_bytes: usize, what: &str) -> Result<()> {
    memory_guard(args.max_memory_gib, extra_bytes as u128, what)
}

/// Refuses work whose estimated memory exceeds `max_gib` (a `--max-memory-gib`, validated by
/// [`retrofit_io::sysmem::gib_to_bytes`]) or, by default, what this process may still allocate
/// ([`retrofit_io::sysmem::available_memory`]: the smallest of `MemAvailable`, `ulimit -v`,
/// `ulimit -d` and the cgroup's limit). A refusal is a clear error with exit code 1.
pub(crate) fn memory_guard(max_gib: Option<f64>, extra_bytes: u128, what: &str) -> Result<()> {
    const GIB: f64 = (1u64 << 30) as f64;
    let (limit, source) = match max_gib {
        Some(g) => (
            retrofit_io::sysmem::gib_to_bytes(g)
                .map_err(|m| anyhow::Error::new(BadInput(format!("--max-memory-gib: {m}"))))?
                as f64,
            "--max-memory-gib",
        ),
        None => match retrofit_io::sysmem::available_memory() {
            Some(l) => (l.bytes as f64, l.source),
            None => return Ok(()),
        },
    };
    tracing::debug!(
        "{what}: estimated {:.2} GiB beyond the loaded points, limit {:.2} GiB ({source})",
        extra_bytes as f64 / GIB,
        limit / GIB
    );
    if extra_bytes as f64 > limit {
        let size = |b: f64| {
            if b >= GIB {
                format!("{:.2} GiB", b / GIB)
            } else {
                format!("{:.1} MiB", b / (1u64 << 20) as f64)
            }
        };
        return Err(anyhow::Error::new(BadInput(format!(
            "{what} needs about {} beyond the points already loaded, but the limit is {} ({source}); \
             evaluate a subsample or use a machine with more memory",
            size(extra_bytes as f64),
            size(limit)
        )))
        .context(WithCode(1)));
    }
    Ok(())
}

fn need<'a>(p: &'a Option<PathBuf>, flag: &str) -> Result<&'a Path> {
    p.as_deref()
        .ok_or_else(|| BadInput(format!("{flag} is required")).into())
}

fn read_recon(path: &Path) -> Result<Vec<[f32; 3]>> {
    // The official evaluator exits 2 when it cannot read the reconstruction.
    retrofit_io::ply::read_ply_positions(path)
        .map_err(|e| anyhow::Error::new(e).context(WithCode(2)))
}

fn run_eth3d(ctx: &Context, args: &Args) -> Result<()> {
    let tolerances = args.tolerances.clone();
    let recon_path = need(&args.reconstruction_ply_path, "--reconstruction_ply_path")?;
    let mlp = need(&args.ground_truth_mlp_path, "--ground_truth_mlp_path")?;
    let opts = Eth3dOptions {
        tolerances,
        voxel_size: args.voxel_size,
        beam_start_radius_meters: args.beam_start_radius_meters,
        beam_divergence_halfangle_deg: args.beam_divergence_halfangle_deg,
    };
    opts.validate()
        .map_err(|e| anyhow::Error::new(BadInput(e.to_string())).context(WithCode(1)))?;
    let scan_refs =
        retrofit_io::mlp::read_mlp(mlp).map_err(|e| anyhow::Error::new(e).context(WithCode(1)))?;
    // Outputs first: none may be an input, and their folders must exist.
    let mut inputs: Vec<&Path> = vec![recon_path, mlp];
    inputs.extend(scan_refs.iter().map(|s| s.path.as_path()));
    for o in eth3d_outputs(args, &opts.tolerances) {
        retrofit_io::paths::check_output_path(&o, &inputs)
            .map_err(|e| anyhow::Error::new(e).context(WithCode(1)))?;
    }
    // Memory, from the headers, before any point is loaded: a project listing one scan many
    // times must be refused here, not abort in the middle of reading.
    let mut declared_gt = 0u128;
    for s in &scan_refs {
        declared_gt += u128::from(
            retrofit_io::ply::read_ply_vertex_count(&s.path)
                .map_err(|e| anyhow::Error::new(e).context(WithCode(1)))?,
        );
    }
    let declared_rec = u128::from(
        retrofit_io::ply::read_ply_vertex_count(recon_path)
            .map_err(|e| anyhow::Error::new(e).context(WithCode(2)))?,
    );
    let as_usize = |n: u128| usize::try_from(n).unwrap_or(usize::MAX);
    let eval_bytes =
        retrofit_eval::eth3d_memory_bytes(as_usize(declared_rec), as_usize(declared_gt));
    memory_guard(
        args.max_memory_gib,
        12 * (declared_gt + declared_rec) + eval_bytes as u128,
        "reading the inputs and the ETH3D evaluation",
    )?;
    let scans = read_gt_scans(mlp)?;
    let recon = read_recon(recon_path)?;
    let keep = args.completeness_cloud_output_path.is_some()
        || args.accuracy_cloud_output_path.is_some()
        || args.viz.rrd.is_some();
    let num_gt: usize = scans.iter().map(|s| s.points_in_scan.len()).sum();
    let r = if keep {
        // The coloured clouds need the inputs afterwards: evaluate on copies.
        let extra = retrofit_eval::eth3d_memory_bytes(recon.len(), num_gt)
            + 12 * (recon.len() + num_gt)
            + 6 * opts.tolerances.len() * (recon.len() + num_gt);
        check_memory(args, extra, "ETH3D evaluation with coloured clouds")?;
        let r = retrofit_eval::evaluate_eth3d(&recon, &scans, &opts, true)?;
        write_eth3d_clouds(args, &recon, &scans, &r)?;
        (r, Some(recon))
    } else {
        let extra = retrofit_eval::eth3d_memory_bytes(recon.len(), num_gt);
        check_memory(args, extra, "ETH3D evaluation")?;
        (
            retrofit_eval::evaluate_eth3d_owned(recon, scans, &opts, false)?,
            None,
        )
    };
    let (r, recon) = r;
    let curves = eth3d_curves(&r);
    if let Some(p) = &args.plot {
        retrofit_viz::plot::png(p, &curves)?;
    }
    let summary = vec![
        (
            "reconstruction".to_string(),
            recon_path.display().to_string(),
        ),
        ("ground truth".to_string(), mlp.display().to_string()),
        (
            "reconstruction points".to_string(),
            r.num_recon_points.to_string(),
        ),
        (
            "observed for accuracy".to_string(),
            r.num_observed_recon_points.to_string(),
        ),
        ("GT points".to_string(), r.num_gt_points.to_string()),
    ];
    let classes = recon.as_deref().zip(r.recon_classes.as_deref());
    let written =
        super::viz::write_eval(&args.viz, "retrofit eval (ETH3D)", summary, curves, classes)?;
    if ctx.json {
        let mut v = eth3d_json(&r);
        v["written"] = super::viz::written_json(&written);
        return print_json(&v);
    }
    out(format!(
        "Reconstruction points: {} ({} observed for accuracy)",
        r.num_recon_points, r.num_observed_recon_points
    ));
    out(format!("Ground truth points: {}", r.num_gt_points));
    print_eth3d_table(&r);
    out(retrofit_eval::eth3d_official_stdout_tail(&r).trim_end());
    super::viz::print_written(&written);
    Ok(())
}

fn with_suffix(base: &Path, t: f64) -> PathBuf {
    let mut s = base.as_os_str().to_owned();
    s.push(retrofit_eval::eth3d_cloud_file_suffix(t));
    PathBuf::from(s)
}

/// Every file `eval --metric eth3d` writes: the coloured clouds (one per tolerance) and the plot.
fn eth3d_outputs(args: &Args, tolerances: &[f64]) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for base in [
        &args.accuracy_cloud_output_path,
        &args.completeness_cloud_output_path,
    ]
    .into_iter()
    .flatten()
    {
        v.extend(tolerances.iter().map(|&t| with_suffix(base, t)));
    }
    v.extend(args.plot.clone());
    v
}

/// Writes the coloured clouds as one group: each is staged (written and fsynced under a
/// temporary name) and they are put in place only when all are written, so a full disk leaves
/// none of them, old or partial.
fn write_eth3d_clouds(
    args: &Args,
    recon: &[[f32; 3]],
    scans: &[GtScan],
    r: &Eth3dResult,
) -> Result<()> {
    let mut staged = Vec::new();
    if let (Some(base), Some(classes)) = (&args.accuracy_cloud_output_path, &r.recon_classes) {
        for (t, c) in r.tolerances.iter().zip(classes) {
            let cloud = retrofit_io::ply::PointCloud {
                positions: recon.to_vec(),
                colors: Some(retrofit_eval::eth3d_accuracy_colors(c)),
                ..Default::default()
            };
            staged.push(retrofit_io::atomic::stage(&with_suffix(base, *t), |w| {
                retrofit_io::ply::write_ply_to(w, &cloud)
            })?);
        }
    }
    if let (Some(base), Some(complete)) = (&args.completeness_cloud_output_path, &r.gt_complete) {
        let gt = retrofit_eval::eth3d_gt_points_global(scans);
        for (t, c) in r.tolerances.iter().zip(complete) {
            let cloud = retrofit_io::ply::PointCloud {
                positions: gt.clone(),
                colors: Some(retrofit_eval::eth3d_completeness_colors(c)),
                ..Default::default()
            };
            staged.push(retrofit_io::atomic::stage(&with_suffix(base, *t), |w| {
                retrofit_io::ply::write_ply_to(w, &cloud)
            })?);
        }
    }
    for s in staged {
        s.commit()?;
    }
    Ok(())
}

/// Source points, destination points and their weights (none: all 1).
type Correspondences = (Vec<[f64; 3]>, Vec<[f64; 3]>, Option<Vec<f64>>);

/// Correspondences for `--align sim3`: `xs ys zs xd yd zd [w]` per line (source = the
/// reconstruction's frame, destination = the GT's), `#` comments.
fn read_correspondences(path: &Path) -> Result<Correspondences> {
    let text =
        std::fs::read_to_string(path).map_err(|e| BadInput(format!("{}: {e}", path.display())))?;
    let (mut src, mut dst, mut w) = (Vec::new(), Vec::new(), Vec::new());
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Vec<f64> = line
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|e| BadInput(format!("{}:{}: {e}", path.display(), i + 1)))?;
        if !(v.len() == 6 || v.len() == 7) || v.iter().any(|x| !x.is_finite()) {
            return Err(BadInput(format!(
                "{}:{}: expected 6 or 7 finite numbers (xs ys zs xd yd zd [w])",
                path.display(),
                i + 1
            ))
            .into());
        }
        src.push([v[0], v[1], v[2]]);
        dst.push([v[3], v[4], v[5]]);
        w.push(v.get(6).copied().unwrap_or(1.0));
    }
    let weights = w.iter().any(|x| *x != 1.0).then_some(w);
    Ok((src, dst, weights))
}

/// Umeyama Sim(3) of `dst_from_src` and its residuals (inliers within `tolerance`).
fn fit_sim3<P: retrofit_align::Point3>(
    src: &[P],
    dst: &[P],
    weights: Option<&[f64]>,
    tolerance: f64,
) -> Result<(retrofit_core::Sim3, retrofit_align::AlignReport)> {
    let t = retrofit_align::umeyama(src, dst, weights, true)
        .map_err(|e| anyhow::Error::new(e).context(BadInput("Sim(3) alignment".into())))?;
    let report = retrofit_align::residual_report_weighted(src, dst, weights, &t, tolerance)?;
    Ok((t, report))
}

fn run_nn(ctx: &Context, args: &Args) -> Result<()> {
    let tolerances = args.tolerances.clone();
    let recon_path = need(&args.reconstruction_ply_path, "--reconstruction_ply_path")?;
    let gt: Vec<[f32; 3]> = match (&args.ground_truth_ply_path, &args.ground_truth_mlp_path) {
        (Some(p), _) => retrofit_io::ply::read_ply_positions(p)?,
        (None, Some(mlp)) => retrofit_eval::eth3d_gt_points_global(&read_gt_scans(mlp)?),
        (None, None) => {
            return Err(BadInput(
                "nn mode needs --ground_truth_ply_path or --ground_truth_mlp_path".into(),
            )
            .into());
        }
    };
    let mut recon = retrofit_io::ply::read_ply_positions(recon_path)?;
    let mut alignment = serde_json::Value::Null;
    match args.align {
        Align::None => {}
        Align::Sim3 => {
            let (mut t, mut report) = match &args.correspondences {
                Some(p) => {
                    let (src, dst, w) = read_correspondences(p)?;
                    fit_sim3(&src, &dst, w.as_deref(), tolerances[0])?
                }
                None if recon.len() == gt.len() => {
                    // Pixel-aligned point maps: the i-th points correspond. Fitted on the
                    // clouds themselves; a pair with a non-finite coordinate gets weight 0 (a
                    // weight per pair is made only when there is one).
                    let finite = |i: usize| recon[i].iter().chain(&gt[i]).all(|x| x.is_finite());
                    let weights: Option<Vec<f64>> = (!(0..recon.len()).all(finite)).then(|| {
                        (0..recon.len())
                            .map(|i| if finite(i) { 1.0 } else { 0.0 })
                            .collect()
                    });
                    fit_sim3(&recon, &gt, weights.as_deref(), tolerances[0])?
                }
                None => {
                    return Err(BadInput(
                        "--align sim3 needs correspondences: --correspondences FILE, or pixel-aligned clouds of equal size".into(),
                    )
                    .into());
                }
            };
            if args.icp {
                let (t2, r2) = retrofit_align::icp_point_to_point(
                    &recon,
                    &gt,
                    t,
                    &retrofit_align::IcpOptions::default(),
                )
                .map_err(|e| anyhow::Error::new(e).context(BadInput("ICP".into())))?;
                t = t2;
                report = r2;
            }
            for p in &mut recon {
                let q = t.transform_point(&retrofit_core::Vec3::new(
                    f64::from(p[0]),
                    f64::from(p[1]),
                    f64::from(p[2]),
                ));
                *p = [q.x as f32, q.y as f32, q.z as f32];
            }
            alignment = json!({
                "scale": t.scale,
                "rotation_xyzw": t.rotation.coords.as_slice(),
                "translation": t.translation.as_slice(),
                "rms_residual": report.rms_residual,
                "median_residual": report.median_residual,
                "icp": args.icp,
            });
            tracing::info!(
                "aligned by Sim(3): scale {:.6}, RMS residual {:.4} m",
                t.scale,
                report.rms_residual
            );
        }
    }
    let opts = retrofit_eval::NnOptions { tolerances };
    check_memory(
        args,
        retrofit_eval::nn_memory_bytes(recon.len(), gt.len()),
        "NN evaluation",
    )?;
    let num_recon = recon.len();
    let num_gt = gt.len();
    let r = retrofit_eval::evaluate_nn_owned(recon, gt, &opts)?;
    let curves = retrofit_viz::plot::Curves {
        title: "nearest neighbour".into(),
        tolerances: r.tolerances.clone(),
        precision: r.precision.clone(),
        recall: r.recall.clone(),
        f1: r.f1.clone(),
    };
    if let Some(p) = &args.plot {
        retrofit_viz::plot::png(p, &curves)?;
    }
    let summary = vec![
        (
            "reconstruction".to_string(),
            recon_path.display().to_string(),
        ),
        ("reconstruction points".to_string(), num_recon.to_string()),
        ("GT points".to_string(), num_gt.to_string()),
        (
            "accuracy mean / median".to_string(),
            format!("{:.5} / {:.5} m", r.accuracy_mean, r.accuracy_median),
        ),
        (
            "completeness mean / median".to_string(),
            format!(
                "{:.5} / {:.5} m",
                r.completeness_mean, r.completeness_median
            ),
        ),
    ];
    let written = super::viz::write_eval(
        &args.viz,
        "retrofit eval (nearest neighbour)",
        summary,
        curves,
        None,
    )?;
    if ctx.json {
        return print_json(&json!({
            "written": super::viz::written_json(&written),
            "metric": "nn",
            "tolerances": r.tolerances,
            "precision": r.precision,
            "recall": r.recall,
            "f1": r.f1,
            "accuracy_mean": r.accuracy_mean,
            "accuracy_median": r.accuracy_median,
            "completeness_mean": r.completeness_mean,
            "completeness_median": r.completeness_median,
            "overall": r.overall,
            "num_recon_points": r.num_recon_points,
            "num_gt_points": r.num_gt_points,
            "num_skipped_nonfinite": r.num_skipped_nonfinite,
            "alignment": alignment,
        }));
    }
    out(format!(
        "reconstruction points {} · GT points {}",
        r.num_recon_points, r.num_gt_points
    ));
    out(format!(
        "accuracy     mean {:.5} m  median {:.5} m",
        r.accuracy_mean, r.accuracy_median
    ));
    out(format!(
        "completeness mean {:.5} m  median {:.5} m",
        r.completeness_mean, r.completeness_median
    ));
    out(format!("overall      {:.5} m", r.overall));
    out(format!(
        "{:>10}  {:>10}  {:>10}  {:>8}",
        "tolerance", "precision", "recall", "F1"
    ));
    for i in 0..r.tolerances.len() {
        out(format!(
            "{:>8.3} m  {:>10.4}  {:>10.4}  {:>8.4}",
            r.tolerances[i], r.precision[i], r.recall[i], r.f1[i]
        ));
    }
    super::viz::print_written(&written);
    Ok(())
}

fn run_depth(ctx: &Context, args: &Args) -> Result<()> {
    let scene_dir = need(&args.scene, "--scene")?;
    let depth_dir = need(&args.depth_dir, "--depth-dir")?;
    let mut opts = retrofit_eval::DepthOptions::default();
    if let Some(t) = &args.taus {
        opts.taus.clone_from(t);
    }
    let scene = retrofit_io::eth3d::open_scene(scene_dir, None)?;
    let (mut pred, mut gt, mut names) = (Vec::new(), Vec::new(), Vec::new());
    for image in scene.views() {
        let stem = Path::new(&image.name)
            .file_stem()
            .map_or_else(|| image.name.clone(), |s| s.to_string_lossy().into_owned());
        let p = depth_dir.join(format!("{stem}.depth.pfm"));
        let Some(g) = scene.gt_depth_path(image) else {
            tracing::warn!("{}: no GT depth map; skipped", image.name);
            continue;
        };
        if !p.exists() {
            tracing::warn!(
                "{}: no predicted depth {}; skipped",
                image.name,
                p.display()
            );
            continue;
        }
        let cam = scene.model.camera_of(image).ok_or_else(|| {
            BadInput(format!(
                "{}: camera {} missing",
                image.name, image.camera_id
            ))
        })?;
        pred.push(retrofit_io::depth::read_pfm(&p)?);
        gt.push(retrofit_io::depth::read_depth_raw(
            &g,
            cam.width as usize,
            cam.height as usize,
        )?);
        names.push(image.name.clone());
    }
    if pred.is_empty() {
        return Err(BadInput(format!(
            "no view has both a GT depth map and {}/<stem>.depth.pfm",
            depth_dir.display()
        ))
        .into());
    }
    let r = retrofit_eval::evaluate_depth(&pred, &gt, &opts)?;
    let m = |d: &retrofit_eval::DepthMetrics| json!({"abs_rel": d.abs_rel, "rmse": d.rmse, "delta": d.delta, "num_valid": d.num_valid, "num_missing": d.num_missing});
    if ctx.json {
        return print_json(&json!({
            "metric": "depth",
            "taus": opts.taus,
            "overall": m(&r.overall),
            "per_view": names.iter().zip(&r.per_view).map(|(n, d)| { let mut v = m(d); v["name"] = json!(n); v }).collect::<Vec<_>>(),
        }));
    }
    let header: String = opts.taus.iter().map(|t| format!("  δ<{t:<6.4}")).collect();
    out(format!(
        "{:<40} {:>8} {:>9}{header}",
        "view", "AbsRel", "RMSE (m)"
    ));
    let row = |name: &str, d: &retrofit_eval::DepthMetrics| {
        let ds: String = d.delta.iter().map(|x| format!("  {x:>8.4}")).collect();
        out(format!("{name:<40} {:>8.5} {:>9.5}{ds}", d.abs_rel, d.rmse));
    };
    for (n, d) in names.iter().zip(&r.per_view) {
        row(n, d);
    }
    row("overall", &r.overall);
    Ok(())
}
