//! `retrofit-bench-recon`: the reconstruction benchmark (issue 4), one reproducible harness.
//!
//! On a scene with GT (by default a synthetic thin-structure scene it generates, ≥ 2048 px
//! wide): the low-resolution backbone runs **once** and its output is kept in memory
//! ([`retrofit_pipeline::prepare`]); every variant then runs selection / refinement / gating /
//! fusion on it ([`retrofit_pipeline::finish`]).
//!
//! - coarse, sparse (the defaults; refinement really run and timed) and dense (the full-
//!   resolution sweep, prepared once): ETH3D F1, NN accuracy / completeness, the share of
//!   pixels with relative depth error > 1 %, time per stage, the process's CPU time per mode and
//!   the time the hypervisor stole from the machine meanwhile (`/proc`), peak memory (VmHWM,
//!   reset before each mode through `/proc/self/clear_refs`);
//! - the ablations (α sweep, selectors, fusion modes) and the curves against the selection
//!   fraction reuse one refinement of every pixel ([`retrofit_pipeline::Prepared::refine_all`]):
//!   a pixel's refinement does not depend on the rest of the selection, so this is
//!   bit-identical to refining each selection and much cheaper;
//! - selector recall (share of the 10 % highest-error pixels selected) and the gap closed
//!   (coarse → dense) against the selection fraction, plotted to PNG.
//!
//! On a scene without GT depth (a real scene) it reports time, peak memory, points, the recall
//! of the scene's `points3D.txt` against the fused cloud and, with the dense run, the share of
//! the sparse cloud within 1 cm of the dense cloud.
//!
//! Writes `results.json`, `tables.md` and the plots under `--out`.

use anyhow::{Context as _, Result};
use plotters::prelude::*;
use retrofit_cli::harness::procstat::{
    cpu_s, load_average, peak_mib, reset_peak, rss_mib, steal_s,
};
use retrofit_cli::harness::{
    Bars, Context, PipelineArgs, PresetArg, SynthArgs, out, parse_number, print_json, read_weights,
    synth_options,
};
use retrofit_core::Map2;
use retrofit_eval::breakdown::{SurfaceClass, accuracy_by_class, completeness_by_label};
use retrofit_eval::{Eth3dOptions, GtScan, NnOptions};
use retrofit_pipeline::{Mode, NoProgress, Prepared, ReconstructOptions, Reconstruction};
use retrofit_select::{FusionMode, SelectorKind};
use retrofit_viz::plot::draw_curves;
use serde_json::{Value, json};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output folder (scene/, results.json, tables.md, *.png).
    #[arg(long, default_value = "out/bench-recon")]
    pub out: PathBuf,
    /// An existing scene in ETH3D layout instead of a synthetic one. With GT depth maps and
    /// scans it runs the synthetic benchmark; without, the real-scene report.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Synthetic scene preset.
    #[arg(long, default_value_t = PresetArg::Thin, ignore_case = true)]
    pub preset: PresetArg,
    #[arg(long, default_value_t = 2048)]
    pub width: u32,
    #[arg(long, default_value_t = 1365)]
    pub height: u32,
    #[arg(long, default_value_t = 5)]
    pub views: usize,
    /// Seed of the synthetic scene (train-gate uses 1000 and up, the demo 1).
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Skip the dense baseline (slow: the full-resolution sweep of every view).
    #[arg(long)]
    pub no_dense: bool,
    /// Skip the ablations and curves (main table only).
    #[arg(long)]
    pub main_only: bool,
    /// Selection fractions of the curves.
    #[arg(long, value_delimiter = ',', default_values_t = [0.02, 0.05, 0.1, 0.15, 0.2, 0.3], value_parser = parse_number)]
    pub fractions: Vec<f64>,
    /// Also fuse and ETH3D-evaluate every point of the curves (the F1@2cm gap closed).
    #[arg(long)]
    pub f1_curves: bool,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

/// This process's CPU seconds and the machine's stolen seconds, where `/proc` has them: as
/// counters ([`Cpu::now`]) or as what a span of work spent ([`Cpu::since`]).
#[derive(Debug, Clone, Copy)]
struct Cpu {
    cpu: Option<f64>,
    steal: Option<f64>,
}

impl Cpu {
    fn now() -> Self {
        Self {
            cpu: cpu_s(),
            steal: steal_s(),
        }
    }

    /// What was spent from the counters `self` until now.
    fn since(self) -> Self {
        self.zip(Self::now(), |start, end| end - start)
    }

    /// Two spans together.
    fn plus(self, other: Self) -> Self {
        self.zip(other, |a, b| a + b)
    }

    fn zip(self, other: Self, f: impl Fn(f64, f64) -> f64) -> Self {
        Self {
            cpu: self.cpu.zip(other.cpu).map(|(a, b)| f(a, b)),
            steal: self.steal.zip(other.steal).map(|(a, b)| f(a, b)),
        }
    }
}

/// Pooled counts of GT-valid pixels and of those with relative error > 1 %.
fn bad_share(depths: &[&Map2<f32>], gts: &[Map2<f32>]) -> f64 {
    let (mut bad, mut n) = (0usize, 0usize);
    for (d, g) in depths.iter().zip(gts) {
        for (d, g) in d.as_slice().iter().zip(g.as_slice()) {
            if !(g.is_finite() && *g > 0.0) {
                continue;
            }
            n += 1;
            if !(d.is_finite() && *d > 0.0) || (d - g).abs() / g > 0.01 {
                bad += 1;
            }
        }
    }
    if n == 0 {
        f64::NAN
    } else {
        bad as f64 / n as f64
    }
}

