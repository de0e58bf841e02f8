//! `retrofit reconstruct --backbone onnx --model <tiny analytic model>` end to end on a small
//! synthetic scene: the full pipeline (backbone, Sim(3) to the calibration, selection, sparse
//! refinement, fusion) must run and report what the tiny model's closed-form output implies.
//!
//! ONNX Runtime is loaded at run time (`ORT_DYLIB_PATH`, which `scripts/test.sh` exports, or the
//! repo-local `.venv`). Without it these tests FAIL (the binary exits with an error); they never
//! skip.

use retrofit_align::{CalibAlignOptions, align_to_calibration};
use retrofit_core::Vec3;
use retrofit_core::nalgebra::{Rotation3, UnitQuaternion};
use std::path::{Path, PathBuf};

mod common;
use common::retrofit;

// Constants of the tiny model's pose head (scripts/make_tiny_backbone.py): with `v_s` the mean
// of the blue channel of view s ("view code"), `theta_s = KT v_s`, `t_s = (KX, KY, KZ) v_s`.
const KT: f64 = 0.8;
const KX: f64 = 0.5;
const KY: f64 = -0.2;
const KZ: f64 = 0.3;

fn model(name: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../crates/onnx/tests/data")
        .join(name);
    assert!(p.is_file(), "missing test model {}", p.display());
    p
}

fn synth(dir: &Path, views: usize) -> PathBuf {
    common::synth(&dir.join("scene"), "thin", (320, 214), views, 7)
}

fn run_reconstruct(scene: &Path, model: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    retrofit()
        .args(["-q", "--json", "reconstruct"])
        .arg(scene)
        .arg("--out")
        .arg(out)
        .args(["--backbone", "onnx", "--model"])
        .arg(model)
        .args(extra)
        .output()
        .expect("runs")
}

fn reconstruct(scene: &Path, model: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let o = run_reconstruct(scene, model, out, extra);
    common::ok(&o, "reconstruct --backbone onnx");
    serde_json::from_slice(&o.stdout).expect("json")
}

/// The tiny model's camera centre of a view with code `v` in the frame of the view with code
/// `v0` (up to the model's scale normalisation, which a Sim(3) absorbs):
/// `C = R_sᵀ (R_s t_0 − t_s)` with `R_s = R_y(KT (v − v0))`.
fn tiny_centre(v: f64, v0: f64) -> [f64; 3] {
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(
        &Vec3::y_axis(),
        KT * (v - v0),
    ));
    let (t, t0) = (Vec3::new(KX, KY, KZ) * v, Vec3::new(KX, KY, KZ) * v0);
    (r.inverse() * (r * t0 - t)).into()
}

/// Per view (in name order, as the pipeline runs them): the mean blue value in [0, 1] and the
/// calibrated camera centre.
fn views_of(scene: &Path) -> Vec<(f64, [f64; 3])> {
    let s = retrofit_io::eth3d::open_scene(scene, None).expect("scene");
    s.views()
        .into_iter()
        .map(|img| {
            let rgb = retrofit_io::eth3d::read_image_rgb(&s.image_path(img)).expect("image");
            let blue = rgb.as_slice().iter().map(|p| f64::from(p[2])).sum::<f64>()
                / (255.0 * rgb.len() as f64);
            (blue, img.center_in_world().into())
        })
        .collect()
}

fn check_cloud(ply: &Path, summary: &serde_json::Value) {
    let n = summary["points"].as_u64().expect("points") as usize;
    assert!(n > 100, "only {n} points: {summary}");
    let pts = retrofit_io::ply::read_ply_positions(ply).expect("ply");
    assert_eq!(pts.len(), n);
    assert!(pts.iter().all(|p| p.iter().all(|v| v.is_finite())));
}

