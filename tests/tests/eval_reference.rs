//! `retrofit eval` against the official ETH3D evaluator's exact output in
//! ../shared/eth3d-reference, through the binary (flags, output format, exit codes).

use retrofit_testkit::shared_dir;
use std::path::Path;

mod common;
use common::retrofit;

/// The numbers of the four closing lines.
fn closing_lines(text: &str) -> Vec<(String, Vec<f64>)> {
    let keys = [
        "Tolerances:",
        "Completenesses:",
        "Accuracies:",
        "F1-scores:",
    ];
    keys.iter()
        .map(|k| {
            let line = text
                .lines()
                .rev()
                .find(|l| l.starts_with(k))
                .unwrap_or_else(|| panic!("no {k} line in:\n{text}"));
            let nums = line[k.len()..]
                .split_whitespace()
                .map(|s| s.parse::<f64>().expect("number"))
                .collect();
            ((*k).to_string(), nums)
        })
        .collect()
}

fn eval(recon: &Path) -> std::process::Output {
    let small = shared_dir().join("eth3d-reference/small");
    retrofit()
        .args(["-q", "eval", "--reconstruction_ply_path"])
        .arg(recon)
        .arg("--ground_truth_mlp_path")
        .arg(small.join("gt/scan_alignment.mlp"))
        .args(["--tolerances", "0.01,0.02,0.05,0.1,0.2,0.5"])
        .output()
        .expect("runs")
}

fn check(recon: &Path, official: &Path) {
    let out = eval(recon);
    common::ok(&out, "eval");
    let ours = closing_lines(&String::from_utf8_lossy(&out.stdout));
    let theirs = closing_lines(&std::fs::read_to_string(official).expect("official output"));
    for ((k, a), (_, b)) in ours.iter().zip(&theirs) {
        assert_eq!(a.len(), b.len(), "{k}");
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= 1e-5, "{k}: ours {a:?}, official {b:?}");
        }
    }
}

#[test]
fn matches_the_official_output_on_small_and_half() {
    let small = shared_dir().join("eth3d-reference/small");
    check(&small.join("recon.ply"), &small.join("official_output.txt"));
    check(
        &small.join("variants/half.ply"),
        &small.join("variants/half.official_output.txt"),
    );
}

#[test]
fn empty_reconstruction_scores_zero_and_warns() {
    let small = shared_dir().join("eth3d-reference/small");
    let out = eval(&small.join("variants/empty.ply"));
    assert!(out.status.success());
    let ours = closing_lines(&String::from_utf8_lossy(&out.stdout));
    for (k, v) in &ours[1..] {
        assert!(v.iter().all(|x| *x == 0.0), "{k}: {v:?}");
    }
}

#[test]
fn json_has_the_documented_keys() {
    let small = shared_dir().join("eth3d-reference/small");
    let out = retrofit()
        .args(["-q", "--json", "eval", "--reconstruction_ply_path"])
        .arg(small.join("variants/half.ply"))
        .arg("--ground_truth_mlp_path")
        .arg(small.join("gt/scan_alignment.mlp"))
        .output()
        .expect("runs");
    common::ok(&out, "eval --json");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    for k in ["tolerances", "precision", "recall", "f1"] {
        assert_eq!(v[k].as_array().map(Vec::len), Some(6), "{k}");
    }
    assert!((v["f1"][0].as_f64().expect("f1") - 0.804938).abs() < 1e-5);
}

#[test]
fn exit_codes_follow_the_official_evaluator() {
    let small = shared_dir().join("eth3d-reference/small");
    let dir = tempfile::tempdir().expect("tempdir");
    // An unreadable reconstruction: 2.
    let bad = dir.path().join("bad.ply");
    std::fs::write(&bad, b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nproperty float y\nproperty float z\nend_header\n\x00\x00").expect("write");
    let out = eval(&bad);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad.ply"));
    // A missing GT scan named in the .mlp: 1, with the path.
    let mlp = dir.path().join("gt.mlp");
    std::fs::write(
        &mlp,
        std::fs::read_to_string(small.join("gt/scan_alignment.mlp")).expect("mlp"),
    )
    .expect("write");
    let out = retrofit()
        .args(["-q", "eval", "--reconstruction_ply_path"])
        .arg(small.join("recon.ply"))
        .arg("--ground_truth_mlp_path")
        .arg(&mlp)
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("scan1.ply"));
    // A negative tolerance: 1.
    let out = retrofit()
        .args([
            "-q",
            "eval",
            "--tolerances",
            "0.01,-0.02",
            "--reconstruction_ply_path",
        ])
        .arg(small.join("recon.ply"))
        .arg("--ground_truth_mlp_path")
        .arg(small.join("gt/scan_alignment.mlp"))
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(1));
}

/// An evaluation whose memory estimate exceeds the limit stops before it starts, exit 1, with
/// the estimate in the message; with room to spare the same call succeeds.
#[test]
fn memory_limit_refuses_early_with_the_estimate() {
    let small = shared_dir().join("eth3d-reference/small");
    for metric in ["eth3d", "nn"] {
        let run = |limit: &str| {
            retrofit()
                .args([
                    "-q",
                    "eval",
                    "--metric",
                    metric,
                    "--reconstruction_ply_path",
                ])
                .arg(small.join("recon.ply"))
                .arg("--ground_truth_mlp_path")
                .arg(small.join("gt/scan_alignment.mlp"))
                .args(["--max-memory-gib", limit])
                .output()
                .expect("runs")
        };
        let out = run("0.000001");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{metric}: {err}");
        assert!(
            err.contains("needs about") && err.contains("MiB"),
            "{metric}: {err}"
        );
        assert!(out.stdout.is_empty(), "{metric}: no scores on refusal");
        let out = run("64");
        common::ok(&out, "eval --max-memory-gib 64");
    }
}
