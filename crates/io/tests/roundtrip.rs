//! Exact round trips: COLMAP text and binary, depth raw, PFM, .mlp, PNG/JPEG images and previews.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::nalgebra::UnitQuaternion;
use retrofit_core::{
    Camera, CameraModel, Image, Map2, Point2D, Point3D, Rigid3, SparseModel, Vec2, Vec3,
};
use retrofit_io::{IoErrorKind, colmap, depth, eth3d, mlp};

use retrofit_testkit::shared_dir as shared;

fn random_rigid(rng: &mut ChaCha8Rng) -> Rigid3 {
    let axis = Vec3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    );
    Rigid3::new(
        UnitQuaternion::from_scaled_axis(axis * 2.0),
        Vec3::new(
            rng.random_range(-50.0..50.0),
            rng.random_range(-50.0..50.0),
            rng.random_range(-50.0..50.0),
        ),
    )
}

fn random_model(seed: u64) -> SparseModel {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut m = SparseModel::default();
    m.cameras.insert(
        3,
        Camera::from_params(
            3,
            CameraModel::SimplePinhole,
            640,
            480,
            &[500.123456789, 320.5, 240.25],
        )
        .expect("cam"),
    );
    m.cameras.insert(
        7,
        Camera::pinhole(7, 6048, 4032, 3411.0 / 3.0, 3409.7, 3030.1, 2013.9),
    );
    let names = [
        "dslr_images_undistorted/DSC_0001.JPG",
        "a name with spaces.png",
        "ünïcode/ß.jpg",
        "x",
    ];
    for (k, name) in names.iter().enumerate() {
        let id = 10 * k as u32 + 1;
        let n = if k == 1 { 0 } else { 20 + k };
        let points2d = (0..n)
            .map(|j| Point2D {
                xy: Vec2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0)),
                point3d_id: (j % 3 != 0).then_some(j as u64 * 1000),
            })
            .collect();
        m.images.insert(
            id,
            Image {
                id,
                camera_id: if k % 2 == 0 { 3 } else { 7 },
                name: (*name).to_string(),
                cam_from_world: random_rigid(&mut rng),
                points2d,
            },
        );
    }
    for j in 0..30u64 {
        m.points3d.insert(
            j * 1000,
            Point3D {
                id: j * 1000,
                p_in_world: Vec3::new(rng.random_range(-1e3..1e3), rng.random(), -1e-7 * j as f64),
                rgb: [rng.random(), rng.random(), rng.random()],
                error: rng.random_range(0.0..2.0),
                track: (0..(j % 4) as u32).map(|t| (10 * t + 1, t * 7)).collect(),
            },
        );
    }
    m
}

#[test]
fn colmap_text_round_trip_is_exact() {
    let dir = tempfile::tempdir().expect("tempdir");
    for seed in 0..5 {
        let m = random_model(seed);
        colmap::write_model_text(&m, dir.path()).expect("write");
        let back = colmap::read_model_text(dir.path()).expect("read");
        assert_eq!(back, m, "seed {seed}");
        assert_eq!(colmap::read_model(dir.path()).expect("read"), m);
        // writing what was read gives the same bytes
        let first = std::fs::read(dir.path().join("images.txt")).expect("read");
        colmap::write_model_text(&back, dir.path()).expect("write");
        assert_eq!(
            std::fs::read(dir.path().join("images.txt")).expect("read"),
            first
        );
    }
    let text = std::fs::read_to_string(dir.path().join("images.txt")).expect("read");
    assert!(text.starts_with("# Image list with two lines of data per image:\n"));
    assert!(
        text.contains(" 7 a name with spaces.png\n\n"),
        "empty POINTS2D line"
    );
    assert!(text.contains(" -1"), "-1 for points without a 3D point");
}