/// Where the per-pixel errors are (issue 13): every GT-valid pixel of the fused depth maps,
/// split by refined or coarse (unselected), by depth edge (a GT depth jump > 5 % within 2 px) or
/// interior, and by the angle between the viewing ray and the GT surface normal (fronto < 30°,
/// oblique 30–60°, slanted > 60°). For each class: its share of the pixels and the share of its
/// pixels whose point lies more than 5 mm / 1 cm / 2 cm off the GT surface along its normal
/// (|d − g| · cos θ, the offset that the ETH3D beam model sees, amplified on surfaces the
/// scanner sees at grazing angles).
fn error_breakdown(maps: &[retrofit_pipeline::ViewMaps], gts: &[Map2<f32>]) -> Value {
    const CLASSES: [&str; 3] = ["fronto", "oblique", "slanted"];
    // [refined][edge][angle] -> (n, > 5 mm, > 1 cm, > 2 cm)
    let mut acc = [[[[0usize; 4]; 3]; 2]; 2];
    for (m, g) in maps.iter().zip(gts) {
        let (w, h) = (g.width(), g.height());
        if m.depth.width() != w || m.depth.height() != h {
            continue;
        }
        let cam = &m.camera;
        let ray = |c: usize, r: usize| {
            retrofit_core::Vec3::new(
                (c as f64 + 0.5 - cam.cx) / cam.fx,
                (r as f64 + 0.5 - cam.cy) / cam.fy,
                1.0,
            )
        };
        let ok = |d: f32| d > 0.0 && d < f32::INFINITY;
        for r in 2..h.saturating_sub(2) {
            for c in 2..w.saturating_sub(2) {
                let gd = *g.get(c, r);
                if !ok(gd) {
                    continue;
                }
                let (gx, gy) = (*g.get(c + 1, r), *g.get(c, r + 1));
                if !(ok(gx) && ok(gy)) {
                    continue;
                }
                let mut edge = false;
                'e: for dr in -2i64..=2 {
                    for dc in -2i64..=2 {
                        let n = *g.get((c as i64 + dc) as usize, (r as i64 + dr) as usize);
                        if !ok(n) || (n - gd).abs() > 0.05 * gd {
                            edge = true;
                            break 'e;
                        }
                    }
                }
                let p = ray(c, r) * f64::from(gd);
                let px = ray(c + 1, r) * f64::from(gx);
                let py = ray(c, r + 1) * f64::from(gy);
                let n = (px - p).cross(&(py - p));
                let cos = if n.norm() > 0.0 {
                    (n.dot(&p) / (n.norm() * p.norm())).abs()
                } else {
                    1.0
                };
                let angle = cos.clamp(0.0, 1.0).acos().to_degrees();
                let a = if angle < 30.0 {
                    0
                } else if angle < 60.0 {
                    1
                } else {
                    2
                };
                let refined = m.selected.as_ref().is_some_and(|s| *s.get(c, r));
                let d = *m.depth.get(c, r);
                let off = if ok(d) {
                    f64::from((d - gd).abs()) * cos
                } else {
                    f64::INFINITY
                };
                let cell = &mut acc[usize::from(refined)][usize::from(edge)][a];
                cell[0] += 1;
                for (k, t) in [0.005, 0.01, 0.02].into_iter().enumerate() {
                    if off > t {
                        cell[k + 1] += 1;
                    }
                }
            }
        }
    }
    let total: usize = acc.iter().flatten().flatten().map(|x| x[0]).sum();
    let mut rows = Vec::new();
    for (ri, rname) in ["coarse", "refined"].iter().enumerate() {
        for (ei, ename) in ["interior", "edge"].iter().enumerate() {
            for (ai, aname) in CLASSES.iter().enumerate() {
                let x = acc[ri][ei][ai];
                let frac = |k: usize| {
                    if x[0] > 0 {
                        x[k] as f64 / x[0] as f64
                    } else {
                        f64::NAN
                    }
                };
                rows.push(json!({
                    "pixels": rname, "where": ename, "angle": aname,
                    "share": x[0] as f64 / total.max(1) as f64,
                    "off_5mm": frac(1), "off_1cm": frac(2), "off_2cm": frac(3),
                    // this class's share of all the pixels that are off by more than 1 cm
                    "count_off_1cm": x[2],
                }));
            }
        }
    }
    json!(rows)
}

/// Stack maps of one width vertically (to pool per-view rankings); None if widths differ.
fn stack(maps: &[Map2<f32>]) -> Option<Map2<f32>> {
    let w = maps.first()?.width();
    if maps.iter().any(|m| m.width() != w) {
        return None;
    }
    let h: usize = maps.iter().map(Map2::height).sum();
    let v: Vec<f32> = maps
        .iter()
        .flat_map(|m| m.as_slice().iter().copied())
        .collect();
    Map2::from_vec(w, h, v).ok()
}

struct Gt {
    depths: Vec<Map2<f32>>,
    scans: Vec<GtScan>,
    points: Vec<[f32; 3]>,
    /// The synthetic scene's scan labels, where `dslr_scan_eval/scan_labels.txt` exists.
    labels: Option<GtLabels>,
}

/// Per GT point (in the order of `Gt::points`): its primitive and its surface class.
struct GtLabels {
    primitives: Vec<retrofit_io::Primitive>,
    primitive: Vec<u32>,
    class: Vec<u32>,
}

