//! The typed command line: one `clap::ValueEnum` per enumeration (the help lists the values), one
//! flattened argument group per pipeline stage, and the one place where the groups become
//! [`ReconstructOptions`] ([`PipelineArgs::to_options`]).
//!
//! The libraries do not depend on clap: each value enum here mirrors a library enum and converts
//! into it. A flag whose option has a plain default takes that default from the library's
//! `Default` (so `--help` shows it and the two cannot drift); a flag stays an `Option` only where
//! "not given" means something (`--fraction` against `--alpha`, `--voxel`, `--resolution`).

use crate::exit::BadInput;
use anyhow::{Context as _, Result};
use retrofit_pipeline::{BackboneKind, Mode, ReconstructOptions};
use std::path::{Path, PathBuf};

/// `enum $cli` as a `clap::ValueEnum` mirroring `$lib`, with conversions both ways and a
/// `Display` that prints the command-line name (used by `default_value_t`).
macro_rules! value_enum {
    ($(#[$m:meta])* $cli:ident => $lib:ty { $($(#[$vm:meta])* $v:ident => $lv:path),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
        pub enum $cli { $($(#[$vm])* $v),+ }

        impl From<$cli> for $lib {
            fn from(v: $cli) -> Self {
                match v { $($cli::$v => $lv),+ }
            }
        }

        impl From<$lib> for $cli {
            fn from(v: $lib) -> Self {
                match v { $($lv => $cli::$v),+ }
            }
        }

        impl std::fmt::Display for $cli {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                let v = clap::ValueEnum::to_possible_value(self).ok_or(std::fmt::Error)?;
                f.write_str(v.get_name())
            }
        }
    };
}

value_enum! {
    /// What `reconstruct` computes.
    ModeArg => Mode {
        /// Backbone at low resolution, sparse full-resolution refinement, gated fusion.
        Sparse => Mode::Sparse,
        /// Backbone only, fused at the backbone's resolution.
        Coarse => Mode::Coarse,
        /// The plane sweep at full resolution for every pixel, each then polished as sparse
        /// mode polishes its unrefined pixels (the baseline; --no-polish: the sweep alone).
        Dense => Mode::Dense,
    }
}

value_enum! {
    /// The selector of the pixels to refine.
    SelectorArg => retrofit_select::SelectorKind {
        /// The backbone's normalised softmax entropy H(p) (the paper's selector).
        Entropy => retrofit_select::SelectorKind::Entropy,
        /// Entropy of the 3×3-neighbourhood mixture of distributions.
        MixtureEntropy => retrofit_select::SelectorKind::MixtureEntropy,
        /// Relative gradient of the coarse depth.
        Edge => retrofit_select::SelectorKind::Edge,
        /// Logistic regression over every feature (the default).
        Learned => retrofit_select::SelectorKind::Learned,
        /// Seeded uniform random scores (ablation baseline).
        Random => retrofit_select::SelectorKind::Random,
        /// Every pixel.
        All => retrofit_select::SelectorKind::All,
    }
}

value_enum! {
    /// How coarse and refined depth are combined.
    FusionArg => retrofit_select::FusionMode {
        /// The learned gate w = σ(MLP(…)) (default).
        Gated => retrofit_select::FusionMode::Gated,
        /// The refined value replaces the coarse one.
        Direct => retrofit_select::FusionMode::Direct,
        /// Weights from the two entropies.
        Entropy => retrofit_select::FusionMode::Entropy,
    }
}

value_enum! {
    /// A synthetic scene preset.
    PresetArg => retrofit_synth::Preset {
        /// Planes, boxes, a sphere, poles, cables and a railing (the paper's case).
        #[value(alias = "thin-structures", alias = "thin_structures", alias = "thinstructures")]
        Thin => retrofit_synth::Preset::ThinStructures,
        /// Ground plane, two walls and four boxes.
        Boxes => retrofit_synth::Preset::Boxes,
        /// Ground plane, a back wall and three slanted planes.
        Planes => retrofit_synth::Preset::Planes,
    }
}

#[cfg(feature = "onnx")]
value_enum! {
    /// Where the ONNX model runs (ONNX Runtime's execution provider).
    ProviderArg => retrofit_onnx::ExecutionProvider {
        /// ONNX Runtime's CPU provider.
        Cpu => retrofit_onnx::ExecutionProvider::Cpu,
        /// CUDA (needs the onnxruntime-gpu wheel and a GPU).
        Cuda => retrofit_onnx::ExecutionProvider::Cuda,
        /// TensorRT (needs the onnxruntime-gpu wheel, TensorRT and a GPU).
        Tensorrt => retrofit_onnx::ExecutionProvider::TensorRt,
    }
}

/// Which backbone gives the coarse prediction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BackboneArg {
    /// The embedded plane-sweep stereo (metric, needs no weights).
    #[value(alias = "planesweep")]
    PlaneSweep,
    /// A VGGT-style ONNX model (needs --model).
    Onnx,
    /// The scene's GT depth (only where the scene has ground_truth_depth/, as synthetic scenes
    /// do): ablations of the stages after the backbone on perfect coarse geometry.
    Oracle,
}

/// The support planes of the ZNCC windows (`--polish-planes`, `--refine-planes`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PlanesArg {
    /// Fronto-parallel ZNCC windows.
    Fronto,
    /// Windows warped by a plane fitted to the coarse depth around each pixel
    /// (fronto-parallel where the fit is degenerate or grazing).
    Slanted,
}

/// Backbone options (`--mode`, `--backbone`, …).
#[derive(Debug, Clone, clap::Args)]
pub struct BackboneArgs {
    /// What to compute.
    #[arg(long, default_value_t = ModeArg::Sparse)]
    pub mode: ModeArg,
    /// The backbone.
    #[arg(long, default_value_t = BackboneArg::PlaneSweep, value_enum)]
    pub backbone: BackboneArg,
    /// ONNX model with the VGGT contract (needed by --backbone onnx).
    #[arg(long, required_if_eq("backbone", "onnx"))]
    pub model: Option<PathBuf>,
    /// Longer image side of the backbone's input.
    #[arg(long, default_value_t = defaults().backbone_longer_side)]
    pub backbone_resolution: u32,
    /// Depth hypotheses of the backbone's plane sweep.
    #[arg(long, default_value_t = defaults().plane_sweep.num_depths)]
    pub num_depths: usize,
    /// ZNCC window side of --mode dense (default: the backbone's window in pixels).
    #[arg(long)]
    pub dense_window: Option<usize>,
    /// Depth range NEAR,FAR in metres (default: from the sparse points).
    #[arg(long, value_parser = parse_range)]
    pub depth_range: Option<(f64, f64)>,
    /// With --backbone onnx, align the prediction to the calibration on the camera centres
    /// only (by default the sparse keypoints' points3D are used as well).
    #[arg(long)]
    pub align_centres_only: bool,
    /// With --backbone onnx: where the model runs. A provider the loaded ONNX Runtime lacks
    /// (the CPU wheel has only the CPU) falls back to the CPU with a warning.
    #[cfg(feature = "onnx")]
    #[arg(long, default_value_t = defaults().onnx.provider.into())]
    pub onnx_provider: ProviderArg,
    /// Fail (exit 1) instead of falling back to the CPU when --onnx-provider is not available.
    #[cfg(feature = "onnx")]
    #[arg(long)]
    pub onnx_provider_strict: bool,
}

/// Selection options (`--selector`, `--fraction`, `--alpha`, `--weights`).
#[derive(Debug, Clone, clap::Args)]
pub struct SelectArgs {
    /// The selector.
    #[arg(long, default_value_t = defaults().select.kind.into())]
    pub selector: SelectorArg,
    /// Fraction of pixels to refine (top-k by score) [default: 0.15].
    #[arg(long)]
    pub fraction: Option<f64>,
    /// Threshold α on the calibrated score instead of a fraction (the paper's H > α).
    #[arg(long, conflicts_with = "fraction")]
    pub alpha: Option<f32>,
    /// Folder with selector.json and gate.json to use instead of the committed weights (e.g.
    /// the output of `retrofit train-gate --out DIR`).
    #[arg(long)]
    pub weights: Option<PathBuf>,
}

/// Sparse refinement options (`--refine-*`, `--wide-*`).
#[derive(Debug, Clone, clap::Args)]
pub struct RefineArgs {
    /// The sparse refiner's search radius around each candidate depth, in coarse planes.
    #[arg(long, default_value_t = defaults().refine.radius_steps)]
    pub refine_radius: usize,
    /// ... and around the neighbouring cells' depths (at most --refine-radius) [default: 1].
    #[arg(long)]
    pub refine_neighbour_radius: Option<usize>,
    /// The sparse refiner's ZNCC window side at full resolution (odd).
    #[arg(long, default_value_t = defaults().refine.window)]
    pub refine_window: usize,
    /// The sparse refiner's coarse-to-fine stride in lattice steps (1 = every step).
    #[arg(long, default_value_t = defaults().refine.coarse_stride)]
    pub refine_stride: usize,
    /// The sparse refiner's wide search: pixels whose best local cost (1 − ZNCC) stays above
    /// this are searched over every coarse plane too (≥ 2 disables it).
    #[arg(long, default_value_t = defaults().refine.wide_search_threshold)]
    pub wide_search_threshold: f32,
    /// ... and only where the reference window's intensity std is at least this (grey in [0, 1]).
    #[arg(long, default_value_t = defaults().refine.wide_search_min_std)]
    pub wide_search_min_std: f32,
    /// The wide search scores every n-th coarse plane, then searches around the best.
    #[arg(long, default_value_t = defaults().refine.wide_stride)]
    pub wide_stride: usize,
    /// The sparse refiner's work tiles, in low-resolution cells per side: a tile's cells share
    /// the warps of their common candidate planes (speed only, results are unchanged).
    #[arg(long, default_value_t = defaults().refine.tile_cells)]
    pub refine_tile: usize,
    /// The sparse refiner's support planes: slanted also searches, after the fronto-parallel
    /// search, the plane fitted to the coarse depth around each pixel and keeps the better
    /// match [default: fronto].
    #[arg(long, value_enum)]
    pub refine_planes: Option<PlanesArg>,
    /// Upsample the unrefined coarse depth bilinearly in inverse depth where the four
    /// surrounding low-resolution depths agree to within this relative tolerance (nearest
    /// elsewhere), e.g. 0.06; default and 0: nearest everywhere.
    #[arg(long)]
    pub coarse_smooth: Option<f64>,
    /// Do not polish the unrefined pixels (by default each is re-matched at full resolution
    /// over ±--polish-radius lattice steps, --polish-sub-steps per coarse plane, around its
    /// coarse depth, and kept where the minimum is inside the window and its cost is at most
    /// --polish-max-cost, else dropped): the coarse depth as it is. In --mode dense, every
    /// pixel is polished around the full-resolution sweep's depth; this keeps the sweep's.
    #[arg(long)]
    pub no_polish: bool,
    /// Polish: lattice planes per coarse plane step [default: 2].
    #[arg(long)]
    pub polish_sub_steps: Option<usize>,
    /// Polish: lattice steps searched on either side of the coarse depth [default: 2].
    #[arg(long)]
    pub polish_radius: Option<usize>,
    /// Polish: ZNCC window side (odd) [default: 7].
    #[arg(long)]
    pub polish_window: Option<usize>,
    /// Polish: the most cost (1 − ZNCC) a polished depth may have to be kept [default: 0.5].
    #[arg(long)]
    pub polish_max_cost: Option<f32>,
    /// Keep the coarse depth of the pixels whose polish is not accepted (default: drop them).
    #[arg(long)]
    pub polish_keep_rejected: bool,
    /// Polish: a minimum at the end of the window re-centres it at most this often [default: 2].
    #[arg(long)]
    pub polish_recentre: Option<usize>,
    /// Polish: the support planes of the ZNCC windows [default: slanted].
    #[arg(long, value_enum)]
    pub polish_planes: Option<PlanesArg>,
    /// Polish, slanted planes: slopes are rounded to multiples of this many lattice steps per
    /// pixel, so that pixels with similar planes share warps [default: 0.0625].
    #[arg(long)]
    pub polish_slope_quantum: Option<f64>,
    /// Polish, slanted planes: planes seen beyond this angle (degrees) from their normal fall
    /// back to fronto-parallel [default: 85].
    #[arg(long)]
    pub polish_max_slant: Option<f64>,
    /// Polish, slanted planes: the largest residual (coarse plane steps) of the plane fitted to
    /// a cell's 3×3 coarse neighbourhood for the fit to be used [default: 1].
    #[arg(long)]
    pub polish_fit_tolerance: Option<f64>,
    /// Polish: keep the centre depth unless the best match costs more than this less than the
    /// centre's (default: always take the best match).
    #[arg(long)]
    pub polish_keep_margin: Option<f32>,
    /// Polish: accept a depth-edge pixel's polished depth only at a cost of at most this (0
    /// drops every edge pixel; the polish's --polish-max-cost treats them as the others)
    /// [default: 0.2].
    #[arg(long)]
    pub polish_edge_max_cost: Option<f32>,
    /// Polish: a pixel is a depth-edge pixel where its cell's 3×3 coarse depths differ by more
    /// than this (relative) or one has no depth [default: 0.05].
    #[arg(long)]
    pub polish_edge_tolerance: Option<f64>,
    /// Polish: a depth-edge pixel (its cell's (2N+1)² coarse depths differ by more than the edge
    /// tolerance) also searches its neighbour cells' depths and planes within N cells that lie
    /// behind its own and keeps the best match; 0 searches its own only, 0..=2 [default: 1].
    #[arg(long, value_name = "N")]
    pub polish_edge_neighbours: Option<usize>,
    /// Polish: a pixel left without depth is polished once more around the depth of its nearest
    /// pixel within N px that lies in front of its coarse depth by more than the edge tolerance
    /// (a thin structure that the coarse depth missed); 0 turns this fill off, 0..=8
    /// [default: 3].
    #[arg(long, value_name = "N")]
    pub polish_fill_radius: Option<usize>,
    /// Polish: rounds of the fill, each from the depths the round before left, 1..=4
    /// [default: 2].
    #[arg(long, value_name = "N")]
    pub polish_fill_rounds: Option<usize>,
    /// Polish: the fill's ZNCC window side (odd, 3..=31), small so that a pixel beside a
    /// structure's edge matches at its depth only if it shows the structure [default: 3].
    #[arg(long, value_name = "N")]
    pub polish_fill_window: Option<usize>,
    /// Polish: the fill's cost limit for a pixel beside a structure's edge rather than between
    /// two of its depths (those have the edge limit); 0 fills only the pixels between two
    /// [default: 0.2].
    #[arg(long)]
    pub polish_fill_extend_max_cost: Option<f32>,
}

/// Fusion options (`--fusion`, `--voxel`).
#[derive(Debug, Clone, clap::Args)]
pub struct FuseArgs {
    /// Fusion of coarse and refined depth.
    #[arg(long, default_value_t = defaults().fusion.into())]
    pub fusion: FusionArg,
    /// Voxel size in metres for downsampling the fused cloud (default: none).
    #[arg(long)]
    pub voxel: Option<f64>,
    /// Views (the seed included) that must agree for a point to be kept (default 3).
    #[arg(long)]
    pub min_consistent_views: Option<usize>,
    /// A neighbour agrees with a seed when the depths differ by at most this, relative to the
    /// neighbour's (default 0.01).
    #[arg(long)]
    pub fuse_max_depth_error: Option<f64>,
    /// A neighbour agrees with a seed when its point lands within this many pixels of the seed
    /// pixel (default 0.7).
    #[arg(long)]
    pub fuse_max_reproj_error: Option<f64>,
}

/// Output options (`--resolution`, `--dump`).
#[derive(Debug, Clone, clap::Args)]
pub struct OutputArgs {
    /// Longer side of the output depth maps (default: the images' own resolution).
    #[arg(long)]
    pub resolution: Option<u32>,
    /// Sparse mode: rows of full-resolution pixels the per-view stage works on at a time
    /// (memory and time only, never a bit of the result; default: about 1 MP a band).
    #[arg(long, value_name = "ROWS")]
    pub strip_rows: Option<usize>,
    /// Write per-view PNGs (image, coarse depth, entropy, selection, refined depth, error vs GT) and PFMs here.
    #[arg(long)]
    pub dump: Option<PathBuf>,
    /// Keep the per-view maps even without --dump (set by --rrd / --report).
    #[arg(skip)]
    pub keep_maps: bool,
}

/// Pipeline options shared by `reconstruct`, `demo`, `train-gate` and `bench-recon`, one group
/// per stage.
#[derive(Debug, Clone, clap::Args)]
pub struct PipelineArgs {
    #[command(flatten, next_help_heading = "Backbone")]
    pub backbone: BackboneArgs,
    #[command(flatten, next_help_heading = "Selection")]
    pub select: SelectArgs,
    #[command(flatten, next_help_heading = "Sparse refinement")]
    pub refine: RefineArgs,
    #[command(flatten, next_help_heading = "Fusion")]
    pub fuse: FuseArgs,
    #[command(flatten, next_help_heading = "Output")]
    pub output: OutputArgs,
}

/// The library's defaults, which the flags show and start from.
fn defaults() -> ReconstructOptions {
    ReconstructOptions::default()
}

fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or("expected NEAR,FAR")?;
    let a: f64 = a.trim().parse().map_err(|e| format!("{a}: {e}"))?;
    let b: f64 = b.trim().parse().map_err(|e| format!("{b}: {e}"))?;
    Ok((a, b))
}