#[test]
fn colmap_binary_round_trip_and_agreement_with_text() {
    let dir = tempfile::tempdir().expect("tempdir");
    let m = random_model(9);
    colmap::write_model_binary(&m, dir.path()).expect("write");
    assert_eq!(colmap::read_model_binary(dir.path()).expect("read"), m);
    assert_eq!(
        colmap::read_model(dir.path()).expect("read (no cameras.txt → binary)"),
        m
    );
    // the real fountain model through binary
    let fountain =
        colmap::read_model_text(&shared().join("data/fountain-P11/dslr_calibration_undistorted"))
            .expect("text");
    let d2 = tempfile::tempdir().expect("tempdir");
    colmap::write_model_binary(&fountain, d2.path()).expect("write");
    assert_eq!(
        colmap::read_model_binary(d2.path()).expect("read"),
        fountain
    );
    // layout check against COLMAP's: cameras.bin = u64 n, then u32 id, i32 model, u64 w, u64 h, f64×4
    let bytes = std::fs::read(d2.path().join("cameras.bin")).expect("read");
    assert_eq!(bytes.len(), 8 + 4 + 4 + 8 + 8 + 4 * 8);
    assert_eq!(&bytes[..8], &1u64.to_le_bytes());
    assert_eq!(&bytes[12..16], &1i32.to_le_bytes(), "PINHOLE = 1");
    assert_eq!(&bytes[16..24], &3072u64.to_le_bytes());
    assert_eq!(&bytes[32..40], &2759.48f64.to_le_bytes());
}

#[test]
fn depth_raw_and_pfm_round_trips_are_exact() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut d = Map2::from_fn(37, 23, |_, _| rng.random_range(0.1f32..100.0));
    *d.get_mut(0, 0) = f32::INFINITY;
    *d.get_mut(36, 22) = -0.0;
    let raw = dir.path().join("d.raw");
    depth::write_depth_raw(&raw, &d).expect("write");
    assert_eq!(std::fs::metadata(&raw).expect("meta").len(), 37 * 23 * 4);
    let back = depth::read_depth_raw(&raw, 37, 23).expect("read");
    assert_eq!(back.map(|v| v.to_bits()), d.map(|v| v.to_bits()));
    // row-major: byte offset of (col 5, row 2) is (2*37+5)*4
    let bytes = std::fs::read(&raw).expect("read");
    let o = (2 * 37 + 5) * 4;
    assert_eq!(
        f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]),
        *d.get(5, 2)
    );
    let err = depth::read_depth_raw(&raw, 23, 36).expect_err("wrong size");
    assert_eq!(err.kind(), IoErrorKind::SizeMismatch);

    let pfm = dir.path().join("d.pfm");
    depth::write_pfm(&pfm, &d).expect("write");
    let back = depth::read_pfm(&pfm).expect("read");
    assert_eq!(back.map(|v| v.to_bits()), d.map(|v| v.to_bits()));
    let bytes = std::fs::read(&pfm).expect("read");
    assert!(bytes.starts_with(b"Pf\n37 23\n-1\n"));
    // the first stored row is the bottom one
    let h = b"Pf\n37 23\n-1\n".len();
    assert_eq!(&bytes[h..h + 4], &d.get(0, 22).to_le_bytes());
}

#[test]
fn pfm_reads_big_endian_and_bottom_to_top() {
    let dir = tempfile::tempdir().expect("tempdir");
    // 2×2, big-endian (positive scale), stored bottom row first: bottom = [3, 4], top = [1, 2]
    let mut bytes = b"Pf 2 2 1.0\n".to_vec();
    for v in [3.0f32, 4.0, 1.0, 2.0] {
        bytes.extend_from_slice(&v.to_be_bytes());
    }
    let p = dir.path().join("be.pfm");
    std::fs::write(&p, bytes).expect("write");
    let m = depth::read_pfm(&p).expect("read");
    assert_eq!(m.as_slice(), &[1.0, 2.0, 3.0, 4.0]);
}

