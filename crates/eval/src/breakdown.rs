//! Where the error is (issue 13): the ETH3D per-point results ([`crate::evaluate_eth3d`] with
//! `keep_per_point`) split by GT label.
//!
//! - **Completeness per label** (a primitive, or thin / not thin): the share of that label's GT
//!   points that are complete, per point (not voxel-weighted as the official score).
//! - **Accuracy per surface class**: every reconstruction point takes the class of its nearest GT
//!   point ([`nearest_gt`]). The evaluator judges a point against scan beams, not against one GT
//!   point, so there is no single "judging" GT point; the nearest one is defined for every point
//!   (the unobserved too) and is the surface the point is an estimate of. Per class: its share
//!   of the points, `accurate / (accurate + inaccurate)` per point, and its share of all the
//!   inaccurate points.
//! - **Surface class** of a GT point ([`SurfaceClass::of`]): thin if it lies on a thin primitive;
//!   otherwise by the angle between its surface normal and the direction from it to the nearest
//!   camera centre (the view that sees it at the finest resolution): fronto-parallel ≤ 30°,
//!   oblique 30–60°, slanted > 60°.

use crate::EvalError;
use crate::eth3d::AccuracyClass;
use crate::kdtree::KdTree;
use rayon::prelude::*;

/// Upper angle of the fronto-parallel class, degrees.
pub const FRONTO_MAX_DEG: f64 = 30.0;
/// Upper angle of the oblique class, degrees (above: slanted).
pub const OBLIQUE_MAX_DEG: f64 = 60.0;

/// The surface class of a GT point (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum SurfaceClass {
    /// On a thin primitive (pole, cable, rail).
    Thin = 0,
    /// Normal within 30° of the direction to the nearest camera.
    Fronto = 1,
    /// 30–60°.
    Oblique = 2,
    /// Beyond 60°.
    Slanted = 3,
}

impl SurfaceClass {
    /// Every class, in index order.
    pub const ALL: [Self; 4] = [Self::Thin, Self::Fronto, Self::Oblique, Self::Slanted];

    /// `"thin"`, `"fronto"`, `"oblique"`, `"slanted"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Thin => "thin",
            Self::Fronto => "fronto",
            Self::Oblique => "oblique",
            Self::Slanted => "slanted",
        }
    }

    /// The class of the GT point `p` with unit normal `normal` (either orientation), given the
    /// camera centres (world frame). A degenerate normal or no camera gives `Slanted`.
    pub fn of(thin: bool, normal: [f32; 3], p: [f32; 3], camera_centres: &[[f64; 3]]) -> Self {
        if thin {
            return Self::Thin;
        }
        let p = p.map(f64::from);
        let nearest = camera_centres.iter().min_by(|a, b| {
            let d = |c: &[f64; 3]| (0..3).map(|k| (c[k] - p[k]).powi(2)).sum::<f64>();
            d(a).total_cmp(&d(b))
        });
        let Some(c) = nearest else {
            return Self::Slanted;
        };
        let v = [c[0] - p[0], c[1] - p[1], c[2] - p[2]];
        let n = normal.map(f64::from);
        let (nv, vv, nn) = (
            n[0] * v[0] + n[1] * v[1] + n[2] * v[2],
            v[0] * v[0] + v[1] * v[1] + v[2] * v[2],
            n[0] * n[0] + n[1] * n[1] + n[2] * n[2],
        );
        let cos = nv.abs() / (vv * nn).sqrt();
        if !cos.is_finite() {
            return Self::Slanted;
        }
        let angle = cos.clamp(0.0, 1.0).acos().to_degrees();
        if angle <= FRONTO_MAX_DEG {
            Self::Fronto
        } else if angle <= OBLIQUE_MAX_DEG {
            Self::Oblique
        } else {
            Self::Slanted
        }
    }
}

