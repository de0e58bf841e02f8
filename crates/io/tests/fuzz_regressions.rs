//! Every input saved in `tests/data/fuzz-regressions/<target>/` (see its README): each once made
//! a fuzz target fail; now each gives the exact error kind, named after the file (and line, for
//! text formats), and never a panic or a hang.

mod common;
use common::check;
use retrofit_core::Camera;
use retrofit_io::{IoErrorKind, colmap, depth, mlp, ply};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn input(rel: &str) -> (PathBuf, Vec<u8>) {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/fuzz-regressions")
        .join(rel);
    let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    (p, bytes)
}

/// The cameras the `colmap_binary` target gives `images.bin`: ids 0..64.
fn cameras() -> BTreeMap<u32, Camera> {
    (0..64)
        .map(|id| {
            (
                id,
                Camera::pinhole(id, 640, 480, 500.0, 500.0, 320.0, 240.0),
            )
        })
        .collect()
}

#[test]
fn colmap_binary_points3d_with_a_nan_position_is_refused() {
    // was accepted (the text reader refused it): a NaN point reached the model
    let (p, bytes) = input("colmap_binary/points3d_nan_position");
    assert_eq!(bytes[0], 2, "a points3D.bin input");
    let e = colmap::parse_points3d_binary(&bytes[1..], &p).expect_err("NaN x");
    let m = check(e, IoErrorKind::InvalidValue, &p, None);
    assert!(
        m.contains("point 7 has a non-finite position (at byte 16)"),
        "{m}"
    );
}

#[test]
fn colmap_binary_image_with_a_nan_point2d_is_refused() {
    let (p, bytes) = input("colmap_binary/images_nan_point2d");
    assert_eq!(bytes[0], 1, "an images.bin input");
    let e = colmap::parse_images_binary(&bytes[1..], &p, &cameras()).expect_err("NaN x");
    let m = check(e, IoErrorKind::InvalidValue, &p, None);
    // 8 (count) + 4 + 56 + 4 (id, pose, camera) + 6 ("a.jpg\0") + 8 (num_points2D)
    assert!(
        m.contains("image 1: non-finite points2D coordinate (at byte 86)"),
        "{m}"
    );
}

#[test]
fn colmap_quaternion_whose_norm_overflows_is_refused() {
    // QW = QX = 1e300: the norm is +inf, and normalising gave the zero quaternion, accepted as a
    // "rotation"
    let (p, bytes) = input("colmap_binary/images_quaternion_norm_overflow");
    assert_eq!(bytes[0], 1, "an images.bin input");
    let e = colmap::parse_images_binary(&bytes[1..], &p, &cameras()).expect_err("1e300");
    let m = check(e, IoErrorKind::InvalidValue, &p, None);
    assert!(
        m.contains("image 1:") && m.contains("quaternion's norm"),
        "{m}"
    );

    let (p, bytes) = input("colmap_text/images_quaternion_norm_overflow");
    assert_eq!(bytes[0], 1, "an images.txt input");
    let e = colmap::parse_images_text(&bytes[1..], &p).expect_err("1e300");
    let msg = e.to_string();
    assert!(
        matches!(e.core_error(), Some(retrofit_core::CoreError::NonFinite(_))),
        "{msg}"
    );
    let m = check(e, IoErrorKind::InvalidValue, &p, Some(1));
    assert!(m.contains("quaternion's norm"), "{m}");
}

#[test]
fn pfm_of_zero_width_and_huge_height_is_refused_at_once() {
    // was accepted after looping over 2^64 - 1 empty rows (a hang)
    let (p, _) = input("pfm/zero_width_huge_height");
    let e = depth::read_pfm(&p).expect_err("no pixels");
    // the header's last line, as the other PFM header errors
    let m = check(e, IoErrorKind::InvalidValue, &p, Some(3));
    assert!(
        m.contains("PFM size 0×18446744073709551615 has no pixels"),
        "{m}"
    );
}