#[test]
fn previews_and_images_round_trip() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = Map2::from_fn(64, 8, |c, r| {
        if r == 0 && c == 0 {
            f32::NAN
        } else if c == 1 {
            -1.0
        } else {
            c as f32
        }
    });
    let p = dir.path().join("d.png");
    depth::write_depth_png(&p, &d, Some((2.0, 63.0))).expect("write");
    let img = eth3d::read_image_rgb(&p).expect("read");
    assert_eq!((img.width(), img.height()), (64, 8));
    assert_eq!(*img.get(0, 0), [0, 0, 0], "NaN is black");
    assert_eq!(*img.get(1, 3), [0, 0, 0], "negative depth is black");
    assert_eq!(*img.get(0, 1), [0, 0, 0], "depth 0 is black");
    assert_eq!(*img.get(2, 3), depth::colormap(0.0));
    assert_eq!(*img.get(63, 3), depth::colormap(1.0));
    assert_eq!(*img.get(40, 5), depth::colormap(38.0 / 61.0));
    // default range: 2nd–98th percentile of the valid depths, so extremes saturate
    depth::write_depth_png(&p, &d, None).expect("write");
    let img = eth3d::read_image_rgb(&p).expect("read");
    assert_eq!(*img.get(2, 3), depth::colormap(0.0));
    assert_eq!(*img.get(63, 3), depth::colormap(1.0));
    // scalar maps keep negative values
    depth::write_scalar_png(&p, &d, (-1.0, 1.0)).expect("write");
    let img = eth3d::read_image_rgb(&p).expect("read");
    assert_eq!(*img.get(1, 3), depth::colormap(0.0));
    assert_eq!(*img.get(0, 0), [0, 0, 0]);
    // masks
    let mask = Map2::from_fn(5, 3, |c, r| (c + r) % 2 == 0);
    depth::write_mask_png(&p, &mask).expect("write");
    let img = eth3d::read_image_rgb(&p).expect("read");
    assert_eq!(img.map(|v| v[0] == 255), mask);
    // RGB PNG is lossless, JPEG close
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let rgb = Map2::from_fn(33, 17, |c, r| [(c * 7) as u8, (r * 13) as u8, rng.random()]);
    eth3d::write_image_rgb(&p, &rgb).expect("write png");
    assert_eq!(eth3d::read_image_rgb(&p).expect("read"), rgb);
    let smooth = Map2::from_fn(64, 64, |c, r| [(c * 4) as u8, (r * 4) as u8, 128]);
    let j = dir.path().join("x.JPG");
    eth3d::write_image_rgb(&j, &smooth).expect("write jpeg");
    let back = eth3d::read_image_rgb(&j).expect("read");
    let max_err = back
        .as_slice()
        .iter()
        .zip(smooth.as_slice())
        .flat_map(|(a, b)| (0..3).map(move |k| (i32::from(a[k]) - i32::from(b[k])).abs()))
        .max();
    assert!(max_err.expect("pixels") <= 8, "jpeg error {max_err:?}");
    let err = eth3d::write_image_rgb(&dir.path().join("x.tiff"), &rgb).expect_err("unsupported");
    assert_eq!(err.kind(), IoErrorKind::InvalidValue);
}

#[test]
fn colormap_runs_from_blue_to_red() {
    let lo = depth::colormap(0.0);
    let hi = depth::colormap(1.0);
    assert!(lo[2] > lo[0], "low end is blue-ish: {lo:?}");
    assert!(hi[0] > hi[2], "high end is red-ish: {hi:?}");
    assert_eq!(depth::colormap(-5.0), lo);
    assert_eq!(depth::colormap(f32::NAN), lo);
    assert_eq!(depth::colormap(7.0), hi);
}

#[test]
fn mlp_round_trip() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let scans: Vec<(String, Rigid3)> = ["scan1.ply", "sub dir/scan & \"2\".ply"]
        .iter()
        .map(|n| ((*n).to_string(), random_rigid(&mut rng)))
        .collect();
    std::fs::create_dir(dir.path().join("sub dir")).expect("mkdir");
    let cloud = retrofit_io::PointCloud::from_positions(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
    for (n, _) in &scans {
        retrofit_io::ply::write_ply(&dir.path().join(n), &cloud).expect("scan");
    }
    let p = dir.path().join("scan_alignment.mlp");
    mlp::write_mlp(&p, &scans).expect("write");
    let back = mlp::read_mlp(&p).expect("read");
    assert_eq!(back.len(), 2);
    for ((name, rigid), s) in scans.iter().zip(&back) {
        assert_eq!(s.path, dir.path().join(name));
        let d = (s.global_from_scan.to_matrix4() - rigid.to_matrix4())
            .abs()
            .max();
        assert!(d < 1e-12, "{d}");
    }
    let with_points = mlp::read_scans(&p).expect("scans");
    assert_eq!(with_points[1].1, cloud.positions);
    // an absolute filename is used as is
    let abs = dir.path().join("scan1.ply");
    let q = dir.path().join("abs.mlp");
    mlp::write_mlp(
        &q,
        &[(abs.to_string_lossy().into_owned(), Rigid3::identity())],
    )
    .expect("write");
    assert_eq!(mlp::read_mlp(&q).expect("read")[0].path, abs);
}
