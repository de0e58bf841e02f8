//! The oracle backbone (`--backbone oracle`, issue 16): a third backbone that the pipeline knows
//! only as `dyn Backbone`. On a synthetic scene it predicts the GT depth, so its coarse cloud is
//! far more accurate than the plane sweep's at the same resolution; on a scene without GT depth
//! it is refused before any work.

use std::path::{Path, PathBuf};

mod common;
use common::{retrofit, stderr};

fn synth(dir: &Path) -> PathBuf {
    common::synth(&dir.join("scene"), "thin", (240, 160), 4, 5)
}

/// A coarse reconstruction with `backbone`, scored by ETH3D at 1 / 2 / 5 cm: (accuracy, F1).
fn coarse_scores(scene: &Path, dir: &Path, backbone: &str) -> (Vec<f64>, Vec<f64>) {
    let ply = dir.join(format!("{backbone}.ply"));
    let o = retrofit()
        .args(["-q", "reconstruct"])
        .arg(scene)
        .arg("--out")
        .arg(&ply)
        .args([
            "--mode",
            "coarse",
            "--backbone",
            backbone,
            "--backbone-resolution",
            "120",
        ])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{backbone}: {}", stderr(&o));
    let o = retrofit()
        .args(["-q", "--json", "eval", "--tolerances", "0.01,0.02,0.05"])
        .arg("--reconstruction_ply_path")
        .arg(&ply)
        .arg("--ground_truth_mlp_path")
        .arg(scene.join("dslr_scan_eval/scan_alignment.mlp"))
        .output()
        .expect("runs");
    assert!(o.status.success(), "eval {backbone}: {}", stderr(&o));
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).expect("eval json");
    let v = |k: &str| -> Vec<f64> {
        e[k].as_array()
            .unwrap_or_else(|| panic!("{k} in {e}"))
            .iter()
            .map(|x| x.as_f64().expect("number"))
            .collect()
    };
    (v("accuracy"), v("f1"))
}

#[test]
fn the_oracle_backbone_is_a_plug_in_that_predicts_the_gt() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = synth(dir.path());
    let (acc_oracle, f1_oracle) = coarse_scores(&scene, dir.path(), "oracle");
    let (acc_sweep, f1_sweep) = coarse_scores(&scene, dir.path(), "plane-sweep");
    // GT depth sampled at the backbone's resolution (half the image's) and upsampled nearest:
    // nearly every point within 5 cm (the nearest upsampling alone costs accuracy at 1–2 cm)
    assert!(acc_oracle[2] > 0.95, "oracle accuracy {acc_oracle:?}");
    // F1 at every tolerance, accuracy at 2 and 5 cm (at 1 cm the sweep's sparser cloud keeps
    // mostly its best points; the measured figures are 0.47 oracle, 0.52 sweep)
    for t in 0..3 {
        assert!(
            f1_oracle[t] > f1_sweep[t] && (t == 0 || acc_oracle[t] > acc_sweep[t]),
            "tolerance {t}: oracle {acc_oracle:?} / {f1_oracle:?}, sweep {acc_sweep:?} / {f1_sweep:?}"
        );
    }
}

#[test]
fn the_oracle_is_refused_where_the_scene_has_no_gt_depth() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = synth(dir.path());
    std::fs::remove_dir_all(scene.join("ground_truth_depth")).expect("remove GT depth");
    let out = dir.path().join("cloud.ply");
    let o = retrofit()
        .args(["-q", "reconstruct"])
        .arg(&scene)
        .arg("--out")
        .arg(&out)
        .args(["--mode", "coarse", "--backbone", "oracle"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("needs GT depth") && e.contains("has none for view"),
        "{e}"
    );
    assert!(!out.exists(), "nothing is written");
    // dense mode is the full-resolution sweep: the oracle is not a dense backbone
    let o = retrofit()
        .args(["-q", "reconstruct"])
        .arg(synth(&dir.path().join("again")))
        .arg("--out")
        .arg(&out)
        .args(["--mode", "dense", "--backbone", "oracle"])
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("dense mode"), "{}", stderr(&o));
}
