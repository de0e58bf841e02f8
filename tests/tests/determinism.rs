//! The same input and options give bit-identical PLY and JSON output whatever the thread count.

use std::path::Path;
use std::process::Command;

fn retrofit(threads: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_retrofit-e2e"));
    c.env("RAYON_NUM_THREADS", threads);
    c
}

/// The reconstruct summary without its wall-clock timings.
fn summary_without_times(stdout: &[u8]) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_slice(stdout).expect("json");
    v.as_object_mut().expect("object").remove("times_s");
    v.as_object_mut().expect("object").remove("out");
    v
}

fn reconstruct(scene: &Path, out: &Path, threads: &str) -> serde_json::Value {
    let o = retrofit(threads)
        .args(["-q", "--json", "reconstruct"])
        .arg(scene)
        .arg("--out")
        .arg(out)
        .args(["--backbone-resolution", "128", "--num-depths", "48"])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    summary_without_times(&o.stdout)
}

#[test]
fn reconstruct_is_bit_identical_with_one_and_two_threads() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = dir.path().join("scene");
    let s = retrofit("2")
        .args([
            "-q", "synth", "--preset", "thin", "--width", "320", "--height", "214", "--views", "3",
            "--seed", "5", "--out",
        ])
        .arg(&scene)
        .output()
        .expect("runs");
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    let a = dir.path().join("a.ply");
    let b = dir.path().join("b.ply");
    let ja = reconstruct(&scene, &a, "1");
    let jb = reconstruct(&scene, &b, "2");
    assert_eq!(ja, jb);
    let (pa, pb) = (std::fs::read(&a).expect("a"), std::fs::read(&b).expect("b"));
    assert!(ja["points"].as_u64().expect("points") > 0, "{ja}");
    assert!(
        pa == pb,
        "the PLYs differ ({} vs {} bytes)",
        pa.len(),
        pb.len()
    );
}
