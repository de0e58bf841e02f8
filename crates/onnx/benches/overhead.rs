//! Time spent outside `Session::run` in `OnnxBackbone::predict`, on the tiny analytic model and
//! on a medium conv model (ten 3×3 convs, 32–64 channels, at 518×350). The medium model is
//! generated into `target/onnx-bench/medium.onnx` by `scripts/make_tiny_backbone.py --medium`
//! (needs `.venv` with `onnx` and `numpy`: `.venv/bin/pip install onnx numpy`).
//!
//! `cargo bench -p retrofit-onnx --bench overhead`

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::{BackboneInput, Map2};
use retrofit_onnx::{OnnxBackbone, OnnxOptions};
use std::path::{Path, PathBuf};
use std::time::Duration;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn medium_model() -> PathBuf {
    let out = root().join("target/onnx-bench/medium.onnx");
    if !out.is_file() {
        let py = root().join(".venv/bin/python");
        let status = std::process::Command::new(&py)
            .arg(root().join("scripts/make_tiny_backbone.py"))
            .args(["--medium", "--out"])
            .arg(&out)
            .status()
            .unwrap_or_else(|e| panic!("running {}: {e}", py.display()));
        assert!(
            status.success(),
            "generating the medium model failed (pip install onnx numpy into .venv)"
        );
    }
    out
}

fn views(count: usize, w: usize, h: usize) -> Vec<BackboneInput> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    (0..count)
        .map(|i| BackboneInput {
            index: i,
            name: format!("v{i}"),
            rgb: Map2::from_fn(w, h, |c, r| {
                let n: f32 = rng.random_range(0.0..0.1);
                [
                    (c as f32 / w as f32 + n).min(1.0),
                    r as f32 / h as f32,
                    (i as f32 + 0.5) / count as f32,
                ]
            }),
            camera: None,
            cam_from_world: None,
            depth_range: None,
            source_views: Vec::new(),
        })
        .collect()
}

fn case(c: &mut Criterion, label: &str, model: &Path, views: &[BackboneInput], opts: OnnxOptions) {
    let mut bb = OnnxBackbone::new(model, opts).unwrap_or_else(|e| panic!("{e}"));
    bb.predict(views).expect("warm-up");
    let mut runs = Vec::new();
    c.bench_function(label, |b| {
        b.iter(|| {
            let out = bb.predict(views).expect("predict");
            runs.push(bb.last_timings().clone());
            out
        })
    });
    let n = runs.len().max(1) as f64;
    let mean = |f: &dyn Fn(&retrofit_onnx::Timings) -> Duration| {
        runs.iter().map(|t| f(t).as_secs_f64()).sum::<f64>() / n
    };
    let total = mean(&|t| t.total);
    let run = mean(&|t| t.run);
    eprintln!(
        "RESULT {label}: total {:.2} ms, Session::run {:.2} ms, outside {:.1} % (pre {:.2} ms, post {:.2} ms, align {:.2} ms) over {} calls",
        total * 1e3,
        run * 1e3,
        (total - run) / total * 100.0,
        mean(&|t| t.preprocess) * 1e3,
        mean(&|t| t.postprocess) * 1e3,
        mean(&|t| t.align) * 1e3,
        runs.len()
    );
}

fn benches(c: &mut Criterion) {
    let tiny = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tiny_backbone.onnx");
    let v518 = views(4, 518, 350);
    case(
        c,
        "tiny 4 views 518x350",
        &tiny,
        &v518,
        OnnxOptions::default(),
    );
    let v1036 = views(4, 1036, 700);
    case(
        c,
        "tiny 4 views 1036x700 -> 518x350",
        &tiny,
        &v1036,
        OnnxOptions::default(),
    );
    let v12 = views(12, 518, 350);
    case(
        c,
        "tiny 12 views, windows of 6 (overlap 2)",
        &tiny,
        &v12,
        OnnxOptions {
            chunk_size: 6,
            overlap: 2,
            ..OnnxOptions::default()
        },
    );
    let medium = medium_model();
    let v2 = views(2, 518, 350);
    case(
        c,
        "medium conv 2 views 518x350",
        &medium,
        &v2,
        OnnxOptions::default(),
    );
}

criterion_group! {
    name = overhead;
    config = Criterion::default().sample_size(10).measurement_time(Duration::from_secs(8)).warm_up_time(Duration::from_secs(1));
    targets = benches
}
criterion_main!(overhead);
