//! The tiny analytic model (tests/data/tiny_backbone*.onnx, built by
//! scripts/make_tiny_backbone.py) run through ONNX Runtime: decoded cameras, points, depth,
//! confidences and entropy checked against the closed-form answer. These tests fail (never
//! skip) when ONNX Runtime cannot be loaded: run `bash scripts/test.sh`, or create `.venv`
//! with `onnxruntime==1.31.1`.

mod common;

use common::*;
use retrofit_core::{Backbone, Camera, UncertaintySource, Vec3};
use retrofit_onnx::{
    OnnxBackbone, OnnxError, OnnxOptions, OutputResolution, PointSource, init_runtime,
};

fn opts(width: usize) -> OnnxOptions {
    OnnxOptions {
        target_width: width,
        output_resolution: OutputResolution::Model,
        ..OnnxOptions::default()
    }
}

fn backbone(name: &str, o: OnnxOptions) -> OnnxBackbone {
    OnnxBackbone::new(model(name), o).unwrap_or_else(|e| panic!("loading {name}: {e}"))
}

#[test]
fn runtime_loads_and_is_recent() {
    let rt = init_runtime().unwrap_or_else(|e| panic!("{e}"));
    let v = rt
        .version
        .expect("the wheel's library name carries its version");
    assert!((v.0, v.1) >= (1, 31), "{v:?}");
    assert!(!rt.build_info.is_empty());
}

#[test]
fn decodes_the_analytic_answer() {
    let (w, h) = (42, 28);
    let inputs = views(3, w, h, 1);
    let mut bb = backbone("tiny_backbone.onnx", opts(w));
    assert!(!bb.is_metric());
    let out = bb.predict(&inputs).expect("predict");
    assert_eq!(out.len(), 3);
    let imgs: Vec<_> = inputs.iter().map(|v| &v.rgb).collect();
    let e = expected(&imgs);
    for (s, v) in out.iter().enumerate() {
        assert_eq!(v.index, s);
        assert_eq!((v.depth.width(), v.depth.height()), (w, h));
        assert_eq!(
            v.uncertainty_source,
            UncertaintySource::LogitEntropy { channels: 8 }
        );
        // intrinsics: fov → focal, VGGT's principal point W/2 in integer-centre coordinates
        let c = &v.camera;
        assert!(
            (c.fx - e.fx).abs() < 1e-4 && (c.fy - e.fy).abs() < 1e-4,
            "{c:?}"
        );
        assert!((c.cx - 21.5).abs() < 1e-12 && (c.cy - 14.5).abs() < 1e-12);
        assert_eq!((c.width, c.height), (42, 28));
        // pose
        let p = &v.cam_from_world;
        let want = &e.cam_from_world[s];
        assert!(
            p.rotation.angle_to(&want.rotation) < 1e-5,
            "view {s}: {p:?} vs {want:?}"
        );
        assert!(
            (p.translation - want.translation).norm() < 1e-5,
            "view {s}: {p:?} vs {want:?}"
        );
        if s == 0 {
            assert!(p.rotation.angle() < 1e-6 && p.translation.norm() < 1e-6);
        }
        // maps
        let d = max_abs_diff(
            v.depth.as_slice().iter().map(|&x| f64::from(x)),
            e.depth[s].iter().copied(),
        );
        assert!(d < 1e-5, "depth {d}");
        let d = max_abs_diff(
            v.points.as_slice().iter().flat_map(|p| p.map(f64::from)),
            e.world_points[s].iter().flat_map(|p| *p),
        );
        assert!(
            d < 1e-4,
            "points (from depth + camera, COLMAP pixel centres) differ by {d}"
        );
        let d = max_abs_diff(
            v.confidence.as_slice().iter().map(|&x| f64::from(x)),
            e.depth_conf[s].iter().copied(),
        );
        assert!(d < 1e-4, "depth_conf {d}");
        let (name, pc) = &v.extras[0];
        assert_eq!(name, "world_points_conf");
        let d = max_abs_diff(
            pc.as_slice().iter().map(|&x| f64::from(x)),
            e.points_conf[s].iter().copied(),
        );
        assert!(d < 1e-4, "world_points_conf {d}");
        let d = max_abs_diff(
            v.entropy.as_slice().iter().map(|&x| f64::from(x)),
            e.entropy[s].iter().copied(),
        );
        assert!(d < 1e-5, "entropy {d}");
        // the camera and pose reproduce the points from the depth
        let k = 5 * w + 17;
        let pc = c.unproject(
            &Camera::pixel_center(17, 5),
            f64::from(v.depth.as_slice()[k]),
        );
        let pw = v.cam_from_world.inverse().transform_point(&pc);
        let q = v.points.as_slice()[k];
        assert!((pw - Vec3::new(q[0].into(), q[1].into(), q[2].into())).norm() < 1e-4);
    }
    let t = bb.last_timings();
    assert_eq!(t.windows, 1);
    assert!(t.run > std::time::Duration::ZERO && t.total >= t.run);

    // the point head gives the same points, with world_points_conf as the confidence
    let mut bb = backbone(
        "tiny_backbone.onnx",
        OnnxOptions {
            points_from: PointSource::PointHead,
            ..opts(w)
        },
    );
    let out2 = bb.predict(&inputs).expect("predict");
    for (s, v) in out2.iter().enumerate() {
        let d = max_abs_diff(
            v.points.as_slice().iter().flat_map(|p| p.map(f64::from)),
            e.world_points[s].iter().flat_map(|p| *p),
        );
        assert!(d < 1e-4, "point head {d}");
        let d = max_abs_diff(
            v.confidence.as_slice().iter().map(|&x| f64::from(x)),
            e.points_conf[s].iter().copied(),
        );
        assert!(d < 1e-4);
        assert_eq!(v.extras[0].0, "depth_conf");
    }
}

