//! Nearest-neighbour scoring: precision / recall / F1 at tolerances (strict `<`), plus the
//! mean and median NN distances both ways (DTU-style "accuracy", "completeness", "overall").
//!
//! Distances are exact (f64 from the f32 coordinates). Each cloud becomes a k-d tree
//! ([`crate::kdtree`]) and is queried in the other tree's point order (spatially coherent), each
//! query bounded by its distance to the previous query's neighbour.

use crate::EvalError;
use crate::kdtree::{KdTree, spatial_sort};
use rayon::prelude::*;

const CHUNK: usize = 4096;

/// Options of [`evaluate_nn`].
#[derive(Debug, Clone, PartialEq)]
pub struct NnOptions {
    /// Distance tolerances in metres, strictly increasing. A point counts for tolerance `t`
    /// iff its NN distance is `< t`. Default `0.01,0.02,0.05,0.1,0.2,0.5`.
    pub tolerances: Vec<f64>,
}

impl Default for NnOptions {
    fn default() -> Self {
        Self {
            tolerances: vec![0.01, 0.02, 0.05, 0.1, 0.2, 0.5],
        }
    }
}

impl NnOptions {
    pub fn validate(&self) -> Result<(), EvalError> {
        let t = &self.tolerances;
        if t.is_empty() {
            return Err(EvalError::InvalidOptions(
                "the tolerance list is empty".into(),
            ));
        }
        if let Some(v) = t
            .iter()
            .find(|v| !(v.is_finite() && **v > 0.0 && (**v as f32) > 0.0))
        {
            return Err(EvalError::InvalidOptions(format!(
                "tolerances must be finite and > 0 (also as float32), got {v}"
            )));
        }
        if let Some(w) = t.windows(2).find(|w| w[1] <= w[0]) {
            return Err(EvalError::InvalidOptions(format!(
                "tolerances must be strictly increasing, got {} then {}",
                w[0], w[1]
            )));
        }
        Ok(())
    }
}

/// Result of [`evaluate_nn`].
#[derive(Debug, Clone, PartialEq)]
pub struct NnResult {
    pub tolerances: Vec<f64>,
    /// Fraction of reconstruction points with NN distance to the GT `< t`.
    pub precision: Vec<f64>,
    /// Fraction of GT points with NN distance to the reconstruction `< t`.
    pub recall: Vec<f64>,
    /// `2PR/(P+R)`, 0 when both are 0.
    pub f1: Vec<f64>,
    /// Mean / median reconstruction → GT distance (+inf if the reconstruction is empty).
    pub accuracy_mean: f64,
    pub accuracy_median: f64,
    /// Mean / median GT → reconstruction distance (+inf if the reconstruction is empty).
    pub completeness_mean: f64,
    pub completeness_median: f64,
    /// `(accuracy_mean + completeness_mean) / 2`.
    pub overall: f64,
    pub num_recon_points: usize,
    pub num_gt_points: usize,
    /// Non-finite reconstruction points skipped.
    pub num_skipped_nonfinite: usize,
    /// Non-finite GT points skipped.
    pub num_skipped_nonfinite_gt: usize,
}

/// Exact NN distance to `tree` of every query in `queries`, in that order (callers pass a
/// spatially coherent order, such as another tree's points).
pub(crate) fn nn_distances(tree: &KdTree, queries: &[[f32; 3]]) -> Vec<f64> {
    let mut out = vec![0.0f64; queries.len()];
    out.par_chunks_mut(CHUNK)
        .zip(queries.par_chunks(CHUNK))
        .for_each(|(out, queries)| {
            // The neighbour of the previous query bounds this one's distance.
            let mut anchor: Option<[f32; 3]> = None;
            for (o, q) in out.iter_mut().zip(queries) {
                let mut bound = f64::INFINITY;
                if let Some(a) = anchor {
                    let dx = q[0] as f64 - a[0] as f64;
                    let dy = q[1] as f64 - a[1] as f64;
                    let dz = q[2] as f64 - a[2] as f64;
                    // exact up to one rounding: the margin keeps the anchor itself inside
                    bound = (dx * dx + dy * dy + dz * dz) * (1.0 + 1e-12) + 1e-300;
                }
                let hit = tree
                    .nearest(q, bound)
                    .or_else(|| tree.nearest(q, f64::INFINITY));
                *o = hit.map_or(f64::INFINITY, |h| h.d2.sqrt());
                anchor = hit.map(|h| h.point);
            }
        });
    out
}

struct Stats {
    frac_below: Vec<f64>,
    mean: f64,
    median: f64,
}

