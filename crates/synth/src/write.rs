//! Writing a generated scene in the ETH3D high-res multi-view layout, through `retrofit-io`.

use crate::SynthScene;
use retrofit_io::IoError;
use retrofit_io::ply::PointCloud;
use std::path::Path;

/// Folder of the COLMAP model, relative to the scene root.
pub const CALIBRATION_DIR: &str = "dslr_calibration_undistorted";
/// Folder of the GT depth maps, relative to the scene root (followed by the image NAME).
pub const GT_DEPTH_DIR: &str = "ground_truth_depth";
/// Folder of the evaluation GT (`scan_alignment.mlp` and the scan PLYs).
pub const SCAN_EVAL_DIR: &str = "dslr_scan_eval";

fn mkdir(dir: &Path) -> Result<(), IoError> {
    std::fs::create_dir_all(dir).map_err(|source| IoError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

/// Write `scene` under `root` in ETH3D's layout:
/// - `images/<NAME>` (e.g. `images/dslr_images_undistorted/0000.png`);
/// - `dslr_calibration_undistorted/{cameras,images,points3D}.txt`;
/// - `ground_truth_depth/<NAME>`: raw little-endian f32, row-major, `+inf` where there is no GT
///   (the file keeps the image's name, as ETH3D does);
/// - `dslr_scan_eval/scan_alignment.mlp` and `scan1.ply`… (binary float32 x, y, z, scanner-local);
/// - `dslr_scan_eval/scan_labels.txt` ([`retrofit_io::scan_labels`]): the object table and, per
///   scan point, the object it lies on and the surface normal there (a sidecar the ETH3D
///   evaluator does not read).
///
/// Folders are created as needed; existing files are replaced (atomically, file by file).
pub fn write_eth3d(scene: &SynthScene, root: &Path) -> Result<(), IoError> {
    let calib = root.join(CALIBRATION_DIR);
    mkdir(&calib)?;
    retrofit_io::colmap::write_model_text(&scene.model, &calib)?;
    for (img, (rgb, depth)) in scene
        .model
        .images_by_name()
        .iter()
        .zip(scene.images.iter().zip(&scene.gt_depth))
    {
        let image_path = root.join("images").join(&img.name);
        let depth_path = root.join(GT_DEPTH_DIR).join(&img.name);
        for p in [&image_path, &depth_path] {
            if let Some(parent) = p.parent() {
                mkdir(parent)?;
            }
        }
        retrofit_io::eth3d::write_image_rgb(&image_path, rgb)?;
        retrofit_io::depth::write_depth_raw(&depth_path, depth)?;
    }
    let eval = root.join(SCAN_EVAL_DIR);
    mkdir(&eval)?;
    for scan in &scene.scans {
        retrofit_io::ply::write_ply(
            &eval.join(&scan.filename),
            &PointCloud::from_positions(scan.points_in_scan.clone()),
        )?;
    }
    let entries: Vec<(String, retrofit_core::Rigid3)> = scene
        .scans
        .iter()
        .map(|s| (s.filename.clone(), s.global_from_scan))
        .collect();
    retrofit_io::mlp::write_mlp(&eval.join("scan_alignment.mlp"), &entries)?;
    retrofit_io::scan_labels::write_scan_labels(
        &eval.join(retrofit_io::scan_labels::SCAN_LABELS_FILE),
        &scene.scan_labels(),
    )?;
    tracing::info!(root = %root.display(), views = scene.images.len(), "synth: wrote ETH3D scene");
    Ok(())
}
