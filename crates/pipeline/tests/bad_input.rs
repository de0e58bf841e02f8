//! Bad input: each problem gives a clear error naming the view, and one bad view is skipped
//! with a warning without losing the rest.

use retrofit_io::eth3d::{Eth3dScene, open_scene};
use retrofit_pipeline::{NoProgress, PipelineError, ReconstructOptions, reconstruct};
use retrofit_synth::{SynthOptions, generate, write_eth3d};
use std::path::{Path, PathBuf};

fn tiny_scene(dir: &Path) -> Eth3dScene {
    let opts = SynthOptions {
        width: 128,
        height: 96,
        num_views: 4,
        seed: 5,
        scan_step_deg: 1.0,
        points_per_view: 200,
        ..SynthOptions::default()
    };
    let s = generate(&opts).expect("synth");
    write_eth3d(&s, dir).expect("write");
    open_scene(dir, None).expect("open")
}

fn small_opts() -> ReconstructOptions {
    let mut o = ReconstructOptions {
        backbone_longer_side: 64,
        ..ReconstructOptions::default()
    };
    o.plane_sweep.num_depths = 16;
    o
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("retrofit-bad-input-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn no_sparse_points_requires_a_depth_range() {
    let dir = tmp("nopoints");
    let mut scene = tiny_scene(&dir);
    scene.model.points3d.clear();
    for im in scene.model.images.values_mut() {
        im.points2d.clear();
    }
    let err = reconstruct(&scene, &small_opts(), &NoProgress).expect_err("no depth range");
    assert!(matches!(err, PipelineError::NoDepthRange), "{err}");
    assert!(err.to_string().contains("give a depth range"), "{err}");
    let mut o = small_opts();
    o.depth_range = Some((1.0, 20.0));
    let rec = reconstruct(&scene, &o, &NoProgress).expect("with --depth-range");
    assert!(!rec.cloud.positions.is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_image_whose_size_differs_from_its_calibration_is_skipped_and_named() {
    let dir = tmp("size");
    let scene = tiny_scene(&dir);
    let views = scene.views();
    let bad = views[1].name.clone();
    // replace the image by one of another size
    let path = scene.image_path(views[1]);
    let img = retrofit_core::Map2::filled(100, 80, [128u8, 128, 128]);
    retrofit_io::eth3d::write_image_rgb(&path, &img).expect("write image");
    let rec = reconstruct(&scene, &small_opts(), &NoProgress).expect("the other views work");
    let r = rec.views.iter().find(|v| v.name == bad).expect("report");
    let why = r.skipped.as_deref().expect("skipped");
    assert!(why.contains("100x80") && why.contains("128x96"), "{why}");
    assert!(
        why.contains(&bad) || why.contains(path.to_string_lossy().as_ref()),
        "{why}"
    );
    let used = rec.views.iter().filter(|v| v.skipped.is_none()).count();
    assert_eq!(used, 3);
    assert!(!rec.cloud.positions.is_empty());
    // every view bad: an error
    for v in &views {
        retrofit_io::eth3d::write_image_rgb(&scene.image_path(v), &img).expect("write image");
    }
    let err = reconstruct(&scene, &small_opts(), &NoProgress).expect_err("all bad");
    assert!(matches!(err, PipelineError::NoUsableView(_)), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_view_without_a_usable_source_view_is_named() {
    let dir = tmp("nosource");
    let mut scene = tiny_scene(&dir);
    // keep one image only: it has no source view
    let keep = *scene.model.images.keys().next().expect("an image");
    scene.model.images.retain(|&id, _| id == keep);
    let name = scene.model.images[&keep].name.clone();
    let err = reconstruct(&scene, &small_opts(), &NoProgress).expect_err("no source view");
    assert!(matches!(err, PipelineError::NoUsableView(_)), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains(&name) && msg.contains("no usable source view"),
        "{msg}"
    );
    let o = small_opts();
    let prepared = retrofit_pipeline::prepare(&scene, &o, &NoProgress).expect("prepare");
    let why = prepared
        .prediction(0)
        .expect("held in memory")
        .expect_err("no prediction");
    assert!(why.contains("no usable source view"), "{why}");
    assert_eq!(prepared.image(0).name, name);
    let _ = std::fs::remove_dir_all(&dir);
}
