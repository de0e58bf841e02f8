//! `retrofit train-gate`: fit the learned selector (with the calibration of every raw selector)
//! and the fusion gate on synthetic scenes with exact GT depth. The small JSON results are
//! committed under `crates/select/weights/` and loaded by default.

use super::{Context, out, print_json};
use crate::args::PipelineArgs;
use crate::args::PresetArg;
use anyhow::{Context as _, Result};
use retrofit_pipeline::training::{TrainingSamples, collect_training_samples};
use serde_json::json;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where to write selector.json and gate.json.
    #[arg(long, default_value = "crates/select/weights")]
    pub out: PathBuf,
    /// Working folder for the synthetic training scenes.
    #[arg(long, default_value = "out/train-gate")]
    pub work: PathBuf,
    /// Number of synthetic scenes (seeds 1000, 1001, …; the demo and benchmarks use other seeds).
    #[arg(long, default_value_t = 3)]
    pub scenes: usize,
    /// Synthetic scene preset.
    #[arg(long, default_value_t = PresetArg::Thin, ignore_case = true)]
    pub preset: PresetArg,
    #[arg(long, default_value_t = 1536)]
    pub width: u32,
    #[arg(long, default_value_t = 1024)]
    pub height: u32,
    #[arg(long, default_value_t = 5)]
    pub views: usize,
    /// Selector samples drawn per view.
    #[arg(long, default_value_t = 20000)]
    pub samples_per_view: usize,
    /// Seed of the subsampling and of the gate's initialisation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

pub fn run(ctx: &Context, args: Args) -> Result<()> {
    let opts = args.pipeline.to_options()?;
    let mut samples = TrainingSamples::default();
    for k in 0..args.scenes {
        let scene_dir = args.work.join(format!("scene{k}"));
        let synth_args = super::synth::Args {
            preset: args.preset,
            out: scene_dir.clone(),
            width: args.width,
            height: args.height,
            views: args.views,
            seed: 1000 + k as u64,
        };
        tracing::info!("training scene {}/{}: synthesising", k + 1, args.scenes);
        drop(super::synth::write_scene(&synth_args)?);
        let scene = retrofit_io::eth3d::open_scene(&scene_dir, None)?;
        let mut gt = Vec::new();
        for image in scene.views() {
            gt.push(
                scene
                    .read_gt_depth(image)?
                    .ok_or_else(|| anyhow::anyhow!("{}: no GT depth map", image.name))?,
            );
        }
        tracing::info!(
            "training scene {}/{}: collecting samples",
            k + 1,
            args.scenes
        );
        let s = collect_training_samples(
            &scene,
            &gt,
            &opts,
            args.samples_per_view,
            args.seed + k as u64,
        )
        .with_context(|| format!("collecting samples from {}", scene_dir.display()))?;
        samples.selector.extend(s.selector);
        samples.gate.extend(s.gate);
    }
    let topts = retrofit_select::TrainOptions {
        seed: args.seed,
        ..retrofit_select::TrainOptions::default()
    };
    tracing::info!("fitting the selector on {} samples", samples.selector.len());
    let mut model = retrofit_select::fit_selector(&samples.selector, &topts)?;
    tracing::info!("fitting the gate on {} samples", samples.gate.len());
    let mut gate = retrofit_select::fit_gate(&samples.gate, &topts)?;
    let provenance = format!(
        "trained by `retrofit train-gate` on {} synthetic '{}' scenes ({} views at {}x{}, seeds 1000..{}), {} selector and {} gate samples (the pixels the {:?} selector picks)",
        args.scenes,
        args.preset,
        args.views,
        args.width,
        args.height,
        1000 + args.scenes,
        samples.selector.len(),
        samples.gate.len(),
        opts.select.kind
    );
    model.note.clone_from(&provenance);
    gate.note = provenance;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    for (name, text) in [
        ("selector.json", retrofit_select::save_weights_json(&model)?),
        ("gate.json", retrofit_select::save_weights_json(&gate)?),
    ] {
        let p = args.out.join(name);
        retrofit_io::atomic::write_atomic(&p, |w| {
            use std::io::Write as _;
            w.write_all(text.as_bytes())?;
            w.write_all(b"\n")
        })?;
    }
    if ctx.json {
        return print_json(&json!({
            "out": args.out,
            "selector_samples": samples.selector.len(),
            "gate_samples": samples.gate.len(),
        }));
    }
    out(format!(
        "wrote {}/selector.json and gate.json ({} selector samples, {} gate samples)",
        args.out.display(),
        samples.selector.len(),
        samples.gate.len()
    ));
    Ok(())
}
