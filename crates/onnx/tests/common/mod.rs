//! The tiny model's analytic outputs (mirrors the constants of scripts/make_tiny_backbone.py)
//! and helpers shared by the integration tests.
#![allow(dead_code)]

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::nalgebra::{Rotation3, UnitQuaternion};
use retrofit_core::{BackboneInput, Map2, Rigid3, Vec3};
use std::path::PathBuf;

pub const A: f64 = 1.0;
pub const B: f64 = 2.0;
pub const KT: f64 = 0.8;
pub const KX: f64 = 0.5;
pub const KY: f64 = -0.2;
pub const KZ: f64 = 0.3;
pub const FOV_H: f64 = 0.9;
pub const FOV_W: f64 = 1.2;
pub const KC: f64 = 3.0;
pub const KP: f64 = 2.0;
pub const KF: f64 = 4.0;
pub const C_FEAT: usize = 8;

pub fn model(name: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name);
    assert!(
        p.is_file(),
        "missing test model {} (run scripts/make_tiny_backbone.py)",
        p.display()
    );
    p
}

/// `n` views of `w × h`: red and green random per pixel, blue constant per view (the view
/// code, which drives the tiny model's pose).
pub fn views(n: usize, w: usize, h: usize, seed: u64) -> Vec<BackboneInput> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let blue = 0.1 + 0.8 * (i as f32 + 0.5) / n as f32;
            let rgb = Map2::from_fn(w, h, |_, _| {
                [
                    rng.random_range(0.0..1.0f32),
                    rng.random_range(0.0..1.0f32),
                    blue,
                ]
            });
            BackboneInput {
                index: i,
                name: format!("view{i}.png"),
                rgb,
                camera: None,
                cam_from_world: None,
                depth_range: None,
                source_views: Vec::new(),
            }
        })
        .collect()
}

/// The analytic prediction of the tiny model for `images` (model-resolution RGB maps, in the
/// order given: the first is the reference view).
pub struct Expected {
    pub depth: Vec<Vec<f64>>,
    pub cam_from_world: Vec<Rigid3>,
    pub fx: f64,
    pub fy: f64,
    pub world_points: Vec<Vec<[f64; 3]>>,
    pub depth_conf: Vec<Vec<f64>>,
    pub points_conf: Vec<Vec<f64>>,
    pub entropy: Vec<Vec<f64>>,
}

pub fn expected(images: &[&Map2<[f32; 3]>]) -> Expected {
    let (w, h) = (images[0].width(), images[0].height());
    let inten = |m: &Map2<[f32; 3]>| -> Vec<f64> {
        m.as_slice()
            .iter()
            .map(|p| (f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])) / 3.0)
            .collect()
    };
    let code = |m: &Map2<[f32; 3]>| {
        m.as_slice().iter().map(|p| f64::from(p[2])).sum::<f64>() / m.len() as f64
    };
    let d0: Vec<f64> = inten(images[0]).iter().map(|i| A + B * i).collect();
    let m = d0.iter().sum::<f64>() / d0.len() as f64;
    let v0 = code(images[0]);
    let t0 = Vec3::new(KX * v0, KY * v0, KZ * v0);
    let fx = (w as f64 / 2.0) / (FOV_W / 2.0).tan();
    let fy = (h as f64 / 2.0) / (FOV_H / 2.0).tan();
    let mut e = Expected {
        depth: vec![],
        cam_from_world: vec![],
        fx,
        fy,
        world_points: vec![],
        depth_conf: vec![],
        points_conf: vec![],
        entropy: vec![],
    };
    for img in images {
        let i_s = inten(img);
        let v = code(img);
        let dth = KT * v - KT * v0;
        let rot =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(&Vec3::y_axis(), dth));
        let ts = Vec3::new(KX * v, KY * v, KZ * v);
        let t = (ts - (rot * t0)) / m;
        let pose = Rigid3::new(rot, t);
        let depth: Vec<f64> = i_s.iter().map(|i| (A + B * i) / m).collect();
        let inv = pose.inverse();
        let pts = (0..w * h)
            .map(|k| {
                let (u, vv) = ((k % w) as f64, (k / w) as f64);
                let z = depth[k];
                let pc = Vec3::new(
                    (u - w as f64 / 2.0) / fx * z,
                    (vv - h as f64 / 2.0) / fy * z,
                    z,
                );
                inv.transform_point(&pc).into()
            })
            .collect();
        e.depth_conf
            .push(i_s.iter().map(|i| 1.0 + (KC * (i - 0.5)).exp()).collect());
        e.points_conf.push(
            img.as_slice()
                .iter()
                .map(|p| 1.0 + (KP * (f64::from(p[0]) - 0.5)).exp())
                .collect(),
        );
        e.entropy.push(
            i_s.iter()
                .map(|i| {
                    let x = KF * i;
                    let z = x.exp() + (C_FEAT - 1) as f64;
                    (z.ln() - x * x.exp() / z) / (C_FEAT as f64).ln()
                })
                .collect(),
        );
        e.depth.push(depth);
        e.cam_from_world.push(pose);
        e.world_points.push(pts);
    }
    e
}

pub fn max_abs_diff(a: impl IntoIterator<Item = f64>, b: impl IntoIterator<Item = f64>) -> f64 {
    a.into_iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}
