//! ETH3D mode on a synthetic ~2M × 2M case and NN mode on 2M GT × 1M recon.
//!
//! Scene: a 6 × 5 × 2.8 m box room with a box object, moved by a generic rigid motion; two
//! scanners ray-cast over azimuth/inclination grids (1M rays each); recon = GT + σ≈3 mm noise
//! with a hole (a 0.6 m sphere on a wall) and uniform outliers in the room.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::nalgebra::UnitQuaternion;
use retrofit_core::{Rigid3, Vec3};
use retrofit_eval::{
    Eth3dOptions, GtScan, NnOptions, eth3d_gt_points_global, evaluate_eth3d, evaluate_nn,
};
use std::hint::black_box;

use retrofit_testkit::room;
use room::{ROOM, cast};

fn noise(rng: &mut ChaCha8Rng, sigma: f32) -> f32 {
    (rng.random_range(-0.5f32..0.5)
        + rng.random_range(-0.5f32..0.5)
        + rng.random_range(-0.5f32..0.5))
        * 2.0
        * sigma
}

/// (scans, merged GT in the global frame, recon, global_from_room)
fn scene(
    rays_per_scan: usize,
    recon_keep: f64,
    seed: u64,
) -> (Vec<GtScan>, Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let g = Rigid3::new(
        UnitQuaternion::from_scaled_axis(Vec3::new(0.3, -0.2, 0.7)),
        Vec3::new(12.3, -4.1, 1.7),
    );
    let n_inc = ((rays_per_scan as f64 / 2.0).sqrt()) as usize;
    let n_az = rays_per_scan / n_inc;
    let mut scans = Vec::new();
    for c in [Vec3::new(1.5, 1.3, 1.6), Vec3::new(4.7, 3.9, 1.4)] {
        let mut pts = Vec::with_capacity(n_az * n_inc);
        for i in 0..n_az {
            let az =
                -std::f64::consts::PI + (i as f64 + 0.5) * 2.0 * std::f64::consts::PI / n_az as f64;
            for j in 0..n_inc {
                let inc = 0.15 + (j as f64 + 0.5) * (std::f64::consts::PI - 0.3) / n_inc as f64;
                let d = Vec3::new(inc.sin() * az.cos(), inc.sin() * az.sin(), inc.cos());
                let s = d * cast(&c, &d);
                pts.push([s.x as f32, s.y as f32, s.z as f32]);
            }
        }
        let global_from_scan = g * Rigid3::new(UnitQuaternion::identity(), c);
        scans.push(GtScan {
            global_from_scan,
            points_in_scan: pts,
        });
    }
    let gt = eth3d_gt_points_global(&scans);
    let hole = g.transform_point(&Vec3::new(0.0, 2.5, 1.4));
    let mut recon = Vec::with_capacity(gt.len());
    for p in &gt {
        if rng.random_range(0.0..1.0) >= recon_keep {
            continue;
        }
        let dh = (Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64) - hole).norm();
        if dh < 0.6 {
            continue;
        }
        recon.push([
            p[0] + noise(&mut rng, 0.003),
            p[1] + noise(&mut rng, 0.003),
            p[2] + noise(&mut rng, 0.003),
        ]);
    }
    let n_out = recon.len() / 20;
    for _ in 0..n_out {
        let r = Vec3::new(
            rng.random_range(0.0..ROOM[0]),
            rng.random_range(0.0..ROOM[1]),
            rng.random_range(0.0..ROOM[2]),
        );
        let v = g.transform_point(&r);
        recon.push([v.x as f32, v.y as f32, v.z as f32]);
    }
    (scans, gt, recon)
}

fn bench(c: &mut Criterion) {
    let (scans, gt, recon) = scene(1_000_000, 1.0, 7);
    eprintln!(
        "ETH3D case: {} GT points, {} recon points",
        gt.len(),
        recon.len()
    );
    let opts = Eth3dOptions::default();
    let r = evaluate_eth3d(&recon, &scans, &opts, false).expect("eval");
    eprintln!(
        "completeness {:?}\naccuracy {:?}\nobserved {}",
        r.completeness, r.accuracy, r.num_observed_recon_points
    );
    let mut g = c.benchmark_group("eval");
    g.sample_size(10);
    g.throughput(Throughput::Elements((gt.len() + recon.len()) as u64));
    g.bench_function("eth3d_2Mx2M", |b| {
        b.iter(|| evaluate_eth3d(black_box(&recon), &scans, &opts, false))
    });

    let (_, gt2, recon2) = scene(1_000_000, 0.5, 8);
    eprintln!(
        "NN case: {} GT points, {} recon points",
        gt2.len(),
        recon2.len()
    );
    let nn = NnOptions::default();
    let r = evaluate_nn(&recon2, &gt2, &nn).expect("eval");
    eprintln!(
        "precision {:?}\nrecall {:?}\nacc mean {} comp mean {}",
        r.precision, r.recall, r.accuracy_mean, r.completeness_mean
    );
    g.throughput(Throughput::Elements((gt2.len() + recon2.len()) as u64));
    g.bench_function("nn_2Mx1M", |b| {
        b.iter(|| evaluate_nn(black_box(&recon2), &gt2, &nn))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
