//! Aligning an up-to-scale prediction to the calibration: the Sim(3) `calib_from_pred` from
//! predicted and calibrated camera centres, optionally with point correspondences. Every
//! backbone whose geometry is not metric in the calibrated frame (`Backbone::is_metric()` false)
//! goes through [`align_to_calibration`], which the pipeline calls once per run.

use crate::{AlignError, AlignReport, HuberOptions, umeyama_huber};
use retrofit_core::Sim3;
use retrofit_core::nalgebra::{Matrix3, Vector3};

/// Options of [`align_to_calibration`].
#[derive(Debug, Clone, PartialEq)]
pub struct CalibAlignOptions {
    /// Huber threshold relative to the spread of the calibrated positions (the RMS distance of
    /// the calibrated centres and points from their centroid). Default 0.05.
    pub huber_delta_relative: f64,
    /// IRLS re-weightings. Default 5.
    pub iterations: usize,
    /// Share of the total weight given to the point correspondences when there are any (the
    /// centres share the rest equally). Default 0.5.
    pub points_share: f64,
    /// Reject configurations whose source spread is this close to a line: the ratio of the
    /// second to the first eigenvalue of the weighted covariance. Default 1e-6.
    pub collinear_tolerance: f64,
}

impl Default for CalibAlignOptions {
    fn default() -> Self {
        Self {
            huber_delta_relative: 0.05,
            iterations: 5,
            points_share: 0.5,
            collinear_tolerance: 1e-6,
        }
    }
}

impl CalibAlignOptions {
    pub fn validate(&self) -> Result<(), AlignError> {
        if !(self.huber_delta_relative.is_finite() && self.huber_delta_relative > 0.0) {
            return Err(AlignError::InvalidOptions(format!(
                "huber_delta_relative must be > 0, got {}",
                self.huber_delta_relative
            )));
        }
        if !(self.points_share > 0.0 && self.points_share < 1.0) {
            return Err(AlignError::InvalidOptions(format!(
                "points_share must be in (0, 1), got {}",
                self.points_share
            )));
        }
        if self.iterations == 0 {
            return Err(AlignError::InvalidOptions("iterations must be >= 1".into()));
        }
        if !(self.collinear_tolerance.is_finite() && self.collinear_tolerance >= 0.0) {
            return Err(AlignError::InvalidOptions(
                "collinear_tolerance must be >= 0".into(),
            ));
        }
        Ok(())
    }
}

/// The Sim(3) `calib_from_pred` taking predicted geometry to the calibrated frame, from the
/// predicted and calibrated camera centres (same order), optionally with point
/// correspondences (`pred_points[i]` ↔ `calib_points[i]`, e.g. the prediction at the sparse
/// model's keypoints and the triangulated `points3d`). Weighted Umeyama with scale, refined by
/// Huber IRLS; the report gives the residuals (in calibrated units) over all pairs.
///
/// Errors (never NaN): mismatched lengths, fewer than 3 pairs, non-finite values, coincident or
/// collinear configurations.
pub fn align_to_calibration(
    pred_centres: &[[f64; 3]],
    calib_centres: &[[f64; 3]],
    pred_points: Option<&[[f64; 3]]>,
    calib_points: Option<&[[f64; 3]]>,
    opts: &CalibAlignOptions,
) -> Result<(Sim3, AlignReport), AlignError> {
    opts.validate()?;
    if pred_centres.len() != calib_centres.len() {
        return Err(AlignError::InvalidOptions(format!(
            "{} predicted camera centres but {} calibrated ones",
            pred_centres.len(),
            calib_centres.len()
        )));
    }
    let (pp, cp): (&[[f64; 3]], &[[f64; 3]]) = match (pred_points, calib_points) {
        (Some(a), Some(b)) if a.len() == b.len() => (a, b),
        (None, None) => (&[], &[]),
        (Some(a), Some(b)) => {
            return Err(AlignError::InvalidOptions(format!(
                "{} predicted points but {} calibrated ones",
                a.len(),
                b.len()
            )));
        }
        _ => {
            return Err(AlignError::InvalidOptions(
                "give both predicted and calibrated points, or neither".into(),
            ));
        }
    };
    let (nc, np) = (pred_centres.len(), pp.len());
    let n = nc + np;
    if n < 3 {
        return Err(AlignError::Degenerate(format!(
            "need at least 3 correspondences to align to the calibration, got {nc} centres and {np} points"
        )));
    }
    let src: Vec<[f64; 3]> = pred_centres.iter().chain(pp).copied().collect();
    let dst: Vec<[f64; 3]> = calib_centres.iter().chain(cp).copied().collect();
    for (what, set) in [("predicted", &src), ("calibrated", &dst)] {
        if let Some(i) = set.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(AlignError::Degenerate(format!(
                "{what} position {i} is not finite"
            )));
        }
    }
    let (wc, wp) = if np == 0 {
        (1.0 / nc as f64, 0.0)
    } else if nc == 0 {
        (0.0, 1.0 / np as f64)
    } else {
        (
            (1.0 - opts.points_share) / nc as f64,
            opts.points_share / np as f64,
        )
    };
    let weights: Vec<f64> = (0..n).map(|i| if i < nc { wc } else { wp }).collect();
    for (what, set) in [("predicted", &src), ("calibrated", &dst)] {
        let (l1, l2) = spread_eigen(set, &weights);
        if l1 <= 0.0 {
            return Err(AlignError::Degenerate(format!(
                "the {what} positions coincide ({nc} centres, {np} points)"
            )));
        }
        if l2 <= opts.collinear_tolerance * l1 {
            return Err(AlignError::Degenerate(format!(
                "the {what} positions are collinear ({nc} centres, {np} points): the rotation about their line is undetermined"
            )));
        }
    }
    let spread = rms_spread(&dst, &weights);
    let huber = HuberOptions {
        delta: opts.huber_delta_relative * spread,
        iterations: opts.iterations,
    };
    let (t, report) = umeyama_huber(&src, &dst, Some(&weights), true, &huber).map_err(|e| {
        AlignError::Degenerate(format!(
            "aligning {nc} predicted centres and {np} points to the calibration: {e}"
        ))
    })?;
    Ok((t, report))
}

