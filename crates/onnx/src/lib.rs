//! retrofit-onnx: a VGGT-style ONNX backbone run through ONNX Runtime (`ort`, `load-dynamic`),
//! with chunked Sim(3) alignment of overlapping windows and the Sim(3) alignment of a
//! non-metric prediction to a calibrated frame.
//!
//! - [`runtime`]: finding and loading `libonnxruntime.so.1.31.x` ([`find_onnxruntime`],
//!   [`init_runtime`]);
//! - [`contract`]: the model's input/output contract, checked at load;
//! - [`preprocess`]: VGGT's crop-mode resize and the exact input ↔ model pixel mapping;
//! - [`decode`]: pose encoding, normalised softmax entropy of head features, and the
//!   confidence-derived uncertainty fallback;
//! - [`chunk`]: window planning and window alignment (pure, no ONNX
//!   Runtime needed);
//! - [`provider`]: the execution provider (CPU, CUDA, TensorRT) and its CPU fallback;
//! - [`backbone`]: [`OnnxBackbone`], the [`retrofit_core::Backbone`] implementation.
//!
//! This crate reads only the model file and locates the runtime library (the files listed in
//! ARCHITECTURE.md's filesystem allow-list); it does no other I/O.

pub mod backbone;
pub mod chunk;
pub mod contract;
pub mod decode;
pub mod error;
pub mod preprocess;
pub mod provider;
pub mod runtime;

pub use backbone::{
    OnnxBackbone, OnnxOptions, OutputResolution, PointSource, Timings, estimate_attention_bytes,
};
pub use chunk::{ChunkAlignOptions, WindowAlignment, WindowGeometry, align_windows, plan_windows};
pub use contract::ModelContract;
pub use error::OnnxError;
pub use preprocess::ResizePlan;
pub use provider::ExecutionProvider;
pub use runtime::{RuntimeInfo, find_onnxruntime, init_runtime, init_runtime_from};
