//! Finding and loading the ONNX Runtime shared library (ort's `load-dynamic`).
//!
//! ONNX Runtime is not a Rust dependency: it is the `libonnxruntime.so.1.31.1` shipped in the PyPI
//! wheel `onnxruntime==1.31.1`. [`find_onnxruntime`] looks for it, in this order:
//!
//! 1. `ORT_DYLIB_PATH` (a file; it must exist);
//! 2. a repo-local venv, `.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so*`,
//!    in the current directory and each of its ancestors, then in the workspace root known at
//!    compile time (`CARGO_MANIFEST_DIR/../..`);
//! 3. the site-packages of `python3` (`import onnxruntime`).
//!
//! [`init_runtime`] loads it once per process (ort can load only one library per process).

use crate::OnnxError;
use ort::environment::Environment;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

/// The oldest ONNX Runtime this crate accepts (ort rc.15 uses API 31).
pub const MIN_ORT_VERSION: (u32, u32) = (1, 31);
/// The version the README installs.
pub const RECOMMENDED_ORT_VERSION: &str = "1.31.1";

/// The loaded runtime.
#[derive(Debug)]
pub struct RuntimeInfo {
    /// The library that was loaded.
    pub path: PathBuf,
    /// The version parsed from the file name (`libonnxruntime.so.X.Y.Z`), if it has one.
    pub version: Option<(u32, u32, u32)>,
    /// ONNX Runtime's build-info string.
    pub build_info: String,
    pub(crate) env: Environment,
}

static RUNTIME: OnceLock<RuntimeInfo> = OnceLock::new();
static INIT_LOCK: Mutex<()> = Mutex::new(());

/// The `X.Y.Z` of a file named like `libonnxruntime.so.X.Y.Z` (or `libonnxruntime.X.Y.Z.dylib`).
pub fn version_from_file_name(path: &Path) -> Option<(u32, u32, u32)> {
    let name = path.file_name()?.to_str()?;
    let rest = name.strip_prefix("libonnxruntime")?;
    let digits: Vec<u32> = rest
        .split('.')
        .filter(|s| !s.is_empty())
        .filter_map(|s| s.parse::<u32>().ok())
        .collect();
    match digits.as_slice() {
        [a, b, c, ..] => Some((*a, *b, *c)),
        [a, b] => Some((*a, *b, 0)),
        _ => None,
    }
}

/// `.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so*` under `root`, the
/// highest version first.
fn venv_candidates(root: &Path) -> Vec<PathBuf> {
    let lib = root.join(".venv").join("lib");
    let Ok(entries) = std::fs::read_dir(&lib) else {
        return Vec::new();
    };
    let mut found = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name();
        if !name.to_string_lossy().starts_with("python3") {
            continue;
        }
        let capi = e
            .path()
            .join("site-packages")
            .join("onnxruntime")
            .join("capi");
        found.extend(libs_in(&capi));
    }
    found
}

/// `libonnxruntime.so*` files in `dir`, the highest version first.
fn libs_in(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut libs: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                n.starts_with("libonnxruntime.so")
                    || n.starts_with("libonnxruntime.") && n.ends_with(".dylib")
            })
        })
        .filter(|p| p.is_file())
        .collect();
    libs.sort_by(|a, b| {
        version_from_file_name(b)
            .cmp(&version_from_file_name(a))
            .then(a.cmp(b))
    });
    libs
}

