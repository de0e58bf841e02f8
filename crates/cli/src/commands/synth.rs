//! `retrofit synth --preset NAME --out DIR`

use super::{Context, out, print_json};
use crate::args::PresetArg;
use anyhow::{Context as _, Result};
use retrofit_synth::{SynthOptions, SynthScene};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene preset.
    #[arg(long, default_value_t = PresetArg::Thin, ignore_case = true)]
    pub preset: PresetArg,
    /// Output folder (written in ETH3D layout).
    #[arg(long)]
    pub out: PathBuf,
    /// Image width in pixels.
    #[arg(long, default_value_t = 2048)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 1365)]
    pub height: u32,
    /// Number of views.
    #[arg(long, default_value_t = 8)]
    pub views: usize,
    /// Random seed (the scene is deterministic for a seed).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

pub fn options(args: &Args) -> Result<SynthOptions> {
    let opts = SynthOptions {
        preset: args.preset.into(),
        width: args.width,
        height: args.height,
        num_views: args.views,
        seed: args.seed,
        ..SynthOptions::default()
    };
    opts.validate()
        .map_err(|e| crate::exit::BadInput(format!("synthetic scene options: {e}")))?;
    Ok(opts)
}

/// Render the scene of `args` and write it to `args.out` in ETH3D layout (`synth`, and the
/// scenes `demo` and `train-gate` make).
pub fn write_scene(args: &Args) -> Result<SynthScene> {
    let opts = options(args)?;
    tracing::info!(
        "rendering a {} scene: {} views at {}x{}",
        args.preset,
        opts.num_views,
        opts.width,
        opts.height
    );
    let scene = retrofit_synth::generate(&opts).context("generating the synthetic scene")?;
    retrofit_synth::write_eth3d(&scene, &args.out)?;
    Ok(scene)
}

pub fn run(ctx: &Context, args: Args) -> Result<()> {
    let t0 = Instant::now();
    let scene = write_scene(&args)?;
    let secs = t0.elapsed().as_secs_f64();
    let n_scan: usize = scene.scans.iter().map(|s| s.points_in_scan.len()).sum();
    if ctx.json {
        return print_json(&json!({
            "out": args.out,
            "preset": args.preset.to_string(),
            "num_views": scene.images.len(),
            "width": args.width,
            "height": args.height,
            "num_points3d": scene.model.points3d.len(),
            "num_scans": scene.scans.len(),
            "num_scan_points": n_scan,
            "seconds": secs,
        }));
    }
    out(format!(
        "wrote {} ({} views at {}x{}, {} sparse points, {} scans with {} points) in {secs:.1} s",
        args.out.display(),
        scene.images.len(),
        args.width,
        args.height,
        scene.model.points3d.len(),
        scene.scans.len(),
        n_scan
    ));
    Ok(())
}
