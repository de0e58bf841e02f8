//! Errors of ONNX Runtime discovery and loading. No test in this binary loads a working
//! runtime, so the process-wide "already loaded" state never hides a failure.

use retrofit_onnx::runtime::{check_runtime_file, version_from_file_name};
use retrofit_onnx::{OnnxError, find_onnxruntime, init_runtime_from};
use std::path::Path;
use std::process::Command;

fn scratch(name: &str) -> std::path::PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("onnx-runtime-errors");
    std::fs::create_dir_all(&d).expect("scratch dir");
    d.join(name)
}

#[test]
fn versions_from_file_names() {
    assert_eq!(
        version_from_file_name(Path::new("/x/libonnxruntime.so.1.31.1")),
        Some((1, 31, 1))
    );
    assert_eq!(
        version_from_file_name(Path::new("libonnxruntime.1.22.0.dylib")),
        Some((1, 22, 0))
    );
    assert_eq!(version_from_file_name(Path::new("libonnxruntime.so")), None);
    assert_eq!(version_from_file_name(Path::new("libfoo.so.1.31.1")), None);
}

#[test]
fn too_old_library_is_rejected_before_loading() {
    let p = scratch("libonnxruntime.so.1.20.0");
    std::fs::write(&p, b"not a library").expect("write");
    let e = init_runtime_from(&p).expect_err("too old");
    assert!(matches!(e, OnnxError::RuntimeLoad { .. }));
    let m = e.to_string();
    assert!(
        m.contains("1.20.0 is too old") && m.contains("onnxruntime==1.31.1"),
        "{m}"
    );
    assert!(check_runtime_file(&p).is_err());
}

#[test]
fn a_file_that_is_not_a_library_is_an_error_not_a_panic() {
    let p = scratch("libonnxruntime.so.1.31.1");
    std::fs::write(&p, b"definitely not ELF").expect("write");
    let e = init_runtime_from(&p).expect_err("garbage");
    assert!(matches!(e, OnnxError::RuntimeLoad { .. }), "{e}");
    let e = init_runtime_from(&scratch("libonnxruntime.so.9.9.9-missing")).expect_err("missing");
    assert!(e.to_string().contains("no such file"), "{e}");
}

#[test]
fn not_found_message_says_how_to_install() {
    let e = OnnxError::RuntimeNotFound {
        searched: "here".into(),
    };
    let m = e.to_string();
    assert!(
        m.contains("pip install onnxruntime==1.31.1") && m.contains("ORT_DYLIB_PATH"),
        "{m}"
    );
}

const BAD_PATH: &str = "/nonexistent/libonnxruntime.so.1.31.1";

/// Runs in a child process (below) with ORT_DYLIB_PATH pointing nowhere.
#[test]
#[ignore = "run by ort_dylib_path_pointing_nowhere_is_a_clear_error in a child process"]
fn child_with_bad_ort_dylib_path() {
    if std::env::var("ORT_DYLIB_PATH").ok().as_deref() != Some(BAD_PATH) {
        return; // only meaningful when spawned by the test below
    }
    let e = find_onnxruntime().expect_err("bad ORT_DYLIB_PATH");
    let m = e.to_string();
    assert!(m.contains("ORT_DYLIB_PATH is set but is not a file"), "{m}");
}

#[test]
fn ort_dylib_path_pointing_nowhere_is_a_clear_error() {
    let exe = std::env::current_exe().expect("test binary");
    let out = Command::new(exe)
        .args([
            "--exact",
            "child_with_bad_ort_dylib_path",
            "--ignored",
            "--test-threads",
            "1",
        ])
        .env("ORT_DYLIB_PATH", BAD_PATH)
        .output()
        .expect("spawn");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("1 passed"),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