#[test]
fn reconstruct_with_the_tiny_model_reports_its_analytic_alignment() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = synth(dir.path(), 4);
    let ply = dir.path().join("cloud.ply");
    // centres only: the residual then has a closed form
    let j = reconstruct(
        &scene,
        &model("tiny_backbone.onnx"),
        &ply,
        &["--align-centres-only"],
    );
    assert_eq!(j["backbone"], "onnx:tiny_backbone", "{j}");
    // the model has the 8-channel head-feature output: the uncertainty is its softmax entropy
    assert_eq!(
        j["uncertainty"],
        serde_json::json!({ "LogitEntropy": { "channels": 8 } }),
        "{j}"
    );
    assert_eq!(j["views"].as_array().expect("views").len(), 4);
    check_cloud(&ply, &j);

    // The residual of the Sim(3) from the predicted to the calibrated camera centres. The
    // tiny model's centres are a closed-form function of each view's mean blue value, so the
    // same robust fit on those closed-form centres must give the same residual. (The model
    // sees the image after two resamplings, whose mean blue differs from the file's by
    // ~1e-3: hence the tolerance.)
    let views = views_of(&scene);
    let v0 = views[0].0;
    let pred: Vec<[f64; 3]> = views.iter().map(|(v, _)| tiny_centre(*v, v0)).collect();
    let calib: Vec<[f64; 3]> = views.iter().map(|(_, c)| *c).collect();
    let (_, expected) =
        align_to_calibration(&pred, &calib, None, None, &CalibAlignOptions::default())
            .expect("the closed-form centres align");
    let got = j["sim3_residual_rms"].as_f64().expect("residual");
    assert!(got.is_finite() && got >= 0.0, "{j}");
    assert!(
        (got - expected.rms_residual).abs() <= 0.02 * expected.rms_residual + 1e-4,
        "reported Sim(3) residual {got} m, closed form {} m",
        expected.rms_residual
    );
}

#[test]
fn without_head_features_the_summary_says_confidence() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = synth(dir.path(), 4);
    let ply = dir.path().join("cloud.ply");
    let j = reconstruct(&scene, &model("tiny_backbone_nofeat.onnx"), &ply, &[]);
    assert_eq!(j["backbone"], "onnx:tiny_backbone_nofeat", "{j}");
    assert_eq!(j["uncertainty"], "Confidence", "{j}");
    check_cloud(&ply, &j);
}

/// Two views give two camera centres, which cannot fix a Sim(3); the sparse keypoints'
/// points3D can. Centres only is a clear error (exit 1, no cloud), the default runs.
#[test]
fn two_views_align_on_the_sparse_keypoints() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = synth(dir.path(), 2);
    let ply = dir.path().join("cloud.ply");
    let o = run_reconstruct(
        &scene,
        &model("tiny_backbone.onnx"),
        &ply,
        &["--align-centres-only"],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("at least 3 correspondences"), "{err}");
    assert!(!ply.exists());

    // two views can agree at most in pairs: a point needs 2 consistent views here
    let j = reconstruct(
        &scene,
        &model("tiny_backbone.onnx"),
        &ply,
        &["--min-consistent-views", "2"],
    );
    assert_eq!(j["views"].as_array().expect("views").len(), 2, "{j}");
    let r = j["sim3_residual_rms"].as_f64().expect("residual");
    assert!(r.is_finite() && r >= 0.0, "{j}");
    let pts = retrofit_io::ply::read_ply_positions(&ply).expect("ply");
    assert!(pts.iter().all(|p| p.iter().all(|v| v.is_finite())));
}

/// The CPU wheel has no CUDA: `--onnx-provider cuda` warns and gives the CPU's cloud bit for bit;
/// with `--onnx-provider-strict` it is a clear error (exit 1, no cloud). A missing `--model` file
/// is bad input (exit 1) that names the file once.
#[test]
fn a_missing_provider_falls_back_or_fails_when_strict() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = synth(dir.path(), 4);
    let (cpu, cuda) = (dir.path().join("cpu.ply"), dir.path().join("cuda.ply"));
    let m = model("tiny_backbone.onnx");
    reconstruct(&scene, &m, &cpu, &[]);
    let o = retrofit()
        .args(["--json", "reconstruct"])
        .arg(&scene)
        .arg("--out")
        .arg(&cuda)
        .args(["--backbone", "onnx", "--onnx-provider", "cuda", "--model"])
        .arg(&m)
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("CUDAExecutionProvider is not available") && err.contains("CPU"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&cpu).expect("cpu ply"),
        std::fs::read(&cuda).expect("cuda ply")
    );

    let strict = dir.path().join("strict.ply");
    let o = run_reconstruct(
        &scene,
        &m,
        &strict,
        &["--onnx-provider", "tensorrt", "--onnx-provider-strict"],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("TensorrtExecutionProvider is not available"),
        "{err}"
    );
    assert!(!strict.exists());

    let o = run_reconstruct(&scene, &dir.path().join("none.onnx"), &strict, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.matches("none.onnx").count(), 1, "{err}");
    assert!(err.contains("No such file or directory"), "{err}");
}
