//! Speed of the selection stage at the project's working sizes: features and scores at the
//! backbone resolution (512×341), selection at full resolution (3072×2048), the gate per pixel.

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::{BackboneView, Camera, Map2, Rigid3, UncertaintySource};
use retrofit_select::*;
use std::hint::black_box;

const LOW: (usize, usize) = (512, 341);
const FULL: (usize, usize) = (3072, 2048);

fn lowres_view(r: &mut ChaCha8Rng) -> (BackboneView, Map2<f32>) {
    let (w, h) = LOW;
    let mut rnd = |a: f32, b: f32| Map2::from_fn(w, h, |_, _| r.random_range(a..b));
    let depth = rnd(2.0, 20.0);
    let entropy = rnd(0.0, 1.0);
    let extras = vec![
        ("mixture_entropy".to_string(), rnd(0.0, 1.0)),
        ("peak_ratio".to_string(), rnd(1.0, 5.0)),
        ("best_cost".to_string(), rnd(0.0, 2.0)),
    ];
    let gray = rnd(0.0, 1.0);
    let view = BackboneView {
        index: 0,
        points: Map2::filled(w, h, [0.0; 3]),
        confidence: entropy.map(|e| 1.0 - e),
        entropy,
        uncertainty_source: UncertaintySource::LogitEntropy { channels: 96 },
        camera: Camera::pinhole(1, w as u32, h as u32, 460.0, 460.0, 256.0, 170.5),
        cam_from_world: Rigid3::identity(),
        extras,
        depth,
    };
    (view, gray)
}

fn bench(c: &mut Criterion) {
    let mut r = ChaCha8Rng::seed_from_u64(1);
    let (view, gray) = lowres_view(&mut r);
    let (view2, _) = lowres_view(&mut r);
    let mut g = c.benchmark_group("select");
    g.sample_size(20);
    g.bench_function("compute_features 512x341", |b| {
        b.iter(|| black_box(compute_features(&view, &gray, None)))
    });
    g.bench_function("cross_view_consistency 512x341, 4 neighbours", |b| {
        let nbs = [&view2, &view2, &view2, &view2];
        b.iter(|| black_box(cross_view_consistency(&view, &nbs)))
    });
    let f = compute_features(&view, &gray, None);
    for kind in [
        SelectorKind::Entropy,
        SelectorKind::Edge,
        SelectorKind::Learned,
    ] {
        let s = Selector::new(SelectOptions {
            kind,
            ..Default::default()
        })
        .expect("selector");
        g.bench_function(format!("score {kind} 512x341"), |b| {
            b.iter(|| black_box(s.score(&f)))
        });
    }
    let s = Selector::new(SelectOptions::default()).expect("selector");
    let score = s.score(&f);
    g.bench_function("select top-15% 3072x2048 (incl. upsampling)", |b| {
        b.iter(|| black_box(s.select_upsampled(&score, FULL.0, FULL.1)))
    });
    let sa = Selector::new(SelectOptions {
        fraction: None,
        alpha: Some(0.3),
        ..Default::default()
    })
    .expect("selector");
    g.bench_function("select alpha 3072x2048 (incl. upsampling)", |b| {
        b.iter(|| black_box(sa.select_upsampled(&score, FULL.0, FULL.1)))
    });
    let gate = Gate::default_weights();
    let n = 1_000_000;
    let px: Vec<[f32; 4]> = (0..n)
        .map(|_| {
            [
                r.random_range(2.0f32..20.0),
                r.random_range(2.0f32..20.0),
                r.random_range(0.0f32..1.0),
                r.random_range(0.0f32..1.0),
            ]
        })
        .collect();
    g.bench_function("gate fuse 1M pixels (8 hidden)", |b| {
        b.iter(|| {
            let s: f32 = px
                .iter()
                .map(|p| gate.fuse(FusionMode::Gated, GatePixel::new(p[0], p[1], p[2], p[3])))
                .sum();
            black_box(s)
        })
    });
    let samples: Vec<GateSample> = px[..20_000]
        .iter()
        .map(|p| GateSample {
            coarse: p[0],
            refined: p[1],
            h_coarse: p[2],
            h_refined: p[3],
            gt: p[0],
        })
        .collect();
    g.bench_function("fit_gate 20k samples x 10 epochs", |b| {
        let o = TrainOptions {
            epochs: 10,
            ..Default::default()
        };
        b.iter(|| black_box(fit_gate(&samples, &o).expect("fit")))
    });
    let sel_samples: Vec<SelectorSample> = (0..LOW.0 * LOW.1)
        .map(|i| SelectorSample {
            features: f.at_index(i),
            coarse_rel_error: if r.random_range(0.0f32..1.0) < f.at_index(i)[0] * 0.3 {
                0.02
            } else {
                0.001
            },
        })
        .collect();
    g.bench_function("fit_selector 174k samples", |b| {
        b.iter(|| black_box(fit_selector(&sel_samples, &TrainOptions::default()).expect("fit")))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
