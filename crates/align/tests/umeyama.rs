//! Umeyama / Huber / ICP against known transforms (seeded synthetic data).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_align::{
    AlignError, HuberOptions, IcpOptions, icp_point_to_point, umeyama, umeyama_huber,
};
use retrofit_core::nalgebra::UnitQuaternion;
use retrofit_core::{Sim3, Vec3};

fn random_sim3(rng: &mut ChaCha8Rng, with_scale: bool) -> Sim3 {
    let axis = Vec3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    );
    let rot = UnitQuaternion::from_scaled_axis(axis.normalize() * rng.random_range(0.1..3.1));
    let t = Vec3::new(
        rng.random_range(-10.0..10.0),
        rng.random_range(-10.0..10.0),
        rng.random_range(-10.0..10.0),
    );
    let s = if with_scale {
        rng.random_range(0.2..5.0)
    } else {
        1.0
    };
    Sim3::new(s, rot, t)
}

fn random_cloud(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            [
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.5..3.0),
            ]
        })
        .collect()
}

fn apply(t: &Sim3, p: &[f64; 3]) -> [f64; 3] {
    let v = t.transform_point(&Vec3::new(p[0], p[1], p[2]));
    [v.x, v.y, v.z]
}

fn assert_close(a: &Sim3, b: &Sim3, tol: f64) {
    assert!(
        (a.scale - b.scale).abs() < tol,
        "scale {} vs {}",
        a.scale,
        b.scale
    );
    assert!(
        a.rotation.angle_to(&b.rotation) < tol,
        "rotation differs by {}",
        a.rotation.angle_to(&b.rotation)
    );
    assert!(
        (a.translation - b.translation).norm() < tol,
        "translation {:?} vs {:?}",
        a.translation,
        b.translation
    );
}

#[test]
fn recovers_random_sim3_and_se3_exactly_without_noise() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for trial in 0..40 {
        let with_scale = trial % 2 == 0;
        let gt = random_sim3(&mut rng, with_scale);
        let n = [3usize, 4, 10, 1000][trial % 4];
        let src = random_cloud(&mut rng, n);
        let dst: Vec<[f64; 3]> = src.iter().map(|p| apply(&gt, p)).collect();
        let est = umeyama(&src, &dst, None, with_scale).expect("fit");
        assert_close(&est, &gt, 1e-9);
        assert!((est.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-12);
    }
}

#[test]
fn parallel_path_and_f32_input_agree() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let gt = random_sim3(&mut rng, true);
    let src = random_cloud(&mut rng, 300_000);
    let dst: Vec<[f64; 3]> = src.iter().map(|p| apply(&gt, p)).collect();
    let est = umeyama(&src, &dst, None, true).expect("fit");
    assert_close(&est, &gt, 1e-9);
    // f32 inputs: exact up to the f32 rounding of the inputs
    let s32: Vec<[f32; 3]> = src
        .iter()
        .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
        .collect();
    let d32: Vec<[f32; 3]> = dst
        .iter()
        .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
        .collect();
    let est32 = umeyama(&s32, &d32, None, true).expect("fit");
    assert_close(&est32, &gt, 1e-5);
}

#[test]
fn recovers_under_gaussian_noise() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..5 {
        let gt = random_sim3(&mut rng, true);
        let src = random_cloud(&mut rng, 20_000);
        let dst: Vec<[f64; 3]> = src
            .iter()
            .map(|p| {
                let q = apply(&gt, p);
                // approx N(0, 0.01 * scale) via sum of uniforms
                let mut nz = || {
                    (0..4).map(|_| rng.random_range(-0.5f64..0.5)).sum::<f64>() * 0.017 * gt.scale
                };
                [q[0] + nz(), q[1] + nz(), q[2] + nz()]
            })
            .collect();
        let est = umeyama(&src, &dst, None, true).expect("fit");
        assert!(
            (est.scale / gt.scale - 1.0).abs() < 2e-3,
            "{} vs {}",
            est.scale,
            gt.scale
        );
        assert!(est.rotation.angle_to(&gt.rotation) < 2e-3);
        assert!((est.translation - gt.translation).norm() < 0.02 * gt.scale.max(1.0));
    }
}