#[test]
fn chunked_windows_match_one_window() {
    let (w, h) = (28, 14);
    let inputs = views(9, w, h, 2);
    let mut one = backbone("tiny_backbone.onnx", opts(w));
    let a = one.predict(&inputs).expect("one window");
    let mut chunked = backbone(
        "tiny_backbone.onnx",
        OnnxOptions {
            chunk_size: 4,
            overlap: 2,
            ..opts(w)
        },
    );
    let b = chunked.predict(&inputs).expect("chunked");
    assert_eq!(chunked.last_timings().windows, 4);
    let al = chunked.last_window_alignment();
    assert_eq!(al.len(), 4);
    // each window is normalised by its first view's mean depth: the scale differs from 1
    assert!(
        al.iter()
            .skip(1)
            .any(|x| (x.world_from_window.scale - 1.0).abs() > 0.01)
    );
    for x in al.iter().skip(1) {
        let r = x.report.as_ref().expect("report");
        assert!(r.rms_residual < 1e-4, "{r:?}");
    }
    for (va, vb) in a.iter().zip(&b) {
        let d = max_abs_diff(
            va.points.as_slice().iter().flat_map(|p| p.map(f64::from)),
            vb.points.as_slice().iter().flat_map(|p| p.map(f64::from)),
        );
        assert!(d < 2e-4, "view {}: points differ by {d}", va.index);
        let d = max_abs_diff(
            va.depth.as_slice().iter().map(|&x| f64::from(x)),
            vb.depth.as_slice().iter().map(|&x| f64::from(x)),
        );
        assert!(d < 2e-4, "view {}: depth differs by {d}", va.index);
        assert!(
            va.cam_from_world
                .rotation
                .angle_to(&vb.cam_from_world.rotation)
                < 1e-4
        );
        assert!((va.cam_from_world.translation - vb.cam_from_world.translation).norm() < 2e-4);
    }
}