/// Per label `0..num_labels`, the share of its GT points that are complete; `None` for a label
/// without points. `labels[i]` is GT point `i`'s label; labels `>= num_labels` are ignored.
pub fn completeness_by_label(
    complete: &[bool],
    labels: &[u32],
    num_labels: usize,
) -> Result<Vec<Option<f64>>, EvalError> {
    if complete.len() != labels.len() {
        return Err(EvalError::InvalidOptions(format!(
            "{} completeness flags for {} labels",
            complete.len(),
            labels.len()
        )));
    }
    let mut n = vec![(0usize, 0usize); num_labels];
    for (&c, &l) in complete.iter().zip(labels) {
        if let Some(x) = n.get_mut(l as usize) {
            x.0 += 1;
            x.1 += usize::from(c);
        }
    }
    Ok(n.into_iter()
        .map(|(all, done)| (all > 0).then(|| done as f64 / all as f64))
        .collect())
}

/// Accuracy of one class of reconstruction points.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassAccuracy {
    /// Points of the class.
    pub points: usize,
    /// Their share of all the classified-or-not points with a class.
    pub share: f64,
    pub accurate: usize,
    pub inaccurate: usize,
    /// `accurate / (accurate + inaccurate)`; `None` where none is observed.
    pub accuracy: Option<f64>,
    /// This class's share of all the inaccurate points (`None` if there are none).
    pub share_of_inaccurate: Option<f64>,
}

/// Per class `0..num_classes`, the accuracy of the reconstruction points of that class
/// (`point_class[i]` for point `i`, whose ETH3D class is `classes[i]`). Points with a class
/// `>= num_classes` are left out (a non-finite point without a nearest GT point).
pub fn accuracy_by_class(
    classes: &[AccuracyClass],
    point_class: &[u32],
    num_classes: usize,
) -> Result<Vec<ClassAccuracy>, EvalError> {
    if classes.len() != point_class.len() {
        return Err(EvalError::InvalidOptions(format!(
            "{} accuracy classes for {} point classes",
            classes.len(),
            point_class.len()
        )));
    }
    let mut n = vec![[0usize; 3]; num_classes];
    for (&c, &k) in classes.iter().zip(point_class) {
        if let Some(x) = n.get_mut(k as usize) {
            x[0] += 1;
            match c {
                AccuracyClass::Accurate => x[1] += 1,
                AccuracyClass::Inaccurate => x[2] += 1,
                AccuracyClass::Unobserved => {}
            }
        }
    }
    let total: usize = n.iter().map(|x| x[0]).sum();
    let bad: usize = n.iter().map(|x| x[2]).sum();
    Ok(n.into_iter()
        .map(|[points, accurate, inaccurate]| ClassAccuracy {
            points,
            share: points as f64 / total.max(1) as f64,
            accurate,
            inaccurate,
            accuracy: (accurate + inaccurate > 0)
                .then(|| accurate as f64 / (accurate + inaccurate) as f64),
            share_of_inaccurate: (bad > 0).then(|| inaccurate as f64 / bad as f64),
        })
        .collect())
}

