//! Brute-force oracles (seeded proptest cases): NN distances, precision/recall, ETH3D
//! completeness (O(n·m) NN) and ETH3D accuracy (beam test over every scan point, no grid).
// The oracles compare arrays indexed by tolerance side by side: indices read best.
#![allow(clippy::needless_range_loop)]

use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::nalgebra::UnitQuaternion;
use retrofit_core::{Rigid3, Vec3};
use retrofit_eval::kdtree::KdTree;
use retrofit_eval::{
    AccuracyClass, Eth3dOptions, GtScan, NnOptions, eth3d_gt_points_global, evaluate_eth3d,
    evaluate_nn,
};
use std::collections::HashMap;

fn cloud(rng: &mut ChaCha8Rng, n: usize, ext: f32) -> Vec<[f32; 3]> {
    (0..n)
        .map(|_| {
            [
                rng.random_range(-ext..ext),
                rng.random_range(-ext..ext),
                rng.random_range(-ext..ext),
            ]
        })
        .collect()
}

fn d2_64(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    (0..3).map(|k| (a[k] as f64 - b[k] as f64).powi(2)).sum()
}

fn brute_nn(pts: &[[f32; 3]], q: &[f32; 3]) -> f64 {
    pts.iter()
        .map(|p| d2_64(p, q))
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

proptest! {
    #![proptest_config(retrofit_testkit::proptest_config(12))]

    #[test]
    fn nn_mode_matches_brute_force(seed in 0u64..1_000_000) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n_gt = rng.random_range(1..400usize);
        let n_rec = rng.random_range(1..400usize);
        let gt = cloud(&mut rng, n_gt, 1.0);
        // recon: noisy copies of GT points plus far outliers
        let mut rec: Vec<[f32; 3]> = (0..n_rec).map(|i| {
            let g = gt[i % gt.len()];
            [g[0] + rng.random_range(-0.05..0.05), g[1] + rng.random_range(-0.05..0.05), g[2]]
        }).collect();
        rec.extend(cloud(&mut rng, 20, 5.0));
        let opts = NnOptions { tolerances: vec![0.01, 0.03, 0.1, 0.5] };
        let r = evaluate_nn(&rec, &gt, &opts).expect("eval");
        let acc: Vec<f64> = rec.iter().map(|q| brute_nn(&gt, q)).collect();
        let comp: Vec<f64> = gt.iter().map(|q| brute_nn(&rec, q)).collect();
        for (ti, &t) in opts.tolerances.iter().enumerate() {
            let p = acc.iter().filter(|&&d| d < t).count() as f64 / acc.len() as f64;
            let rc = comp.iter().filter(|&&d| d < t).count() as f64 / comp.len() as f64;
            prop_assert_eq!(r.precision[ti], p);
            prop_assert_eq!(r.recall[ti], rc);
            let f = if p + rc > 0.0 { 2.0 * p * rc / (p + rc) } else { 0.0 };
            prop_assert!((r.f1[ti] - f).abs() < 1e-15);
        }
        let am = acc.iter().sum::<f64>() / acc.len() as f64;
        let cm = comp.iter().sum::<f64>() / comp.len() as f64;
        prop_assert!((r.accuracy_mean - am).abs() < 1e-12);
        prop_assert!((r.completeness_mean - cm).abs() < 1e-12);
        prop_assert_eq!(r.accuracy_median, median(acc));
        prop_assert_eq!(r.completeness_median, median(comp));
        prop_assert!((r.overall - 0.5 * (am + cm)).abs() < 1e-12);
    }

    #[test]
    fn kdtree_distances_match_brute_force(seed in 0u64..1_000_000) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = rng.random_range(1..2000usize);
        let pts = cloud(&mut rng, n, 1.0);
        let tree = KdTree::new(&pts).expect("tree");
        for q in cloud(&mut rng, 100, 3.0) {
            let hit = tree.nearest(&q, f64::INFINITY).expect("hit");
            prop_assert_eq!(hit.d2.sqrt(), brute_nn(&pts, &q));
        }
    }

    #[test]
    fn eth3d_matches_brute_force_definitions(seed in 0u64..1_000_000) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (scans, recon) = scene(&mut rng);
        let opts = Eth3dOptions { tolerances: vec![0.002, 0.005, 0.01, 0.05], voxel_size: 0.02, ..Eth3dOptions::default() };
        let r = evaluate_eth3d(&recon, &scans, &opts, true).expect("eval");
        let tol_sq: Vec<f32> = opts.tolerances.iter().map(|&t| { let t = t as f32; t * t }).collect();
        let inv = (1.0 / (opts.voxel_size as f32) as f64) as f32;

        // Completeness: O(n·m) float32 NN.
        let gt = eth3d_gt_points_global(&scans);
        let first: Vec<usize> = gt.iter().map(|g| {
            let d2 = recon.iter().map(|p| {
                let (a, b, c) = (g[0] - p[0], g[1] - p[1], g[2] - p[2]);
                (a * a + b * b) + c * c
            }).fold(f32::INFINITY, f32::min);
            tol_sq.iter().position(|&t| d2 <= t).unwrap_or(tol_sq.len())
        }).collect();
        let gc = r.gt_complete.as_ref().expect("per point");
        for t in 0..tol_sq.len() {
            for (i, &f) in first.iter().enumerate() {
                prop_assert_eq!(gc[t][i], f <= t, "gt point {} tolerance {}", i, t);
            }
        }
        let comp = brute_completeness(&gt, &first, tol_sq.len(), inv);
        for t in 0..tol_sq.len() {
            prop_assert!((r.completeness[t] - comp[t]).abs() < 1e-6, "completeness {} vs {}", r.completeness[t], comp[t]);
        }

        // Accuracy: beam test against every scan point of every scan.
        let cls = brute_accuracy_classes(&recon, &scans, &opts, &tol_sq);
        let rc = r.recon_classes.as_ref().expect("per point");
        for t in 0..tol_sq.len() {
            for i in 0..recon.len() {
                prop_assert_eq!(rc[t][i], cls[t][i], "recon point {} tolerance {}", i, t);
            }
        }
        let acc = brute_accuracy(&recon, &cls, inv);
        for t in 0..tol_sq.len() {
            prop_assert!((r.accuracy[t] - acc[t]).abs() < 1e-6, "accuracy {} vs {}", r.accuracy[t], acc[t]);
        }
        let observed = (0..recon.len()).filter(|&i| cls[tol_sq.len() - 1][i] != AccuracyClass::Unobserved).count();
        prop_assert_eq!(r.num_observed_recon_points, observed);
        prop_assert!(observed > 0);
    }
}