#[test]
fn input_resolution_maps_and_camera() {
    // 84×56 input → model 42×28 (half size): maps come back at 84×56
    let inputs = views(2, 84, 56, 3);
    let mut bb = backbone(
        "tiny_backbone.onnx",
        OnnxOptions {
            output_resolution: OutputResolution::Input,
            ..opts(42)
        },
    );
    let out = bb.predict(&inputs).expect("predict");
    let mut model_res = backbone("tiny_backbone.onnx", opts(42));
    let m = model_res.predict(&inputs).expect("predict");
    for (v, vm) in out.iter().zip(&m) {
        assert_eq!((v.depth.width(), v.depth.height()), (84, 56));
        assert_eq!((v.camera.width, v.camera.height), (84, 56));
        // the input camera is the model camera scaled by 2 (rays unchanged)
        let c2 = vm.camera.rescaled(84, 56);
        assert!(
            (v.camera.fx - c2.fx).abs() < 1e-9
                && (v.camera.cx - c2.cx).abs() < 1e-9
                && (v.camera.cy - c2.cy).abs() < 1e-9
        );
        // input pixel (c, r) reads model pixel (c/2, r/2)
        for (c, r) in [(0, 0), (13, 7), (83, 55), (40, 31)] {
            assert_eq!(v.depth.get(c, r), vm.depth.get(c / 2, r / 2));
            assert_eq!(v.entropy.get(c, r), vm.entropy.get(c / 2, r / 2));
            // the input camera unprojects to (nearly) the model's point: within half a model pixel
            let z = f64::from(*v.depth.get(c, r));
            let pw = v
                .cam_from_world
                .inverse()
                .transform_point(&v.camera.unproject(&Camera::pixel_center(c, r), z));
            let q = v.points.get(c, r);
            let dist = (pw - Vec3::new(q[0].into(), q[1].into(), q[2].into())).norm();
            assert!(dist < z / vm.camera.fx, "({c}, {r}): {dist}");
        }
    }
    // a portrait image is centre-cropped: rows outside the crop are invalid
    let inputs = views(1, 14, 28, 4);
    let mut bb = backbone(
        "tiny_backbone.onnx",
        OnnxOptions {
            output_resolution: OutputResolution::Input,
            ..opts(14)
        },
    );
    let out = bb.predict(&inputs).expect("predict");
    let v = &out[0];
    assert_eq!((v.depth.width(), v.depth.height()), (14, 28));
    assert!(
        v.depth.get(3, 6).is_nan() && v.points.get(3, 6)[0].is_nan() && *v.entropy.get(3, 6) == 1.0
    );
    assert!(
        v.depth.get(3, 7).is_finite()
            && v.depth.get(3, 20).is_finite()
            && v.depth.get(3, 21).is_nan()
    );
    assert!(
        (v.camera.cy - (7.0 + 7.5)).abs() < 1e-9,
        "cy = 14/2 + 0.5 + 7 rows cropped: {:?}",
        v.camera
    );
}

#[test]
fn confidence_fallback_without_features() {
    let inputs = views(2, 42, 28, 5);
    let mut bb = backbone("tiny_backbone_nofeat.onnx", opts(42));
    assert!(!bb.contract().has_features);
    let out = bb.predict(&inputs).expect("predict");
    for v in &out {
        assert_eq!(v.uncertainty_source, UncertaintySource::Confidence);
        for (e, c) in v.entropy.as_slice().iter().zip(v.confidence.as_slice()) {
            assert!((e - 1.0 / c).abs() < 1e-6);
        }
    }
}

#[test]
fn fixed_size_model() {
    // 84×56 → the fixed 42×28 model
    let inputs = views(2, 84, 56, 6);
    let mut bb = backbone(
        "tiny_backbone_fixed_28x42.onnx",
        OnnxOptions {
            output_resolution: OutputResolution::Input,
            ..OnnxOptions::default()
        },
    );
    assert_eq!(bb.contract().fixed_size, Some((28, 42)));
    let out = bb.predict(&inputs).expect("predict");
    assert_eq!((out[0].depth.width(), out[0].camera.width), (84, 84));
    let fx = 21.0 / (FOV_W / 2.0).tan() * 2.0;
    assert!((out[0].camera.fx - fx).abs() < 1e-4);
}