fn stats(mut d: Vec<f64>, tol: &[f64]) -> Stats {
    let n = d.len();
    if n == 0 {
        return Stats {
            frac_below: vec![0.0; tol.len()],
            mean: f64::INFINITY,
            median: f64::INFINITY,
        };
    }
    let counts: Vec<usize> = d
        .par_chunks(65_536)
        .map(|c| {
            let mut k = vec![0usize; tol.len()];
            for &v in c {
                for (kt, &t) in k.iter_mut().zip(tol) {
                    if v < t {
                        *kt += 1;
                    }
                }
            }
            k
        })
        .reduce(
            || vec![0usize; tol.len()],
            |a, b| a.iter().zip(&b).map(|(x, y)| x + y).collect(),
        );
    // Fixed chunks summed in order: the same mean on any number of threads.
    let sum: f64 = d
        .par_chunks(65_536)
        .map(|c| c.iter().sum::<f64>())
        .collect::<Vec<f64>>()
        .iter()
        .sum();
    let mid = n / 2;
    let (_, &mut hi, _) = d.select_nth_unstable_by(mid, f64::total_cmp);
    let median = if n % 2 == 1 {
        hi
    } else {
        let lo = d[..mid].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lo + hi)
    };
    Stats {
        frac_below: counts.iter().map(|&c| c as f64 / n as f64).collect(),
        mean: sum / n as f64,
        median,
    }
}

/// Plain nearest-neighbour evaluation of `recon` against `gt` (same frame). Non-finite points
/// are skipped and counted. An empty reconstruction scores 0 (means/medians +inf) with a
/// warning; an empty GT is an error.
///
/// This copies the inputs; [`evaluate_nn_owned`] takes them by value and needs no copy.
pub fn evaluate_nn(
    recon: &[[f32; 3]],
    gt: &[[f32; 3]],
    opts: &NnOptions,
) -> Result<NnResult, EvalError> {
    evaluate_nn_owned(recon.to_vec(), gt.to_vec(), opts)
}

/// Heap bytes [`evaluate_nn_owned`] needs at its peak beyond its inputs: one tree's nodes at a
/// time and one f64 distance per query.
pub fn nn_memory_bytes(num_recon: usize, num_gt: usize) -> usize {
    let nodes = |n: usize| KdTree::memory_bytes(n, false) - 12 * n;
    (nodes(num_gt) + 8 * num_recon).max(nodes(num_recon) + 8 * num_gt)
}

/// As [`evaluate_nn`], consuming the inputs: each cloud becomes its k-d tree in place, in turn,
/// and is queried in the other's spatial order. The peak heap beyond the inputs is
/// [`nn_memory_bytes`].
pub fn evaluate_nn_owned(
    mut recon: Vec<[f32; 3]>,
    mut gt: Vec<[f32; 3]>,
    opts: &NnOptions,
) -> Result<NnResult, EvalError> {
    opts.validate()?;
    let ok = |p: &[f32; 3]| p.iter().all(|v| v.is_finite());
    let (n_rec_in, n_gt_in) = (recon.len(), gt.len());
    recon.retain(ok);
    gt.retain(ok);
    let skipped = n_rec_in - recon.len();
    let skipped_gt = n_gt_in - gt.len();
    if skipped + skipped_gt > 0 {
        tracing::warn!(
            "NN evaluation: skipped {skipped} non-finite reconstruction and {skipped_gt} GT points"
        );
    }
    if gt.is_empty() {
        return Err(EvalError::EmptyInput(
            "the ground truth has no (finite) points".into(),
        ));
    }
    let (n_rec, n_gt) = (recon.len(), gt.len());
    let tol = &opts.tolerances;
    let (acc, comp) = if recon.is_empty() {
        tracing::warn!("NN evaluation: the reconstruction is empty; all scores are 0");
        (stats(Vec::new(), tol), stats(Vec::new(), tol))
    } else {
        // One tree at a time: the reconstruction is put in spatial order in place, queried
        // against the GT tree; then the GT tree's points (already in spatial order) are
        // queried against a tree over the reconstruction.
        // Both sorts side by side: the top levels of each are single-threaded.
        let (sorted, gt_tree) =
            rayon::join(|| spatial_sort(&mut recon), || KdTree::from_points(gt));
        sorted?;
        let gt_tree = gt_tree?;
        let acc = stats(nn_distances(&gt_tree, &recon), tol);
        let gt = gt_tree.into_points();
        // `recon` is still in the order spatial_sort left it: a tree order, so no re-sort.
        let rec_tree = KdTree::from_sorted_points(recon)?;
        let comp = stats(nn_distances(&rec_tree, &gt), tol);
        (acc, comp)
    };
    let f1 = acc
        .frac_below
        .iter()
        .zip(&comp.frac_below)
        .map(|(&p, &r)| {
            if p + r > 0.0 {
                2.0 * p * r / (p + r)
            } else {
                0.0
            }
        })
        .collect();
    Ok(NnResult {
        tolerances: tol.clone(),
        precision: acc.frac_below,
        recall: comp.frac_below,
        f1,
        accuracy_mean: acc.mean,
        accuracy_median: acc.median,
        completeness_mean: comp.mean,
        completeness_median: comp.median,
        overall: 0.5 * (acc.mean + comp.mean),
        num_recon_points: n_rec,
        num_gt_points: n_gt,
        num_skipped_nonfinite: skipped,
        num_skipped_nonfinite_gt: skipped_gt,
    })
}
