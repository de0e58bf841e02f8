//! Homography warping against point projection on an analytic scene.
use retrofit_testkit::planes as scene;

use retrofit_core::{Camera, Vec3};
use retrofit_stereo::{FrontoParallelWarp, plane_sweep_homography, warp_bilinear, zncc_box};
use scene::{Plane, look_at, render};

#[test]
fn warping_a_source_at_the_true_plane_reproduces_the_reference() {
    let planes = [Plane::z(4.0, 3)];
    let cam = Camera::pinhole(1, 160, 120, 150.0, 150.0, 80.0, 60.0);
    let rp = look_at(Vec3::zeros(), Vec3::new(0.0, 0.0, 4.0));
    let sp = look_at(Vec3::new(0.4, 0.1, 0.0), Vec3::new(0.0, 0.0, 4.0));
    let (ref_img, _) = render(&planes, &cam, &rp, 2);
    let (src_img, _) = render(&planes, &cam, &sp, 2);
    let src_from_ref = sp.compose(&rp.inverse());
    let warped = warp_bilinear(
        &src_img,
        &plane_sweep_homography(&cam, &cam, &src_from_ref, 4.0),
        160,
        120,
    );
    let cost = zncc_box(&ref_img, &warped, 7);
    let wrong = warp_bilinear(
        &src_img,
        &plane_sweep_homography(&cam, &cam, &src_from_ref, 3.0),
        160,
        120,
    );
    let cost_wrong = zncc_box(&ref_img, &wrong, 7);
    let (mut n, mut good, mut sum_wrong) = (0, 0, 0.0);
    for r in 0..120 {
        for c in 0..160 {
            let (x, y) = (*cost.get(c, r), *cost_wrong.get(c, r));
            if x.is_finite() && y.is_finite() {
                n += 1;
                good += usize::from(x < 0.05);
                sum_wrong += y;
            }
        }
    }
    assert!(n > 10_000, "{n}");
    assert!(good as f64 > 0.98 * n as f64, "{good}/{n}");
    assert!(sum_wrong / n as f32 > 0.5);
    // and the f32 row warp maps like the f64 homography
    let fw = FrontoParallelWarp::new(&cam, &rp, &cam, &sp);
    let (x, y) = fw.map(100.5, 30.5, 0.25).expect("in front");
    let p = retrofit_core::Vec2::new(100.5, 30.5);
    let uv = cam
        .project(&sp.transform_point(&rp.inverse().transform_point(&cam.unproject(&p, 4.0))))
        .expect("in front");
    assert!((x - uv.x).abs() < 1e-9 && (y - uv.y).abs() < 1e-9);
}
