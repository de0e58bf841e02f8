//! Point-to-point ICP (Besl & McKay) refinement, as the Pi3 protocol runs after Umeyama.

use crate::AlignError;
use crate::kdtree::KdTree;
use crate::umeyama::{AlignReport, transform_change, umeyama};
use rayon::prelude::*;
use retrofit_core::Sim3;

/// Options of [`icp_point_to_point`].
#[derive(Debug, Clone, PartialEq)]
pub struct IcpOptions {
    /// Maximum number of iterations. Default 30.
    pub max_iterations: usize,
    /// Pairs farther apart than this (in dst units, metres) are ignored. Default 0.1.
    pub max_correspondence_distance: f64,
    /// Estimate a scale too (Sim(3) ICP). Default false (scale of `init` kept).
    pub with_scale: bool,
    /// Stop when the transform changes by less than this (rotation angle in radians plus
    /// relative translation and scale change). Default 1e-9.
    pub convergence: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            max_correspondence_distance: 0.1,
            with_scale: false,
            convergence: 1e-9,
        }
    }
}

impl IcpOptions {
    pub fn validate(&self) -> Result<(), AlignError> {
        if self.max_iterations == 0 {
            return Err(AlignError::InvalidOptions(
                "max_iterations must be >= 1".into(),
            ));
        }
        if self.max_correspondence_distance.is_nan() || self.max_correspondence_distance <= 0.0 {
            return Err(AlignError::InvalidOptions(format!(
                "max_correspondence_distance must be > 0 (may be inf), got {}",
                self.max_correspondence_distance
            )));
        }
        if !(self.convergence >= 0.0 && self.convergence.is_finite()) {
            return Err(AlignError::InvalidOptions(format!(
                "convergence must be finite and >= 0, got {}",
                self.convergence
            )));
        }
        Ok(())
    }
}

/// Refine `init` (`dst_from_src`) by point-to-point ICP: each iteration matches every
/// transformed src point to its exact nearest dst point (within the correspondence distance),
/// then re-estimates the transform from the original src points to their matches with
/// [`umeyama`]. Without `with_scale` the scale of `init` is kept fixed.
///
/// The report's residuals are over the final inlier pairs (`inlier_fraction` = matched / n).
pub fn icp_point_to_point(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    init: Sim3,
    opts: &IcpOptions,
) -> Result<(Sim3, AlignReport), AlignError> {
    opts.validate()?;
    if src.len() < 3 {
        return Err(AlignError::TooFewPoints {
            n: src.len(),
            min: 3,
        });
    }
    if dst.len() < 3 {
        return Err(AlignError::TooFewPoints {
            n: dst.len(),
            min: 3,
        });
    }
    if let Some(i) = src.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(AlignError::NonFinite {
            what: "src",
            index: i,
        });
    }
    let tree = KdTree::new(dst)?;
    let max_d2 = opts.max_correspondence_distance * opts.max_correspondence_distance;
    let fixed_scale = init.scale;
    let mut t = init;
    let mut iterations = 0;
    let mut last: (Vec<[f64; 3]>, Vec<[f64; 3]>, Vec<f64>) = (vec![], vec![], vec![]);
    for _ in 0..opts.max_iterations {
        let pairs: Vec<([f64; 3], [f64; 3], f64)> = src
            .par_iter()
            .filter_map(|p| {
                let s = [p[0] as f64, p[1] as f64, p[2] as f64];
                let v = t.transform_point(&retrofit_core::Vec3::new(s[0], s[1], s[2]));
                let hit = tree.nearest_f64(&[v.x, v.y, v.z], max_d2)?;
                let d = [
                    hit.point[0] as f64,
                    hit.point[1] as f64,
                    hit.point[2] as f64,
                ];
                Some((s, d, hit.d2.sqrt()))
            })
            .collect();
        if pairs.len() < 3 {
            return Err(AlignError::Degenerate(format!(
                "only {} correspondences within {} m",
                pairs.len(),
                opts.max_correspondence_distance
            )));
        }
        let s: Vec<[f64; 3]> = pairs.iter().map(|p| p.0).collect();
        let d: Vec<[f64; 3]> = pairs.iter().map(|p| p.1).collect();
        let r: Vec<f64> = pairs.iter().map(|p| p.2).collect();
        let mut t_new = if opts.with_scale {
            umeyama(&s, &d, None, true)?
        } else {
            // Fixed scale: fit a rigid transform to the scaled source.
            let ss: Vec<[f64; 3]> = s
                .iter()
                .map(|p| [p[0] * fixed_scale, p[1] * fixed_scale, p[2] * fixed_scale])
                .collect();
            let rig = umeyama(&ss, &d, None, false)?;
            Sim3::new(fixed_scale, rig.rotation, rig.translation)
        };
        if !opts.with_scale {
            t_new.scale = fixed_scale;
        }
        iterations += 1;
        let change = transform_change(&t, &t_new);
        t = t_new;
        last = (s, d, r);
        if change < opts.convergence {
            break;
        }
    }
    // Residuals of the final transform over the last correspondence set.
    let (s, d, _) = &last;
    let mut res: Vec<f64> = s
        .iter()
        .zip(d)
        .map(|(a, b)| {
            let v = t.transform_point(&retrofit_core::Vec3::new(a[0], a[1], a[2]));
            ((v.x - b[0]).powi(2) + (v.y - b[1]).powi(2) + (v.z - b[2]).powi(2)).sqrt()
        })
        .collect();
    let m = res.len();
    let sq: f64 = res.iter().map(|v| v * v).sum();
    res.sort_unstable_by(f64::total_cmp);
    let median = if m % 2 == 1 {
        res[m / 2]
    } else {
        0.5 * (res[m / 2 - 1] + res[m / 2])
    };
    Ok((
        t,
        AlignReport {
            rms_residual: (sq / m as f64).sqrt(),
            median_residual: median,
            inlier_fraction: m as f64 / src.len() as f64,
            iterations,
            num_points: m,
        },
    ))
}
