//! The COLMAP binary readers. The first byte picks the file (0: cameras.bin, 1: images.bin,
//! 2: points3D.bin), the rest is its contents; images may refer to cameras 0..64. No panic, no
//! allocation from a count the file cannot hold; errors name the file; accepted cameras, poses
//! and points are finite and valid.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retrofit_core::Camera;
use retrofit_fuzz::{check_error, check_rigid};
use retrofit_io::colmap;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::LazyLock;

static CAMERAS: LazyLock<BTreeMap<u32, Camera>> = LazyLock::new(|| {
    (0..64)
        .map(|id| {
            (
                id,
                Camera::pinhole(id, 640, 480, 500.0, 500.0, 320.0, 240.0),
            )
        })
        .collect()
});

fuzz_target!(|data: &[u8]| {
    let Some((&which, body)) = data.split_first() else {
        return;
    };
    match which % 3 {
        0 => {
            let path = Path::new("fuzz/cameras.bin");
            match colmap::parse_cameras_binary(body, path) {
                Ok(cams) => {
                    for (id, c) in &cams {
                        assert_eq!(*id, c.id);
                        c.validate().expect("accepted cameras are valid");
                    }
                }
                Err(e) => check_error(&e, path, body),
            }
        }
        1 => {
            let path = Path::new("fuzz/images.bin");
            match colmap::parse_images_binary(body, path, &CAMERAS) {
                Ok(images) => {
                    for (id, img) in &images {
                        assert_eq!(*id, img.id);
                        assert!(CAMERAS.contains_key(&img.camera_id));
                        check_rigid(&img.cam_from_world);
                        for p in &img.points2d {
                            assert!(
                                p.xy.x.is_finite() && p.xy.y.is_finite(),
                                "image {id}: non-finite point2D {:?}",
                                p.xy
                            );
                        }
                    }
                }
                Err(e) => check_error(&e, path, body),
            }
        }
        _ => {
            let path = Path::new("fuzz/points3D.bin");
            match colmap::parse_points3d_binary(body, path) {
                Ok(points) => {
                    for (id, p) in &points {
                        assert_eq!(*id, p.id);
                        assert!(
                            p.p_in_world.iter().all(|v| v.is_finite()),
                            "point {id}: non-finite position {:?}",
                            p.p_in_world
                        );
                    }
                }
                Err(e) => check_error(&e, path, body),
            }
        }
    }
});