fn read_gt(scene: &retrofit_io::eth3d::Eth3dScene) -> Result<Option<Gt>> {
    let Some(mlp) = scene.scan_alignment_path() else {
        return Ok(None);
    };
    let mut depths = Vec::new();
    for image in scene.views() {
        let Some(d) = scene.read_gt_depth(image)? else {
            return Ok(None);
        };
        depths.push(d);
    }
    let refs = retrofit_io::mlp::read_scans(&mlp)?;
    let names: Vec<String> = refs
        .iter()
        .map(|(r, _)| {
            r.path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        })
        .collect();
    let scans: Vec<GtScan> = refs
        .into_iter()
        .map(|(r, pts)| GtScan {
            global_from_scan: r.global_from_scan,
            points_in_scan: pts,
        })
        .collect();
    let points = retrofit_eval::eth3d_gt_points_global(&scans);
    let labels_path = mlp.with_file_name(retrofit_io::scan_labels::SCAN_LABELS_FILE);
    let labels = if labels_path.is_file() {
        let cams: Vec<[f64; 3]> = scene
            .views()
            .iter()
            .map(|i| i.center_in_world().into())
            .collect();
        Some(
            gt_labels(
                &retrofit_io::read_scan_labels(&labels_path)?,
                &names,
                &scans,
                &points,
                &cams,
            )
            .with_context(|| format!("{}", labels_path.display()))?,
        )
    } else {
        None
    };
    Ok(Some(Gt {
        depths,
        scans,
        points,
        labels,
    }))
}

/// The labels of every GT point, scan by scan in the `.mlp`'s order (`names`: its scans' file
/// names), and their surface classes ([`SurfaceClass::of`], camera centres `cams`).
fn gt_labels(
    l: &retrofit_io::ScanLabels,
    names: &[String],
    scans: &[GtScan],
    points: &[[f32; 3]],
    cams: &[[f64; 3]],
) -> Result<GtLabels> {
    let mut primitive = Vec::with_capacity(points.len());
    let mut class = Vec::with_capacity(points.len());
    for (name, s) in names.iter().zip(scans) {
        let pts = l
            .scan(name)
            .with_context(|| format!("no labels for scan {name}"))?;
        anyhow::ensure!(
            pts.len() == s.points_in_scan.len(),
            "{} labels for the {} points of {name}",
            pts.len(),
            s.points_in_scan.len()
        );
        for p in pts {
            let prim = l
                .primitives
                .get(p.primitive as usize)
                .context("primitive id out of range")?;
            primitive.push(p.primitive);
            let q = points[primitive.len() - 1];
            class.push(SurfaceClass::of(prim.thin, p.normal, q, cams) as u32);
        }
    }
    Ok(GtLabels {
        primitives: l.primitives.clone(),
        primitive,
        class,
    })
}

/// Where the error is (issue 13), for one cloud: completeness per primitive and of the thin
/// primitives together, and accuracy per surface class (each reconstruction point in the class
/// of its nearest GT point), per tolerance. Point shares, not the voxel-weighted official ones.
fn label_breakdown(
    points: &[[f32; 3]],
    gt: &Gt,
    labels: &GtLabels,
    eth: &retrofit_eval::Eth3dResult,
) -> Result<Value> {
    let (Some(complete), Some(classes)) = (&eth.gt_complete, &eth.recon_classes) else {
        anyhow::bail!("the evaluation kept no per-point results");
    };
    let np = labels.primitives.len();
    let per_tol: Vec<Vec<Option<f64>>> = complete
        .iter()
        .map(|c| completeness_by_label(c, &labels.primitive, np))
        .collect::<Result<_, _>>()?;
    let thin_of: Vec<u32> = labels
        .primitive
        .iter()
        .map(|&p| u32::from(labels.primitives[p as usize].thin))
        .collect();
    let thin: Vec<Vec<Option<f64>>> = complete
        .iter()
        .map(|c| completeness_by_label(c, &thin_of, 2))
        .collect::<Result<_, _>>()?;
    let mut counts = vec![0usize; np];
    for &p in &labels.primitive {
        counts[p as usize] += 1;
    }
    let prims: Vec<Value> = labels
        .primitives
        .iter()
        .enumerate()
        .filter(|(i, _)| counts[*i] > 0)
        .map(|(i, p)| {
            json!({"id": p.id, "name": p.name, "kind": p.kind, "thin": p.thin,
                   "gt_points": counts[i],
                   "completeness": per_tol.iter().map(|v| v[i]).collect::<Vec<_>>()})
        })
        .collect();
    let near = retrofit_eval::breakdown::nearest_gt(points, &gt.points)?;
    let point_class: Vec<u32> = near
        .iter()
        .map(|&i| labels.class.get(i as usize).copied().unwrap_or(u32::MAX))
        .collect();
    let by: Vec<Vec<retrofit_eval::breakdown::ClassAccuracy>> = classes
        .iter()
        .map(|c| accuracy_by_class(c, &point_class, SurfaceClass::ALL.len()))
        .collect::<Result<_, _>>()?;
    let gt_n = labels.class.len().max(1) as f64;
    let surfaces: Vec<Value> = SurfaceClass::ALL
        .iter()
        .map(|&c| {
            let k = c as usize;
            json!({"class": c.name(),
                   "gt_share": labels.class.iter().filter(|&&x| x == c as u32).count() as f64 / gt_n,
                   "points": by[0][k].points, "share": by[0][k].share,
                   "accuracy": by.iter().map(|b| b[k].accuracy).collect::<Vec<_>>(),
                   "share_of_inaccurate": by.iter().map(|b| b[k].share_of_inaccurate).collect::<Vec<_>>()})
        })
        .collect();
    Ok(json!({
        "primitives": prims,
        "thin_completeness": thin.iter().map(|v| v[1]).collect::<Vec<_>>(),
        "non_thin_completeness": thin.iter().map(|v| v[0]).collect::<Vec<_>>(),
        "surface_classes": surfaces,
    }))
}

