//! The COLMAP text readers. The first byte picks the file (0: cameras.txt, 1: images.txt,
//! 2: points3D.txt), the rest is its contents. No panic; errors name the file and a line that
//! exists; accepted cameras, poses and points are finite and valid.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retrofit_fuzz::{check_error, check_rigid};
use retrofit_io::colmap;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Some((&which, body)) = data.split_first() else {
        return;
    };
    match which % 3 {
        0 => {
            let path = Path::new("fuzz/cameras.txt");
            match colmap::parse_cameras_text(body, path) {
                Ok(cams) => {
                    for (id, c) in &cams {
                        assert_eq!(*id, c.id);
                        c.validate().expect("accepted cameras are valid");
                    }
                }
                Err(e) => {
                    check_error(&e, path, body);
                    assert!(e.line().is_some(), "text errors name the line: {e}");
                }
            }
        }
        1 => {
            let path = Path::new("fuzz/images.txt");
            match colmap::parse_images_text(body, path) {
                Ok(images) => {
                    for (id, img) in &images {
                        assert_eq!(*id, img.id);
                        assert!(!img.name.is_empty() && img.name.trim() == img.name);
                        check_rigid(&img.cam_from_world);
                        for p in &img.points2d {
                            assert!(p.xy.x.is_finite() && p.xy.y.is_finite());
                        }
                    }
                }
                Err(e) => {
                    check_error(&e, path, body);
                    assert!(e.line().is_some(), "text errors name the line: {e}");
                }
            }
        }
        _ => {
            let path = Path::new("fuzz/points3D.txt");
            match colmap::parse_points3d_text(body, path) {
                Ok(points) => {
                    for (id, p) in &points {
                        assert_eq!(*id, p.id);
                        assert!(p.p_in_world.iter().all(|v| v.is_finite()));
                    }
                }
                Err(e) => {
                    check_error(&e, path, body);
                    assert!(e.line().is_some(), "text errors name the line: {e}");
                }
            }
        }
    }
});
