//! `OnnxOptions::provider` on the runtime the tests load (the CPU wheel `onnxruntime`, which has
//! only the CPU provider): a GPU provider falls back to the CPU with the same results, or is an
//! error when strict. Fails (never skips) without ONNX Runtime, like the other ONNX tests.

mod common;

use common::*;
use retrofit_onnx::{
    ExecutionProvider, OnnxBackbone, OnnxError, OnnxOptions, OutputResolution, provider,
};

fn opts(p: ExecutionProvider, strict: bool) -> OnnxOptions {
    OnnxOptions {
        target_width: 42,
        output_resolution: OutputResolution::Model,
        provider: p,
        provider_strict: strict,
        ..OnnxOptions::default()
    }
}

#[test]
fn the_cpu_wheel_has_the_cpu_provider_only() {
    retrofit_onnx::init_runtime().unwrap_or_else(|e| panic!("{e}"));
    assert!(provider::is_available(ExecutionProvider::Cpu).expect("cpu"));
    assert!(!provider::is_available(ExecutionProvider::Cuda).expect("cuda"));
    assert!(!provider::is_available(ExecutionProvider::TensorRt).expect("tensorrt"));
}

#[test]
fn a_missing_gpu_provider_falls_back_to_the_cpu_with_the_same_results() {
    let inputs = views(3, 42, 28, 1);
    let run = |p| {
        let mut bb = OnnxBackbone::new(model("tiny_backbone.onnx"), opts(p, false))
            .unwrap_or_else(|e| panic!("{p}: {e}"));
        bb.predict(&inputs).unwrap_or_else(|e| panic!("{p}: {e}"))
    };
    let cpu = run(ExecutionProvider::Cpu);
    for p in [ExecutionProvider::Cuda, ExecutionProvider::TensorRt] {
        let got = run(p);
        assert_eq!(got.len(), cpu.len());
        for (a, b) in got.iter().zip(&cpu) {
            assert_eq!(a.depth.as_slice(), b.depth.as_slice(), "{p}");
            assert_eq!(a.confidence.as_slice(), b.confidence.as_slice(), "{p}");
        }
    }
}

#[test]
fn a_missing_provider_is_an_error_when_strict() {
    for p in [ExecutionProvider::Cuda, ExecutionProvider::TensorRt] {
        let e = OnnxBackbone::new(model("tiny_backbone.onnx"), opts(p, true))
            .expect_err("strict without the provider");
        match &e {
            OnnxError::ProviderUnavailable { provider, reason } => {
                assert_eq!(*provider, p.ort_name());
                assert!(reason.contains("onnxruntime-gpu"), "{e}");
            }
            _ => panic!("expected ProviderUnavailable, got {e}"),
        }
    }
    // the CPU is always there
    OnnxBackbone::new(
        model("tiny_backbone.onnx"),
        opts(ExecutionProvider::Cpu, true),
    )
    .expect("strict cpu");
}