const TOL: [f64; 3] = [0.01, 0.02, 0.05];

/// Cloud metrics against the GT: ETH3D F1 and NN accuracy / completeness; with `by_label` and a
/// labelled GT, also [`label_breakdown`].
fn cloud_metrics(points: &[[f32; 3]], gt: &Gt, by_label: bool) -> Result<Value> {
    let labels = gt.labels.as_ref().filter(|_| by_label);
    if points.is_empty() {
        return Ok(json!(null));
    }
    let eth = retrofit_eval::evaluate_eth3d(
        points,
        &gt.scans,
        &Eth3dOptions {
            tolerances: TOL.to_vec(),
            ..Eth3dOptions::default()
        },
        // the per-point results only where the breakdown by label needs them
        labels.is_some(),
    )?;
    let nn = retrofit_eval::evaluate_nn(
        points,
        &gt.points,
        &NnOptions {
            tolerances: TOL.to_vec(),
        },
    )?;
    let mut v = json!({
        "f1": eth.f1, "eth3d_accuracy": eth.accuracy, "eth3d_completeness": eth.completeness,
        "nn_acc_mean": nn.accuracy_mean, "nn_acc_median": nn.accuracy_median,
        "nn_comp_mean": nn.completeness_mean, "nn_comp_median": nn.completeness_median,
    });
    if let Some(l) = labels {
        v["by_label"] = label_breakdown(points, gt, l, &eth)?;
    }
    Ok(v)
}

fn times_json(r: &Reconstruction) -> Value {
    json!(r.times)
}

/// The per-view full-resolution depth maps that were fused (coarse: the coarse depth
/// upsampled nearest, as the sparse mode starts from).
fn full_depths(rec: &Reconstruction) -> Vec<Map2<f32>> {
    rec.maps
        .iter()
        .map(|m| {
            let (w, h) = (m.camera.width as usize, m.camera.height as usize);
            if m.depth.width() == w && m.depth.height() == h {
                m.depth.clone()
            } else {
                m.depth.resize_nearest(w, h)
            }
        })
        .collect()
}

struct Ctx<'a> {
    prepared: &'a Prepared<'a>,
    cache: &'a retrofit_pipeline::RefineCache,
    gt: &'a Gt,
    base: ReconstructOptions,
}

impl Ctx<'_> {
    /// A variant on the cached refinement: its per-pixel share > 1 %, the selection and
    /// (with `fuse`) the cloud metrics; gap closed relative to coarse → dense.
    fn variant(&self, opts: &ReconstructOptions, fuse: bool) -> Result<Value> {
        let mut o = opts.clone();
        o.keep_maps = true;
        o.fuse_cloud = fuse;
        let t = Instant::now();
        let rec = retrofit_pipeline::finish(self.prepared, &o, &NoProgress, Some(self.cache))?;
        let secs = t.elapsed().as_secs_f64();
        let depths = full_depths(&rec);
        let bad = bad_share(&depths.iter().collect::<Vec<_>>(), &self.gt.depths);
        let mut v = json!({
            "selector": o.select.kind.name(),
            "fraction": o.select.fraction, "alpha": o.select.alpha,
            "fusion": o.fusion.to_string(),
            "selected_fraction": rec.selected_fraction,
            "bad_share": bad, "seconds": secs,
        });
        if fuse {
            v["points"] = json!(rec.cloud.positions.len());
            v["cloud"] = cloud_metrics(&rec.cloud.positions, self.gt, false)?;
        }
        Ok(v)
    }
}

