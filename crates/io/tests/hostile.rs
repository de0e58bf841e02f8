//! Hostile inputs (issue 18): endless lines, links to /dev/zero, truncated JPEGs, PLY headers
//! without `end_header`. Each case failed (ran out of memory, or read silently) before its fix.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::Map2;
use retrofit_io::{IoErrorKind, colmap, eth3d, mlp, ply};
use std::path::Path;

/// A few MiB without a line end, as `/dev/zero` gives.
fn endless(path: &Path, prefix: &[u8]) {
    let mut bytes = prefix.to_vec();
    bytes.extend(std::iter::repeat_n(b'7', 3 << 20));
    std::fs::write(path, bytes).expect("write");
}

fn small_model(dir: &Path) {
    std::fs::write(
        dir.join("cameras.txt"),
        "# c\n1 PINHOLE 100 80 50 50 50 40\n",
    )
    .expect("write");
    std::fs::write(dir.join("images.txt"), "# i\n1 1 0 0 0 0 0 0 1 a.png\n\n").expect("write");
    std::fs::write(dir.join("points3D.txt"), "# p\n").expect("write");
}

#[test]
fn colmap_text_lines_are_capped() {
    let dir = tempfile::tempdir().expect("tempdir");
    small_model(dir.path());
    colmap::read_model_text(dir.path()).expect("the small model reads");
    for name in ["cameras.txt", "images.txt", "points3D.txt"] {
        let sub = dir.path().join(name.replace(".txt", ""));
        std::fs::create_dir(&sub).expect("mkdir");
        small_model(&sub);
        endless(&sub.join(name), b"# header\n");
        let err = colmap::read_model_text(&sub).expect_err("refused");
        assert_eq!(err.kind(), IoErrorKind::TooLarge, "{err}");
        assert!(err.to_string().contains(&format!("{name}:2: ")), "{err}");
        // the same file linked to /dev/zero stops at the cap too
        std::fs::remove_file(sub.join(name)).expect("rm");
        std::os::unix::fs::symlink("/dev/zero", sub.join(name)).expect("link");
        let err = colmap::read_model_text(&sub).expect_err("refused");
        assert!(err.to_string().contains(&format!("{name}:1: ")), "{err}");
    }
}

#[test]
fn mlp_and_ascii_ply_lines_are_capped() {
    let dir = tempfile::tempdir().expect("tempdir");
    let m = dir.path().join("scan.mlp");
    endless(&m, b"<!DOCTYPE MeshLabDocument>\n<MeshLabProject>\n");
    let err = mlp::read_mlp(&m).expect_err("refused");
    assert_eq!(err.kind(), IoErrorKind::TooLarge, "{err}");
    assert!(err.to_string().contains("scan.mlp:3: "), "{err}");
    std::fs::remove_file(&m).expect("rm");
    std::os::unix::fs::symlink("/dev/zero", &m).expect("link");
    let err = mlp::read_mlp(&m).expect_err("refused");
    assert!(err.to_string().contains("scan.mlp:1: "), "{err}");

    let p = dir.path().join("a.ply");
    endless(
        &p,
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n",
    );
    let err = ply::read_ply(&p).expect_err("refused");
    assert_eq!(err.kind(), IoErrorKind::TooLarge, "{err}");
    assert!(err.to_string().contains("a.ply:9: "), "{err}");
    let bytes = std::fs::read(&p).expect("read");
    let err = ply::parse_ply(&bytes, &p).expect_err("refused");
    assert!(err.to_string().contains("a.ply:9: "), "{err}");
}

#[test]
fn binary_ply_without_end_header_says_so() {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("b.ply");
    let mut bytes =
        b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n".to_vec();
    bytes.extend([0x80u8, 0xff, 0xfe, 0x00, 0x10, b'\n', 0x99]);
    std::fs::write(&p, &bytes).expect("write");
    let err = ply::read_ply(&p).expect_err("refused");
    assert!(err.to_string().contains("no end_header"), "{err}");
}

#[test]
fn inputs_that_are_not_files_are_reported_as_such() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path().join("cloud.ply");
    std::fs::create_dir(&d).expect("mkdir");
    let err = ply::read_ply(&d).expect_err("a directory");
    assert!(err.to_string().contains("is a directory"), "{err}");
    let (a, b) = (dir.path().join("x.ply"), dir.path().join("y.ply"));
    std::os::unix::fs::symlink(&b, &a).expect("link");
    std::os::unix::fs::symlink(&a, &b).expect("link");
    let err = ply::read_ply(&a).expect_err("a loop");
    assert!(err.to_string().contains("symlink loop"), "{err}");
    let err = mlp::read_mlp(&a).expect_err("a loop");
    assert!(err.to_string().contains("symlink loop"), "{err}");
}

#[test]
fn truncated_jpeg_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut rng = ChaCha8Rng::seed_from_u64(18);
    let img = Map2::from_fn(96, 64, |c, r| [(c * 2) as u8, (r * 3) as u8, rng.random()]);
    let full = dir.path().join("full.jpg");
    eth3d::write_image_rgb(&full, &img).expect("write");
    let bytes = std::fs::read(&full).expect("read");
    assert_eq!(eth3d::jpeg_end(&bytes), Some(bytes.len()));
    let whole = eth3d::read_image_rgb(&full).expect("a whole JPEG reads");
    // bytes after the end-of-image marker (some cameras append data) are fine
    let tail = dir.path().join("tail.jpg");
    let mut with_tail = bytes.clone();
    with_tail.extend_from_slice(b"trailing camera data \xff\xd8");
    std::fs::write(&tail, &with_tail).expect("write");
    assert_eq!(eth3d::read_image_rgb(&tail).expect("reads"), whole);
    // cut anywhere after the header: refused, naming the file
    for cut in [bytes.len() / 2, bytes.len() - 2, bytes.len() - 1, 700] {
        let half = dir.path().join(format!("half{cut}.jpg"));
        std::fs::write(&half, &bytes[..cut]).expect("write");
        let err = eth3d::read_image_rgb(&half).expect_err("truncated");
        assert_eq!(err.kind(), IoErrorKind::Truncated, "{err}");
        assert!(err.to_string().contains(&format!("half{cut}.jpg")), "{err}");
    }
}
