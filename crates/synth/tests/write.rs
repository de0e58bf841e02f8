//! `write_eth3d` writes the exact ETH3D layout, and `retrofit-io` reads back what was generated.

use retrofit_core::Vec3;
use retrofit_synth::{ImageFormat, SynthOptions, generate, write_eth3d};
use std::path::{Path, PathBuf};

fn files_under(root: &Path) -> Vec<String> {
    fn walk(dir: &Path, root: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).expect("read_dir") {
            let p: PathBuf = e.expect("entry").path();
            if p.is_dir() {
                walk(&p, root, out);
            } else {
                out.push(
                    p.strip_prefix(root)
                        .expect("prefix")
                        .to_string_lossy()
                        .into_owned(),
                );
            }
        }
    }
    let mut out = Vec::new();
    walk(root, root, &mut out);
    out.sort();
    out
}

#[test]
fn writes_the_eth3d_layout_and_reads_back() {
    let opts = SynthOptions {
        num_views: 3,
        points_per_view: 100,
        scan_step_deg: 1.5,
        ..SynthOptions::small(80, 60)
    };
    let scene = generate(&opts).expect("generate");
    let dir = tempfile::tempdir().expect("tempdir");
    let root = dir.path().join("synth_scene");
    write_eth3d(&scene, &root).expect("write");

    let mut want = vec![
        "dslr_calibration_undistorted/cameras.txt".to_string(),
        "dslr_calibration_undistorted/images.txt".to_string(),
        "dslr_calibration_undistorted/points3D.txt".to_string(),
        "dslr_scan_eval/scan1.ply".to_string(),
        "dslr_scan_eval/scan2.ply".to_string(),
        "dslr_scan_eval/scan_alignment.mlp".to_string(),
        "dslr_scan_eval/scan_labels.txt".to_string(),
    ];
    for i in 0..3 {
        want.push(format!(
            "ground_truth_depth/dslr_images_undistorted/{i:04}.png"
        ));
        want.push(format!("images/dslr_images_undistorted/{i:04}.png"));
    }
    want.sort();
    assert_eq!(files_under(&root), want);

    let opened = retrofit_io::eth3d::open_scene(&root, None).expect("open_scene");
    assert_eq!(opened.model, scene.model);
    for (k, img) in opened.views().iter().enumerate() {
        let rgb = retrofit_io::eth3d::read_image_rgb(&opened.image_path(img)).expect("image");
        assert_eq!(rgb, scene.images[k]);
        let depth_path = opened.gt_depth_path(img).expect("GT depth path");
        assert_eq!(depth_path, root.join("ground_truth_depth").join(&img.name));
        let depth = retrofit_io::depth::read_depth_raw(&depth_path, 80, 60).expect("depth");
        let a: Vec<u32> = depth.as_slice().iter().map(|v| v.to_bits()).collect();
        let b: Vec<u32> = scene.gt_depth[k]
            .as_slice()
            .iter()
            .map(|v| v.to_bits())
            .collect();
        assert_eq!(a, b);
    }
    let mlp = opened.scan_alignment_path().expect("scan_alignment.mlp");
    let scans = retrofit_io::mlp::read_scans(&mlp).expect("scans");
    assert_eq!(scans.len(), scene.scans.len());
    for ((sref, pts), want) in scans.iter().zip(&scene.scans) {
        assert_eq!(sref.path, root.join("dslr_scan_eval").join(&want.filename));
        assert_eq!(pts, &want.points_in_scan);
        let p = Vec3::new(0.3, -1.2, 2.0);
        let d = (sref.global_from_scan.transform_point(&p)
            - want.global_from_scan.transform_point(&p))
        .norm();
        assert!(d < 1e-9, "global_from_scan differs by {d}");
    }
    // the sidecar: the object table and one label per scan point, normals to 4 decimals
    let labels = retrofit_io::read_scan_labels(&root.join("dslr_scan_eval/scan_labels.txt"))
        .expect("scan labels");
    assert_eq!(labels.primitives.len(), scene.mesh.objects.len());
    for (p, o) in labels.primitives.iter().zip(&scene.mesh.objects) {
        assert_eq!((p.id, &p.name, p.thin), (o.id, &o.name, o.kind.is_thin()));
        assert_eq!(p.kind, o.kind.name());
        assert_eq!(p.diameter_m, o.thickness_m);
    }
    assert_eq!(labels.scans.len(), scene.scans.len());
    for (s, want) in scene.scans.iter().zip(&labels.scans) {
        let got = labels.scan(&s.filename).expect("scan listed");
        assert_eq!(want.0, s.filename);
        assert_eq!(got.len(), s.points_in_scan.len());
        for (a, b) in got.iter().zip(&s.labels) {
            assert_eq!(a.primitive, b.primitive);
            for k in 0..3 {
                assert!((a.normal[k] - b.normal[k]).abs() <= 0.5e-4 + 1e-6);
            }
        }
    }
}

#[test]
fn jpeg_names_and_files() {
    let opts = SynthOptions {
        num_views: 2,
        points_per_view: 20,
        num_scanners: 1,
        scan_step_deg: 3.0,
        image_format: ImageFormat::Jpeg,
        ..SynthOptions::small(64, 48)
    };
    let scene = generate(&opts).expect("generate");
    assert_eq!(
        scene.image_names(),
        vec![
            "dslr_images_undistorted/0000.jpg",
            "dslr_images_undistorted/0001.jpg"
        ]
    );
    let dir = tempfile::tempdir().expect("tempdir");
    write_eth3d(&scene, dir.path()).expect("write");
    let opened = retrofit_io::eth3d::open_scene(dir.path(), None).expect("open_scene");
    for (k, img) in opened.views().iter().enumerate() {
        let rgb = retrofit_io::eth3d::read_image_rgb(&opened.image_path(img)).expect("jpeg");
        assert_eq!((rgb.width(), rgb.height()), (64, 48));
        // lossy, but close to the rendered image on average
        let mad: f64 = rgb
            .as_slice()
            .iter()
            .zip(scene.images[k].as_slice())
            .map(|(a, b)| {
                (0..3)
                    .map(|i| (f64::from(a[i]) - f64::from(b[i])).abs())
                    .sum::<f64>()
                    / 3.0
            })
            .sum::<f64>()
            / rgb.len() as f64;
        assert!(mad < 8.0, "mean abs difference {mad}");
    }
    assert!(!dir.path().join("dslr_scan_eval/scan2.ply").exists());
}

/// Writes a scene for looking at: `SYNTH_PREVIEW_DIR=out/preview cargo test -p retrofit-synth --test
/// write -- --ignored preview`.
#[test]
#[ignore = "writes a preview scene into $SYNTH_PREVIEW_DIR"]
fn preview() {
    let Some(dir) = std::env::var_os("SYNTH_PREVIEW_DIR") else {
        return;
    };
    let opts = SynthOptions {
        num_views: 3,
        ..SynthOptions::small(1024, 683)
    };
    let scene = generate(&opts).expect("generate");
    write_eth3d(&scene, Path::new(&dir)).expect("write");
}