pub fn run(ctx: &Context, args: Args) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let load_start = load_average();
    let t_all = Instant::now();
    let scene_dir = match &args.scene {
        Some(s) => s.clone(),
        None => {
            let dir = args.out.join("scene");
            if !dir.join("dslr_scan_eval").exists() {
                let sa = SynthArgs {
                    preset: args.preset,
                    out: dir.clone(),
                    width: args.width,
                    height: args.height,
                    views: args.views,
                    seed: args.seed,
                };
                let so = synth_options(&sa)?;
                tracing::info!("synthesising {}x{} x {}", so.width, so.height, so.num_views);
                let synth = retrofit_synth::generate(&so)?;
                retrofit_synth::write_eth3d(&synth, &dir)?;
            }
            dir
        }
    };
    let scene = retrofit_io::eth3d::open_scene(&scene_dir, None)?;
    let gt = read_gt(&scene)?;
    // The weights are read after the dense run (it does not use them), so that a training run
    // may still be writing them when the benchmark starts.
    let mut pargs = args.pipeline.clone();
    let weights_dir = pargs.select.weights.take();
    let mut base = pargs.to_options()?;
    // `--backbone oracle`: the scene's GT depth maps, as `retrofit reconstruct` reads them
    retrofit_cli::harness::with_oracle_depths(&scene, &mut base)?;
    base.mode = Mode::Sparse;
    base.keep_maps = gt.is_some();
    // every variant runs on one preparation: hold every view's images, not a few (the same
    // bits either way; only the time of loading them again differs)
    base.images_in_memory = Some(usize::MAX);
    let bars = Bars::default();

    // Dense first: its own (full-resolution) preparation, dropped before the rest.
    let dense: Option<(Reconstruction, Option<f64>, Cpu)> = if args.no_dense {
        None
    } else {
        reset_peak();
        let c0 = Cpu::now();
        let dopts = ReconstructOptions {
            mode: Mode::Dense,
            ..base.clone()
        };
        let dp = retrofit_pipeline::prepare(&scene, &dopts, &bars)?;
        let rec = retrofit_pipeline::finish(&dp, &dopts, &bars, None)?;
        Some((rec, peak_mib(), c0.since()))
    };
    if let Some(dir) = &weights_dir {
        let (m, g) = read_weights(dir)?;
        base.selector_model = Some(m);
        base.gate = Some(g);
    }

    // Coarse and sparse share one backbone pass.
    let peak_reset = reset_peak();
    let rss_before_sparse = rss_mib();
    let c0 = Cpu::now();
    let prepared = retrofit_pipeline::prepare(&scene, &base, &bars)?;
    let cpu_prepare = c0.since();
    let mut results = json!({
        "scene": scene_dir, "load_average_start": load_start,
        "threads": rayon_threads(), "peak_reset_supported": peak_reset,
        "options": format!("{:?}", base.select),
        "rss_mib_before_coarse_sparse": rss_before_sparse,
    });
    // each mode's CPU: the shared backbone pass plus its own finish
    let c0 = Cpu::now();
    let coarse = retrofit_pipeline::finish(
        &prepared,
        &ReconstructOptions {
            mode: Mode::Coarse,
            ..base.clone()
        },
        &bars,
        None,
    )?;
    let coarse_cpu = cpu_prepare.plus(c0.since());
    let c0 = Cpu::now();
    let sparse = retrofit_pipeline::finish(&prepared, &base, &bars, None)?;
    let sparse_cpu = cpu_prepare.plus(c0.since());
    let sparse_peak = peak_mib();
    let coarse_depths = full_depths(&coarse);
    let sparse_depths = full_depths(&sparse);

    let mut tables = String::new();
    let la = load_average();
    let main_row = |name: &str, rec: &Reconstruction, peak: Option<f64>, cpu: Cpu| {
        json!({"mode": name, "points": rec.cloud.positions.len(), "times_s": times_json(rec),
               "cpu_s": cpu.cpu, "steal_s": cpu.steal,
               "peak_mib": peak, "selected_fraction": rec.selected_fraction})
    };
    let mut rows = vec![
        main_row("coarse", &coarse, None, coarse_cpu),
        main_row("sparse", &sparse, sparse_peak, sparse_cpu),
    ];

    let Some(gt) = gt else {
        // Real scene: points3D recall, sparse vs dense.
        drop(prepared);

        if let Some((d, p, c)) = &dense {
            rows.push(main_row("dense", d, *p, *c));
            add_speedups(&mut rows);
        }
        let pts = scene.model.points_in_world_f32();
        let nn = |cloud: &[[f32; 3]], gt_pts: &[[f32; 3]]| {
            retrofit_eval::evaluate_nn(
                cloud,
                gt_pts,
                &NnOptions {
                    tolerances: TOL.to_vec(),
                },
            )
        };
        for (row, rec) in rows.iter_mut().zip(
            [Some(&coarse), Some(&sparse), dense.as_ref().map(|d| &d.0)]
                .into_iter()
                .flatten(),
        ) {
            if !rec.cloud.positions.is_empty() && !pts.is_empty() {
                row["points3d_recall"] = json!(nn(&rec.cloud.positions, &pts)?.recall);
            }
        }
        if let Some((d, _, _)) = &dense {
            let r = nn(&sparse.cloud.positions, &d.cloud.positions)?;
            results["sparse_within_1cm_of_dense"] = json!(r.precision[0]);
        }
        results["main"] = json!(rows);
        results["load_average_end"] = json!(la);
        results["points3d"] = json!(pts.len());
        return finish_output(ctx, &args, &results, &real_tables(&results));
    };

    // Per-pixel and cloud metrics of coarse and sparse (dense at the end: the slowest part).
    for (row, rec, depths) in [
        (0usize, &coarse, &coarse_depths),
        (1, &sparse, &sparse_depths),
    ] {
        rows[row]["cloud"] = cloud_metrics(&rec.cloud.positions, &gt, true)?;
        rows[row]["bad_share"] = json!(bad_share(&depths.iter().collect::<Vec<_>>(), &gt.depths));
    }
    results["error_breakdown"] = error_breakdown(&sparse.maps, &gt.depths);
    results["main"] = json!(rows.clone());
    write_json(&args.out.join("results.json"), &results)?;

    if !args.main_only {
        let t = Instant::now();
        let cache = prepared.refine_all(&base, &bars)?;
        results["refine_all_s"] = json!(t.elapsed().as_secs_f64());
        let cx = Ctx {
            prepared: &prepared,
            cache: &cache,
            gt: &gt,
            base: base.clone(),
        };
        // α sweep (default selector), selector ablation, fusion ablation: fused and evaluated.
        let mut alpha = Vec::new();
        for a in [0.1f32, 0.3, 0.6, 0.8] {
            let mut o = cx.base.clone();
            o.select.fraction = None;
            o.select.alpha = Some(a);
            alpha.push(cx.variant(&o, true)?);
        }
        results["alpha_sweep"] = json!(alpha);
        let kinds = [
            SelectorKind::Random,
            SelectorKind::Edge,
            SelectorKind::Entropy,
            SelectorKind::MixtureEntropy,
            SelectorKind::Learned,
        ];
        let mut sel = Vec::new();
        for k in kinds {
            let mut o = cx.base.clone();
            o.select.kind = k;
            sel.push(cx.variant(&o, true)?);
        }
        results["selector_ablation"] = json!(sel);
        let mut fus = Vec::new();
        for f in [FusionMode::Direct, FusionMode::Entropy, FusionMode::Gated] {
            let mut o = cx.base.clone();
            o.fusion = f;
            fus.push(cx.variant(&o, true)?);
        }
        results["fusion_ablation"] = json!(fus);
        // Curves: recall and gap closed against the selection fraction.
        let fractions = &args.fractions;
        let err_full: Vec<Map2<f32>> = coarse_depths
            .iter()
            .zip(&gt.depths)
            .map(|(d, g)| retrofit_pipeline::stats::relative_error(d, g))
            .collect();
        let err_stack = stack(&err_full).context("views of different widths")?;
        let features: Vec<retrofit_select::PixelFeatures> = (0..prepared.len())
            .map(|i| prepared.features(i)?.context("no features"))
            .collect::<Result<_>>()?;
        let mut curves = Vec::new();
        for k in kinds {
            // the same selector model as the runs (`--weights`, or the committed one)
            let selector = cx.base.selector_with(retrofit_select::SelectOptions {
                kind: k,
                ..cx.base.select.clone()
            })?;
            let scores: Vec<Map2<f32>> = features
                .iter()
                .enumerate()
                .map(|(i, f)| {
                    let c = prepared.camera(i);
                    selector
                        .score(f)
                        .resize_nearest(c.width as usize, c.height as usize)
                })
                .collect();
            let score_stack = stack(&scores).context("views of different widths")?;
            let recall = retrofit_select::recall_curve(&score_stack, &err_stack, fractions)?;
            let mut pts = Vec::new();
            for (&f, &r) in fractions.iter().zip(&recall) {
                let mut o = cx.base.clone();
                o.select.kind = k;
                o.select.fraction = Some(f);
                let mut v = cx.variant(&o, args.f1_curves)?;
                v["recall_top10"] = json!(r);
                pts.push(v);
            }
            curves.push(json!({"selector": k.name(), "points": pts}));
        }
        results["curves"] = json!(curves);
        write_json(&args.out.join("results.json"), &results)?;
    }
    drop(prepared);

    if let Some((d, p, c)) = &dense {
        let mut row = main_row("dense", d, *p, *c);
        let depths = full_depths(d);
        row["cloud"] = cloud_metrics(&d.cloud.positions, &gt, true)?;
        row["bad_share"] = json!(bad_share(&depths.iter().collect::<Vec<_>>(), &gt.depths));
        rows.push(row);
        add_speedups(&mut rows);
    }
    results["main"] = json!(rows);
    add_gaps(&mut results);
    plot_curves(&args.out, &results, &args.fractions)?;
    results["load_average_end"] = json!(load_average());
    results["total_s"] = json!(t_all.elapsed().as_secs_f64());
    write!(tables, "{}", synth_tables(&results)).ok();
    finish_output(ctx, &args, &results, &tables)
}

