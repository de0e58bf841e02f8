//! Issue 18, defect 5: a closed stdout ends quietly with exit 0, a full one is an error (exit 1),
//! and neither panics ("failed printing to stdout", exit 101 before the fix).

use std::process::Stdio;

mod common;
use common::retrofit;

fn temple() -> std::path::PathBuf {
    let p =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/templeSparseRing");
    assert!(
        p.is_dir(),
        "{} is missing: the reference data ../shared must sit next to the repository",
        p.display()
    );
    p
}

#[test]
fn a_closed_stdout_ends_quietly_with_exit_0() {
    for json in [false, true] {
        let mut cmd = retrofit();
        if json {
            cmd.arg("--json");
        }
        let mut child = cmd
            .arg("info")
            .arg(temple())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("runs");
        // close the read end before the program writes: its writes get EPIPE
        drop(child.stdout.take());
        let o = child.wait_with_output().expect("waits");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(0), "json {json}: {err}");
        assert!(!err.contains("panicked"), "json {json}: {err}");
    }
}

#[test]
fn a_full_stdout_is_an_error_with_exit_1() {
    let full = std::path::Path::new("/dev/full");
    assert!(full.exists(), "/dev/full is needed by this test");
    for json in [false, true] {
        let mut cmd = retrofit();
        if json {
            cmd.arg("--json");
        }
        let o = cmd
            .arg("info")
            .arg(temple())
            .stdout(
                std::fs::OpenOptions::new()
                    .write(true)
                    .open(full)
                    .expect("opens /dev/full"),
            )
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "json {json}: {err}");
        assert!(!err.contains("panicked"), "json {json}: {err}");
        assert!(
            err.to_lowercase().contains("stdout") || err.to_lowercase().contains("space"),
            "json {json}: {err}"
        );
    }
}
