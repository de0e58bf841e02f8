//! `retrofit demo`: the main job on the embedded default. A synthetic scene with thin
//! structures → sparse reconstruction (plane-sweep backbone) → ETH3D evaluation against the
//! scene's GT scans. Writes the scene, the cloud and the per-view PNGs under `--out`.

use super::reconstruct::{print_summary, reconstruct_scene, summary_json};
use super::{Context, out, print_json};
use crate::args::PipelineArgs;
use crate::args::{PresetArg, parse_length};
use anyhow::Result;
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output folder: scene/, cloud.ply and dump/ are written there.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Synthetic scene preset.
    #[arg(long, default_value_t = PresetArg::Thin, ignore_case = true)]
    pub preset: PresetArg,
    /// Image width (the defaults keep the demo within about two minutes on 2 cores; the
    /// benchmarks run at 2048 px and more).
    #[arg(long, default_value_t = 1024)]
    pub width: u32,
    /// Image height.
    #[arg(long, default_value_t = 683)]
    pub height: u32,
    /// Number of views.
    #[arg(long, default_value_t = 5)]
    pub views: usize,
    /// Random seed of the scene.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// ETH3D tolerances in metres.
    #[arg(long, value_delimiter = ',', default_values_t = [0.01, 0.02, 0.05], value_parser = parse_length)]
    pub tolerances: Vec<f64>,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    #[command(flatten)]
    pub viz: super::viz::VizArgs,
}

pub fn run(ctx: &Context, mut args: Args) -> Result<()> {
    let t0 = Instant::now();
    args.viz.check()?;
    args.pipeline.output.keep_maps |= args.viz.keeps_maps();
    let scene_dir = args.out.join("scene");
    let synth_args = super::synth::Args {
        preset: args.preset,
        out: scene_dir.clone(),
        width: args.width,
        height: args.height,
        views: args.views,
        seed: args.seed,
    };
    drop(super::synth::write_scene(&synth_args)?);
    let t_synth = t0.elapsed().as_secs_f64();

    if args.pipeline.output.dump.is_none() {
        args.pipeline.output.dump = Some(args.out.join("dump"));
    }
    let cloud_path = args.out.join("cloud.ply");
    let (scene, rec) = reconstruct_scene(&scene_dir, None, &args.pipeline, &cloud_path)?;

    let mlp = scene
        .scan_alignment_path()
        .ok_or_else(|| anyhow::anyhow!("the synthetic scene has no GT scans"))?;
    let eth = super::eval::eth3d_on_points(&rec.cloud.positions, &mlp, args.tolerances.clone())?;
    let written = super::viz::write_reconstruction(
        &args.viz,
        &scene,
        &rec,
        "retrofit demo",
        vec![super::eval::eth3d_curves(&eth)],
    )?;
    let total = t0.elapsed().as_secs_f64();
    if ctx.json {
        return print_json(&json!({
            "scene": scene_dir,
            "cloud": cloud_path,
            "synth_s": t_synth,
            "total_s": total,
            "reconstruction": summary_json(&rec),
            "eth3d": super::eval::eth3d_json(&eth),
            "written": super::viz::written_json(&written),
        }));
    }
    out(format!(
        "scene         {} ({t_synth:.1} s to synthesise)",
        scene_dir.display()
    ));
    print_summary(&rec);
    out(format!("wrote         {}", cloud_path.display()));
    super::eval::print_eth3d_table(&eth);
    super::viz::print_written(&written);
    out(format!("total         {total:.1} s"));
    Ok(())
}
