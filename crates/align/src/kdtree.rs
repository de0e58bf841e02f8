//! An exact 3-D nearest-neighbour tree over `f32` points with `f64` distances.
//!
//! A complete, balanced binary tree in heap layout (node `k` has children `2k+1`, `2k+2`):
//! every level splits each node's points at the median of its widest axis, leaves hold at
//! most [`LEAF_SIZE`] points stored contiguously, and every node keeps its **tight** bounding
//! box. Tight boxes make pruning exact on flat structures (walls, floors, axis-aligned or not),
//! and make far queries (outliers, holes) cheap compared with split-plane-only trees.
//!
//! Distances are computed in f64 from the f32 coordinates (the differences are exact), so the
//! returned squared distance is the true one up to one f64 rounding.

use crate::AlignError;
use rayon::prelude::*;

/// Maximum number of points in a leaf.
pub const LEAF_SIZE: usize = 16;
const PAR_BUILD: usize = 32_768;

/// One nearest-neighbour answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NnHit {
    /// Squared Euclidean distance in f64.
    pub d2: f64,
    /// The neighbour's coordinates.
    pub point: [f32; 3],
    /// The neighbour's index in the slice the tree was built from (only when the tree was
    /// built with indices).
    pub index: Option<u32>,
}

/// An immutable exact NN tree. See the module docs.
#[derive(Debug, Clone)]
pub struct KdTree {
    points: Vec<[f32; 3]>,
    indices: Option<Vec<u32>>,
    lo: Vec<[f32; 3]>,
    hi: Vec<[f32; 3]>,
    /// Leaf `j` (node `first_leaf + j`) holds `points[leaf_start[j]..leaf_start[j + 1]]`.
    leaf_start: Vec<u32>,
    /// Per internal node: a plane `x[dim] = val` with every point of the left child on or
    /// below it and every point of the right child on or above it.
    split: Vec<Split>,
    first_leaf: usize,
}

#[derive(Debug, Clone, Copy)]
struct Split {
    val: f32,
    dim: u8,
}

trait HasPoint: Send + Sync + Copy {
    fn p(&self) -> &[f32; 3];
}
impl HasPoint for [f32; 3] {
    #[inline(always)]
    fn p(&self) -> &[f32; 3] {
        self
    }
}
#[derive(Clone, Copy)]
struct Item {
    p: [f32; 3],
    i: u32,
}
impl HasPoint for Item {
    #[inline(always)]
    fn p(&self) -> &[f32; 3] {
        &self.p
    }
}

