//! ONNX Runtime execution providers: where the model runs (CPU, CUDA, TensorRT).
//!
//! The providers are registered on the session at load time through `ort`'s execution provider
//! API, on the dynamically loaded runtime: the CPU wheel `onnxruntime` has only the CPU
//! provider, the GPU wheel `onnxruntime-gpu` adds CUDA and TensorRT (which also need the CUDA /
//! TensorRT libraries of the machine). Where the requested provider is missing or fails to
//! register, [`register`] warns and keeps the CPU, or fails when asked to be strict.

use crate::OnnxError;
use ort::ep::ExecutionProvider as _;
use ort::session::builder::SessionBuilder;

/// Where the model runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExecutionProvider {
    /// ONNX Runtime's CPU provider (default; every build has it).
    #[default]
    Cpu,
    /// NVIDIA CUDA (the `onnxruntime-gpu` wheel and a CUDA-capable GPU).
    Cuda,
    /// NVIDIA TensorRT, falling back to ONNX Runtime's CPU kernels for unsupported nodes.
    TensorRt,
}

impl ExecutionProvider {
    /// ONNX Runtime's name of the provider.
    pub fn ort_name(self) -> &'static str {
        match self {
            Self::Cpu => ort::ep::CPU::NAME,
            Self::Cuda => ort::ep::CUDA::NAME,
            Self::TensorRt => ort::ep::TensorRT::NAME,
        }
    }
}

impl std::fmt::Display for ExecutionProvider {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Cpu => "cpu",
            Self::Cuda => "cuda",
            Self::TensorRt => "tensorrt",
        })
    }
}

/// Whether the loaded runtime was built with `provider` (it may still fail to register, e.g.
/// without a GPU).
pub fn is_available(provider: ExecutionProvider) -> Result<bool, OnnxError> {
    let r = match provider {
        ExecutionProvider::Cpu => return Ok(true),
        ExecutionProvider::Cuda => ort::ep::CUDA::is_available(),
        ExecutionProvider::TensorRt => ort::ep::TensorRT::is_available(),
    };
    r.map_err(|e| OnnxError::ort("listing the execution providers", e))
}

/// Registers `provider` on `builder`, returning the provider the session will use. Where the
/// loaded runtime lacks it or its registration fails, the CPU is used with a warning, or, with
/// `strict`, [`OnnxError::ProviderUnavailable`] is returned.
pub fn register(
    builder: &mut SessionBuilder,
    provider: ExecutionProvider,
    strict: bool,
) -> Result<ExecutionProvider, OnnxError> {
    let reason = match is_available(provider)? {
        true => {
            let r = match provider {
                ExecutionProvider::Cpu => return Ok(ExecutionProvider::Cpu),
                ExecutionProvider::Cuda => ort::ep::CUDA::default().register(builder),
                ExecutionProvider::TensorRt => ort::ep::TensorRT::default().register(builder),
            };
            match r {
                Ok(()) => return Ok(provider),
                Err(e) => format!("registering it failed: {e}"),
            }
        }
        false => "the loaded ONNX Runtime was built without it (the CPU wheel `onnxruntime`; \
                  the GPU wheel is `onnxruntime-gpu`)"
            .to_string(),
    };
    if strict {
        return Err(OnnxError::ProviderUnavailable {
            provider: provider.ort_name(),
            reason,
        });
    }
    tracing::warn!(
        "execution provider {} is not available ({reason}); running on the CPU",
        provider.ort_name()
    );
    Ok(ExecutionProvider::Cpu)
}
