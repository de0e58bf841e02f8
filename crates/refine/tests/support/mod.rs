//! The analytic scene the refine and polish tests share: textured planes seen by a reference and
//! three source views at 640×480, with the reference's exact GT depth at full and at the
//! coarse (160×120) resolution.
#![allow(dead_code)]

use retrofit_core::{BackboneView, Camera, Map2, Rigid3, UncertaintySource, Vec3};
use retrofit_refine::{RefineInput, RefineView};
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

/// The reference's coarse prediction with `depth` (at any resolution; confident, zero entropy).
pub fn coarse_view(s: &Scene, depth: Map2<f32>) -> BackboneView {
    let (w, h) = (depth.width(), depth.height());
    BackboneView {
        index: 0,
        points: Map2::filled(w, h, [f32::NAN; 3]),
        confidence: Map2::filled(w, h, 1.0),
        entropy: Map2::filled(w, h, 0.0),
        depth,
        uncertainty_source: UncertaintySource::LogitEntropy { channels: DC },
        camera: s.cam.rescaled(w as u32, h as u32),
        cam_from_world: s.poses[0],
        extras: vec![],
    }
}

/// The refiner's (and the polish's) input: view 0 the reference, the others its sources.
pub fn input<'a>(
    s: &'a Scene,
    coarse: &'a BackboneView,
    selected: &'a [(u32, u32)],
) -> RefineInput<'a> {
    let view = |i: usize| RefineView {
        gray: &s.grays[i],
        camera: &s.cam,
        cam_from_world: &s.poses[i],
    };
    RefineInput {
        reference: view(0),
        sources: (1..s.grays.len()).map(view).collect(),
        coarse,
        depth_range: (NEAR, FAR),
        num_coarse_planes: DC,
        selected,
    }
}

/// A textured background plane at 5 m and a foreground plane at 3 m whose edge is at
/// full-resolution column 260.
pub fn edge_scene() -> Vec<Plane> {
    let mut bg = Plane::z(5.0, 1);
    bg.scale = 0.04;
    let mut fg = Plane::z(3.0, 2);
    fg.scale = 0.04;
    fg.clip = Some((Vec3::x(), -0.3)); // edge at full-res column 260
    vec![bg, fg]
}

/// `q` (a low-resolution map) with the nearer depth fattened by `cells` cells along the rows,
/// as the plane sweep fattens a foreground.
pub fn fattened(q: &Map2<f32>, cells: usize) -> Map2<f32> {
    let (w, h) = (q.width(), q.height());
    Map2::from_fn(w, h, |c, r| {
        (c.saturating_sub(cells)..(c + cells + 1).min(w))
            .map(|x| *q.get(x, r))
            .fold(f32::INFINITY, f32::min)
    })
}

/// One textured plane through (0, 0, 4 m), tilted `deg` degrees about the vertical axis.
pub fn tilted(deg: f64) -> Scene {
    let t = deg.to_radians();
    let n = Vec3::new(t.sin(), 0.0, t.cos());
    build(&[Plane {
        n,
        offset: n.dot(&Vec3::new(0.0, 0.0, 4.0)),
        clip: None,
        flat: None,
        seed: 9,
        scale: 0.04,
    }])
}

/// The bit patterns of `v`, to compare results exactly (NaN included).
pub fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// The pixels on a grid of `step` (columns, rows) over the interior `[20, 620) × [20, 460)`
/// whose GT depth lies inside the depth range.
pub fn grid_in_range(s: &Scene, (step_c, step_r): (usize, usize)) -> Vec<(u32, u32)> {
    (20..460u32)
        .step_by(step_r)
        .flat_map(|r| (20..620u32).step_by(step_c).map(move |c| (c, r)))
        .filter(|&(c, r)| {
            let z = f64::from(*s.gt.get(c as usize, r as usize));
            z > NEAR && z < FAR
        })
        .collect()
}
