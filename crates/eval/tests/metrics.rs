//! Depth metrics on hand-computable maps; option validation and edge cases.

use retrofit_core::Map2;
use retrofit_eval::{
    DepthOptions, Eth3dOptions, EvalError, GtScan, NnOptions, evaluate_depth, evaluate_eth3d,
    evaluate_nn,
};

#[test]
fn depth_metrics_by_hand() {
    // view 0: gt 1,2,4,inf ; pred 1.1, 2, 2, 5  -> valid pixels 0..3
    let gt0 = Map2::from_vec(2, 2, vec![1.0f32, 2.0, 4.0, f32::INFINITY]).expect("map");
    let pr0 = Map2::from_vec(2, 2, vec![1.1f32, 2.0, 2.0, 5.0]).expect("map");
    // view 1: gt 2, 0 (invalid), pred NaN (invalid), 1 -> no valid pixel
    let gt1 = Map2::from_vec(2, 1, vec![2.0f32, 0.0]).expect("map");
    let pr1 = Map2::from_vec(2, 1, vec![f32::NAN, 1.0]).expect("map");
    let opts = DepthOptions {
        taus: vec![1.05, 1.25, 2.5],
    };
    let r = evaluate_depth(&[pr0, pr1], &[gt0, gt1], &opts).expect("eval");
    let v = &r.per_view[0];
    assert_eq!(v.num_valid, 3);
    let e0 = 1.1f32 as f64 - 1.0;
    let abs_rel = (e0 / 1.0 + 0.0 + 2.0 / 4.0) / 3.0;
    let rmse = ((e0 * e0 + 0.0 + 4.0) / 3.0).sqrt();
    assert!((v.abs_rel - abs_rel).abs() < 1e-12, "{}", v.abs_rel);
    assert!((v.rmse - rmse).abs() < 1e-12);
    // ratios: 1.1, 1.0, 2.0
    assert_eq!(v.delta, vec![1.0 / 3.0, 2.0 / 3.0, 1.0]);
    assert_eq!(r.per_view[1].num_valid, 0);
    assert!(r.per_view[1].abs_rel.is_nan());
    // pooled = view 0 here
    assert_eq!(r.overall.num_valid, 3);
    assert!((r.overall.abs_rel - abs_rel).abs() < 1e-12);
    // default taus
    let d = DepthOptions::default();
    assert_eq!(d.taus.len(), 4);
    assert!((d.taus[0] - 1.25f64.sqrt()).abs() < 1e-15 && (d.taus[3] - 1.953125).abs() < 1e-15);
}

/// A view predicting nothing (all NaN) is a failed view: its GT pixels fail every δ, so it
/// lowers "overall" instead of being left out of it (which rewarded predicting nothing).
#[test]
fn an_all_nan_view_counts_as_failed() {
    let gt = Map2::filled(4, 2, 2.0f32);
    let good = Map2::filled(4, 2, 2.1f32);
    let nothing = Map2::filled(4, 2, f32::NAN);
    let opts = DepthOptions { taus: vec![1.25] };
    let one = evaluate_depth(
        std::slice::from_ref(&good),
        std::slice::from_ref(&gt),
        &opts,
    )
    .expect("eval");
    let r = evaluate_depth(&[good, nothing], &[gt.clone(), gt], &opts).expect("eval");
    assert_eq!(one.overall.delta, vec![1.0]);
    assert_eq!(r.per_view[1].delta, vec![0.0]);
    assert_eq!(r.per_view[1].num_missing, 8);
    assert_eq!(r.overall.delta, vec![0.5]);
    assert_eq!(r.overall.num_missing, 8);
    assert_eq!(r.overall.num_valid, 8);
}

