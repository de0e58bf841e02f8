//! A run killed with SIGKILL while writing a large PLY leaves the old file or none, never a
//! truncated one.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

const HELPER: &str = env!("CARGO_BIN_EXE_write-big-ply");

fn temp_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .expect("dir")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n != "cloud.ply")
        .collect()
}

fn kill_while_writing(dir: &Path, target: &Path) {
    let mut child = Command::new(HELPER)
        .arg(target)
        .arg("30000000") // 30M points ≈ 480 MB: seconds to write on this machine
        .spawn()
        .expect("spawn");
    // Wait until the temporary file exists and has grown, then kill.
    let t0 = Instant::now();
    loop {
        let growing = temp_files(dir).iter().any(|n| {
            std::fs::metadata(dir.join(n))
                .map(|m| m.len() > 1_000_000)
                .unwrap_or(false)
        });
        if growing || t0.elapsed() > Duration::from_secs(120) {
            break;
        }
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill(); // SIGKILL on Unix
    let _ = child.wait();
}

#[test]
fn sigkill_mid_write_never_leaves_a_truncated_ply() {
    let dir = tempfile::tempdir().expect("tempdir");
    let target = dir.path().join("cloud.ply");

    // No old file: afterwards there is none (or, if the writer won the race, a complete one).
    kill_while_writing(dir.path(), &target);
    if target.exists() {
        let c = retrofit_io::ply::read_ply(&target).expect("a complete file");
        assert_eq!(c.positions.len(), 30_000_000);
    }

    // An old file: afterwards it is intact (or completely replaced).
    let old = retrofit_io::ply::PointCloud {
        positions: vec![[1.0, 2.0, 3.0]; 10],
        ..Default::default()
    };
    retrofit_io::ply::write_ply(&target, &old).expect("write old");
    kill_while_writing(dir.path(), &target);
    let c = retrofit_io::ply::read_ply(&target).expect("old or new, complete");
    assert!(
        c.positions.len() == 10 || c.positions.len() == 30_000_000,
        "{}",
        c.positions.len()
    );
    if c.positions.len() == 10 {
        assert_eq!(c.positions, old.positions);
    }
}
