//! The plane sweep on analytic scenes with exact GT.
use retrofit_testkit::planes as scene;

use retrofit_backbone::{
    BackboneError, PlaneSweep, PlaneSweepOptions, depth_hypotheses, sweep_view,
};
use retrofit_core::{Backbone, BackboneInput, Camera, Map2, Vec3};
use scene::Plane;

const NEAR: f64 = 2.5;
const FAR: f64 = 6.0;
const D: usize = 64;

/// Background plane z = 5 (untextured where x > 1.0), foreground plane z = 3 for x < −0.3.
fn scene() -> Vec<Plane> {
    let mut bg = Plane::z(5.0, 1);
    bg.flat = Some((Vec3::x(), 1.0));
    let mut fg = Plane::z(3.0, 2);
    fg.clip = Some((Vec3::x(), -0.3));
    vec![bg, fg]
}

fn views(planes: &[Plane]) -> (Vec<BackboneInput>, Map2<f32>) {
    let cam = Camera::pinhole(1, 160, 120, 150.0, 150.0, 80.0, 60.0);
    scene::cross_views(planes, &cam, Vec3::new(0.0, 0.0, 4.0), (NEAR, FAR), 2)
}

fn extra<'a>(v: &'a retrofit_core::BackboneView, name: &str) -> &'a Map2<f32> {
    &v.extras
        .iter()
        .find(|e| e.0 == name)
        .expect("extra present")
        .1
}

#[test]
fn recovers_plane_depths_and_entropy_tracks_texture() {
    let planes = scene();
    let (inputs, gt) = views(&planes);
    let opts = PlaneSweepOptions {
        num_depths: D,
        ..Default::default()
    };
    let out = sweep_view(0, &inputs, &opts).expect("sweep");
    let step = (1.0 / NEAR - 1.0 / FAR) / (D - 1) as f64;
    let cam = &out.camera;
    // textured pixels away from the depth edge (u ≈ 65), the flat region (u > 110) and borders
    let (mut n, mut within_half, mut errs) = (0, 0, vec![]);
    let (mut h_tex, mut n_tex, mut h_flat, mut n_flat) = (0.0, 0, 0.0, 0);
    for r in 6..114 {
        for c in 6..154 {
            let z = f64::from(*gt.get(c, r));
            let e = f64::from(*out.entropy.get(c, r));
            if c > 118 {
                h_flat += e;
                n_flat += 1;
            }
            if (58..=72).contains(&c) || c > 104 {
                continue;
            }
            h_tex += e;
            n_tex += 1;
            let est = f64::from(*out.depth.get(c, r));
            let err = (1.0 / est - 1.0 / z).abs() / step; // in hypothesis steps
            n += 1;
            within_half += usize::from(err < 0.5);
            errs.push(err);
        }
    }
    errs.sort_by(f64::total_cmp);
    let median = errs[errs.len() / 2];
    assert!(
        within_half as f64 > 0.97 * n as f64,
        "{within_half}/{n} within half a step"
    );
    assert!(median < 0.15, "median error {median} steps");
    let (h_tex, h_flat) = (h_tex / n_tex as f64, h_flat / n_flat as f64);
    assert!(
        h_flat > h_tex + 0.3,
        "entropy textured {h_tex:.3} vs flat {h_flat:.3}"
    );
    // confidence and mixture entropy follow the same way
    let mix = extra(&out, "mixture_entropy");
    assert!(mix.get(140, 60) > out.entropy.get(30, 60));
    assert!(out.confidence.get(30, 60) > out.confidence.get(140, 60));
    // extras are consistent with the depth
    let idx = extra(&out, "depth_index");
    let hyps = depth_hypotheses((NEAR, FAR), D);
    let k = *idx.get(30, 60) as usize;
    assert!((1.0 / hyps[k] - 1.0 / f64::from(*out.depth.get(30, 60))).abs() <= 0.5 * step + 1e-9);
    let best = extra(&out, "best_cost");
    assert!(*best.get(30, 60) < 0.2, "{}", best.get(30, 60));
    assert!(*extra(&out, "peak_ratio").get(30, 60) > 2.0);
    // points are the unprojected depths
    let p = out.points.get(30, 60);
    let z = f64::from(*out.depth.get(30, 60));
    let q = cam.unproject(&Camera::pixel_center(30, 60), z);
    let q = out.cam_from_world.inverse().transform_point(&q);
    assert!((f64::from(p[0]) - q.x).abs() < 1e-4 && (f64::from(p[2]) - q.z).abs() < 1e-4);
    assert_eq!(
        out.uncertainty_source,
        retrofit_core::UncertaintySource::LogitEntropy { channels: D }
    );
}

