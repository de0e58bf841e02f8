//! Shared setup of the refine benches: the 2048×1365 synthetic scene of the backbone benches,
//! its coarse 512×341 sweep (D = 128), and selections of a given fraction of the pixels.
#![allow(dead_code)]
pub use retrofit_testkit::bench_views as scene_views;

use retrofit_backbone::{PlaneSweepOptions, sweep_view};
use retrofit_core::{BackboneInput, BackboneView, Camera, Map2, Rigid3};
use retrofit_refine::{RefineInput, RefineView};
use retrofit_stereo::rgb_f32_to_gray;

pub const W: u32 = 2048;
pub const H: u32 = 1365;
pub const LW: u32 = 512;
pub const LH: u32 = 341;
pub const D: usize = 128;

pub struct Setup {
    pub full: Vec<BackboneInput>,
    pub grays: Vec<Map2<f32>>,
    pub cams: Vec<Camera>,
    pub poses: Vec<Rigid3>,
    pub coarse: BackboneView,
    pub coarse_seconds: f64,
}

pub fn setup() -> Setup {
    let full = scene_views::inputs(W, H);
    let low = scene_views::inputs(LW, LH);
    let t0 = std::time::Instant::now();
    let coarse = sweep_view(
        0,
        &low,
        &PlaneSweepOptions {
            num_depths: D,
            ..Default::default()
        },
    )
    .expect("coarse sweep");
    let coarse_seconds = t0.elapsed().as_secs_f64();
    let grays = full.iter().map(|v| rgb_f32_to_gray(&v.rgb)).collect();
    let cams = full
        .iter()
        .map(|v| v.camera.clone().expect("camera"))
        .collect();
    let poses = full
        .iter()
        .map(|v| v.cam_from_world.expect("pose"))
        .collect();
    Setup {
        full,
        grays,
        cams,
        poses,
        coarse,
        coarse_seconds,
    }
}

fn hash(a: u64, b: u64) -> f64 {
    let mut h = a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= h >> 31;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 29;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Scattered: each pixel independently with probability `frac` (the worst case for tiling).
pub fn scattered(frac: f64) -> Vec<(u32, u32)> {
    (0..H)
        .flat_map(|r| (0..W).map(move |c| (c, r)))
        .filter(|&(c, r)| frac >= 1.0 || hash(u64::from(c), u64::from(r)) < frac)
        .collect()
}

/// Clustered: whole low-res cells (4×4 full-res pixels) with probability `frac`, as an
/// uncertainty selector tends to pick them.
pub fn clustered(frac: f64) -> Vec<(u32, u32)> {
    let (sx, sy) = (f64::from(LW) / f64::from(W), f64::from(LH) / f64::from(H));
    (0..H)
        .flat_map(|r| (0..W).map(move |c| (c, r)))
        .filter(|&(c, r)| {
            let (x, y) = (
                ((f64::from(c) + 0.5) * sx) as u64,
                ((f64::from(r) + 0.5) * sy) as u64,
            );
            frac >= 1.0 || hash(x + 7, y + 13) < frac
        })
        .collect()
}

pub fn input<'a>(s: &'a Setup, selected: &'a [(u32, u32)]) -> RefineInput<'a> {
    RefineInput {
        reference: RefineView {
            gray: &s.grays[0],
            camera: &s.cams[0],
            cam_from_world: &s.poses[0],
        },
        sources: (1..5)
            .map(|i| RefineView {
                gray: &s.grays[i],
                camera: &s.cams[i],
                cam_from_world: &s.poses[i],
            })
            .collect(),
        coarse: &s.coarse,
        depth_range: (scene_views::NEAR, scene_views::FAR),
        num_coarse_planes: D,
        selected,
    }
}