fn with_outliers(
    rng: &mut ChaCha8Rng,
    gt: &Sim3,
    n: usize,
    frac: f64,
) -> (Vec<[f64; 3]>, Vec<[f64; 3]>, Vec<bool>) {
    let src = random_cloud(rng, n);
    let mut is_out = vec![false; n];
    let dst = src
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q = apply(gt, p);
            if rng.random_range(0.0..1.0) < frac {
                is_out[i] = true;
                [
                    q[0] + rng.random_range(-5.0..5.0),
                    q[1] + rng.random_range(-5.0..5.0),
                    q[2] + 3.0,
                ]
            } else {
                q
            }
        })
        .collect();
    (src, dst, is_out)
}

#[test]
fn outliers_are_removed_by_weights_and_downweighted_by_huber() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let gt = random_sim3(&mut rng, true);
    let (src, dst, is_out) = with_outliers(&mut rng, &gt, 5000, 0.2);
    // plain fit is badly off
    let plain = umeyama(&src, &dst, None, true).expect("fit");
    assert!((plain.translation - gt.translation).norm() > 0.1);
    // zero weight on outliers: exact again
    let w: Vec<f64> = is_out.iter().map(|&o| if o { 0.0 } else { 2.5 }).collect();
    let est = umeyama(&src, &dst, Some(&w), true).expect("fit");
    assert_close(&est, &gt, 1e-9);
    // Huber IRLS without knowing the outliers: much better than the plain fit
    let opts = HuberOptions {
        delta: 0.05,
        iterations: 20,
    };
    let (hub, rep) = umeyama_huber(&src, &dst, None, true, &opts).expect("fit");
    let err_plain = (plain.translation - gt.translation).norm();
    let err_hub = (hub.translation - gt.translation).norm();
    assert!(
        err_hub < 0.2 * err_plain,
        "huber {err_hub} vs plain {err_plain}"
    );
    assert!(
        rep.inlier_fraction > 0.7 && rep.inlier_fraction < 0.9,
        "{}",
        rep.inlier_fraction
    );
    assert!(rep.median_residual < 0.05);
    assert!(rep.iterations >= 1 && rep.iterations <= 20);
}

#[test]
fn mirrored_input_gives_a_proper_rotation() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let src = random_cloud(&mut rng, 500);
    // dst = reflection of src (x -> -x): no rotation fits exactly, but the result must be proper
    let dst: Vec<[f64; 3]> = src.iter().map(|p| [-p[0], p[1], p[2]]).collect();
    for with_scale in [false, true] {
        let est = umeyama(&src, &dst, None, with_scale).expect("fit");
        let det = est.rotation.to_rotation_matrix().matrix().determinant();
        assert!((det - 1.0).abs() < 1e-12, "det {det}");
        assert!(est.scale > 0.0 && est.scale.is_finite());
    }
    // planar src mirrored across its own plane: the guard gives the exact identity-like fit
    let planar: Vec<[f64; 3]> = (0..100)
        .map(|i| [(i % 10) as f64, (i / 10) as f64 * 0.7, 0.0])
        .collect();
    let mirrored: Vec<[f64; 3]> = planar.iter().map(|p| [p[0], p[1], -p[2]]).collect();
    let est = umeyama(&planar, &mirrored, None, true).expect("fit");
    assert!(est.rotation.angle() < 1e-9 && (est.scale - 1.0).abs() < 1e-9);
}

