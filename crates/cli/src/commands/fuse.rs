//! `retrofit fuse SCENE --depth-dir DIR --out cloud.ply`: fuse a depth folder written by
//! `reconstruct --depth-dir` (one process, or the shards of `--shard I/N --no-fuse`) into one
//! cloud, bit-identical to the one-process `reconstruct` with the same options.
//!
//! The depth-affecting options are the folder's (its sidecars store them); `--voxel`,
//! `--min-consistent-views`, `--fuse-max-depth-error` and `--fuse-max-reproj-error` are
//! fusion's own and can differ from the reconstruction's.

use super::depth_folder::{self, Folder, State};
use super::{Context, out, print_json};
use crate::exit::BadInput;
use anyhow::Result;
use serde_json::json;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene root in ETH3D layout (the one the depth folder was made from).
    pub scene: PathBuf,
    /// The depth folder (`reconstruct --depth-dir`).
    #[arg(long)]
    pub depth_dir: PathBuf,
    /// Output point cloud (binary little-endian float32 PLY with colour and confidence).
    #[arg(long)]
    pub out: PathBuf,
    /// Calibration folder, if not dslr_calibration_undistorted/ or rig_calibration_undistorted/.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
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
    /// Fuse the views that are in the folder when some are missing (a warning lists them),
    /// instead of exiting 1.
    #[arg(long)]
    pub allow_missing: bool,
}

pub fn run(ctx: &Context, args: Args) -> Result<()> {
    let t0 = std::time::Instant::now();
    let scene = retrofit_io::eth3d::open_scene(&args.scene, args.calibration.as_deref())?;
    let dir = &args.depth_dir;
    if !dir.is_dir() {
        return Err(BadInput(format!("{}: no such depth folder", dir.display())).into());
    }
    // the folder's options: those of its first view with a sidecar or a failure marker
    let mut found = None;
    for image in scene.views() {
        let side = retrofit_io::depthdir::view_paths(dir, &image.name)?.sidecar;
        let failed = retrofit_io::depthdir::failed_path(dir, &image.name)?;
        if let Some(p) = [side, failed].into_iter().find(|p| p.is_file()) {
            found = Some(p);
            break;
        }
    }
    let Some(first) = found else {
        return Err(BadInput(format!(
            "{}: no view of {} is in this depth folder (no NAME.json sidecar)",
            dir.display(),
            args.scene.display()
        ))
        .into());
    };
    let text = std::fs::read(&first).map_err(|e| BadInput(format!("{}: {e}", first.display())))?;
    let value: serde_json::Value = serde_json::from_slice(&text)
        .map_err(|e| BadInput(format!("{}: not JSON: {e}", first.display())))?;
    let mut pargs = depth_folder::replay_options(&value["options"], &first)?;
    pargs.fuse.voxel = args.voxel;
    pargs.fuse.min_consistent_views = args.min_consistent_views;
    pargs.fuse.fuse_max_depth_error = args.fuse_max_depth_error;
    pargs.fuse.fuse_max_reproj_error = args.fuse_max_reproj_error;
    let opts = pargs.to_options()?;
    super::reconstruct::check_before_work(&scene, &opts, &pargs, Some(&args.out))?;
    let folder = Folder::new(dir.clone(), false, &scene, &pargs, &opts)?;
    let states = folder.scan()?;
    let mut missing = std::collections::BTreeSet::new();
    let mut failed = 0usize;
    for ((name, _), state) in folder.views.iter().zip(states) {
        match state {
            State::Done => {}
            State::Failed(why) => {
                tracing::info!("view {name} has no depth map: {why}");
                failed += 1;
            }
            State::Missing => {
                missing.insert(name.clone());
            }
            State::Damaged(e) => {
                return Err(anyhow::Error::new(e).context(BadInput(format!(
                    "view {name}'s maps in {} are damaged: refused (`retrofit reconstruct` \
                     with the same arguments and --depth-dir computes it again)",
                    dir.display()
                ))));
            }
        }
    }
    if !missing.is_empty() {
        let list = missing.iter().cloned().collect::<Vec<_>>().join(", ");
        if !args.allow_missing {
            return Err(BadInput(format!(
                "{} of {} views are missing from {}: {list} (run their shards first, or give \
                 --allow-missing to fuse the others)",
                missing.len(),
                folder.views.len(),
                dir.display()
            ))
            .into());
        }
        tracing::warn!(
            "fusing without {} missing views (--allow-missing): {list}",
            missing.len()
        );
    }
    let n_missing = missing.len();
    let bars = crate::progress::Bars::default();
    let source = depth_folder::Source {
        folder: &folder,
        absent: missing,
    };
    // streamed: the maps read on demand, the points straight into the PLY
    let stats = super::reconstruct::fuse_to_ply(&scene, &opts, &source, &bars, &args.out)?;
    let points = stats.output_points;
    let fused = folder.views.len() - n_missing - failed;
    let secs = t0.elapsed().as_secs_f64();
    if ctx.json {
        return print_json(&json!({
            "points": points,
            "views_fused": fused,
            "views_failed": failed,
            "views_missing": n_missing,
            "time_s": secs,
            "out": args.out,
        }));
    }
    out(format!(
        "views         {fused} fused, {failed} without a depth map, {n_missing} missing"
    ));
    out(format!("points        {points}"));
    out(format!("time          {secs:.1} s"));
    out(format!("wrote         {}", args.out.display()));
    Ok(())
}