/// Largest and second-largest eigenvalues of the weighted covariance of `pts`.
fn spread_eigen(pts: &[[f64; 3]], w: &[f64]) -> (f64, f64) {
    let sw: f64 = w.iter().sum();
    let mut mu = Vector3::zeros();
    for (p, &wi) in pts.iter().zip(w) {
        mu += Vector3::from(*p) * wi;
    }
    mu /= sw;
    let mut cov = Matrix3::zeros();
    for (p, &wi) in pts.iter().zip(w) {
        let d = Vector3::from(*p) - mu;
        cov += d * d.transpose() * wi;
    }
    cov /= sw;
    let mut ev: Vec<f64> = cov.symmetric_eigenvalues().iter().copied().collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    (ev[0], ev[1])
}

fn rms_spread(pts: &[[f64; 3]], w: &[f64]) -> f64 {
    let sw: f64 = w.iter().sum();
    let mut mu = Vector3::zeros();
    for (p, &wi) in pts.iter().zip(w) {
        mu += Vector3::from(*p) * wi;
    }
    mu /= sw;
    let s: f64 = pts
        .iter()
        .zip(w)
        .map(|(p, &wi)| (Vector3::from(*p) - mu).norm_squared() * wi)
        .sum();
    (s / sw).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use retrofit_core::Vec3;
    use retrofit_core::nalgebra::UnitQuaternion;

    fn random_sim3(rng: &mut ChaCha8Rng) -> Sim3 {
        let axis = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        Sim3::new(
            rng.random_range(0.3..3.0),
            UnitQuaternion::from_scaled_axis(axis * 1.2),
            Vec3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
            ),
        )
    }

    fn sim3_close(a: &Sim3, b: &Sim3, tol: f64) -> bool {
        (a.scale / b.scale - 1.0).abs() < tol
            && a.rotation.angle_to(&b.rotation) < tol
            && (a.translation - b.translation).norm() < tol * (1.0 + b.translation.norm())
    }

    #[test]
    fn calibration_alignment_recovers_sim3() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let calib_from_pred = random_sim3(&mut rng);
        let pred_c: Vec<[f64; 3]> = (0..8)
            .map(|i| {
                let a = i as f64 * 0.7;
                [a.cos(), 0.2 * a.sin(), a.sin()]
            })
            .collect();
        let map =
            |p: &[f64; 3]| -> [f64; 3] { calib_from_pred.transform_point(&Vec3::from(*p)).into() };
        let mut calib_c: Vec<[f64; 3]> = pred_c.iter().map(map).collect();
        calib_c[3][0] += 5.0; // one grossly wrong camera
        let (t, rep) =
            align_to_calibration(&pred_c, &calib_c, None, None, &CalibAlignOptions::default())
                .expect("align");
        assert!(
            sim3_close(&t, &calib_from_pred, 0.05),
            "{t:?} vs {calib_from_pred:?}"
        );
        assert!(
            rep.median_residual < 0.05 * calib_from_pred.scale,
            "{rep:?}"
        );
        // collinear centres alone are degenerate, but points fix it
        let line: Vec<[f64; 3]> = (0..5).map(|i| [i as f64, 2.0 * i as f64, 0.5]).collect();
        let line_c: Vec<[f64; 3]> = line.iter().map(map).collect();
        let e = align_to_calibration(&line, &line_c, None, None, &CalibAlignOptions::default())
            .expect_err("collinear");
        assert!(e.to_string().contains("collinear"), "{e}");
        let pts: Vec<[f64; 3]> = (0..50)
            .map(|_| {
                [
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(1.0..3.0),
                ]
            })
            .collect();
        let pts_c: Vec<[f64; 3]> = pts.iter().map(map).collect();
        let (t, rep) = align_to_calibration(
            &line,
            &line_c,
            Some(&pts),
            Some(&pts_c),
            &CalibAlignOptions::default(),
        )
        .expect("align");
        assert!(sim3_close(&t, &calib_from_pred, 1e-6));
        assert!(rep.rms_residual < 1e-6 && rep.num_points == 55);
        // too few, mismatched, non-finite, coincident
        let opts = CalibAlignOptions::default();
        let refused = |p: &[[f64; 3]], c: &[[f64; 3]], extra: Option<&[[f64; 3]]>| {
            align_to_calibration(p, c, extra, None, &opts).is_err()
        };
        assert!(refused(&pred_c[..2], &calib_c[..2], None));
        assert!(refused(&pred_c, &calib_c[..4], None));
        // sparse points without their calibrated twins
        assert!(refused(&line, &line_c, Some(&pts)));
        let mut nan = pred_c.clone();
        nan[0][1] = f64::NAN;
        assert!(refused(&nan, &calib_c, None));
        let same = vec![[1.0, 2.0, 3.0]; 4];
        let e = align_to_calibration(
            &same,
            &calib_c[..4],
            None,
            None,
            &CalibAlignOptions::default(),
        )
        .expect_err("coincident");
        assert!(e.to_string().contains("coincide"), "{e}");
    }
}
