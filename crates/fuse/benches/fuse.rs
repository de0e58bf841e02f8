//! Fusion throughput on synthetic depth maps of a random scene of planes.
//!
//! `cargo bench -p retrofit-fuse --bench fuse` runs 11 views at 768×512 and at the full ETH3D
//! resolution 3072×2048 (≈ 69 M pixels). The depth maps are exact ray casts of a random scene
//! (a back wall, a floor and random rectangles in between) with ±0.3 % multiplicative noise and
//! 1 % gross outliers, so the consistency check does real work. Set `FUSE_BENCH_SMALL_ONLY=1`
//! to skip the large case.
#![allow(clippy::unwrap_used)]

use retrofit_testkit::quads as common;

use common::{Quad, Scene, View, arc_views, views_as_fuse};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use retrofit_core::{Camera, Vec3};
use retrofit_fuse::{FuseOptions, fuse, voxel_downsample};
use std::time::{Duration, Instant};

fn random_scene(seed: u64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut quads = vec![
        // back wall and floor (world y is down)
        Quad::new(
            Vec3::new(0.0, 0.0, 4.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            12.0,
            8.0,
            [180, 170, 160],
        ),
        Quad::new(
            Vec3::new(0.0, 1.5, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
            12.0,
            12.0,
            [90, 90, 80],
        ),
    ];
    for _ in 0..12 {
        let c = Vec3::new(
            rng.random_range(-2.5..2.5),
            rng.random_range(-1.0..1.2),
            rng.random_range(-1.5..3.0),
        );
        let u = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-0.3..0.3),
            rng.random_range(-1.0..1.0),
        );
        let v = Vec3::new(
            rng.random_range(-0.3..0.3),
            1.0,
            rng.random_range(-0.5..0.5),
        );
        quads.push(Quad::new(
            c,
            u,
            v,
            rng.random_range(0.2..1.0),
            rng.random_range(0.2..0.8),
            [
                rng.random_range(0..=255u8),
                rng.random_range(0..=255u8),
                rng.random_range(0..=255u8),
            ],
        ));
    }
    Scene { quads }
}

fn make_views(w: u32, h: u32) -> Vec<View> {
    let scene = random_scene(42);
    let s = f64::from(w) / 3072.0;
    // ETH3D-like intrinsics at this resolution
    let cam = Camera::pinhole(1, w, h, 2759.48 * s, 2764.16 * s, 1520.69 * s, 1006.81 * s);
    let mut views = arc_views(
        &scene,
        11,
        &cam,
        7.0,
        1.0,
        0.3,
        Vec3::new(0.0, 0.0, 1.0),
        f32::NAN,
    );
    for (k, v) in views.iter_mut().enumerate() {
        let width = v.depth.width();
        v.depth
            .as_mut_slice()
            .par_chunks_mut(width)
            .enumerate()
            .for_each(|(r, row)| {
                let mut rng = ChaCha8Rng::seed_from_u64(((k as u64) << 32) | r as u64);
                for d in row {
                    if rng.random_range(0.0..1.0) < 0.01 {
                        *d = rng.random_range(1.0f32..15.0);
                    } else {
                        *d *= 1.0 + rng.random_range(-0.003f32..0.003);
                    }
                }
            });
    }
    views
}

fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

struct Case {
    views: Vec<View>,
}

impl Case {
    fn new(w: u32, h: u32) -> Self {
        let t = Instant::now();
        let views = make_views(w, h);
        eprintln!("setup {w}x{h} x{}: {:.1?}", views.len(), t.elapsed());
        Self { views }
    }

    fn fuse_views(&self) -> Vec<retrofit_fuse::FuseView<'_>> {
        let mut fv = views_as_fuse(&self.views);
        if std::env::var_os("FUSE_BENCH_NO_COLOR").is_some() {
            fv.iter_mut().for_each(|v| v.colors = None);
        }
        fv
    }

    /// One fusion with its statistics and memory, to stderr.
    fn report(&self, opts: &FuseOptions, label: &str) -> retrofit_fuse::FusedCloud {
        let fv = self.fuse_views();
        let pixels: usize = fv.iter().map(|v| v.depth.len()).sum();
        let rss_before = peak_rss_mib();
        let t = Instant::now();
        let cloud = fuse(&fv, opts).unwrap();
        let el = t.elapsed();
        let rss_after = peak_rss_mib();
        let (w, h) = (fv[0].depth.width(), fv[0].depth.height());
        eprintln!(
            "{label} {w}x{h} x{}: {pixels} px in {el:.2?} ({:.1} Mpx/s), {} points, seeds tested {}, \
             peak RSS {:?} MiB before / {:?} MiB after, {} rayon threads",
            fv.len(),
            pixels as f64 / el.as_secs_f64() / 1e6,
            cloud.len(),
            cloud
                .stats
                .views
                .iter()
                .map(|s| s.seeds_tested)
                .sum::<usize>(),
            rss_before.map(|x| x.round()),
            rss_after.map(|x| x.round()),
            rayon::current_num_threads()
        );
        cloud
    }
}

fn benches(c: &mut Criterion) {
    // criterion: 11 views at 768×512
    let small = Case::new(768, 512);
    let cloud = small.report(&FuseOptions::default(), "fuse");
    let fv = small.fuse_views();
    let mut g = c.benchmark_group("fuse_11x768x512");
    g.sample_size(10).measurement_time(Duration::from_secs(15));
    g.bench_function("fuse_default", |b| {
        b.iter(|| fuse(&fv, &FuseOptions::default()).unwrap())
    });
    let stride2 = FuseOptions {
        pixel_stride: 2,
        ..FuseOptions::default()
    };
    g.bench_function("fuse_stride2", |b| b.iter(|| fuse(&fv, &stride2).unwrap()));
    g.bench_function("voxel_downsample_1cm", |b| {
        b.iter(|| voxel_downsample(&cloud, 0.01))
    });
    g.finish();
    drop(fv);
    drop(small);

    // full ETH3D resolution: one fusion takes tens of seconds, too long for criterion's ten
    // samples, so it is timed directly (two runs with the defaults, one with stride 2)
    if std::env::var_os("FUSE_BENCH_SMALL_ONLY").is_none() {
        let large = Case::new(3072, 2048);
        let cloud = large.report(&FuseOptions::default(), "fuse");
        let t = Instant::now();
        let down = voxel_downsample(&cloud, 0.01);
        eprintln!(
            "voxel_downsample 1 cm: {} -> {} points in {:.2?}",
            cloud.len(),
            down.len(),
            t.elapsed()
        );
        drop((cloud, down));
        large.report(&FuseOptions::default(), "fuse (repeat)");
        large.report(
            &FuseOptions {
                pixel_stride: 2,
                ..FuseOptions::default()
            },
            "fuse stride 2",
        );
    }
}

criterion_group!(fuse_benches, benches);
criterion_main!(fuse_benches);