/// A positive, finite length in metres (one element of `--tolerances`).
pub fn parse_length(s: &str) -> Result<f64, String> {
    let t: f64 = s
        .trim()
        .parse()
        .map_err(|e| format!("{s:?} is not a number ({e})"))?;
    if !(t.is_finite() && t > 0.0) {
        return Err(format!("{t} is not a positive length"));
    }
    Ok(t)
}

/// A finite number (one element of a comma-separated list).
pub fn parse_number(s: &str) -> Result<f64, String> {
    let t: f64 = s
        .trim()
        .parse()
        .map_err(|e| format!("{s:?} is not a number ({e})"))?;
    if !t.is_finite() {
        return Err(format!("{t} is not finite"));
    }
    Ok(t)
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

impl PipelineArgs {
    /// The options of every stage, from the defaults and the flags; validated.
    pub fn to_options(&self) -> Result<ReconstructOptions> {
        let (b, s, r, f, o) = (
            &self.backbone,
            &self.select,
            &self.refine,
            &self.fuse,
            &self.output,
        );
        let (selector_model, gate) = match &s.weights {
            Some(dir) => {
                let (m, g) = read_weights(dir)
                    .with_context(|| BadInput(format!("--weights {}", dir.display())))?;
                (Some(m), Some(g))
            }
            None => (None, None),
        };
        let mut opts = ReconstructOptions {
            mode: b.mode.into(),
            backbone: match b.backbone {
                BackboneArg::PlaneSweep => BackboneKind::PlaneSweep,
                BackboneArg::Onnx => BackboneKind::Onnx {
                    // clap requires --model with --backbone onnx
                    model: b.model.clone().unwrap_or_default(),
                },
                // the maps come from the scene: `reconstruct::with_oracle_depths` fills them
                BackboneArg::Oracle => BackboneKind::Oracle {
                    depths: Default::default(),
                },
            },
            backbone_longer_side: b.backbone_resolution,
            output_longer_side: o.resolution,
            strip_rows: o.strip_rows,
            depth_range: b.depth_range,
            dense_window: b.dense_window,
            align_keypoints: !b.align_centres_only,
            fusion: f.fusion.into(),
            keep_maps: o.dump.is_some() || o.keep_maps,
            selector_model,
            gate,
            ..defaults()
        };
        opts.plane_sweep.num_depths = b.num_depths;
        #[cfg(feature = "onnx")]
        {
            opts.onnx.provider = b.onnx_provider.into();
            opts.onnx.provider_strict = b.onnx_provider_strict;
        }
        opts.select.kind = s.selector.into();
        if s.alpha.is_some() {
            opts.select.fraction = None;
            opts.select.alpha = s.alpha;
        } else if s.fraction.is_some() {
            opts.select.fraction = s.fraction;
        }
        let rf = &mut opts.refine;
        rf.neighbour_radius_steps = r
            .refine_neighbour_radius
            .unwrap_or(rf.neighbour_radius_steps.min(r.refine_radius));
        rf.radius_steps = r.refine_radius;
        rf.window = r.refine_window;
        rf.coarse_stride = r.refine_stride;
        rf.wide_search_threshold = r.wide_search_threshold;
        rf.wide_search_min_std = r.wide_search_min_std;
        rf.wide_stride = r.wide_stride;
        rf.tile_cells = r.refine_tile;
        if let Some(planes) = r.refine_planes {
            rf.slanted = planes == PlanesArg::Slanted;
        }
        if let Some(t) = r.coarse_smooth {
            opts.coarse_smooth_tolerance = (t != 0.0).then_some(t);
        }
        if r.no_polish {
            opts.polish = None;
        }
        if let Some(p) = opts.polish.as_mut() {
            p.sub_steps = r.polish_sub_steps.unwrap_or(p.sub_steps);
            p.radius = r.polish_radius.unwrap_or(p.radius);
            p.window = r.polish_window.unwrap_or(p.window);
            p.max_cost = r.polish_max_cost.unwrap_or(p.max_cost);
            p.drop_rejected &= !r.polish_keep_rejected;
            p.max_recentre = r.polish_recentre.unwrap_or(p.max_recentre);
            if let Some(planes) = r.polish_planes {
                p.slanted = planes == PlanesArg::Slanted;
            }
            p.slope_quantum = r.polish_slope_quantum.unwrap_or(p.slope_quantum);
            p.max_slant_deg = r.polish_max_slant.unwrap_or(p.max_slant_deg);
            p.fit_tolerance = r.polish_fit_tolerance.unwrap_or(p.fit_tolerance);
            p.keep_margin = r.polish_keep_margin.or(p.keep_margin);
            p.edge_max_cost = r.polish_edge_max_cost.or(p.edge_max_cost);
            p.edge_tolerance = r.polish_edge_tolerance.unwrap_or(p.edge_tolerance);
            p.edge_neighbours = r.polish_edge_neighbours.unwrap_or(p.edge_neighbours);
            p.fill_radius = r.polish_fill_radius.unwrap_or(p.fill_radius);
            p.fill_rounds = r.polish_fill_rounds.unwrap_or(p.fill_rounds);
            p.fill_window = r.polish_fill_window.unwrap_or(p.fill_window);
            p.fill_extend_max_cost = r.polish_fill_extend_max_cost.or(p.fill_extend_max_cost);
        }
        opts.fuse.voxel_size = f.voxel.or(opts.fuse.voxel_size);
        if let Some(n) = f.min_consistent_views {
            opts.fuse.min_consistent_views = n;
        }
        let fuse = &mut opts.fuse;
        fuse.max_relative_depth_error = f
            .fuse_max_depth_error
            .unwrap_or(fuse.max_relative_depth_error);
        fuse.max_reproj_error_px = f.fuse_max_reproj_error.unwrap_or(fuse.max_reproj_error_px);
        opts.validate()?;
        Ok(opts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(extra: &[&str]) -> Result<ReconstructOptions> {
        #[derive(clap::Parser)]
        struct P {
            #[command(flatten)]
            opts: PipelineArgs,
        }
        let argv = std::iter::once("retrofit").chain(extra.iter().copied());
        <P as clap::Parser>::try_parse_from(argv)?.opts.to_options()
    }

    #[test]
    fn polish_flags_reach_the_options_and_bad_values_are_rejected() {
        assert_eq!(parse(&["--no-polish"]).expect("off").polish, None);
        let q = parse(&[]).expect("defaults").polish.expect("on by default");
        assert!(q.drop_rejected);
        let o = parse(&["--polish-radius", "3", "--polish-keep-rejected"]).expect("polish");
        let p = o.polish.expect("polish on");
        assert_eq!((p.radius, p.drop_rejected), (3, false));
        // the flags not given keep the defaults
        assert_eq!((p.sub_steps, p.window), (q.sub_steps, q.window));
        assert_ne!(q.radius, 3);
        let o = parse(&[
            "--polish-planes",
            "slanted",
            "--polish-slope-quantum",
            "0.125",
            "--polish-max-slant",
            "80",
            "--polish-fit-tolerance",
            "0.5",
            "--polish-keep-margin",
            "0.02",
            "--polish-edge-max-cost",
            "0.2",
            "--polish-edge-tolerance",
            "0.1",
            "--polish-edge-neighbours",
            "2",
            "--polish-fill-radius",
            "5",
            "--polish-fill-rounds",
            "4",
            "--polish-fill-window",
            "5",
            "--polish-fill-extend-max-cost",
            "0.05",
        ])
        .expect("slanted");
        let p = o.polish.expect("polish on");
        assert!(p.slanted);
        assert_eq!(
            (
                p.slope_quantum,
                p.max_slant_deg,
                p.fit_tolerance,
                p.keep_margin
            ),
            (0.125, 80.0, 0.5, Some(0.02))
        );
        assert_eq!(
            (p.edge_max_cost, p.edge_tolerance, p.edge_neighbours),
            (Some(0.2), 0.1, 2)
        );
        assert_eq!(
            (
                p.fill_radius,
                p.fill_rounds,
                p.fill_window,
                p.fill_extend_max_cost
            ),
            (5, 4, 5, Some(0.05))
        );
        let p = parse(&["--polish-planes", "fronto"])
            .expect("fronto")
            .polish;
        assert!(!p.expect("polish on").slanted);
        for bad in [
            &["--polish-radius", "0"][..],
            &["--polish-window", "4"],
            &["--polish-max-cost", "3"],
            &["--polish-recentre", "9"],
            &["--polish-planes", "curved"],
            &["--polish-slope-quantum", "0"],
            &["--polish-max-slant", "90"],
            &["--polish-edge-neighbours", "3"],
            &["--polish-fit-tolerance", "-1"],
            &["--polish-keep-margin", "-0.1"],
            &["--polish-edge-max-cost", "0.6"],
            &["--polish-edge-max-cost", "-1"],
            &["--polish-edge-tolerance", "0"],
            &["--polish-fill-radius", "9"],
            &["--polish-fill-rounds", "0"],
            &["--polish-fill-rounds", "5"],
            &["--polish-fill-window", "4"],
            &["--polish-fill-window", "1"],
            &["--polish-fill-extend-max-cost", "0.6"],
            &["--polish-fill-extend-max-cost", "-0.1"],
        ] {
            assert!(parse(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn refine_planes_flag_reaches_the_options_and_bad_values_are_rejected() {
        let rf = |a: &[&str]| parse(a).map(|o| o.refine.slanted);
        assert!(rf(&["--refine-planes", "slanted"]).expect("slanted"));
        assert!(!rf(&["--refine-planes", "fronto"]).expect("fronto"));
        assert_eq!(
            rf(&[]).expect("defaults"),
            ReconstructOptions::default().refine.slanted
        );
        assert!(parse(&["--refine-planes", "curved"]).is_err());
    }

    #[test]
    fn fusion_tolerance_flags_reach_the_options_and_bad_values_are_rejected() {
        let d = parse(&[]).expect("defaults").fuse;
        let o = parse(&[
            "--fuse-max-depth-error",
            "0.005",
            "--fuse-max-reproj-error",
            "1.5",
        ])
        .expect("fusion");
        assert_eq!(
            (o.fuse.max_relative_depth_error, o.fuse.max_reproj_error_px),
            (0.005, 1.5)
        );
        assert_ne!(
            (d.max_relative_depth_error, d.max_reproj_error_px),
            (0.005, 1.5)
        );
        assert_eq!(o.fuse.min_consistent_views, d.min_consistent_views);
        for bad in [
            &["--fuse-max-depth-error", "0"][..],
            &["--fuse-max-depth-error", "1"],
            &["--fuse-max-depth-error", "NaN"],
            &["--fuse-max-reproj-error", "0"],
            &["--fuse-max-reproj-error", "-2"],
            &["--fuse-max-reproj-error", "inf"],
        ] {
            assert!(parse(bad).is_err(), "{bad:?}");
        }
    }
}
