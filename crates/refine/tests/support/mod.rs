//! The analytic scene the refine and polish tests share: textured planes seen by a reference and
//! three source views at 640×480, with the reference's exact GT depth at full and at the
//! coarse (160×120) resolution.
#![allow(dead_code)]

use retrofit_core::{Camera, Map2, Rigid3, Vec3};
use retrofit_testkit::planes::{Plane, look_at, render};

pub const NEAR: f64 = 2.5;
pub const FAR: f64 = 6.0;
pub const DC: usize = 64; // coarse planes
pub const W: usize = 640;
pub const H: usize = 480;
pub const LW: usize = 160;
pub const LH: usize = 120;

pub struct Scene {
    pub cam: Camera,
    pub poses: Vec<Rigid3>,
    pub grays: Vec<Map2<f32>>,
    pub gt: Map2<f32>,
    pub gt_low: Map2<f32>,
}

pub fn build(planes: &[Plane]) -> Scene {
    let cam = Camera::pinhole(1, W as u32, H as u32, 600.0, 600.0, 320.0, 240.0);
    let target = Vec3::new(0.0, 0.0, 4.0);
    let centers = [
        Vec3::zeros(),
        Vec3::new(0.35, 0.0, 0.0),
        Vec3::new(-0.35, 0.0, 0.0),
        Vec3::new(0.0, 0.3, 0.0),
    ];
    let poses: Vec<Rigid3> = centers.iter().map(|c| look_at(*c, target)).collect();
    let mut grays = vec![];
    let mut gt = None;
    for (i, p) in poses.iter().enumerate() {
        let (g, d) = render(planes, &cam, p, 2);
        grays.push(g);
        if i == 0 {
            gt = Some(d);
        }
    }
    let low = cam.rescaled(LW as u32, LH as u32);
    let (_, gt_low) = render(planes, &low, &poses[0], 1);
    Scene {
        cam,
        poses,
        grays,
        gt: gt.expect("reference"),
        gt_low,
    }
}

pub fn rho_step() -> f64 {
    (1.0 / NEAR - 1.0 / FAR) / (DC - 1) as f64
}
