//! Our exact k-d tree against kiddo 6 (`ImmutableKdTree<f32, 3>`), on the evaluation's cases:
//! a tree over the GT and one nearest-neighbour query per reconstruction point, in the
//! spatially sorted order that `eval` queries in. Scene: the evaluation room of
//! `retrofit-testkit` (a generic rigid motion, σ ≈ 3 mm noise, a 0.6 m hole, 5 % outliers).
//! kiddo gets the generic rotation that `../shared/docs/crates.md` recommends (points on
//! axis-aligned planes slow it 4–5×); rotating is counted in its times.
//!
//! ```text
//! cargo bench --manifest-path benchmarks/kiddo/Cargo.toml                         # 2M GT × 1M recon
//! RETROFIT_KIDDO_LARGE=1 cargo bench --manifest-path benchmarks/kiddo/Cargo.toml  # and 10M × 5M
//! ```
//!
//! Before timing, both trees answer the first 20 000 queries and must agree on the distance
//! (to 20 µm, kiddo's f32 rounding of rotated coordinates): a benchmark of a wrong answer would
//! mean nothing.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use retrofit_align::kdtree::{KdTree, spatial_sort};
use retrofit_testkit::room::{gt_global, recon};
use std::hint::black_box;

/// A generic rotation (axis (0.36, 0.48, 0.8), 0.7 rad) as a row-major matrix.
fn generic_rotation() -> [[f32; 3]; 3] {
    let (a, t) = ([0.36f64, 0.48, 0.8], 0.7f64);
    let (c, s) = (t.cos(), t.sin());
    let m = |i: usize, j: usize| {
        let k = [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]];
        let id = if i == j { 1.0 } else { 0.0 };
        (c * id + s * k[i][j] + (1.0 - c) * a[i] * a[j]) as f32
    };
    std::array::from_fn(|i| std::array::from_fn(|j| m(i, j)))
}

fn rotate(r: &[[f32; 3]; 3], p: &[f32; 3]) -> [f32; 3] {
    std::array::from_fn(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2])
}

type Kiddo = ImmutableKdTree<f32, 3>;

fn kiddo_build(gt: &[[f32; 3]], r: &[[f32; 3]; 3]) -> Kiddo {
    let rotated: Vec<[f32; 3]> = gt.par_iter().map(|p| rotate(r, p)).collect();
    ImmutableKdTree::new_from_slice(&rotated).expect("kiddo builds")
}

fn kiddo_query(tree: &Kiddo, queries: &[[f32; 3]], r: &[[f32; 3]; 3]) -> f64 {
    queries
        .par_iter()
        .map(|q| f64::from(tree.query(&rotate(r, q)).nearest_one::<SquaredEuclidean<f32>>().execute().distance))
        .sum()
}

fn ours_query(tree: &KdTree, queries: &[[f32; 3]]) -> f64 {
    queries
        .par_iter()
        .map(|q| tree.nearest(q, f64::INFINITY).map_or(0.0, |h| h.d2))
        .sum()
}

fn case(c: &mut Criterion, num_gt: usize, num_recon: usize, samples: usize) {
    let gt = gt_global(num_gt);
    let mut queries = recon(num_recon, 5);
    spatial_sort(&mut queries).expect("finite queries");
    let r = generic_rotation();
    let ours = KdTree::new(&gt).expect("finite GT");
    let theirs = kiddo_build(&gt, &r);
    for q in queries.iter().take(20_000) {
        let a = ours.nearest(q, f64::INFINITY).expect("a hit").d2;
        let b = f64::from(theirs.query(&rotate(&r, q)).nearest_one::<SquaredEuclidean<f32>>().execute().distance);
        // kiddo works in f32 on rotated coordinates (up to ~20 m here, so ~2 µm of rounding
        // each): the distances agree to 20 µm
        assert!((a.sqrt() - b.sqrt()).abs() <= 2e-5, "query {q:?}: ours {a}, kiddo {b}");
    }
    let label = format!("{}Mx{}M", num_gt / 1_000_000, num_recon / 1_000_000);

    let mut g = c.benchmark_group(format!("build {label}"));
    g.sample_size(samples).throughput(Throughput::Elements(num_gt as u64));
    g.bench_function(BenchmarkId::new("ours", &label), |b| {
        b.iter(|| KdTree::new(black_box(&gt)).expect("finite"))
    });
    g.bench_function(BenchmarkId::new("kiddo", &label), |b| {
        b.iter(|| kiddo_build(black_box(&gt), &r))
    });
    g.finish();

    let mut g = c.benchmark_group(format!("query {label}"));
    g.sample_size(samples).throughput(Throughput::Elements(num_recon as u64));
    g.bench_function(BenchmarkId::new("ours", &label), |b| {
        b.iter(|| ours_query(&ours, black_box(&queries)))
    });
    g.bench_function(BenchmarkId::new("kiddo", &label), |b| {
        b.iter(|| kiddo_query(&theirs, black_box(&queries), &r))
    });
    g.finish();
}

fn bench(c: &mut Criterion) {
    case(c, 2_000_000, 1_000_000, 10);
    if std::env::var_os("RETROFIT_KIDDO_LARGE").is_some() {
        case(c, 10_000_000, 5_000_000, 10);
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