#[test]
fn degenerate_inputs_are_errors() {
    let p3 = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    assert!(matches!(
        umeyama(&p3[..2], &p3[..2], None, true),
        Err(AlignError::TooFewPoints { n: 2, .. })
    ));
    assert!(matches!(
        umeyama::<[f64; 3]>(&[], &[], None, true),
        Err(AlignError::TooFewPoints { n: 0, .. })
    ));
    assert!(matches!(
        umeyama(&p3, &p3[..2], None, true),
        Err(AlignError::LengthMismatch { .. })
    ));
    let collinear: Vec<[f64; 3]> = (0..10)
        .map(|i| [i as f64, 2.0 * i as f64, -(i as f64)])
        .collect();
    assert!(matches!(
        umeyama(&collinear, &collinear, None, true),
        Err(AlignError::Degenerate(_))
    ));
    let same = vec![[1.0, 2.0, 3.0]; 10];
    assert!(matches!(
        umeyama(&same, &same, None, false),
        Err(AlignError::Degenerate(_))
    ));
    let src: Vec<[f64; 3]> = (0..10)
        .map(|i| [i as f64, (i * i) as f64, (i % 3) as f64])
        .collect();
    assert!(matches!(
        umeyama(&src, &same, None, true),
        Err(AlignError::Degenerate(_))
    ));
    assert!(matches!(
        umeyama(&src, &src, Some(&[0.0; 10]), true),
        Err(AlignError::Degenerate(_))
    ));
    let mut w = vec![1.0; 10];
    w[4] = -1.0;
    assert!(matches!(
        umeyama(&src, &src, Some(&w), true),
        Err(AlignError::InvalidWeight { index: 4, .. })
    ));
    w[4] = f64::NAN;
    assert!(matches!(
        umeyama(&src, &src, Some(&w), true),
        Err(AlignError::InvalidWeight { index: 4, .. })
    ));
    let mut bad = src.clone();
    bad[7][1] = f64::NAN;
    assert!(matches!(
        umeyama(&bad, &src, None, true),
        Err(AlignError::NonFinite {
            what: "src",
            index: 7
        })
    ));
    assert!(matches!(
        umeyama(&src, &bad, None, true),
        Err(AlignError::NonFinite {
            what: "dst",
            index: 7
        })
    ));
    bad[0][0] = f64::INFINITY;
    assert!(matches!(
        umeyama(&bad, &src, None, true),
        Err(AlignError::NonFinite {
            what: "src",
            index: 0
        })
    ));
    // only two points with non-zero weight are collinear
    let mut w2 = vec![0.0; 10];
    w2[1] = 1.0;
    w2[2] = 1.0;
    assert!(umeyama(&src, &src, Some(&w2), true).is_err());
    assert!(
        HuberOptions {
            delta: 0.0,
            iterations: 5
        }
        .validate()
        .is_err()
    );
    assert!(
        HuberOptions {
            delta: 0.1,
            iterations: 0
        }
        .validate()
        .is_err()
    );
    assert!(HuberOptions::default().validate().is_ok());
    assert!(
        IcpOptions {
            max_iterations: 0,
            ..Default::default()
        }
        .validate()
        .is_err()
    );
}

#[test]
fn icp_refines_a_perturbed_initial_guess() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    // a structured, non-symmetric surface cloud: a bumpy sheet
    let dst: Vec<[f32; 3]> = (0..20_000)
        .map(|_| {
            let x: f64 = rng.random_range(-1.0..1.0);
            let y: f64 = rng.random_range(-1.0..1.0);
            let z = 0.3 * (3.0 * x).sin() * (2.0 * y).cos() + 0.2 * x * y;
            [x as f32, y as f32, z as f32]
        })
        .collect();
    let gt = Sim3::new(
        1.0,
        UnitQuaternion::from_scaled_axis(Vec3::new(0.02, -0.03, 0.05)),
        Vec3::new(0.03, -0.02, 0.01),
    );
    let inv = gt.inverse();
    // src = gt^-1(dst) so that dst = gt(src)
    let src: Vec<[f32; 3]> = dst
        .iter()
        .map(|p| {
            let v = inv.transform_point(&Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64));
            [v.x as f32, v.y as f32, v.z as f32]
        })
        .collect();
    let opts = IcpOptions {
        max_iterations: 60,
        max_correspondence_distance: 0.2,
        ..Default::default()
    };
    let (est, rep) = icp_point_to_point(&src, &dst, Sim3::identity(), &opts).expect("icp");
    assert!(
        est.rotation.angle_to(&gt.rotation) < 1e-4,
        "{}",
        est.rotation.angle_to(&gt.rotation)
    );
    assert!((est.translation - gt.translation).norm() < 1e-4);
    assert_eq!(est.scale, 1.0);
    assert!(rep.inlier_fraction > 0.99);
    assert!(rep.rms_residual < 1e-4, "{}", rep.rms_residual);
}
