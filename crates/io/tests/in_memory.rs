//! The in-memory parsers (`parse_*`, used by the fuzz targets) give exactly what the path-based
//! readers give, errors included, on the malformed-input corpus and on real data.

use retrofit_io::{colmap, depth, mlp, ply};
use std::path::{Path, PathBuf};

fn files(rel: &str, ext: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(rel);
    let mut out: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == ext))
        .collect();
    out.sort();
    assert!(!out.is_empty(), "no .{ext} in {}", dir.display());
    out
}

/// Same value, or the same error message.
fn same<T: PartialEq + std::fmt::Debug>(a: retrofit_io::Result<T>, b: retrofit_io::Result<T>) {
    match (a, b) {
        (Ok(a), Ok(b)) => assert_eq!(a, b),
        (Err(a), Err(b)) => {
            assert_eq!(a.kind(), b.kind());
            assert_eq!(a.to_string(), b.to_string());
        }
        (a, b) => panic!("{a:?} vs {b:?}"),
    }
}

#[test]
fn ply_parse_equals_read_on_the_corpus_and_real_clouds() {
    let mut paths = files("../../tests/corpus/ply", "ply");
    paths.push(retrofit_testkit::shared_dir().join("eth3d-reference/small/recon.ply"));
    paths.push(retrofit_testkit::shared_dir().join("eth3d-reference/small/variants/half.ply"));
    let mut ok = 0;
    for p in &paths {
        let bytes = std::fs::read(p).expect("read");
        let full = ply::read_ply(p);
        ok += usize::from(full.is_ok());
        same(ply::parse_ply(&bytes, p), full);
        same(
            ply::parse_ply_positions(&bytes, p),
            ply::read_ply_positions(p),
        );
    }
    assert!(ok >= 2, "the real clouds read");
}

#[test]
fn ply_parse_equals_read_in_every_format() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cloud = ply::PointCloud {
        positions: vec![[1.0, -2.5, 3.25], [0.0, 1e-3, -7.0]],
        colors: Some(vec![[1, 2, 3], [250, 128, 0]]),
        normals: Some(vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
        confidence: Some(vec![0.5, 1.0]),
    };
    let bin = dir.path().join("b.ply");
    let asc = dir.path().join("a.ply");
    ply::write_ply(&bin, &cloud).expect("write");
    ply::write_ply_ascii(&asc, &cloud).expect("write");
    for p in [bin, asc] {
        let bytes = std::fs::read(&p).expect("read");
        assert_eq!(ply::parse_ply(&bytes, &p).expect("parse"), cloud);
        same(ply::parse_ply(&bytes, &p), ply::read_ply(&p));
        // every cut of the file gives the same error both ways
        for cut in (0..bytes.len()).step_by(7) {
            let q = dir.path().join("cut.ply");
            std::fs::write(&q, &bytes[..cut]).expect("write");
            same(ply::parse_ply(&bytes[..cut], &q), ply::read_ply(&q));
        }
    }
}

#[test]
fn pfm_and_mlp_parse_equal_read_on_the_corpus() {
    for p in files("../../tests/corpus/depth", "pfm") {
        let bytes = std::fs::read(&p).expect("read");
        same(depth::parse_pfm(&bytes, &p), depth::read_pfm(&p));
    }
    let mut mlps = files("../../tests/corpus/mlp", "mlp");
    mlps.push(retrofit_testkit::shared_dir().join("eth3d-reference/small/gt/scan_alignment.mlp"));
    for p in mlps {
        let bytes = std::fs::read(&p).expect("read");
        match mlp::read_mlp(&p) {
            // parse_mlp does not look for the scan files
            Err(e) if e.kind() == retrofit_io::IoErrorKind::MissingFile => {
                assert!(mlp::parse_mlp(&bytes, &p).is_ok(), "{e}");
            }
            r => same(mlp::parse_mlp(&bytes, &p), r),
        }
    }
}

#[test]
fn colmap_parse_equals_read_on_a_real_model_text_and_binary() {
    let calib =
        retrofit_testkit::shared_dir().join("data/templeSparseRing/dslr_calibration_undistorted");
    let model = colmap::read_model_text(&calib).expect("real model");
    let text = |f: &str| std::fs::read(calib.join(f)).expect("read");
    assert_eq!(
        colmap::parse_cameras_text(&text("cameras.txt"), &calib.join("cameras.txt"))
            .expect("cameras"),
        model.cameras
    );
    assert_eq!(
        colmap::parse_images_text(&text("images.txt"), &calib.join("images.txt")).expect("images"),
        model.images
    );
    assert_eq!(
        colmap::parse_points3d_text(&text("points3D.txt"), &calib.join("points3D.txt"))
            .expect("points"),
        model.points3d
    );
    let dir = tempfile::tempdir().expect("tempdir");
    colmap::write_model_binary(&model, dir.path()).expect("write");
    let bin = |f: &str| {
        (
            dir.path().join(f),
            std::fs::read(dir.path().join(f)).expect("read"),
        )
    };
    let (p, b) = bin("cameras.bin");
    let cameras = colmap::parse_cameras_binary(&b, &p).expect("cameras");
    let (p, b) = bin("images.bin");
    let images = colmap::parse_images_binary(&b, &p, &cameras).expect("images");
    let (p, b) = bin("points3D.bin");
    let points3d = colmap::parse_points3d_binary(&b, &p).expect("points");
    let back = colmap::read_model_binary(dir.path()).expect("read");
    assert_eq!(
        (cameras, images, points3d),
        (back.cameras, back.images, back.points3d)
    );
    // a cut images.bin: the same error both ways
    let (p, b) = bin("images.bin");
    std::fs::write(&p, &b[..b.len() / 2]).expect("write");
    same(
        colmap::parse_images_binary(&b[..b.len() / 2], &p, &model.cameras),
        colmap::read_model_binary(dir.path()).map(|m| m.images),
    );
}