/// The sparse row's (`rows[1]`) speed-up over the dense row (`rows[2]`), end to end in wall
/// time and in this process's CPU time.
fn add_speedups(rows: &mut [Value]) {
    let ratio = |key: &dyn Fn(&Value) -> Option<f64>| {
        let (d, s) = (key(&rows[2])?, key(&rows[1])?);
        (s > 0.0).then(|| d / s)
    };
    let wall = ratio(&|r| r["times_s"]["total_s"].as_f64());
    let cpu = ratio(&|r| r["cpu_s"].as_f64());
    rows[1]["speedup_end_to_end"] = json!(wall);
    rows[1]["speedup_cpu"] = json!(cpu);
}

/// Gap closed (coarse → dense) on the share of pixels > 1 % and on F1@2cm, for the sparse row
/// and every ablation and curve point, from the main rows.
fn add_gaps(r: &mut Value) {
    let main = r["main"].clone();
    let by = |m: &str| {
        main.as_array()
            .and_then(|a| a.iter().find(|x| x["mode"] == m))
            .cloned()
    };
    let (Some(c), Some(d)) = (by("coarse"), by("dense")) else {
        return;
    };
    let get = |v: &Value, k: &str| -> Option<f64> {
        if k == "f1" {
            v["cloud"]["f1"][1].as_f64()
        } else {
            v[k].as_f64()
        }
    };
    let gap = |v: &mut Value| {
        for (k, out_k) in [("bad_share", "gap_closed_bad"), ("f1", "gap_closed_f1_2cm")] {
            if let (Some(x), Some(c0), Some(d0)) = (get(v, k), get(&c, k), get(&d, k)) {
                v[out_k] = json!((x - c0) / (d0 - c0));
            }
        }
    };
    if let Some(a) = r["main"].as_array_mut() {
        a.iter_mut().filter(|x| x["mode"] == "sparse").for_each(gap);
    }
    for key in ["alpha_sweep", "selector_ablation", "fusion_ablation"] {
        if let Some(a) = r[key].as_array_mut() {
            a.iter_mut().for_each(gap);
        }
    }
    if let Some(cs) = r["curves"].as_array_mut() {
        for c in cs {
            if let Some(p) = c["points"].as_array_mut() {
                p.iter_mut().for_each(gap);
            }
        }
    }
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn write_json(path: &Path, v: &Value) -> Result<()> {
    let s = serde_json::to_string_pretty(v)?;
    retrofit_io::atomic::write_atomic(path, |w| {
        use std::io::Write as _;
        w.write_all(s.as_bytes())?;
        w.write_all(b"\n")
    })?;
    Ok(())
}

fn finish_output(ctx: &Context, args: &Args, results: &Value, tables: &str) -> Result<()> {
    write_json(&args.out.join("results.json"), results)?;
    let t = tables.to_string();
    retrofit_io::atomic::write_atomic(&args.out.join("tables.md"), |w| {
        use std::io::Write as _;
        w.write_all(t.as_bytes())
    })?;
    if ctx.json {
        return print_json(results);
    }
    out(tables);
    Ok(())
}

fn f(v: &Value, digits: usize) -> String {
    v.as_f64()
        .map_or_else(|| "–".into(), |x| format!("{x:.digits$}"))
}

fn pct(v: &Value) -> String {
    v.as_f64()
        .map_or_else(|| "–".into(), |x| format!("{:.1} %", 100.0 * x))
}

fn f1s(v: &Value) -> String {
    (0..3)
        .map(|i| f(&v["cloud"]["f1"][i], 3))
        .collect::<Vec<_>>()
        .join(" / ")
}

fn synth_tables(r: &Value) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "load average {} → {}\n",
        r["load_average_start"].as_str().unwrap_or("?"),
        r["load_average_end"].as_str().unwrap_or("?")
    );
    let _ = writeln!(
        s,
        "| mode | selected | F1 1/2/5 cm | NN acc / comp mean (m) | px > 1 % | points | backbone s | select s | refine s | gate s | fuse s | total s | CPU s | stolen s | peak MiB |"
    );
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for m in r["main"].as_array().into_iter().flatten() {
        let t = &m["times_s"];
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} / {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            m["mode"].as_str().unwrap_or(""),
            pct(&m["selected_fraction"]),
            f1s(m),
            f(&m["cloud"]["nn_acc_mean"], 4),
            f(&m["cloud"]["nn_comp_mean"], 4),
            pct(&m["bad_share"]),
            m["points"],
            f(&t["backbone_s"], 1),
            f(&t["select_s"], 1),
            f(&t["refine_s"], 1),
            f(&t["gate_s"], 2),
            f(&t["fuse_s"], 1),
            f(&t["total_s"], 1),
            f(&m["cpu_s"], 1),
            f(&m["steal_s"], 1),
            f(&m["peak_mib"], 0),
        );
    }
    if let Some(m) = r["main"].get(1) {
        let _ = writeln!(
            s,
            "\nsparse: gap closed {} (px > 1 %), {} (F1@2cm); end-to-end speed-up over dense {}× wall, {}× CPU",
            pct(&m["gap_closed_bad"]),
            pct(&m["gap_closed_f1_2cm"]),
            f(&m["speedup_end_to_end"], 1),
            f(&m["speedup_cpu"], 1)
        );
    }
    s += &label_tables(r);
    let table = |s: &mut String, title: &str, key: &str, col: &str| {
        let Some(rows) = r[key].as_array() else {
            return;
        };
        let _ = writeln!(
            s,
            "\n{title}\n\n| {col} | selected | F1 1/2/5 cm | px > 1 % | gap closed (px > 1 %) | gap closed (F1@2cm) |\n|---|---|---|---|---|---|"
        );
        for v in rows {
            let name = match key {
                "alpha_sweep" => format!("α = {}", f(&v["alpha"], 1)),
                "fusion_ablation" => v["fusion"].as_str().unwrap_or("").to_string(),
                _ => v["selector"].as_str().unwrap_or("").to_string(),
            };
            let _ = writeln!(
                s,
                "| {name} | {} | {} | {} | {} | {} |",
                pct(&v["selected_fraction"]),
                f1s(v),
                pct(&v["bad_share"]),
                pct(&v["gap_closed_bad"]),
                pct(&v["gap_closed_f1_2cm"])
            );
        }
    };
    table(&mut s, "α sweep (default selector)", "alpha_sweep", "α");
    table(
        &mut s,
        "Selector ablation (default fraction)",
        "selector_ablation",
        "selector",
    );
    table(
        &mut s,
        "Fusion ablation (default selector and fraction)",
        "fusion_ablation",
        "fusion",
    );
    if let Some(curves) = r["curves"].as_array() {
        let fr: Vec<String> = curves[0]["points"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|p| pct(&p["fraction"].as_f64().map_or(json!(null), |x| json!(x))))
            .collect();
        let head = |s: &mut String, what: &str| {
            let _ = writeln!(
                s,
                "\n{what}\n\n| selector | {} |\n|---|{}",
                fr.join(" | "),
                "---|".repeat(fr.len())
            );
        };
        for (what, key) in [
            (
                "Selector recall (share of the 10 % highest-error pixels selected) vs selection",
                "recall_top10",
            ),
            ("Gap closed (px > 1 %) vs selection", "gap_closed_bad"),
            ("Gap closed (F1@2cm) vs selection", "gap_closed_f1_2cm"),
        ] {
            if curves[0]["points"][0].get(key).is_none_or(Value::is_null) {
                continue;
            }
            head(&mut s, what);
            for c in curves {
                let vals: Vec<String> = c["points"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .map(|p| {
                        if key == "recall_top10" {
                            f(&p[key], 2)
                        } else {
                            pct(&p[key])
                        }
                    })
                    .collect();
                let _ = writeln!(
                    s,
                    "| {} | {} |",
                    c["selector"].as_str().unwrap_or(""),
                    vals.join(" | ")
                );
            }
        }
    }
    s
}

