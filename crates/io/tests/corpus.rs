//! The malformed-input corpus in `tests/corpus/<reader>/`: every file must give the expected
//! error kind, and the message must name the file (and the 1-based line for text formats).

mod common;
use common::check;
use retrofit_core::CoreError;
use retrofit_io::{IoErrorKind, colmap, depth, eth3d, mlp, ply};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn corpus(rel: &str) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/corpus");
    assert!(
        root.is_dir(),
        "the malformed-input corpus {} is missing",
        root.display()
    );
    let p = root.join(rel);
    assert!(p.exists(), "corpus entry {} is missing", p.display());
    p
}

#[track_caller]
fn ply_err(rel: &str, kind: IoErrorKind, line: Option<usize>) -> String {
    let p = corpus(rel);
    let e = ply::read_ply(&p).expect_err(rel);
    let msg = check(e, kind, &p, line);
    // the positions-only path agrees
    let e2 = ply::read_ply_positions(&p).expect_err(rel);
    assert_eq!(e2.kind(), kind, "{e2}");
    msg
}

#[test]
fn ply_truncated_body_and_cut_vertex() {
    let m = ply_err("ply/truncated_body.ply", IoErrorKind::Truncated, None);
    assert!(m.contains("10 vertex") && m.contains("96 bytes"), "{m}");
    ply_err("ply/cut_mid_vertex.ply", IoErrorKind::Truncated, None);
}

#[test]
fn ply_header_lying_about_the_vertex_count() {
    // ascii: 5 declared, 3 present → names the last line read (header 7 lines + 3)
    let m = ply_err(
        "ply/lying_vertex_count.ply",
        IoErrorKind::Truncated,
        Some(10),
    );
    assert!(m.contains("after 3 of 5 vertex records"), "{m}");
    // ascii with a 4 Gi count: reported at the end of the data, without allocating for the count
    let m = ply_err(
        "ply/ascii_huge_vertex_count.ply",
        IoErrorKind::Truncated,
        Some(8),
    );
    assert!(m.contains("after 1 of 4294967296 vertex records"), "{m}");
}

#[test]
fn ply_wrong_property_count_bad_value_and_missing_z() {
    let m = ply_err("ply/wrong_property_count.ply", IoErrorKind::Parse, Some(9));
    assert!(m.contains("missing value for z"), "{m}");
    let m = ply_err("ply/bad_ascii_value.ply", IoErrorKind::Parse, Some(9));
    assert!(m.contains("\"abc\""), "{m}");
    let m = ply_err("ply/no_z_property.ply", IoErrorKind::Parse, Some(3));
    assert!(m.contains("\"z\""), "{m}");
}

#[test]
fn ply_header_errors() {
    let m = ply_err("ply/unknown_property_type.ply", IoErrorKind::Parse, Some(4));
    assert!(m.contains("float128"), "{m}");
    ply_err("ply/not_ply.ply", IoErrorKind::Parse, Some(1));
    ply_err("ply/missing_end_header.ply", IoErrorKind::Parse, Some(5));
    let m = ply_err("ply/unknown_format.ply", IoErrorKind::Parse, Some(2));
    assert!(m.contains("binary_middle_endian"), "{m}");
}

#[test]
fn ply_negative_list_counts() {
    let m = ply_err("ply/negative_list_count.ply", IoErrorKind::Parse, None);
    assert!(m.contains("negative count -3"), "{m}");
    let m = ply_err(
        "ply/ascii_negative_list_count.ply",
        IoErrorKind::Parse,
        Some(13),
    );
    assert!(m.contains("negative count -2"), "{m}");
}

#[test]
fn ply_huge_counts_are_refused_before_allocating() {
    let t = Instant::now();
    // 4 Gi vertices × 12 bytes on a 130-byte file: allocating would take 48 GiB and abort
    let m = ply_err("ply/huge_vertex_count.ply", IoErrorKind::Truncated, None);
    assert!(
        m.contains("4294967296 vertex") && m.contains("refused before reading"),
        "{m}"
    );
    ply_err(
        "ply/overflow_vertex_count.ply",
        IoErrorKind::TooLarge,
        Some(3),
    );
    assert!(t.elapsed().as_secs_f64() < 5.0);
}

