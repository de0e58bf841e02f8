//! Umeyama throughput on 10M correspondences (f32 input, with scale, no weights / weights).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_align::umeyama;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let n = 10_000_000;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let src: Vec<[f32; 3]> = (0..n)
        .map(|_| {
            [
                rng.random_range(-5.0f32..5.0),
                rng.random_range(-5.0f32..5.0),
                rng.random_range(0.0f32..3.0),
            ]
        })
        .collect();
    // dst = 1.7 * Rz(0.3) * src + t, plus small noise
    let (s, ct, st) = (1.7f32, 0.3f32.cos(), 0.3f32.sin());
    let dst: Vec<[f32; 3]> = src
        .iter()
        .map(|p| {
            [
                s * (ct * p[0] - st * p[1]) + 1.0 + rng.random_range(-1e-3f32..1e-3),
                s * (st * p[0] + ct * p[1]) - 2.0,
                s * p[2] + 0.5,
            ]
        })
        .collect();
    let w: Vec<f64> = (0..n).map(|i| 0.5 + (i % 7) as f64 * 0.1).collect();
    let mut g = c.benchmark_group("umeyama");
    g.sample_size(10);
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function("10M_f32_sim3", |b| {
        b.iter(|| umeyama(black_box(&src), black_box(&dst), None, true))
    });
    g.bench_function("10M_f32_sim3_weighted", |b| {
        b.iter(|| umeyama(black_box(&src), black_box(&dst), Some(&w), true))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
