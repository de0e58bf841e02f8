//! The synthetic scene of the backbone and refine benches: textured background and foreground planes and a slanted
//! plane, seen by a reference and four source views.

use crate::planes::{Plane, cross_views};
use retrofit_core::{BackboneInput, Camera, Vec3};

pub const NEAR: f64 = 2.5;
pub const FAR: f64 = 8.0;

pub fn planes() -> Vec<Plane> {
    let mut bg = Plane::z(6.0, 1);
    bg.scale = 0.03;
    let mut fg = Plane::z(3.0, 2);
    fg.scale = 0.03;
    fg.clip = Some((Vec3::x(), -0.3));
    let n = Vec3::new(-0.5, 0.0, 0.75f64.sqrt());
    let slant = Plane {
        n,
        offset: n.dot(&Vec3::new(0.8, 0.0, 4.0)),
        clip: Some((-Vec3::x(), -0.5)),
        flat: None,
        seed: 3,
        scale: 0.03,
    };
    vec![bg, fg, slant]
}

/// A camera of `w × h` with a 60° horizontal field of view.
pub fn camera(w: u32, h: u32) -> Camera {
    let f = f64::from(w) / 2.0 / (30f64.to_radians()).tan();
    Camera::pinhole(1, w, h, f, f, f64::from(w) / 2.0, f64::from(h) / 2.0)
}

/// The five views at `w × h` (view 0 is the reference with sources 1–4).
pub fn inputs(w: u32, h: u32) -> Vec<BackboneInput> {
    cross_views(
        &planes(),
        &camera(w, h),
        Vec3::new(0.0, 0.0, 4.5),
        (NEAR, FAR),
        1,
    )
    .0
}
