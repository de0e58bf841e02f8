//! Generation speed: the default 2K scene (2048×1365, 8 views, 2 scans) and its parts.

use criterion::{Criterion, criterion_group, criterion_main};
use retrofit_synth::{SynthOptions, generate};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("synth");
    g.sample_size(10);
    // the default scene: 2048x1365, 8 views, 2 scans at 0.12°, 600 keypoints per view
    let full = SynthOptions::default();
    g.bench_function("generate_2048x1365_8views_default", |b| {
        b.iter(|| black_box(generate(&full).expect("generate")))
    });
    // one 2K view, no scans or points: rendering alone
    let one = SynthOptions {
        num_views: 2,
        num_scanners: 1,
        scan_step_deg: 10.0,
        points_per_view: 0,
        ..SynthOptions::default()
    };
    g.bench_function("render_2048x1365_2views", |b| {
        b.iter(|| black_box(generate(&one).expect("generate")))
    });
    // 3072x2048, 2 views
    let big = SynthOptions {
        width: 3072,
        height: 2048,
        ..one.clone()
    };
    g.bench_function("render_3072x2048_2views", |b| {
        b.iter(|| black_box(generate(&big).expect("generate")))
    });
    // scans alone: tiny images, 2 default scans (0.12° over 60°x45° each)
    let scans = SynthOptions {
        width: 16,
        height: 12,
        points_per_view: 0,
        ..SynthOptions::default()
    };
    g.bench_function("scans_2x_default", |b| {
        b.iter(|| black_box(generate(&scans).expect("generate")))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