fn bbox<T: HasPoint>(items: &[T]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for it in items {
        let p = it.p();
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

/// Splits `items` at the median of the widest axis of `(lo, hi)`, recursively. The box is the
/// parent's with the split coordinate moved to the median: looser than the tight box, but it
/// saves a pass over the points per level (the tight boxes are computed afterwards).
fn split_rec<T: HasPoint>(items: &mut [T], levels_left: usize, lo: [f32; 3], hi: [f32; 3]) {
    if levels_left == 0 || items.len() < 2 {
        return;
    }
    let mut dim = 0;
    for k in 1..3 {
        if hi[k] - lo[k] > hi[dim] - lo[dim] {
            dim = k;
        }
    }
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| a.p()[dim].total_cmp(&b.p()[dim]));
    let m = items[mid].p()[dim];
    let (mut lo_r, mut hi_l) = (lo, hi);
    hi_l[dim] = m;
    lo_r[dim] = m;
    let (l, r) = items.split_at_mut(mid);
    if l.len() + r.len() > PAR_BUILD {
        rayon::join(
            || split_rec(l, levels_left - 1, lo, hi_l),
            || split_rec(r, levels_left - 1, lo_r, hi),
        );
    } else {
        split_rec(l, levels_left - 1, lo, hi_l);
        split_rec(r, levels_left - 1, lo_r, hi);
    }
}

impl KdTree {
    /// Build from finite points (without per-point indices; [`NnHit::index`] is `None`).
    pub fn new(points: &[[f32; 3]]) -> Result<Self, AlignError> {
        Self::from_points(points.to_vec())
    }

    /// Build from finite points, taking ownership: the points are reordered in place, so the
    /// tree costs no second copy of them.
    pub fn from_points(mut points: Vec<[f32; 3]>) -> Result<Self, AlignError> {
        let depth = Self::check(&points)?;
        let (lo, hi) = bbox(&points);
        split_rec(&mut points, depth, lo, hi);
        Ok(Self::finish(points, None, depth))
    }

    /// The points in tree order, dropping the nodes.
    pub fn into_points(self) -> Vec<[f32; 3]> {
        self.points
    }

    /// Build and keep, for every point, its index in `points` (4 more bytes per point).
    pub fn new_with_indices(points: &[[f32; 3]]) -> Result<Self, AlignError> {
        let depth = Self::check(points)?;
        let mut items: Vec<Item> = points
            .par_iter()
            .enumerate()
            .map(|(i, &p)| Item { p, i: i as u32 })
            .collect();
        let (lo, hi) = bbox(&items);
        split_rec(&mut items, depth, lo, hi);
        let mut pts: Vec<[f32; 3]> = items.par_iter().map(|it| it.p).collect();
        let mut idx: Vec<u32> = items.par_iter().map(|it| it.i).collect();
        pts.shrink_to_fit();
        idx.shrink_to_fit();
        Ok(Self::finish(pts, Some(idx), depth))
    }

    /// Validates the input; returns the tree depth.
    fn check(points: &[[f32; 3]]) -> Result<usize, AlignError> {
        let n = points.len();
        if n == 0 {
            return Err(AlignError::TooFewPoints { n: 0, min: 1 });
        }
        if n > u32::MAX as usize {
            return Err(AlignError::InvalidOptions(format!(
                "too many points for a KdTree: {n}"
            )));
        }
        if let Some(i) = points
            .par_iter()
            .position_first(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(AlignError::NonFinite {
                what: "kd-tree points",
                index: i,
            });
        }
        let mut depth = 0usize;
        while n.div_ceil(1 << depth) > LEAF_SIZE {
            depth += 1;
        }
        Ok(depth)
    }

    /// Node boxes and split planes over points already in tree order.
    fn finish(pts: Vec<[f32; 3]>, indices: Option<Vec<u32>>, depth: usize) -> Self {
        let n = pts.len();
        let num_nodes = (1usize << (depth + 1)) - 1;
        let first_leaf = (1usize << depth) - 1;
        // The ranges split_rec produced: each node's range halves at `s + (e - s) / 2`.
        let mut leaf_start = Vec::with_capacity(first_leaf + 2);
        fn ranges(s: u32, e: u32, levels: usize, out: &mut Vec<u32>) {
            if levels == 0 {
                out.push(s);
                return;
            }
            let m = s + (e - s) / 2;
            ranges(s, m, levels - 1, out);
            ranges(m, e, levels - 1, out);
        }
        ranges(0, n as u32, depth, &mut leaf_start);
        leaf_start.push(n as u32);
        let mut lo = vec![[f32::INFINITY; 3]; num_nodes];
        let mut hi = vec![[f32::NEG_INFINITY; 3]; num_nodes];
        {
            let leaf_boxes: Vec<([f32; 3], [f32; 3])> = leaf_start
                .par_windows(2)
                .map(|w| bbox(&pts[w[0] as usize..w[1] as usize]))
                .collect();
            for (j, (l, h)) in leaf_boxes.into_iter().enumerate() {
                lo[first_leaf + j] = l;
                hi[first_leaf + j] = h;
            }
        }
        for k in (0..first_leaf).rev() {
            let (a, b) = (2 * k + 1, 2 * k + 2);
            for d in 0..3 {
                lo[k][d] = lo[a][d].min(lo[b][d]);
                hi[k][d] = hi[a][d].max(hi[b][d]);
            }
        }
        let split = (0..first_leaf)
            .map(|k| separating_plane(&hi[2 * k + 1], &lo[2 * k + 2]))
            .collect();
        Self {
            points: pts,
            indices,
            lo,
            hi,
            leaf_start,
            split,
            first_leaf,
        }
    }

    /// Heap bytes held by a tree over `n` points (`with_indices`: built with indices): what
    /// a caller needs to budget memory before building one.
    pub fn memory_bytes(n: usize, with_indices: bool) -> usize {
        let mut depth = 0usize;
        while n.div_ceil(1 << depth) > LEAF_SIZE {
            depth += 1;
        }
        let leaves = 1usize << depth;
        let nodes = 2 * leaves - 1;
        n * (12 + if with_indices { 4 } else { 0 })
            + nodes * 24
            + (leaves - 1) * std::mem::size_of::<Split>()
            + (leaves + 1) * 4
    }

    /// Heap bytes this tree holds (its vectors' capacities).
    pub fn heap_bytes(&self) -> usize {
        self.points.capacity() * 12
            + self.indices.as_ref().map_or(0, |v| v.capacity() * 4)
            + (self.lo.capacity() + self.hi.capacity()) * 12
            + self.split.capacity() * std::mem::size_of::<Split>()
            + self.leaf_start.capacity() * 4
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The points in tree order: leaves left to right, so neighbours in this order are close
    /// in space.
    pub fn points(&self) -> &[[f32; 3]] {
        &self.points
    }

    /// For every point in tree order, its index in the input slice (trees built with
    /// [`KdTree::new_with_indices`] only).
    pub fn indices(&self) -> Option<&[u32]> {
        self.indices.as_deref()
    }

    #[inline(always)]
    fn box_d2(&self, k: usize, q: &[f64; 3]) -> f64 {
        let (lo, hi) = (&self.lo[k], &self.hi[k]);
        let mut d2 = 0.0;
        for d in 0..3 {
            let l = lo[d] as f64;
            let h = hi[d] as f64;
            let v = if q[d] < l {
                l - q[d]
            } else if q[d] > h {
                q[d] - h
            } else {
                0.0
            };
            d2 += v * v;
        }
        d2
    }

    /// The exact nearest neighbour of `q` with squared distance `<= max_d2`
    /// (`f64::INFINITY` for no limit), or `None` if there is none.
    pub fn nearest(&self, q: &[f32; 3], max_d2: f64) -> Option<NnHit> {
        let qd = [q[0] as f64, q[1] as f64, q[2] as f64];
        self.nearest_f64(&qd, max_d2)
    }

    /// As [`KdTree::nearest`], for an f64 query.
    pub fn nearest_f64(&self, q: &[f64; 3], max_d2: f64) -> Option<NnHit> {
        let mut best = Best {
            d2: max_d2,
            pos: usize::MAX,
        };
        if self.box_d2(0, q) <= best.d2 {
            self.search(0, q, &mut best);
        }
        if best.pos == usize::MAX {
            return None;
        }
        Some(NnHit {
            d2: best.d2,
            point: self.points[best.pos],
            index: self.indices.as_ref().map(|ix| ix[best.pos]),
        })
    }

    fn search(&self, k: usize, q: &[f64; 3], best: &mut Best) {
        if k >= self.first_leaf {
            let j = k - self.first_leaf;
            let s = self.leaf_start[j] as usize;
            let e = self.leaf_start[j + 1] as usize;
            for (j, p) in self.points[s..e].iter().enumerate() {
                let dx = q[0] - p[0] as f64;
                let dy = q[1] - p[1] as f64;
                let dz = q[2] - p[2] as f64;
                let d2 = dx * dx + dy * dy + dz * dz;
                // Ties go to the smallest position, so the answer does not depend on the
                // order in which leaves are visited.
                if d2 < best.d2 || (d2 == best.d2 && s + j < best.pos) {
                    best.d2 = d2;
                    best.pos = s + j;
                }
            }
            return;
        }
        // Near side first by the split plane; the far side only if both the plane and its
        // tight box are within the current best distance.
        let sp = self.split[k];
        let diff = q[sp.dim as usize] - sp.val as f64;
        let (near, far) = if diff <= 0.0 {
            (2 * k + 1, 2 * k + 2)
        } else {
            (2 * k + 2, 2 * k + 1)
        };
        self.search(near, q, best);
        if diff * diff <= best.d2 && self.box_d2(far, q) <= best.d2 {
            self.search(far, q, best);
        }
    }
}

/// Reorders finite `points` in place into the order a tree over them would hold (median
/// splits down to leaves of at most [`LEAF_SIZE`]): a spatially coherent query order that
/// costs no memory.
pub fn spatial_sort(points: &mut [[f32; 3]]) -> Result<(), AlignError> {
    let depth = KdTree::check(points)?;
    let (lo, hi) = bbox(points);
    split_rec(points, depth, lo, hi);
    Ok(())
}

/// A plane between two sibling boxes: the axis with the widest gap between the left box's
/// top and the right box's bottom (one exists, the axis the points were split on), and a
/// value inside that gap.
fn separating_plane(left_hi: &[f32; 3], right_lo: &[f32; 3]) -> Split {
    let mut dim = 0;
    for d in 1..3 {
        if right_lo[d] - left_hi[d] > right_lo[dim] - left_hi[dim] {
            dim = d;
        }
    }
    let (a, b) = (left_hi[dim], right_lo[dim]);
    debug_assert!(a <= b, "siblings overlap on every axis");
    let mid = (0.5 * (a as f64 + b as f64)) as f32;
    Split {
        val: if a <= b { mid.clamp(a, b) } else { a },
        dim: dim as u8,
    }
}

struct Best {
    d2: f64,
    pos: usize,
}

#[inline(always)]
fn spread_bits_21(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | (x << 32)) & 0x1f00000000ffff;
    x = (x | (x << 16)) & 0x1f0000ff0000ff;
    x = (x | (x << 8)) & 0x100f00f00f00f00f;
    x = (x | (x << 4)) & 0x10c30c30c30c30c3;
    x = (x | (x << 2)) & 0x1249249249249249;
    x
}

/// The per-axis minimum and maximum of `points` (`+inf` / `-inf` when there are none).
pub fn bounds(points: impl ParallelIterator<Item = [f32; 3]>) -> ([f32; 3], [f32; 3]) {
    points
        .fold(
            || ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]),
            |(mut lo, mut hi), p| {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
                (lo, hi)
            },
        )
        .reduce(
            || ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]),
            |(mut lo, mut hi), (l, h)| {
                for k in 0..3 {
                    lo[k] = lo[k].min(l[k]);
                    hi[k] = hi[k].max(h[k]);
                }
                (lo, hi)
            },
        )
}