#[test]
fn colmap_camera_errors() {
    let dir = corpus("colmap/wrong_param_count");
    let e = colmap::read_model(&dir).expect_err("param count");
    assert!(
        matches!(
            e.core_error(),
            Some(CoreError::WrongParameterCount {
                expected: 4,
                got: 3,
                ..
            })
        ),
        "{e}"
    );
    check(
        e,
        IoErrorKind::InvalidValue,
        &dir.join("cameras.txt"),
        Some(4),
    );

    let dir = corpus("colmap/unsupported_model");
    let e = colmap::read_model_text(&dir).expect_err("OPENCV");
    let m = check(
        e,
        IoErrorKind::UnsupportedCameraModel,
        &dir.join("cameras.txt"),
        Some(4),
    );
    assert!(m.contains("OPENCV"), "{m}");

    let dir = corpus("colmap/zero_focal");
    let e = colmap::read_model_text(&dir).expect_err("zero focal");
    assert!(
        matches!(e.core_error(), Some(CoreError::InvalidCamera(_))),
        "{e}"
    );
    check(
        e,
        IoErrorKind::InvalidValue,
        &dir.join("cameras.txt"),
        Some(1),
    );
}

#[test]
fn colmap_image_errors() {
    let dir = corpus("colmap/odd_lines");
    let m = check(
        colmap::read_model_text(&dir).expect_err("odd"),
        IoErrorKind::Parse,
        &dir.join("images.txt"),
        Some(8),
    );
    assert!(m.contains("no POINTS2D line"), "{m}");

    let dir = corpus("colmap/nan_pose");
    let e = colmap::read_model_text(&dir).expect_err("nan");
    assert_eq!(e.core_error(), Some(&CoreError::NonFinite("pose")));
    check(
        e,
        IoErrorKind::InvalidValue,
        &dir.join("images.txt"),
        Some(6),
    );

    let dir = corpus("colmap/zero_quaternion");
    let e = colmap::read_model_text(&dir).expect_err("zero q");
    assert_eq!(e.core_error(), Some(&CoreError::ZeroQuaternion));
    check(
        e,
        IoErrorKind::InvalidValue,
        &dir.join("images.txt"),
        Some(4),
    );

    let dir = corpus("colmap/non_utf8_name");
    let m = check(
        colmap::read_model_text(&dir).expect_err("utf8"),
        IoErrorKind::Parse,
        &dir.join("images.txt"),
        Some(6),
    );
    assert!(m.contains("UTF-8"), "{m}");

    let dir = corpus("colmap/unknown_camera");
    let m = check(
        colmap::read_model_text(&dir).expect_err("cam 9"),
        IoErrorKind::InvalidValue,
        &dir.join("images.txt"),
        Some(6),
    );
    assert!(m.contains("camera 9"), "{m}");

    let dir = corpus("colmap/bad_points2d");
    check(
        colmap::read_model_text(&dir).expect_err("points2d"),
        IoErrorKind::Parse,
        &dir.join("images.txt"),
        Some(5),
    );
}

#[test]
fn colmap_points_and_binary_errors() {
    let dir = corpus("colmap/bad_track");
    check(
        colmap::read_model_text(&dir).expect_err("track"),
        IoErrorKind::Parse,
        &dir.join("points3D.txt"),
        Some(2),
    );

    let dir = corpus("colmap/truncated_binary");
    let m = check(
        colmap::read_model(&dir).expect_err("bin"),
        IoErrorKind::Truncated,
        &dir.join("cameras.bin"),
        None,
    );
    assert!(m.contains("number of cameras = 1000"), "{m}");
}

#[test]
fn eth3d_scene_errors() {
    let root = corpus("eth3d/missing_image");
    let e = eth3d::open_scene(&root, None).expect_err("missing image");
    let images_txt = root.join("dslr_calibration_undistorted/images.txt");
    let m = check(e, IoErrorKind::MissingFile, &images_txt, Some(6));
    assert!(
        m.contains(&root.join("images/b.png").display().to_string()),
        "{m}"
    );

    let root = corpus("eth3d/empty_scene");
    let e = eth3d::open_scene(&root, None).expect_err("empty");
    check(
        e,
        IoErrorKind::EmptyScene,
        &root.join("dslr_calibration_undistorted/images.txt"),
        None,
    );

    let root = corpus("eth3d/no_calibration");
    let e = eth3d::open_scene(&root, None).expect_err("no calibration");
    let m = check(e, IoErrorKind::MissingFile, &root, None);
    assert!(m.contains("dslr_calibration_undistorted"), "{m}");

    // an explicit calibration folder that is not there
    let e = eth3d::open_scene(&root, Some(Path::new("rig_calibration_undistorted")))
        .expect_err("given");
    assert_eq!(e.kind(), IoErrorKind::MissingFile, "{e}");
}

