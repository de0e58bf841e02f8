//! Generation speed: the default 2K scene (2048×1365, 8 views, 2 scans) and its parts.

use criterion::{Criterion, criterion_group, criterion_main};
use retrofit_synth::{SynthOptions, generate};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    // the default scene: 2048x1365, 8 views, 2 scans at 0.12°, 600 keypoints per view
    let full = SynthOptions::default();
    // one 2K view, no scans or points: rendering alone
    let one = SynthOptions {
        num_views: 2,
        num_scanners: 1,
        scan_step_deg: 10.0,
        points_per_view: 0,
        ..SynthOptions::default()
    };
    // 3072x2048, 2 views
    let big = SynthOptions {
        width: 3072,
        height: 2048,
        ..one.clone()
    };
    // scans alone: tiny images, 2 default scans (0.12° over 60°x45° each)
    let scans = SynthOptions {
        width: 16,
        height: 12,
        points_per_view: 0,
        ..SynthOptions::default()
    };
    let mut g = c.benchmark_group("synth");
    g.sample_size(10);
    for (name, opts) in [
        ("generate_2048x1365_8views_default", &full),
        ("render_2048x1365_2views", &one),
        ("render_3072x2048_2views", &big),
        ("scans_2x_default", &scans),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| black_box(generate(opts).expect("generate")))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
