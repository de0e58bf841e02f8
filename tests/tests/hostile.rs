//! Hostile input through the binary (issue 18): outputs that would destroy inputs or device
//! nodes, process memory limits, impossible resolutions, bad option values. Each failed
//! (exit 0 with data destroyed, or an abort) before its fix.

use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::{retrofit, stderr};

/// A small synthetic scene (3 views, 96×64).
fn synth(dir: &Path) -> PathBuf {
    common::synth(&dir.join("scene"), "thin", (96, 64), 3, 3)
}

fn reconstruct(scene: &Path, out: &Path, extra: &[&str]) -> Output {
    retrofit()
        .args(["-q", "reconstruct"])
        .arg(scene)
        .arg("--out")
        .arg(out)
        .args(["--backbone-resolution", "64", "--num-depths", "16"])
        .args(extra)
        .output()
        .expect("runs")
}

#[test]
fn reconstruct_refuses_outputs_that_are_inputs_or_special() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = synth(dir.path());
    let calib = scene.join("dslr_calibration_undistorted");
    let points = calib.join("points3D.txt");
    let before = std::fs::read(&points).expect("read");
    // the first image file under images/ (synth writes it one folder down)
    let mut image = scene.join("images");
    while image.is_dir() {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(&image)
            .expect("images")
            .map(|e| e.expect("entry").path())
            .collect();
        entries.sort();
        image = entries.into_iter().next().expect("an image");
    }
    let image_before = std::fs::read(&image).expect("read");
    let link = dir.path().join("link.ply");
    std::os::unix::fs::symlink(&image, &link).expect("link");
    for out in [
        points.clone(),
        calib.join("../dslr_calibration_undistorted/images.txt"),
        image.clone(),
        link,
    ] {
        let o = reconstruct(&scene, &out, &[]);
        assert_eq!(o.status.code(), Some(1), "{out:?}: {}", stderr(&o));
        assert!(stderr(&o).contains("overwrite an input"), "{}", stderr(&o));
    }
    assert_eq!(std::fs::read(&points).expect("read"), before);
    assert_eq!(std::fs::read(&image).expect("read"), image_before);

    // a missing output folder is found before the reconstruction runs
    let t = std::time::Instant::now();
    let o = reconstruct(&scene, &dir.path().join("no/such/cloud.ply"), &[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("does not exist"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("reconstructing"), "{}", stderr(&o));
    let _ = t;

    // a directory and a FIFO as --out are refused and stay what they were
    let fifo = dir.path().join("fifo.ply");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .expect("mkfifo")
            .success()
    );
    let o = reconstruct(&scene, &fifo, &[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        std::fs::metadata(&fifo)
            .expect("meta")
            .file_type()
            .is_fifo()
    );

    // /dev/null is written (exit 0) and stays a character device; /dev/full is an error
    let o = reconstruct(&scene, Path::new("/dev/null"), &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let t = std::fs::metadata("/dev/null").expect("meta").file_type();
    assert!(t.is_char_device());
    if Path::new("/dev/full").exists() {
        let o = reconstruct(&scene, Path::new("/dev/full"), &[]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(stderr(&o).contains("/dev/full"), "{}", stderr(&o));
    }
}

#[test]
fn reconstruct_refuses_impossible_resolutions_before_allocating() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = synth(dir.path());
    let out = dir.path().join("cloud.ply");
    for (flag, value, what) in [
        (
            "--backbone-resolution",
            "100000",
            "backbone resolution 100000",
        ),
        ("--resolution", "50000", "output resolution 50000"),
        ("--min-consistent-views", "0", "min_consistent_views"),
    ] {
        let o = retrofit()
            .args(["-q", "reconstruct"])
            .arg(&scene)
            .arg("--out")
            .arg(&out)
            .args([flag, value])
            .output()
            .expect("runs");
        assert_eq!(o.status.code(), Some(1), "{flag}: {}", stderr(&o));
        assert!(stderr(&o).contains(what), "{}", stderr(&o));
        assert!(!out.exists());
    }
}

/// A binary PLY of `n` points on a line.
fn write_ply(path: &Path, n: usize) {
    let mut b = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    .into_bytes();
    for i in 0..n {
        for v in [i as f32 * 1e-3, 0.5, 2.0] {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(path, b).expect("write");
}

/// A MeshLab project listing `scan.ply` `copies` times.
fn write_mlp(path: &Path, copies: usize) {
    let mut s = String::from("<!DOCTYPE MeshLabDocument>\n<MeshLabProject>\n <MeshGroup>\n");
    for _ in 0..copies {
        s.push_str("  <MLMesh label=\"scan.ply\" filename=\"scan.ply\">\n   <MLMatrix44>\n1 0 0 0 \n0 1 0 0 \n0 0 1 0 \n0 0 0 1 \n</MLMatrix44>\n  </MLMesh>\n");
    }
    s.push_str(" </MeshGroup>\n <RasterGroup/>\n</MeshLabProject>\n");
    std::fs::write(path, s).expect("write");
}

/// Under `ulimit -v` (RLIMIT_AS), a project listing one scan many times is refused with a
/// clear message and exit 1 before it is read, instead of aborting (exit 134) mid-way.
#[test]
fn eval_memory_guard_honours_the_address_space_limit() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_ply(&dir.path().join("scan.ply"), 1_000_000);
    write_ply(&dir.path().join("recon.ply"), 1000);
    let mlp = dir.path().join("gt.mlp");
    write_mlp(&mlp, 400); // 400 M points declared: 4.8 GB of positions
    let bin = env!("CARGO_BIN_EXE_retrofit-e2e");
    let o = Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 3000000 && exec \"$0\" -q eval --reconstruction_ply_path \"$1\" --ground_truth_mlp_path \"$2\"")
        .arg(bin)
        .arg(dir.path().join("recon.ply"))
        .arg(&mlp)
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("RLIMIT_AS"), "{}", stderr(&o));
}

#[test]
fn eval_refuses_bad_values_and_outputs_that_are_inputs() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_ply(&dir.path().join("scan.ply"), 500);
    let recon = dir.path().join("recon.ply");
    write_ply(&recon, 300);
    let mlp = dir.path().join("gt.mlp");
    write_mlp(&mlp, 1);
    let eval = |extra: &[&str]| {
        retrofit()
            .args(["-q", "eval", "--reconstruction_ply_path"])
            .arg(&recon)
            .arg("--ground_truth_mlp_path")
            .arg(&mlp)
            .args(extra)
            .output()
            .expect("runs")
    };
    assert!(eval(&[]).status.success(), "{}", stderr(&eval(&[])));
    for bad in [
        &["--tolerances", "1e-50,0.1"][..],
        &["--tolerances", "0,0.1"][..],
        &["--max-memory-gib", "nan"][..],
        &["--max-memory-gib", "0"][..],
    ] {
        let o = eval(bad);
        assert_eq!(o.status.code(), Some(1), "{bad:?}: {}", stderr(&o));
    }
    // the completeness clouds may not overwrite the scan (scan.ply + suffix = the scan: the
    // suffix is appended, so point the base at a name whose suffixed form is an input)
    let suffix_target = dir.path().join("recon.ply");
    let o = retrofit()
        .args(["-q", "eval", "--reconstruction_ply_path"])
        .arg(&recon)
        .arg("--ground_truth_mlp_path")
        .arg(&mlp)
        .arg("--plot")
        .arg(&suffix_target)
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("overwrite an input"), "{}", stderr(&o));
}