#[test]
fn depth_map_whose_size_disagrees_with_its_camera() {
    let root = corpus("eth3d/depth_mismatch");
    let scene = eth3d::open_scene(&root, None).expect("the scene itself is fine");
    let views = scene.views();
    let cam = scene.model.camera_of(views[0]).expect("camera");
    let (w, h) = (cam.width as usize, cam.height as usize);
    let a = scene.gt_depth_path(views[0]).expect("a has GT depth");
    let m = check(
        depth::read_depth_raw(&a, w, h).expect_err("7×6 vs 8×6"),
        IoErrorKind::SizeMismatch,
        &a,
        None,
    );
    assert!(m.contains("168 bytes") && m.contains("8×6×4 = 192"), "{m}");
    let b = scene.gt_depth_path(views[1]).expect("b has GT depth");
    let d = depth::read_depth_raw(&b, w, h).expect("b is the right size");
    assert!(d.as_slice().iter().all(|&v| v == 2.5));
}

#[test]
fn depth_file_errors() {
    let p = corpus("depth/wrong_size.raw");
    let m = check(
        depth::read_depth_raw(&p, 4, 3).expect_err("44 bytes"),
        IoErrorKind::SizeMismatch,
        &p,
        None,
    );
    assert!(m.contains("4×3×4 = 48"), "{m}");
    let p = corpus("depth/truncated.pfm");
    check(
        depth::read_pfm(&p).expect_err("short"),
        IoErrorKind::Truncated,
        &p,
        None,
    );
    let p = corpus("depth/colour.pfm");
    check(
        depth::read_pfm(&p).expect_err("PF"),
        IoErrorKind::Parse,
        &p,
        Some(1),
    );
    let p = corpus("depth/bad_header.pfm");
    check(
        depth::read_pfm(&p).expect_err("width"),
        IoErrorKind::Parse,
        &p,
        Some(3),
    );
}

#[test]
fn mlp_errors() {
    for (f, what) in [
        ("mlp/non_rigid.mlp", "orthonormal"),
        ("mlp/reflection.mlp", "reflection"),
        ("mlp/bad_last_row.mlp", "last row"),
    ] {
        let p = corpus(f);
        let e = mlp::read_mlp(&p).expect_err(f);
        assert!(
            matches!(e.core_error(), Some(CoreError::NotRigid(_))),
            "{e}"
        );
        let m = check(e, IoErrorKind::InvalidValue, &p, Some(5));
        assert!(m.contains(what), "{m}");
    }
    let p = corpus("mlp/missing_scan.mlp");
    let m = check(
        mlp::read_mlp(&p).expect_err("missing"),
        IoErrorKind::MissingFile,
        &p,
        Some(4),
    );
    assert!(m.contains("scan_missing.ply"), "{m}");
    let p = corpus("mlp/wrong_matrix_count.mlp");
    let m = check(
        mlp::read_mlp(&p).expect_err("15"),
        IoErrorKind::Parse,
        &p,
        Some(5),
    );
    assert!(m.contains("15 numbers"), "{m}");
    let p = corpus("mlp/no_meshgroup.mlp");
    check(
        mlp::read_mlp(&p).expect_err("no group"),
        IoErrorKind::Parse,
        &p,
        None,
    );
}

#[test]
fn failed_writes_leave_no_file_and_no_temp_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    // a writer failing halfway (an invalid cloud is refused up front; here the closure fails)
    let p = dir.path().join("out.ply");
    let cloud = retrofit_io::PointCloud::from_positions(vec![[1.0, 2.0, 3.0]; 1000]);
    let e = retrofit_io::atomic::write_atomic(&p, |w| {
        ply::write_ply_to(w, &cloud)?;
        Err(std::io::Error::other("disk full (simulated)"))
    })
    .expect_err("fails");
    check(e, IoErrorKind::Io, &p, None);
    // PNG of an empty map and a PLY whose folder does not exist
    let e = depth::write_mask_png(
        &dir.path().join("m.png"),
        &retrofit_core::Map2::filled(0, 0, false),
    )
    .expect_err("empty");
    assert_eq!(e.kind(), IoErrorKind::InvalidValue);
    let q = dir.path().join("missing/out.ply");
    check(
        ply::write_ply(&q, &cloud).expect_err("no folder"),
        IoErrorKind::Io,
        &q,
        None,
    );
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .expect("dir")
        .map(|e| e.expect("entry").file_name())
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}