/// 63-bit Morton (Z-order) codes of finite points, quantised on 2²¹ steps per axis over their
/// bounding box. Non-finite points get code `u64::MAX`.
pub fn morton_codes(points: &[[f32; 3]]) -> Vec<u64> {
    let (lo, hi) = bounds(
        points
            .par_iter()
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .copied(),
    );
    let mut scale = [0.0f64; 3];
    for k in 0..3 {
        let ext = hi[k] as f64 - lo[k] as f64;
        scale[k] = if ext > 0.0 { 2_097_151.0 / ext } else { 0.0 };
    }
    points
        .par_iter()
        .map(|p| {
            if !p.iter().all(|v| v.is_finite()) {
                return u64::MAX;
            }
            let mut code = 0u64;
            for k in 0..3 {
                let c = ((p[k] as f64 - lo[k] as f64) * scale[k]) as u64;
                code |= spread_bits_21(c) << k;
            }
            code
        })
        .collect()
}

/// A permutation of `0..points.len()` that visits the points in Morton order (non-finite
/// points last). Querying in this order keeps consecutive queries close in space.
pub fn morton_order(points: &[[f32; 3]]) -> Vec<u32> {
    let codes = morton_codes(points);
    // Sorting (code, index) pairs directly avoids a random access per comparison; the index
    // breaks ties, so the order is unique.
    let mut keyed: Vec<(u64, u32)> = codes
        .into_par_iter()
        .enumerate()
        .map(|(i, c)| (c, i as u32))
        .collect();
    keyed.par_sort_unstable();
    keyed.into_par_iter().map(|(_, i)| i).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn brute(pts: &[[f32; 3]], q: &[f32; 3]) -> (f64, usize) {
        let mut best = (f64::INFINITY, 0);
        for (i, p) in pts.iter().enumerate() {
            let d2: f64 = (0..3).map(|k| (q[k] as f64 - p[k] as f64).powi(2)).sum();
            if d2 < best.0 {
                best = (d2, i);
            }
        }
        best
    }

    #[test]
    fn matches_brute_force_on_random_and_planar_clouds() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for &n in &[1usize, 2, 15, 16, 17, 100, 1000, 5000] {
            // half on an axis-aligned plane, half random
            let pts: Vec<[f32; 3]> = (0..n)
                .map(|i| {
                    let x = rng.random_range(-1.0f32..1.0);
                    let y = rng.random_range(-1.0f32..1.0);
                    let z = if i % 2 == 0 {
                        0.25
                    } else {
                        rng.random_range(-1.0f32..1.0)
                    };
                    [x, y, z]
                })
                .collect();
            let tree = KdTree::new_with_indices(&pts).expect("tree");
            for _ in 0..300 {
                let q = [
                    rng.random_range(-3.0f32..3.0),
                    rng.random_range(-3.0f32..3.0),
                    rng.random_range(-3.0f32..3.0),
                ];
                let (bd, bi) = brute(&pts, &q);
                let hit = tree.nearest(&q, f64::INFINITY).expect("hit");
                assert_eq!(hit.d2, bd);
                let idx = hit.index.expect("index") as usize;
                assert_eq!(pts[idx], hit.point);
                assert_eq!(brute(&[pts[idx]], &q).0, pts_d2(&pts[bi], &q));
                // bounded query: inclusive at exactly the NN distance, none below it
                assert!(tree.nearest(&q, bd).is_some());
                if bd > 0.0 {
                    assert!(tree.nearest(&q, bd * 0.999_999).is_none());
                }
            }
        }
    }

    fn pts_d2(p: &[f32; 3], q: &[f32; 3]) -> f64 {
        (0..3).map(|k| (q[k] as f64 - p[k] as f64).powi(2)).sum()
    }

    #[test]
    fn owned_build_matches_and_memory_estimate_is_exact() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for &n in &[1usize, 7, 16, 17, 33, 1000, 4097] {
            let pts: Vec<[f32; 3]> = (0..n)
                .map(|_| {
                    [
                        rng.random_range(-1.0f32..1.0),
                        rng.random_range(-1.0f32..1.0),
                        rng.random_range(-1.0f32..1.0),
                    ]
                })
                .collect();
            let a = KdTree::new(&pts).expect("tree");
            let b = KdTree::from_points(pts.clone()).expect("tree");
            let c = KdTree::new_with_indices(&pts).expect("tree");
            assert_eq!(a.points(), b.points());
            assert_eq!(a.points(), c.points());
            assert_eq!(a.heap_bytes(), KdTree::memory_bytes(n, false), "n = {n}");
            assert_eq!(c.heap_bytes(), KdTree::memory_bytes(n, true), "n = {n}");
            // every point is found at distance 0, through its index
            for (i, p) in pts.iter().enumerate() {
                let hit = c.nearest(p, f64::INFINITY).expect("hit");
                assert_eq!(hit.d2, 0.0);
                assert_eq!(pts[hit.index.expect("index") as usize], *p, "point {i}");
            }
        }
    }

    #[test]
    fn rejects_empty_and_non_finite() {
        assert!(matches!(
            KdTree::new(&[]),
            Err(AlignError::TooFewPoints { .. })
        ));
        assert!(matches!(
            KdTree::new(&[[0.0, 0.0, 0.0], [f32::NAN, 0.0, 0.0]]),
            Err(AlignError::NonFinite { index: 1, .. })
        ));
    }

    #[test]
    fn morton_order_is_a_permutation_and_groups_space() {
        let pts: Vec<[f32; 3]> = (0..64)
            .map(|i| [(i % 4) as f32, ((i / 4) % 4) as f32, (i / 16) as f32])
            .collect();
        let mut o = morton_order(&pts);
        // the first 8 points in Morton order form the 2x2x2 corner cube
        for &i in &o[..8] {
            let p = pts[i as usize];
            assert!(p.iter().all(|&v| v < 2.0), "{p:?}");
        }
        o.sort_unstable();
        assert_eq!(o, (0..64).collect::<Vec<u32>>());
    }
}
