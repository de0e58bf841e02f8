//! Criterion bench of the low-resolution plane sweep (one reference view, 4 sources).
use criterion::{Criterion, criterion_group, criterion_main};
use retrofit_backbone::{PlaneSweepOptions, sweep_view};
use std::hint::black_box;

use retrofit_testkit::bench_views as support;

fn bench(c: &mut Criterion) {
    let views = support::inputs(512, 341);
    let opts = PlaneSweepOptions::default(); // D = 128, 7×7, best 2 of 4
    let mut g = c.benchmark_group("plane_sweep");
    g.sample_size(10);
    g.bench_function("sweep_view 512x341 D=128 4 sources", |b| {
        b.iter(|| sweep_view(0, black_box(&views), &opts).map(|v| v.depth.len()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