#[test]
fn depth_errors_name_the_view() {
    let a = Map2::filled(2, 2, 1.0f32);
    let b = Map2::filled(3, 2, 1.0f32);
    let e = evaluate_depth(
        &[a.clone(), a.clone()],
        &[a.clone(), b],
        &DepthOptions::default(),
    )
    .expect_err("refused");
    assert!(
        matches!(
            e,
            EvalError::SizeMismatch {
                view: 1,
                pred_w: 2,
                gt_w: 3,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("view 1"));
    let e = evaluate_depth(std::slice::from_ref(&a), &[], &DepthOptions::default())
        .expect_err("refused");
    assert!(matches!(e, EvalError::ViewCountMismatch { pred: 1, gt: 0 }));
    assert!(DepthOptions { taus: vec![1.0] }.validate().is_err());
}

#[test]
fn options_are_validated() {
    let bad = |t: Vec<f64>| {
        Eth3dOptions {
            tolerances: t,
            ..Eth3dOptions::default()
        }
        .validate()
    };
    assert!(bad(vec![]).is_err());
    assert!(bad(vec![0.1, 0.05]).is_err());
    assert!(bad(vec![0.1, 0.1]).is_err());
    assert!(bad(vec![-0.1, 0.2]).is_err());
    assert!(bad(vec![f64::NAN]).is_err());
    // 0, and a tolerance that rounds to 0 in float32, are refused alike
    assert!(bad(vec![0.0, 0.1]).is_err());
    assert!(bad(vec![1e-50, 0.1]).is_err());
    assert!(bad(vec![1e-30, 0.1]).is_ok());
    assert!(
        NnOptions {
            tolerances: vec![1e-50]
        }
        .validate()
        .is_err()
    );
    assert!(Eth3dOptions::default().validate().is_ok());
    assert!(
        Eth3dOptions {
            voxel_size: 0.0,
            ..Eth3dOptions::default()
        }
        .validate()
        .is_err()
    );
    assert!(
        Eth3dOptions {
            beam_divergence_halfangle_deg: -1.0,
            ..Eth3dOptions::default()
        }
        .validate()
        .is_err()
    );
    assert!(NnOptions { tolerances: vec![] }.validate().is_err());
    assert!(
        NnOptions {
            tolerances: vec![0.2, 0.1]
        }
        .validate()
        .is_err()
    );
    assert!(NnOptions::default().validate().is_ok());
}

#[test]
fn nn_edge_cases() {
    let gt = vec![[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0]];
    let opts = NnOptions {
        tolerances: vec![0.1, 0.5, 2.0],
    };
    // empty reconstruction: zeros, infinite means
    let r = evaluate_nn(&[], &gt, &opts).expect("eval");
    assert_eq!(r.precision, vec![0.0; 3]);
    assert_eq!(r.recall, vec![0.0; 3]);
    assert!(r.accuracy_mean.is_infinite());
    // empty GT is an error
    assert!(matches!(
        evaluate_nn(&gt, &[], &opts),
        Err(EvalError::EmptyInput(_))
    ));
    // strict < : a point at exactly 0.5 does not count for t = 0.5
    let rec = vec![[0.0f32, 0.5, 0.0], [f32::NAN, 0.0, 0.0]];
    let r = evaluate_nn(&rec, &gt, &opts).expect("eval");
    assert_eq!(r.num_skipped_nonfinite, 1);
    assert_eq!(r.precision, vec![0.0, 0.0, 1.0]);
    // GT 0 at 0.5, GT 1 at sqrt(1.25)
    assert_eq!(r.recall, vec![0.0, 0.0, 1.0]);
    assert!((r.completeness_mean - 0.5 * (0.5 + 1.25f64.sqrt())).abs() < 1e-12);
    assert!((r.completeness_median - 0.5 * (0.5 + 1.25f64.sqrt())).abs() < 1e-12);
    assert_eq!(r.accuracy_median, 0.5);
    // ETH3D: empty GT is an error, empty recon all zero
    let scans = vec![GtScan {
        global_from_scan: Default::default(),
        points_in_scan: vec![],
    }];
    assert!(matches!(
        evaluate_eth3d(&gt, &scans, &Eth3dOptions::default(), false),
        Err(EvalError::EmptyInput(_))
    ));
}
