//! `retrofit info` on the real scenes in ../shared/data.

use retrofit_testkit::shared_dir;

mod common;
use common::retrofit;

#[test]
fn fountain_has_11_pinhole_views_at_3072x2048_and_a_plausible_depth_range() {
    let scene = shared_dir().join("data/fountain-P11");
    let out = retrofit()
        .args(["-q", "info", "--json"])
        .arg(&scene)
        .output()
        .expect("runs");
    common::ok(&out, "info --json");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["num_views"], 11);
    assert_eq!(v["cameras"][0]["width"], 3072);
    assert_eq!(v["cameras"][0]["height"], 2048);
    assert_eq!(v["cameras"][0]["model"], "PINHOLE");
    assert_eq!(v["num_points3d"], 6414);
    // Strecha's fountain is shot from about 5–15 m.
    let near = v["depth_range_m"][0].as_f64().expect("near");
    let far = v["depth_range_m"][1].as_f64().expect("far");
    assert!(near > 2.0 && near < 8.0, "near {near}");
    assert!(far > near && far < 30.0, "far {far}");
    for view in v["views"].as_array().expect("views") {
        let r = &view["depth_range_m"];
        assert!(r[0].as_f64().expect("near") > 0.0);
    }
}

#[test]
fn human_output_names_the_essentials() {
    let scene = shared_dir().join("data/templeSparseRing");
    let out = retrofit()
        .args(["-q", "info"])
        .arg(&scene)
        .output()
        .expect("runs");
    assert!(out.status.success());
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(s.contains("views        16"), "{s}");
    assert!(s.contains("640x480 PINHOLE"), "{s}");
}

#[test]
fn a_missing_scene_is_bad_input_with_exit_code_1() {
    let out = retrofit()
        .args(["-q", "info", "/nonexistent/scene"])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/scene"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}