/// Two scanners looking at a bumpy wall and a box, scan grids in azimuth/inclination; recon =
/// GT + noise, free-space points in front of the wall, points behind it, and random points.
fn scene(rng: &mut ChaCha8Rng) -> (Vec<GtScan>, Vec<[f32; 3]>) {
    let mut scans = Vec::new();
    for s in 0..2 {
        let axis = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let rot = UnitQuaternion::from_scaled_axis(axis.normalize() * rng.random_range(0.0..3.0));
        let t = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let mut pts = Vec::new();
        // a wall at x ≈ 1.5 m, seen over ±25° azimuth (wrapping at ±180° for scan 1)
        let az0 = if s == 1 { std::f64::consts::PI } else { 0.0 };
        for i in 0..40 {
            for j in 0..30 {
                let az = az0 + (i as f64 - 20.0) * 0.0125 + rng.random_range(-0.001..0.001);
                let inc = std::f64::consts::FRAC_PI_2 + (j as f64 - 15.0) * 0.0125;
                let dir = Vec3::new(inc.sin() * az.cos(), inc.sin() * az.sin(), inc.cos());
                let range = 1.5 / dir.x.abs().max(0.3) + 0.02 * (3.0 * az).sin();
                let p = dir * range;
                pts.push([p.x as f32, p.y as f32, p.z as f32]);
            }
        }
        scans.push(GtScan {
            global_from_scan: Rigid3::new(rot, t),
            points_in_scan: pts,
        });
    }
    let gt = eth3d_gt_points_global(&scans);
    let mut recon = Vec::new();
    for g in &gt {
        match rng.random_range(0..10) {
            0..=5 => recon.push([
                g[0] + rng.random_range(-0.004f32..0.004),
                g[1] + rng.random_range(-0.004f32..0.004),
                g[2] + rng.random_range(-0.004f32..0.004),
            ]),
            6 => recon.push(*g),
            _ => {}
        }
    }
    // points along the scan rays, in front of and behind the surface
    for s in &scans {
        let inv = s.global_from_scan;
        for p in s.points_in_scan.iter().step_by(7) {
            let f: f64 = rng.random_range(0.5..1.2);
            let v = inv.transform_point(&Vec3::new(
                p[0] as f64 * f,
                p[1] as f64 * f,
                p[2] as f64 * f,
            ));
            recon.push([v.x as f32, v.y as f32, v.z as f32]);
        }
    }
    recon.extend(cloud(rng, 50, 2.0));
    (scans, recon)
}

