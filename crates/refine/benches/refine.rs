//! Criterion bench of `refine_sparse` at 2048×1365 (4 sources, coarse 512×341, D = 128) for
//! 1 %, 5 % and 15 % of the pixels; 100 % is timed once in the `refine_once` bench.
use criterion::{Criterion, criterion_group, criterion_main};
use retrofit_refine::{RefineOptions, refine_sparse};
use std::hint::black_box;

mod support;

fn bench(c: &mut Criterion) {
    let s = support::setup();
    let opts = RefineOptions::default();
    let mut g = c.benchmark_group("refine_sparse 2048x1365");
    g.sample_size(10);
    for &f in &[0.01, 0.05, 0.15] {
        let sel = support::scattered(f);
        g.bench_function(format!("scattered {:.0}%", f * 100.0), |b| {
            b.iter(|| {
                refine_sparse(black_box(&support::input(&s, &sel)), &opts).map(|o| o.depth.len())
            })
        });
    }
    let sel = support::clustered(0.15);
    g.bench_function("clustered 15%", |b| {
        b.iter(|| refine_sparse(black_box(&support::input(&s, &sel)), &opts).map(|o| o.depth.len()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