#[test]
fn ply_header_with_50_000_properties_is_checked_for_duplicates_in_linear_time() {
    // found by review and confirmed with the ply target: the duplicate-name check compared each
    // property with all before it, over a minute of CPU for a 1 MiB header (generated here rather
    // than saved: it is 1 MiB). Now a set; the duplicate at the end is still found, on its line.
    let mut h = String::from(
        "ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n",
    );
    let n = 50_000;
    for i in 0..n {
        h.push_str(&format!("property char p{i}\n"));
    }
    h.push_str("property char p17\nend_header\n");
    assert!(h.len() < 1 << 20);
    let p = Path::new("generated/many_properties.ply");
    let e = ply::parse_ply(h.as_bytes(), p).expect_err("duplicate p17");
    let m = check(e, IoErrorKind::Parse, p, Some(6 + n + 1));
    assert!(
        m.contains("duplicate property \"p17\" in element vertex"),
        "{m}"
    );
    // the same names in two elements are no duplicates
    let ok = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement extra 1\nproperty float x\nend_header\n1 2 3\n4\n";
    let cloud = ply::parse_ply(ok.as_bytes(), p).expect("two elements");
    assert_eq!(cloud.positions, [[1.0, 2.0, 3.0]]);
}

#[test]
fn mlp_of_20_000_meshes_reads_in_linear_time_with_the_right_lines() {
    // found by review: the line of every <MLMesh> was counted from the start of the file
    // (quadratic in the number of meshes). Each mesh takes 8 lines; the last one is not rigid.
    let n = 20_000;
    let mut t = String::from("<!DOCTYPE MeshLabDocument>\n<MeshLabProject>\n <MeshGroup>\n");
    for i in 0..n {
        let last = if i == n - 1 { "2" } else { "1" };
        t.push_str(&format!(
            "  <MLMesh label=\"s{i}\" filename=\"s{i}.ply\">\n   <MLMatrix44>\n1 0 0 0 \n0 1 0 0 \n0 0 1 0 \n0 0 0 {last} \n</MLMatrix44>\n  </MLMesh>\n"
        ));
    }
    t.push_str(" </MeshGroup>\n</MeshLabProject>\n");
    let p = Path::new("generated/many.mlp");
    let e = mlp::parse_mlp(t.as_bytes(), p).expect_err("the last matrix");
    // the <MLMatrix44> of mesh n-1 is on line 3 + 8 (n - 1) + 2
    let m = check(e, IoErrorKind::InvalidValue, p, Some(3 + 8 * (n - 1) + 2));
    assert!(m.contains("last row"), "{m}");
    let ok = t.replacen("0 0 0 2 ", "0 0 0 1 ", 1);
    let scans = mlp::parse_mlp(ok.as_bytes(), p).expect("all rigid");
    assert_eq!(scans.len(), n);
    assert_eq!(scans[n - 1].path, Path::new("generated/s19999.ply"));
}

/// Every saved input has a test above, and none reads as a success.
#[test]
fn every_saved_input_is_covered() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fuzz-regressions");
    let mut seen = Vec::new();
    for target in std::fs::read_dir(&root).expect("the regression folder") {
        let target = target.expect("entry").path();
        if !target.is_dir() {
            continue;
        }
        for f in std::fs::read_dir(&target).expect("a target folder") {
            let f = f.expect("entry").path();
            seen.push(format!(
                "{}/{}",
                target.file_name().expect("name").to_string_lossy(),
                f.file_name().expect("name").to_string_lossy()
            ));
        }
    }
    seen.sort();
    assert_eq!(
        seen,
        [
            "colmap_binary/images_nan_point2d",
            "colmap_binary/images_quaternion_norm_overflow",
            "colmap_binary/points3d_nan_position",
            "colmap_text/images_quaternion_norm_overflow",
            "pfm/zero_width_huge_height",
        ],
        "a new input in tests/data/fuzz-regressions needs a test here"
    );
}