fn cell(p: &[f32; 3], inv: f32, shift: f32) -> (i64, i64, i64) {
    let c = |v: f32| (v * inv + shift).floor() as i64;
    (c(p[0]), c(p[1]), c(p[2]))
}

fn brute_completeness(gt: &[[f32; 3]], first: &[usize], nt: usize, inv: f32) -> Vec<f64> {
    let mut sum = vec![0.0f64; nt];
    let mut cells = 0usize;
    for shift in [0.0f32, 0.5] {
        let mut map: HashMap<(i64, i64, i64), (usize, Vec<usize>)> = HashMap::new();
        for (g, &f) in gt.iter().zip(first) {
            let e = map.entry(cell(g, inv, shift)).or_insert((0, vec![0; nt]));
            e.0 += 1;
            for t in f..nt {
                e.1[t] += 1;
            }
        }
        cells += map.len();
        for (n, c) in map.values() {
            for t in 0..nt {
                sum[t] += c[t] as f64 / *n as f64;
            }
        }
    }
    sum.iter()
        .map(|s| (s / cells as f64) as f32 as f64)
        .collect()
}

fn brute_accuracy_classes(
    recon: &[[f32; 3]],
    scans: &[GtScan],
    opts: &Eth3dOptions,
    tol_sq: &[f32],
) -> Vec<Vec<AccuracyClass>> {
    let nt = tol_sq.len();
    let beam0 = opts.beam_start_radius_meters as f32;
    let tan_div = (((std::f64::consts::PI / 180.0) as f32
        * opts.beam_divergence_halfangle_deg as f32) as f64)
        .tan() as f32;
    let dot = |a: &[f32; 3], b: &[f32; 3]| a[0] * b[0] + (a[1] * b[1] + a[2] * b[2]);
    // scan_from_global in float, as the official code builds it
    let xf: Vec<([[f32; 3]; 3], [f32; 3])> = scans
        .iter()
        .map(|s| {
            let m = s.global_from_scan.to_matrix4();
            let mut rt = [[0.0f32; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    rt[i][j] = m[(j, i)] as f32;
                }
            }
            let nt3 = [
                -(m[(0, 3)] as f32),
                -(m[(1, 3)] as f32),
                -(m[(2, 3)] as f32),
            ];
            let t = [dot(&rt[0], &nt3), dot(&rt[1], &nt3), dot(&rt[2], &nt3)];
            (rt, t)
        })
        .collect();
    let mut out = vec![vec![AccuracyClass::Unobserved; recon.len()]; nt];
    for (i, p) in recon.iter().enumerate() {
        let mut first = nt;
        let mut inacc = false;
        for (s, (rt, t)) in scans.iter().zip(&xf) {
            let q = [
                dot(&rt[0], p) + t[0],
                dot(&rt[1], p) + t[1],
                dot(&rt[2], p) + t[2],
            ];
            let beam = beam0 + dot(&q, &q).sqrt() * tan_div;
            for sp in &s.points_in_scan {
                let r = dot(sp, sp).sqrt();
                let d = [sp[0] / r, sp[1] / r, sp[2] / r];
                let along = dot(&d, &q);
                if along < 0.0 {
                    continue;
                }
                let e = [
                    q[0] - along * d[0],
                    q[1] - along * d[1],
                    q[2] - along * d[2],
                ];
                if dot(&e, &e) > beam * beam {
                    continue;
                }
                let f = [sp[0] - q[0], sp[1] - q[1], sp[2] - q[2]];
                let d2 = dot(&f, &f);
                if let Some(k) = tol_sq.iter().position(|&t| d2 <= t) {
                    first = first.min(k);
                }
                if along < r {
                    inacc = true;
                }
            }
        }
        for t in 0..nt {
            out[t][i] = if t >= first {
                AccuracyClass::Accurate
            } else if inacc {
                AccuracyClass::Inaccurate
            } else {
                AccuracyClass::Unobserved
            };
        }
    }
    out
}