#[test]
fn bad_inputs_and_models_are_errors() {
    let e = OnnxBackbone::new(model("tiny_backbone_bad.onnx"), OnnxOptions::default())
        .expect_err("bad model");
    assert!(matches!(e, OnnxError::Contract { .. }), "{e}");
    assert!(e.to_string().contains("`depth`"), "{e}");
    let e = OnnxBackbone::new(
        model("tiny_backbone.onnx").with_extension("missing"),
        OnnxOptions::default(),
    )
    .expect_err("missing");
    match &e {
        OnnxError::Model { path, source } => {
            assert_eq!(source.kind(), std::io::ErrorKind::NotFound, "{e}");
            assert!(path.ends_with("tiny_backbone.missing"), "{e}");
        }
        _ => panic!("expected OnnxError::Model, got {e}"),
    }
    let e = OnnxBackbone::new(
        model("tiny_backbone.onnx"),
        OnnxOptions {
            overlap: 16,
            ..OnnxOptions::default()
        },
    )
    .expect_err("options");
    assert!(matches!(e, OnnxError::Options(_)));

    let mut bb = backbone("tiny_backbone.onnx", opts(42));
    let e = bb.predict(&[]).expect_err("no views");
    assert!(e.to_string().contains("at least 1"), "{e}");
    let mut inputs = views(2, 42, 28, 7);
    inputs[1].rgb = retrofit_core::Map2::filled(28, 28, [0.5f32; 3]);
    let e = bb.predict(&inputs).expect_err("sizes");
    assert!(e.to_string().contains("same size"), "{e}");
}

/// A model that passes the load-time contract check but whose `depth` is one column short at
/// run time: `predict` returns `OutputShape` naming the output and both shapes, no panic.
#[test]
fn output_misshaped_only_at_run_time_is_an_error() {
    let mut bb = backbone("tiny_backbone_runtime_bad.onnx", opts(42));
    let e = bb.predict(&views(2, 42, 28, 7)).expect_err("misshaped");
    match &e {
        OnnxError::OutputShape {
            name,
            got,
            expected,
        } => {
            assert_eq!(name, "depth");
            assert_eq!(got, &vec![1, 2, 28, 41, 1], "{e}");
            assert_eq!(expected, "[1, 2, 28, 42, 1]", "{e}");
        }
        other => panic!("expected OutputShape, got {other}"),
    }
}

/// The memory warning carries the estimate of the largest window's attention tensor, and
/// appears only above the budget: VGGT's 518×350 (37×25 patches + 5 tokens = 930 per view)
/// at 16 views per window is 16·(16·930)²·4 B = 13.2 GiB.
#[test]
fn memory_warning_gives_the_estimate_before_running() {
    let bb = backbone("tiny_backbone.onnx", OnnxOptions::default());
    assert_eq!(bb.memory_warning_for(16, 518, 350).expect("plan"), None);
    let small = OnnxOptions {
        memory_budget_bytes: 1 << 30,
        ..OnnxOptions::default()
    };
    let bb = backbone("tiny_backbone.onnx", small);
    let w = bb
        .memory_warning_for(40, 518, 350)
        .expect("plan")
        .expect("over budget");
    // 40 views → windows of at most 16: the estimate is the 16-view one
    assert!(w.starts_with("16 views per window at 518x350"), "{w}");
    assert!(w.contains("about 13.2 GiB"), "{w}");
    assert!(w.contains("budget 1.0 GiB"), "{w}");
    assert_eq!(bb.memory_warning_for(1, 518, 350).expect("plan"), None);
}