#[test]
fn slanted_plane_within_a_step() {
    // plane through (0, 0, 4) tilted 30° about the y axis
    let n = Vec3::new(0.5, 0.0, 0.75f64.sqrt());
    let plane = Plane {
        n,
        offset: n.dot(&Vec3::new(0.0, 0.0, 4.0)),
        clip: None,
        flat: None,
        seed: 9,
        scale: 0.1,
    };
    let (inputs, gt) = views(&[plane]);
    let opts = PlaneSweepOptions {
        num_depths: D,
        ..Default::default()
    };
    let out = sweep_view(0, &inputs, &opts).expect("sweep");
    let step = (1.0 / NEAR - 1.0 / FAR) / (D - 1) as f64;
    let (mut n_px, mut ok) = (0, 0);
    for r in 6..114 {
        for c in 6..154 {
            let z = f64::from(*gt.get(c, r));
            if !(NEAR..FAR).contains(&z) {
                continue;
            }
            n_px += 1;
            let err = (1.0 / f64::from(*out.depth.get(c, r)) - 1.0 / z).abs() / step;
            ok += usize::from(err < 1.0);
        }
    }
    assert!(n_px > 10_000);
    assert!(ok as f64 > 0.95 * n_px as f64, "{ok}/{n_px}");
}

#[test]
fn view_errors_name_the_view_and_predict_is_metric() {
    let planes = scene();
    let (mut inputs, _) = views(&planes);
    inputs.truncate(3);
    inputs[0].source_views = vec![1, 2];
    inputs[1].source_views = vec![];
    inputs[2].depth_range = None;
    let opts = PlaneSweepOptions {
        num_depths: 16,
        num_sources: 2,
        ..Default::default()
    };
    assert_eq!(
        sweep_view(1, &inputs, &opts).map(|_| ()),
        Err(BackboneError::NoSourceViews {
            view: "view1".into()
        })
    );
    assert_eq!(
        sweep_view(2, &inputs, &opts).map(|_| ()),
        Err(BackboneError::NoDepthRange {
            view: "view2".into()
        })
    );
    let mut ps = PlaneSweep::new(opts.clone()).expect("valid");
    assert!(ps.is_metric());
    // as a plug-in: a view that cannot be swept fails alone, with its reason; the others go on
    let done = std::sync::atomic::AtomicU64::new(0);
    let count = |k: u64| {
        done.fetch_add(k, std::sync::atomic::Ordering::Relaxed);
    };
    let per_view = ps.predict(&inputs, &count).expect("a run");
    assert_eq!(per_view.len(), 3);
    assert_eq!(
        done.load(std::sync::atomic::Ordering::Relaxed),
        3,
        "progress per view"
    );
    assert_eq!(
        per_view[1].as_ref().err().map(String::as_str),
        Some("no usable source view")
    );
    assert!(
        per_view[2]
            .as_ref()
            .err()
            .is_some_and(|e| e.contains("depth")),
        "{:?}",
        per_view[2].as_ref().err()
    );
    // view 0 names sources 1 and 2, which are outside a one-view slice
    let v = ps.predict(&inputs[..1], &|_| ()).expect("a run");
    assert!(
        v[0].as_ref().is_err_and(|e| e.contains("index 1")),
        "{:?}",
        v[0].as_ref().err()
    );
    assert_eq!(
        sweep_view(0, &inputs[..1], &opts).map(|_| ()),
        Err(BackboneError::BadViewIndex { index: 1, len: 1 })
    );
    inputs[1].source_views = vec![0];
    inputs[2].depth_range = Some((NEAR, FAR));
    let all = ps.predict(&inputs, &|_| ()).expect("all views");
    assert_eq!(all.len(), 3);
    assert_eq!(all[2].as_ref().expect("view 2").index, 2);
    assert!(
        PlaneSweep::new(PlaneSweepOptions {
            best_k: 3,
            num_sources: 2,
            ..Default::default()
        })
        .is_err()
    );
}
