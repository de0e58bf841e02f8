//! `retrofit bench`: bad input (exit 1, the manifest's line, nothing written), resuming, and the
//! scores being exactly `retrofit eval`'s.

use std::path::{Path, PathBuf};

mod common;
use common::{retrofit, run, stderr};

fn synth(dir: &Path, preset: &str, seed: u64) -> PathBuf {
    common::synth(&dir.join(preset), preset, (240, 160), 3, seed)
}

const CONFIGS: &str = r#"
[[config]]
name = "sparse"
mode = "sparse"
fraction = 0.2
backbone-resolution = 128
num_depths = 48
"#;

fn write_manifest(dir: &Path, body: &str) -> PathBuf {
    let p = dir.join("MANIFEST.toml");
    std::fs::write(&p, body).expect("write manifest");
    p
}

/// A bad-input run: exit 1, the message on stderr, and no output folder made.
fn refused(manifest: &Path, out: &Path, extra: &[&str]) -> String {
    let o = run(retrofit()
        .arg("bench")
        .arg(manifest)
        .arg("--out")
        .arg(out)
        .args(extra));
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        !out.exists(),
        "{} was made before the input was checked",
        out.display()
    );
    let e = stderr(&o);
    assert!(!e.contains("panicked"), "{e}");
    e
}

#[test]
fn bad_shards_are_refused_before_any_work() {
    let dir = tempfile::tempdir().expect("tempdir");
    let m = write_manifest(
        dir.path(),
        "[[scene]]\npath = \"nowhere\"\n[[config]]\nname = \"c\"\n",
    );
    let out = dir.path().join("out");
    let e = refused(&m, &out, &["--shard", "3/3"]);
    assert!(
        e.contains("--shard \"3/3\"") && e.contains("out of range"),
        "{e}"
    );
    let e = refused(&m, &out, &["--shard", "0/0"]);
    assert!(e.contains("at least 1"), "{e}");
    let e = refused(&m, &out, &["--shard", "auto"]);
    assert!(e.contains("no scheduler found"), "{e}");
    let e = refused(&m, &out, &["--shard", "two/3"]);
    assert!(e.contains("not a non-negative integer"), "{e}");
    // a Kubernetes Indexed Job without --shard-count
    let o = run(retrofit()
        .arg("bench")
        .arg(&m)
        .arg("--out")
        .arg(&out)
        .args(["--shard", "auto"])
        .env("JOB_COMPLETION_INDEX", "1"));
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("--shard-count"), "{}", stderr(&o));
}

#[test]
fn bad_manifests_name_the_line_before_any_work() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = synth(dir.path(), "boxes", 3);
    let out = dir.path().join("out");
    let scene_toml = format!("[[scene]]\npath = {:?}\n", scene.display().to_string());
    // a missing scene, listed after a good one: line 6
    let m = write_manifest(
        dir.path(),
        &format!("{scene_toml}name = \"ok\"\n\n[[scene]]\npath = \"no/such/scene\"\n{CONFIGS}"),
    );
    let e = refused(&m, &out, &[]);
    assert!(e.contains("MANIFEST.toml:6: scene \"scene\""), "{e}");
    // an unknown option: line 10
    let m = write_manifest(
        dir.path(),
        &format!("{scene_toml}{CONFIGS}refine-radus = 2\n"),
    );
    let e = refused(&m, &out, &[]);
    assert!(
        e.contains(
            "MANIFEST.toml:10: configuration \"sparse\", option \"refine-radus\": unknown option"
        ),
        "{e}"
    );
    assert!(
        e.contains("refine-radius"),
        "the known options are listed: {e}"
    );
    // a bad value: line 7 (`fraction`)
    let m = write_manifest(
        dir.path(),
        &format!("{scene_toml}{}", CONFIGS.replace("0.2", "\"lots\"")),
    );
    let e = refused(&m, &out, &[]);
    assert!(
        e.contains("MANIFEST.toml:7: configuration \"sparse\", option \"fraction\""),
        "{e}"
    );
    // a value the options' validation refuses: at the configuration's name (line 5)
    let m = write_manifest(
        dir.path(),
        &format!("{scene_toml}{}", CONFIGS.replace("0.2", "1.5")),
    );
    let e = refused(&m, &out, &[]);
    assert!(
        e.contains("MANIFEST.toml:5: configuration \"sparse\""),
        "{e}"
    );
    // a switch given a number
    let m = write_manifest(
        dir.path(),
        &format!("{scene_toml}{CONFIGS}align-centres-only = 1\n"),
    );
    let e = refused(&m, &out, &[]);
    assert!(
        e.contains("MANIFEST.toml:10:") && e.contains("true or false"),
        "{e}"
    );
    // a TOML error
    let m = write_manifest(dir.path(), "[[scene]]\npath = \n");
    let e = refused(&m, &out, &[]);
    assert!(e.contains("MANIFEST.toml:2:"), "{e}");
    // no manifest at all
    let e = refused(&dir.path().join("missing.toml"), &out, &[]);
    assert!(e.contains("missing.toml"), "{e}");
}

