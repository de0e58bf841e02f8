//! `retrofit info SCENE`

use super::{Context, out, print_json};
use anyhow::Result;
use retrofit_core::scene::percentile_range;
use serde_json::json;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene root in ETH3D layout (holding images/ and dslr_calibration_undistorted/).
    pub scene: PathBuf,
    /// Calibration folder, if not dslr_calibration_undistorted/ or rig_calibration_undistorted/.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
}

pub fn run(ctx: &Context, args: Args) -> Result<()> {
    let scene = retrofit_io::eth3d::open_scene(&args.scene, args.calibration.as_deref())?;
    let model = &scene.model;
    let mut all_depths = Vec::new();
    let mut views = Vec::new();
    for image in scene.views() {
        let cam = model.camera_of(image);
        let depths = model.point_depths_in(image);
        let range = percentile_range(&depths, 2.0, 98.0);
        all_depths.extend_from_slice(&depths);
        views.push(json!({
            "image_id": image.id,
            "name": image.name,
            "camera_id": image.camera_id,
            "width": cam.map(|c| c.width),
            "height": cam.map(|c| c.height),
            "model": cam.map(|c| c.model.name()),
            "num_points2d": image.points2d.len(),
            "num_observed_points3d": depths.len(),
            "depth_range_m": range.map(|(a, b)| [a, b]),
            "center_in_world": image.center_in_world().as_slice(),
        }));
    }
    let range = percentile_range(&all_depths, 2.0, 98.0);
    let mut sizes: Vec<(u32, u32, &str)> = model
        .cameras
        .values()
        .map(|c| (c.width, c.height, c.model.name()))
        .collect();
    sizes.sort_unstable();
    sizes.dedup();
    if ctx.json {
        return print_json(&json!({
            "scene": args.scene,
            "calibration_dir": scene.calibration_dir,
            "num_views": views.len(),
            "num_cameras": model.cameras.len(),
            "num_points3d": model.points3d.len(),
            "cameras": sizes.iter().map(|(w, h, m)| json!({"width": w, "height": h, "model": m})).collect::<Vec<_>>(),
            "depth_range_m": range.map(|(a, b)| [a, b]),
            "ground_truth_scans": scene.scan_alignment_path(),
            "views": views,
        }));
    }
    out(format!("scene        {}", args.scene.display()));
    out(format!("calibration  {}", scene.calibration_dir.display()));
    out(format!("views        {}", views.len()));
    for (w, h, m) in &sizes {
        out(format!("camera       {w}x{h} {m}"));
    }
    out(format!("points3D     {}", model.points3d.len()));
    match range {
        Some((a, b)) => out(format!(
            "depth range  {a:.3} – {b:.3} m (2nd–98th percentile of sparse points)"
        )),
        None => out("depth range  unknown (no sparse points)"),
    }
    if let Some(p) = scene.scan_alignment_path() {
        out(format!("GT scans     {}", p.display()));
    }
    Ok(())
}