/// For every reconstruction point, the index of its nearest GT point (exact; ties to either),
/// or `u32::MAX` for a non-finite point.
pub fn nearest_gt(recon: &[[f32; 3]], gt: &[[f32; 3]]) -> Result<Vec<u32>, EvalError> {
    if gt.len() > u32::MAX as usize - 1 {
        return Err(EvalError::TooManyPoints(gt.len()));
    }
    let finite: Vec<u32> = (0..gt.len() as u32)
        .filter(|&i| gt[i as usize].iter().all(|v| v.is_finite()))
        .collect();
    if finite.is_empty() {
        return Err(EvalError::EmptyInput(
            "the ground truth has no (finite) points".into(),
        ));
    }
    let pts: Vec<[f32; 3]> = finite.iter().map(|&i| gt[i as usize]).collect();
    let tree = KdTree::new_with_indices(&pts)?;
    Ok(recon
        .par_iter()
        .map(|q| {
            if !q.iter().all(|v| v.is_finite()) {
                return u32::MAX;
            }
            tree.nearest(q, f64::INFINITY)
                .and_then(|h| h.index)
                .map_or(u32::MAX, |i| finite[i as usize])
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn surface_class_by_angle_to_the_nearest_camera() {
        let cams = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]];
        let p = [0.0, 0.0, 2.0];
        let at = |deg: f64| {
            let a = deg.to_radians();
            [a.sin() as f32, 0.0, -(a.cos() as f32)]
        };
        use SurfaceClass::*;
        let none: &[[f64; 3]] = &[];
        // (thin, normal, point, cameras, class)
        let cases = [
            (false, at(0.0), p, &cams[..], Fronto),
            (false, at(29.0), p, &cams, Fronto),
            // either orientation of the normal
            (false, at(180.0 - 29.0), p, &cams, Fronto),
            (false, at(45.0), p, &cams, Oblique),
            (false, at(75.0), p, &cams, Slanted),
            (true, at(0.0), p, &cams, Thin),
            (false, [0.0; 3], p, &cams, Slanted),
            (false, at(0.0), p, none, Slanted),
            // the nearest camera decides: from (10, 0, 0) at 26.6°, from the origin it would be
            // 77°
            (false, at(0.0), [9.0, 0.0, 2.0], &cams, Fronto),
            (false, at(0.0), [1.0, 0.0, 2.0], &cams, Fronto),
            (false, at(0.0), [4.0, 0.0, 2.0], &cams, Slanted),
        ];
        for (thin, normal, point, cams, class) in cases {
            assert_eq!(
                SurfaceClass::of(thin, normal, point, cams),
                class,
                "{normal:?} at {point:?}"
            );
        }
    }

    #[test]
    fn label_shares_and_bad_lengths() {
        let c = [true, false, true, true, false];
        let l = [0, 0, 1, 1, 7];
        let r = completeness_by_label(&c, &l, 3).expect("known answer");
        assert_eq!(r, vec![Some(0.5), Some(1.0), None]);
        assert!(completeness_by_label(&c, &l[..4], 3).is_err());
        use AccuracyClass::*;
        let a = accuracy_by_class(
            &[Accurate, Inaccurate, Unobserved, Accurate],
            &[0, 0, 0, 1],
            2,
        )
        .expect("known answer");
        assert_eq!(a[0].points, 3);
        assert_eq!(a[0].accuracy, Some(0.5));
        assert_eq!(a[0].share, 0.75);
        assert_eq!(a[0].share_of_inaccurate, Some(1.0));
        assert_eq!(a[1].accuracy, Some(1.0));
        assert!(accuracy_by_class(&[Accurate], &[0, 1], 2).is_err());
    }

    #[test]
    fn nearest_gt_is_the_brute_force_nearest() {
        let gt: Vec<[f32; 3]> = (0..200)
            .map(|i| {
                let t = i as f32 * 0.37;
                [t.sin(), (1.3 * t).cos(), 0.01 * i as f32]
            })
            .chain([[f32::NAN, 0.0, 0.0]])
            .collect();
        let q: Vec<[f32; 3]> = (0..50)
            .map(|i| {
                let t = i as f32 * 0.91;
                [0.9 * t.cos(), 0.8 * t.sin(), 0.04 * i as f32]
            })
            .chain([[f32::INFINITY, 0.0, 0.0]])
            .collect();
        let got = nearest_gt(&q, &gt).expect("known answer");
        for (qi, &g) in q.iter().zip(&got).take(50) {
            let d = |p: &[f32; 3]| (0..3).map(|k| f64::from(p[k] - qi[k]).powi(2)).sum::<f64>();
            let best = gt[..200].iter().map(d).fold(f64::INFINITY, f64::min);
            assert_eq!(d(&gt[g as usize]), best);
        }
        assert_eq!(got[50], u32::MAX);
        assert!(nearest_gt(&q, &[[f32::NAN; 3]]).is_err());
    }
}