#[test]
fn resumes_and_scores_exactly_as_eval() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = synth(dir.path(), "planes", 4);
    let m = write_manifest(
        dir.path(),
        &format!(
            "tolerances = [0.02, 0.05, 0.1]\n[[scene]]\npath = {:?}\n{CONFIGS}",
            scene.display().to_string()
        ),
    );
    let out = dir.path().join("out");
    let bench = || {
        let o = run(retrofit().arg("bench").arg(&m).arg("--out").arg(&out));
        assert!(o.status.success(), "{}", stderr(&o));
        o
    };
    bench();
    let result_path = out.join("results/planes__sparse.json");
    let first = std::fs::read(&result_path).expect("result");
    let r: serde_json::Value = serde_json::from_slice(&first).expect("json");
    assert_eq!(r["scene"], "planes");
    assert!(r["num_recon_points"].as_u64().expect("points") > 0, "{r}");

    // the second run skips the finished pair and says so
    let o = bench();
    assert!(stderr(&o).contains("finished earlier"), "{}", stderr(&o));
    assert_eq!(std::fs::read(&result_path).expect("result"), first);

    // `retrofit eval` on the kept cloud gives the same scores, to the bit
    let mlp = scene.join("dslr_scan_eval/scan_alignment.mlp");
    let o = run(retrofit()
        .args(["-q", "--json", "eval", "--tolerances", "0.02,0.05,0.1"])
        .arg("--reconstruction_ply_path")
        .arg(out.join("clouds/planes__sparse.ply"))
        .arg("--ground_truth_mlp_path")
        .arg(&mlp));
    assert!(o.status.success(), "{}", stderr(&o));
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).expect("eval json");
    for k in [
        "f1",
        "accuracy",
        "completeness",
        "num_recon_points",
        "num_gt_points",
    ] {
        assert_eq!(r[k], e[k], "{k}");
    }

    // a changed configuration runs again
    let changed = std::fs::read_to_string(&m)
        .expect("manifest")
        .replace("fraction = 0.2", "fraction = 0.25");
    std::fs::write(&m, changed).expect("write");
    let o = bench();
    assert!(stderr(&o).contains("running it again"), "{}", stderr(&o));

    // merge: the three files, the table on stdout, exit 0; --json prints the JSON
    let o = run(retrofit().args(["bench", "merge"]).arg(&out));
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("| 1 | sparse |"), "{table}");
    for f in ["leaderboard.md", "leaderboard.csv", "leaderboard.json"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let o = run(retrofit().args(["--json", "bench", "merge"]).arg(&out));
    let lb: serde_json::Value = serde_json::from_slice(&o.stdout).expect("merge json");
    assert_eq!(lb["rows"][0]["config"], "sparse");
    assert_eq!(lb["rank_tolerance"], 0.02);

    // --report: one self-contained page naming every configuration and scene, with a plot each;
    // an unwritable path is refused before anything is written
    let page = out.join("leaderboard.html");
    let o = run(retrofit()
        .args(["bench", "merge", "--report"])
        .arg(&page)
        .arg(&out));
    assert!(o.status.success(), "{}", stderr(&o));
    let html = std::fs::read_to_string(&page).expect("the report");
    for c in lb["rows"].as_array().expect("rows") {
        let name = c["config"].as_str().expect("config");
        assert!(
            html.contains(&format!("#{} {name}", c["rank"])),
            "{name} missing"
        );
    }
    assert!(html.contains("planes"), "the scene is named");
    assert_eq!(
        html.matches("<svg").count(),
        lb["rows"].as_array().map_or(0, Vec::len)
    );
    // self-contained: no script, nothing fetched (the SVG's xmlns is a name, not a fetch)
    assert!(
        !html.contains("<script") && !html.contains("src=\"http") && !html.contains("href=\"http")
    );
    let o = run(retrofit()
        .args(["bench", "merge", "--report", "/nonexistent-dir/x.html"])
        .arg(&out));
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));

    // merge of a folder with a result missing: exit 1, naming it
    std::fs::remove_file(&result_path).expect("rm");
    let o = run(retrofit().args(["bench", "merge"]).arg(&out));
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("missing: planes__sparse"),
        "{}",
        stderr(&o)
    );
}