/// Per mode with a labelled GT: completeness per primitive (and of the thin ones together) and
/// accuracy per surface class, at 1 / 2 / 5 cm. Nothing for an unlabelled GT.
fn label_tables(r: &Value) -> String {
    let mut s = String::new();
    let three = |v: &Value| (0..3).map(|i| f(&v[i], 3)).collect::<Vec<_>>().join(" / ");
    for m in r["main"].as_array().into_iter().flatten() {
        let b = &m["cloud"]["by_label"];
        if b.is_null() {
            continue;
        }
        let mode = m["mode"].as_str().unwrap_or("");
        let _ = writeln!(
            s,
            "\n{mode}: completeness per primitive (share of its GT points within 1 / 2 / 5 cm)\n\n| primitive | kind | GT points | completeness |\n|---|---|---|---|"
        );
        for p in b["primitives"].as_array().into_iter().flatten() {
            let _ = writeln!(
                s,
                "| {} | {}{} | {} | {} |",
                p["name"].as_str().unwrap_or(""),
                p["kind"].as_str().unwrap_or(""),
                if p["thin"] == true { " (thin)" } else { "" },
                p["gt_points"],
                three(&p["completeness"])
            );
        }
        let _ = writeln!(
            s,
            "| **thin together** | | | **{}** |\n| not thin | | | {} |",
            three(&b["thin_completeness"]),
            three(&b["non_thin_completeness"])
        );
        let _ = writeln!(
            s,
            "\n{mode}: accuracy per surface class (each point in the class of its nearest GT point)\n\n| class | GT share | share of points | accuracy 1 / 2 / 5 cm | share of the inaccurate @1 / 2 cm |\n|---|---|---|---|---|"
        );
        for c in b["surface_classes"].as_array().into_iter().flatten() {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} / {} |",
                c["class"].as_str().unwrap_or(""),
                pct(&c["gt_share"]),
                pct(&c["share"]),
                three(&c["accuracy"]),
                pct(&c["share_of_inaccurate"][0]),
                pct(&c["share_of_inaccurate"][1])
            );
        }
    }
    s
}