fn brute_accuracy(recon: &[[f32; 3]], cls: &[Vec<AccuracyClass>], inv: f32) -> Vec<f64> {
    let nt = cls.len();
    let mut sum = vec![0.0f64; nt];
    let mut valid = vec![0usize; nt];
    for shift in [0.0f32, 0.5] {
        let mut map: HashMap<(i64, i64, i64), Vec<(usize, usize)>> = HashMap::new();
        for (i, p) in recon.iter().enumerate() {
            let e = map.entry(cell(p, inv, shift)).or_insert(vec![(0, 0); nt]);
            for t in 0..nt {
                match cls[t][i] {
                    AccuracyClass::Accurate => e[t].0 += 1,
                    AccuracyClass::Inaccurate => e[t].1 += 1,
                    AccuracyClass::Unobserved => {}
                }
            }
        }
        for c in map.values() {
            for t in 0..nt {
                let n = c[t].0 + c[t].1;
                if n > 0 {
                    sum[t] += (c[t].0 as f32 / n as f32) as f64;
                    valid[t] += 1;
                }
            }
        }
    }
    (0..nt)
        .map(|t| {
            if valid[t] == 0 {
                0.0
            } else {
                (sum[t] / valid[t] as f64) as f32 as f64
            }
        })
        .collect()
}

/// Scan points repeated hundreds of times (a tool that writes invalid returns as one point, or a
/// scan concatenated with itself) leave every classification and score as the brute-force
/// definitions give them: the collapse of coincident points is a shortcut, not an approximation.
#[test]
fn eth3d_with_coincident_scan_points_matches_brute_force() {
    for seed in [3u64, 17, 99] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut scans, mut recon) = scene(&mut rng);
        for s in &mut scans {
            let picks: Vec<[f32; 3]> = (0..4)
                .map(|_| s.points_in_scan[rng.random_range(0..s.points_in_scan.len())])
                .collect();
            for p in &picks {
                s.points_in_scan.extend(std::iter::repeat_n(*p, 700));
            }
        }
        let gt = eth3d_gt_points_global(&scans);
        // reconstruction points on and around the repeated ones
        for _ in 0..300 {
            let g = gt[gt.len() - 1 - rng.random_range(0..2800)];
            let e = rng.random_range(0.0f32..0.03);
            recon.push([g[0] + e, g[1] - e * 0.5, g[2] + e * 0.25]);
        }
        let opts = Eth3dOptions {
            tolerances: vec![0.002, 0.005, 0.01, 0.05],
            voxel_size: 0.02,
            ..Eth3dOptions::default()
        };
        let r = evaluate_eth3d(&recon, &scans, &opts, true).expect("eval");
        let tol_sq: Vec<f32> = opts
            .tolerances
            .iter()
            .map(|&t| {
                let t = t as f32;
                t * t
            })
            .collect();
        let inv = (1.0 / (opts.voxel_size as f32) as f64) as f32;
        let cls = brute_accuracy_classes(&recon, &scans, &opts, &tol_sq);
        let rc = r.recon_classes.as_ref().expect("per point");
        for t in 0..tol_sq.len() {
            for i in 0..recon.len() {
                assert_eq!(
                    rc[t][i], cls[t][i],
                    "seed {seed}: recon point {i} tolerance {t}"
                );
            }
        }
        let acc = brute_accuracy(&recon, &cls, inv);
        for t in 0..tol_sq.len() {
            assert!(
                (r.accuracy[t] - acc[t]).abs() < 1e-6,
                "seed {seed}: accuracy {} vs {}",
                r.accuracy[t],
                acc[t]
            );
        }
        assert_eq!(
            r.num_gt_points,
            gt.len(),
            "every copy still counts for completeness"
        );
    }
}
