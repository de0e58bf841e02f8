//! Loads of the real files in ../shared.

use retrofit_io::{colmap, eth3d, mlp, ply};

use retrofit_testkit::shared_dir as shared;

#[test]
fn fountain_scene_loads() {
    let scene =
        eth3d::open_scene(&shared().join("data/fountain-P11"), None).expect("open fountain");
    assert_eq!(scene.model.images.len(), 11);
    assert_eq!(scene.model.points3d.len(), 6414);
    assert!(
        scene
            .calibration_dir
            .ends_with("dslr_calibration_undistorted")
    );
    let views = scene.views();
    let names: Vec<&str> = views.iter().map(|v| v.name.as_str()).collect();
    let expected: Vec<String> = (0..11).map(|i| format!("{i:04}.jpg")).collect();
    assert_eq!(names, expected);
    let cam = scene.model.camera_of(views[0]).expect("camera");
    assert_eq!((cam.width, cam.height), (3072, 2048));
    assert_eq!(cam.fx, 2759.48);
    assert_eq!(cam.fy, 2_764.16);
    // image 1 from the file's first data line
    let img1 = &scene.model.images[&1];
    assert_eq!(img1.name, "0000.jpg");
    assert_eq!(img1.cam_from_world.translation.x, -3.4804670387709398);
    let q = img1.cam_from_world.colmap_quaternion();
    assert_eq!(q[0], 0.571_883_201_497_417_4);
    // mean observations per image as the header says: 2631.4545...
    let obs: usize = scene
        .model
        .images
        .values()
        .map(|i| i.points2d.iter().filter(|p| p.point3d_id.is_some()).count())
        .sum();
    assert_eq!(obs, 28946);
    // the sparse points project close to their observations (the README says 0.59 px mean)
    let mut sum = 0.0;
    let mut n = 0usize;
    for img in scene.model.images.values() {
        let cam = scene.model.camera_of(img).expect("camera");
        for p2 in &img.points2d {
            let Some(id) = p2.point3d_id else { continue };
            let p3 = &scene.model.points3d[&id];
            let uv = cam
                .project(&img.cam_from_world.transform_point(&p3.p_in_world))
                .expect("in front");
            sum += (uv - p2.xy).norm();
            n += 1;
        }
    }
    let mean = sum / n as f64;
    assert!((0.4..0.8).contains(&mean), "mean reprojection error {mean}");
    assert!(scene.scan_alignment_path().is_none());
    assert!(scene.gt_depth_path(img1).is_none());
    let rgb = eth3d::read_image_rgb(&scene.image_path(img1)).expect("jpeg");
    assert_eq!((rgb.width(), rgb.height()), (3072, 2048));
}

#[test]
fn temple_scene_loads() {
    let scene =
        eth3d::open_scene(&shared().join("data/templeSparseRing"), None).expect("open temple");
    assert_eq!(scene.model.images.len(), 16);
    assert_eq!(scene.model.points3d.len(), 1444);
    let v = scene.views();
    assert_eq!(v[0].name, "templeSR0001.png");
    let rgb = eth3d::read_image_rgb(&scene.image_path(v[0])).expect("png");
    assert_eq!((rgb.width(), rgb.height()), (640, 480));
    // the text model round-trips exactly
    let dir = tempfile::tempdir().expect("tempdir");
    colmap::write_model_text(&scene.model, dir.path()).expect("write");
    assert_eq!(
        colmap::read_model_text(dir.path()).expect("read back"),
        scene.model
    );
}

#[test]
fn eth3d_reference_gt_loads() {
    let mlp_path = shared().join("eth3d-reference/small/gt/scan_alignment.mlp");
    let scans = mlp::read_scans(&mlp_path).expect("read scans");
    assert_eq!(scans.len(), 2);
    assert!(scans[0].0.path.ends_with("scan1.ply"));
    assert!(scans[1].0.path.ends_with("scan2.ply"));
    for (_, pts) in &scans {
        assert_eq!(pts.len(), 98_000);
    }
    let m = scans[0].0.global_from_scan.to_matrix4();
    assert!((m[(0, 3)] - -1.45921104).abs() < 1e-9);
    assert!((m[(2, 2)] - 0.99996144).abs() < 1e-6);
    assert!((m[(1, 0)] - 0.707387091).abs() < 1e-6);
}

#[test]
fn eth3d_reference_recons_load() {
    let small = shared().join("eth3d-reference/small");
    let recon = ply::read_ply(&small.join("recon.ply")).expect("recon");
    assert_eq!(recon.positions.len(), 199_215);
    assert!(recon.colors.is_none() && recon.normals.is_none() && recon.confidence.is_none());
    assert_eq!(
        ply::read_ply_positions(&small.join("recon.ply")).expect("recon"),
        recon.positions
    );
    let half = ply::read_ply_positions(&small.join("variants/half.ply")).expect("half");
    // half.ply holds 99,608 vertices but declares 99,607: like the official evaluator, the
    // trailing one is ignored
    assert_eq!(half.len(), 99_607);
    // half.ply is every second point of recon.ply
    assert!(
        half.iter()
            .zip(recon.positions.iter().step_by(2))
            .all(|(a, b)| a == b)
    );
    let empty = ply::read_ply(&small.join("variants/empty.ply")).expect("empty");
    assert!(empty.positions.is_empty());
}

/// `colmap_like` is recon.ply with COLMAP's fused.ply layout (float x y z nx ny nz, uchar red
/// green blue); the ply is not stored, so it is built here from recon.ply.
#[test]
fn colmap_like_layout_reads_the_same_positions() {
    let small = shared().join("eth3d-reference/small");
    let recon = ply::read_ply_positions(&small.join("recon.ply")).expect("recon");
    let mut bytes = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property float nx\nproperty float ny\nproperty float nz\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        recon.len()
    )
    .into_bytes();
    for (i, p) in recon.iter().enumerate() {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        for v in [0.0f32, 0.6, 0.8] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend_from_slice(&[(i % 256) as u8, 100, 200]);
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("colmap_like.ply");
    std::fs::write(&p, bytes).expect("write");
    assert_eq!(ply::read_ply_positions(&p).expect("positions"), recon);
    let c = ply::read_ply(&p).expect("read");
    assert_eq!(c.positions, recon);
    assert_eq!(c.colors.as_ref().expect("colours")[300], [44, 100, 200]);
    assert!(
        c.normals
            .as_ref()
            .expect("normals")
            .iter()
            .all(|n| *n == [0.0, 0.6, 0.8])
    );
}