fn real_tables(r: &Value) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "load average {} → {}; {} points in points3D\n",
        r["load_average_start"].as_str().unwrap_or("?"),
        r["load_average_end"].as_str().unwrap_or("?"),
        r["points3d"]
    );
    let _ = writeln!(
        s,
        "| mode | selected | points | points3D recall 1/2/5 cm | backbone s | refine s | fuse s | total s | CPU s | stolen s | peak MiB |\n|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for m in r["main"].as_array().into_iter().flatten() {
        let t = &m["times_s"];
        let rec = (0..3)
            .map(|i| f(&m["points3d_recall"][i], 3))
            .collect::<Vec<_>>()
            .join(" / ");
        let _ = writeln!(
            s,
            "| {} | {} | {} | {rec} | {} | {} | {} | {} | {} | {} | {} |",
            m["mode"].as_str().unwrap_or(""),
            pct(&m["selected_fraction"]),
            m["points"],
            f(&t["backbone_s"], 1),
            f(&t["refine_s"], 1),
            f(&t["fuse_s"], 1),
            f(&t["total_s"], 1),
            f(&m["cpu_s"], 1),
            f(&m["steal_s"], 1),
            f(&m["peak_mib"], 0)
        );
    }
    if let Some(m) = r["main"]
        .get(1)
        .filter(|m| !m["speedup_end_to_end"].is_null())
    {
        let _ = writeln!(
            s,
            "\nsparse: end-to-end speed-up over dense {}× wall, {}× CPU",
            f(&m["speedup_end_to_end"], 1),
            f(&m["speedup_cpu"], 1)
        );
    }
    if !r["sparse_within_1cm_of_dense"].is_null() {
        let _ = writeln!(
            s,
            "\nshare of the sparse cloud within 1 cm of the dense cloud: {}",
            pct(&r["sparse_within_1cm_of_dense"])
        );
    }
    s
}

/// recall.png and gap.png (and gap_f1.png with `--f1-curves`) under `dir`.
fn plot_curves(dir: &Path, r: &Value, fractions: &[f64]) -> Result<()> {
    let Some(curves) = r["curves"].as_array() else {
        return Ok(());
    };
    let colours = [BLACK, BLUE, RED, GREEN, MAGENTA, CYAN];
    for (file, key, title, ylo) in [
        (
            "recall.png",
            "recall_top10",
            "selector recall (top-10 % error pixels)",
            0.0,
        ),
        (
            "gap.png",
            "gap_closed_bad",
            "gap closed, share of pixels > 1 % error",
            -0.2,
        ),
        (
            "gap_f1.png",
            "gap_closed_f1_2cm",
            "gap closed, F1@2cm",
            -0.2,
        ),
    ] {
        if curves[0]["points"][0].get(key).is_none_or(Value::is_null) {
            continue;
        }
        let path: PathBuf = dir.join(file);
        let draw = || -> std::result::Result<(), Box<dyn std::error::Error>> {
            let root = BitMapBackend::new(&path, (640, 420)).into_drawing_area();
            root.fill(&WHITE)?;
            let xmax = fractions.iter().copied().fold(0.0, f64::max) * 1.05;
            let mut chart = ChartBuilder::on(&root)
                .caption(title, ("sans-serif", 20))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(48)
                .build_cartesian_2d(0.0..xmax, ylo..1.05f64)?;
            chart.configure_mesh().x_desc("selected fraction").draw()?;
            let series = curves
                .iter()
                .zip(colours.iter().cycle())
                .map(|(c, colour)| {
                    let pts: Vec<(f64, f64)> = c["points"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .filter_map(|p| Some((p["fraction"].as_f64()?, p[key].as_f64()?)))
                        .collect();
                    (c["selector"].as_str().unwrap_or(""), pts, *colour)
                });
            draw_curves(&mut chart, series, 3)?;
            root.present()?;
            Ok(())
        };
        if let Err(e) = draw() {
            tracing::warn!(
                "plot {}: {e} (plots need system fonts through fontconfig)",
                path.display()
            );
        }
    }
    Ok(())
}
