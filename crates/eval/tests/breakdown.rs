//! Per-primitive completeness and accuracy per surface class on a hand-made scan with known
//! answers: a fronto-parallel wall, a wall slanted by 70° and a thin bar, far apart.

use retrofit_core::Rigid3;
use retrofit_eval::breakdown::{
    SurfaceClass, accuracy_by_class, completeness_by_label, nearest_gt,
};
use retrofit_eval::{Eth3dOptions, GtScan, evaluate_eth3d};

const TOL: [f64; 3] = [0.01, 0.02, 0.05];

/// Scanner (and camera) at the origin. Primitive 0: a wall at z = 2 (normal towards the
/// scanner); 1: a wall through (1.5, 0, 2) turned 70° about y; 2: a 1 cm bar along y at
/// x = −1.2, z = 2. Every point with its primitive and unit normal.
fn scene() -> (Vec<[f32; 3]>, Vec<u32>, Vec<[f32; 3]>) {
    let (mut p, mut l, mut n) = (Vec::new(), Vec::new(), Vec::new());
    let step = 0.004f32;
    for i in -40..=40 {
        for j in -40..=40 {
            let (u, v) = (i as f32 * step, j as f32 * step);
            p.push([u, v, 2.0]);
            l.push(0);
            n.push([0.0, 0.0, -1.0]);
        }
    }
    let a = 70f32.to_radians();
    // the slanted wall's in-plane direction and its normal (towards the origin, roughly)
    let (t, nn) = ([a.cos(), 0.0, a.sin()], [a.sin(), 0.0, -a.cos()]);
    let c = [1.5f32, 0.0, 2.0];
    let nn = if nn[0] * c[0] + nn[2] * c[2] > 0.0 {
        nn.map(|x| -x)
    } else {
        nn
    };
    for i in -30..=30 {
        for j in -40..=40 {
            let (u, v) = (i as f32 * step, j as f32 * step);
            p.push([c[0] + u * t[0], v, c[2] + u * t[2]]);
            l.push(1);
            n.push(nn);
        }
    }
    for j in -100..=100 {
        p.push([-1.2, j as f32 * step, 2.0]);
        l.push(2);
        n.push([0.0, 0.0, -1.0]);
    }
    (p, l, n)
}

fn scan(points: Vec<[f32; 3]>) -> Vec<GtScan> {
    vec![GtScan {
        global_from_scan: Rigid3::identity(),
        points_in_scan: points,
    }]
}

fn opts() -> Eth3dOptions {
    Eth3dOptions {
        tolerances: TOL.to_vec(),
        ..Eth3dOptions::default()
    }
}

#[test]
fn per_primitive_completeness_of_the_gt_and_of_the_gt_without_one_primitive() {
    let (gt, labels, _) = scene();
    let scans = scan(gt.clone());
    let r = evaluate_eth3d(&gt, &scans, &opts(), true).expect("known answer");
    for c in r.gt_complete.as_ref().expect("known answer") {
        let by = completeness_by_label(c, &labels, 3).expect("known answer");
        assert_eq!(by, vec![Some(1.0); 3]);
    }
    for drop in 0..3u32 {
        let recon: Vec<[f32; 3]> = gt
            .iter()
            .zip(&labels)
            .filter(|(_, l)| **l != drop)
            .map(|(p, _)| *p)
            .collect();
        let r = evaluate_eth3d(&recon, &scans, &opts(), true).expect("known answer");
        for c in r.gt_complete.as_ref().expect("known answer") {
            let by = completeness_by_label(c, &labels, 4).expect("known answer");
            for (k, v) in by.iter().enumerate().take(3) {
                let want = if k as u32 == drop { 0.0 } else { 1.0 };
                assert_eq!(*v, Some(want), "primitive {k} with {drop} dropped");
            }
            // a label without points is absent, not 0
            assert_eq!(by[3], None);
        }
    }
}

#[test]
fn accuracy_per_surface_class_with_a_known_displaced_subset() {
    let (gt, labels, normals) = scene();
    let cams = [[0.0f64; 3]];
    let thin = |l: u32| l == 2;
    let gt_class: Vec<SurfaceClass> = gt
        .iter()
        .zip(&labels)
        .zip(&normals)
        .map(|((p, &l), n)| SurfaceClass::of(thin(l), *n, *p, &cams))
        .collect();
    // the walls fall in their classes: the fronto wall within atan(0.16·√2 / 2) < 7°, the
    // slanted one at 70° ± 8°
    for (c, &l) in gt_class.iter().zip(&labels) {
        let want = [
            SurfaceClass::Fronto,
            SurfaceClass::Slanted,
            SurfaceClass::Thin,
        ][l as usize];
        assert_eq!(*c, want);
    }
    // recon: the GT, with the fronto wall's points of u > 0 moved 3 cm towards the scanner
    let recon: Vec<[f32; 3]> = gt
        .iter()
        .zip(&labels)
        .map(|(p, &l)| {
            if l == 0 && p[0] > 0.0 {
                let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                p.map(|x| x * (r - 0.03) / r)
            } else {
                *p
            }
        })
        .collect();
    let moved = recon.iter().zip(&gt).filter(|(a, b)| a != b).count();
    let fronto = labels.iter().filter(|&&l| l == 0).count();
    assert_eq!(moved, 40 * 81);
    let r = evaluate_eth3d(&recon, &scan(gt.clone()), &opts(), true).expect("known answer");
    let near = nearest_gt(&recon, &gt).expect("known answer");
    let point_class: Vec<u32> = near.iter().map(|&i| gt_class[i as usize] as u32).collect();
    let n = recon.len() as f64;
    for (t, classes) in r
        .recon_classes
        .as_ref()
        .expect("known answer")
        .iter()
        .enumerate()
    {
        let by = accuracy_by_class(classes, &point_class, 4).expect("known answer");
        // shares: the moved points keep their wall's class (their nearest GT point is theirs)
        assert_eq!(by[SurfaceClass::Fronto as usize].points, fronto);
        assert_eq!(by[SurfaceClass::Oblique as usize].points, 0);
        assert_eq!(by[SurfaceClass::Oblique as usize].accuracy, None);
        assert_eq!(by[SurfaceClass::Thin as usize].share, 201.0 / n);
        for c in [SurfaceClass::Thin, SurfaceClass::Slanted] {
            assert_eq!(by[c as usize].accuracy, Some(1.0), "{c:?} at {}", TOL[t]);
        }
        let f = &by[SurfaceClass::Fronto as usize];
        if TOL[t] < 0.03 {
            // 3 cm in front of the wall, in the free space of their own beams: inaccurate
            assert_eq!(f.inaccurate, moved, "at {}", TOL[t]);
            let want = (fronto - moved) as f64 / fronto as f64;
            assert_eq!(f.accuracy, Some(want));
            assert_eq!(f.share_of_inaccurate, Some(1.0));
        } else {
            assert_eq!(f.accuracy, Some(1.0));
            assert_eq!(f.share_of_inaccurate, None);
        }
    }
}