/// Locate `libonnxruntime` (see the module docs for the search order). The error says how to
/// install it.
pub fn find_onnxruntime() -> Result<PathBuf, OnnxError> {
    let mut searched = Vec::new();
    match std::env::var_os("ORT_DYLIB_PATH") {
        Some(p) if !p.is_empty() => {
            let p = PathBuf::from(p);
            if p.is_file() {
                return Ok(p);
            }
            return Err(OnnxError::RuntimeLoad {
                path: p.display().to_string(),
                reason: "ORT_DYLIB_PATH is set but is not a file; unset it or point it to \
                         .venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.1.31.1"
                    .into(),
            });
        }
        _ => searched.push("ORT_DYLIB_PATH (unset)".to_string()),
    }
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        roots.extend(cwd.ancestors().map(Path::to_path_buf));
    }
    let ws = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    roots.push(ws.canonicalize().unwrap_or(ws));
    for root in &roots {
        if let Some(p) = venv_candidates(root).into_iter().next() {
            return Ok(p);
        }
    }
    searched.push(".venv/lib/python3*/site-packages/onnxruntime/capi in the current directory, its ancestors and the workspace root".into());
    let py = std::process::Command::new("python3")
        .args([
            "-c",
            "import onnxruntime, os; print(os.path.dirname(onnxruntime.__file__))",
        ])
        .output();
    match py {
        Ok(out) if out.status.success() => {
            let dir = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()).join("capi");
            if let Some(p) = libs_in(&dir).into_iter().next() {
                return Ok(p);
            }
            searched.push(format!(
                "python3's onnxruntime ({} has no libonnxruntime.so*)",
                dir.display()
            ));
        }
        _ => searched.push("python3's site-packages (no onnxruntime module)".into()),
    }
    Err(OnnxError::RuntimeNotFound {
        searched: searched.join("; "),
    })
}

/// Check a candidate library before loading it: it must exist, and if its file name carries a
/// version, that version must be at least 1.31.
pub fn check_runtime_file(path: &Path) -> Result<Option<(u32, u32, u32)>, OnnxError> {
    if !path.is_file() {
        return Err(OnnxError::RuntimeLoad {
            path: path.display().to_string(),
            reason: "no such file".into(),
        });
    }
    let version = version_from_file_name(path);
    if let Some((a, b, c)) = version
        && (a, b) < MIN_ORT_VERSION
    {
        return Err(OnnxError::RuntimeLoad {
            path: path.display().to_string(),
            reason: format!(
                "ONNX Runtime {a}.{b}.{c} is too old: retrofit needs >= {}.{} (install onnxruntime=={RECOMMENDED_ORT_VERSION})",
                MIN_ORT_VERSION.0, MIN_ORT_VERSION.1
            ),
        });
    }
    Ok(version)
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<String>()
        .cloned()
        .or_else(|| p.downcast_ref::<&str>().map(|s| (*s).to_string()))
        .unwrap_or_else(|| "unknown panic".into())
}

/// Find ([`find_onnxruntime`]) and load ONNX Runtime, once per process.
pub fn init_runtime() -> Result<&'static RuntimeInfo, OnnxError> {
    if let Some(rt) = RUNTIME.get() {
        return Ok(rt);
    }
    let path = find_onnxruntime()?;
    init_runtime_from(&path)
}

/// Load ONNX Runtime from `path`, once per process. A later call with another path returns the
/// runtime already loaded (with a warning): a process can hold only one. Failures are not
/// cached, so a later call may try another library.
pub fn init_runtime_from(path: &Path) -> Result<&'static RuntimeInfo, OnnxError> {
    let _guard = INIT_LOCK
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some(rt) = RUNTIME.get() {
        if rt.path != path {
            tracing::warn!(
                "ONNX Runtime is already loaded from {}; ignoring {}",
                rt.path.display(),
                path.display()
            );
        }
        return Ok(rt);
    }
    let version = check_runtime_file(path)?;
    let load_err = |reason: String| OnnxError::RuntimeLoad {
        path: path.display().to_string(),
        reason,
    };
    let loaded = catch_unwind(AssertUnwindSafe(
        || -> Result<(Environment, String), OnnxError> {
            let builder = ort::init_from(path).map_err(|e| load_err(e.to_string()))?;
            let env = builder
                .with_name("retrofit")
                .with_telemetry(false)
                .build()
                .map_err(|e| load_err(format!("creating the environment failed: {e}")))?;
            let info = ort::info().to_string();
            Ok((env, info))
        },
    ))
    .map_err(|p| {
        load_err(format!(
            "ONNX Runtime panicked while loading: {}",
            panic_message(p.as_ref())
        ))
    })??;
    let (env, build_info) = loaded;
    tracing::info!("loaded ONNX Runtime from {} ({build_info})", path.display());
    let info = RuntimeInfo {
        path: path.to_path_buf(),
        version,
        build_info,
        env,
    };
    Ok(RUNTIME.get_or_init(|| info))
}
