//! A run killed with SIGKILL (or SIGTERM) while writing a large PLY leaves the old file or none,
//! never a truncated one, and no temporary file.
//!
//! The file has 3M points (57 MB, a fraction of a second to write); `RETROFIT_SLOW_TESTS=1`
//! makes it 30M points (570 MB, seconds), the size the defect was found at.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

const HELPER: &str = env!("CARGO_BIN_EXE_write-big-ply");

/// Points of the PLY that is killed mid-write.
fn num_points() -> usize {
    if std::env::var_os("RETROFIT_SLOW_TESTS").is_some_and(|v| v == "1") {
        30_000_000
    } else {
        3_000_000
    }
}

fn temp_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .expect("dir")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n != "cloud.ply")
        .collect()
}

/// Whether the writer's file in `dir` has grown past 1 MB: a named temporary file, or the
/// anonymous one (`O_TMPFILE`, seen through the child's open descriptors).
fn writing(dir: &Path, pid: u32) -> bool {
    let big = |p: &Path| {
        std::fs::metadata(p)
            .map(|m| m.len() > 1_000_000)
            .unwrap_or(false)
    };
    if temp_files(dir).iter().any(|n| big(&dir.join(n))) {
        return true;
    }
    let Ok(fds) = std::fs::read_dir(format!("/proc/{pid}/fd")) else {
        return false;
    };
    fds.filter_map(|e| e.ok())
        .any(|e| std::fs::read_link(e.path()).is_ok_and(|t| t.starts_with(dir)) && big(&e.path()))
}

/// Runs the writer and sends it `signal` ("KILL", "TERM", "INT") once it is writing.
fn kill_while_writing(dir: &Path, target: &Path, signal: &str) {
    let mut child = Command::new(HELPER)
        .arg(target)
        .arg(num_points().to_string())
        .spawn()
        .expect("spawn");
    // Wait until the temporary file exists and has grown, then kill.
    let t0 = Instant::now();
    loop {
        if writing(dir, child.id()) || t0.elapsed() > Duration::from_secs(120) {
            break;
        }
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = Command::new("kill")
        .arg(format!("-{signal}"))
        .arg(child.id().to_string())
        .status();
    let _ = child.wait();
    // whatever the signal, no temporary file is left behind
    assert!(
        temp_files(dir).is_empty(),
        "SIG{signal} left {:?}",
        temp_files(dir)
    );
}

#[test]
fn sigkill_mid_write_never_leaves_a_truncated_ply() {
    let dir = tempfile::tempdir().expect("tempdir");
    let target = dir.path().join("cloud.ply");

    // No old file: afterwards there is none (or, if the writer won the race, a complete one).
    kill_while_writing(dir.path(), &target, "KILL");
    if target.exists() {
        let c = retrofit_io::ply::read_ply(&target).expect("a complete file");
        assert_eq!(c.positions.len(), num_points());
    }

    // An old file: afterwards it is intact (or completely replaced).
    let old = retrofit_io::ply::PointCloud {
        positions: vec![[1.0, 2.0, 3.0]; 10],
        ..Default::default()
    };
    retrofit_io::ply::write_ply(&target, &old).expect("write old");
    kill_while_writing(dir.path(), &target, "KILL");
    let c = retrofit_io::ply::read_ply(&target).expect("old or new, complete");
    assert!(
        c.positions.len() == 10 || c.positions.len() == num_points(),
        "{}",
        c.positions.len()
    );
    if c.positions.len() == 10 {
        assert_eq!(c.positions, old.positions);
    }
}

/// SIGTERM (and SIGINT) mid-write leave no `.tmp` file: the temporary file is anonymous until
/// the instant before its rename.
#[test]
fn sigterm_mid_write_leaves_no_temporary_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let target = dir.path().join("cloud.ply");
    for signal in ["TERM", "INT"] {
        kill_while_writing(dir.path(), &target, signal);
        if target.exists() {
            let c = retrofit_io::ply::read_ply(&target).expect("a complete file");
            assert_eq!(c.positions.len(), num_points());
            std::fs::remove_file(&target).expect("rm");
        }
    }
}
