//! An exact 3-D nearest-neighbour tree over `f32` points with `f64` distances.
//!
//! A complete, balanced binary tree in heap layout (node `k` has children `2k+1`, `2k+2`):
//! every level splits each node's points at the median of its widest axis, leaves hold at
//! most [`LEAF_SIZE`] points stored contiguously. Every node keeps its **tight** bounding box,
//! a plane separating its children, and a **disc** (centre, normal, radius, thickness) that
//! holds its points.
//!
//! - The search is depth-first and iterative: the near child by the split plane first, each
//!   far child only if its plane and its box are within the best distance so far. A far query
//!   (its first leaf is far away) restarts with the children in the order of their box-and-disc
//!   bounds.
//! - Tight boxes make pruning exact on flat structures (walls, floors), axis-aligned or not.
//! - Discs make far queries (outliers, points over holes) cheap on surfaces tilted against
//!   the axes, where every box is as thick as the surface is tilted.
//!
//! Distances are computed in f64 from the f32 coordinates (the differences are exact), so the
//! returned squared distance is the true one up to one f64 rounding.

use crate::AlignError;
use rayon::prelude::*;

/// Maximum number of points in a leaf (32 measured faster than 16 at 2M and 10M points,
/// with half the nodes).
pub const LEAF_SIZE: usize = 32;
const PAR_BUILD: usize = 32_768;
/// `split_dim` of a node whose points are all the same point (its tight box is a point): the
/// search reads it as that one point at the node's first position, whatever its size, so
/// coincident points (invalid pixels written as (0,0,0), duplicated scans) cost one distance,
/// not one per copy.
const PURE: u8 = 3;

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
    /// Heap-ordered nodes, one cache line each.
    nodes: Vec<Node>,
    /// Leaf `j` (node `first_leaf + j`) holds `points[leaf_start[j]..leaf_start[j + 1]]`.
    leaf_start: Vec<u32>,
    /// Queries whose first leaf leaves them farther than this (squared; twice the mean leaf
    /// disc radius) are far, and finish in [`KdTree::search_far`].
    far_d2: f64,
    first_leaf: usize,
}

/// A thick disc holding points: centre `c`, unit normal `n` (to f32 rounding), every point
/// within `t` of the plane through `c` and within `r` of the normal line through `c`.
///
/// On a flat patch `t` is about 0, so the disc bounds the distance of a far query (an
/// outlier, a point over a hole) by about its height above the patch's plane. The patch's
/// axis-aligned box is as thick as the patch is tilted against the axes, and so lets a far
/// query reach every patch within about `sqrt(2 · height · thickness)` of its foot.
#[derive(Debug, Clone, Copy)]
struct Disc {
    c: [f32; 3],
    n: [f32; 3],
    r: f32,
    t: f32,
}

/// The smallest f32 at or above `x` (for radii that must not shrink).
fn f32_up(x: f64) -> f32 {
    let y = x as f32;
    if (y as f64) < x { y.next_up() } else { y }
}

fn f64s(v: &[f32; 3]) -> [f64; 3] {
    [v[0] as f64, v[1] as f64, v[2] as f64]
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalized(v: [f64; 3]) -> Option<[f64; 3]> {
    let l = dot(&v, &v).sqrt();
    (l > 0.0 && l.is_finite()).then(|| [v[0] / l, v[1] / l, v[2] / l])
}

impl Disc {
    /// A disc of radius and thickness 0 at centre `c` with normal `n` (rounded to f32); the
    /// caller grows `r` and `t` to hold its points.
    fn frame(c: &[f64; 3], n: &[f64; 3]) -> Disc {
        Disc {
            c: c.map(|v| v as f32),
            n: n.map(|v| v as f32),
            r: 0.0,
            t: 0.0,
        }
    }

    /// The disc of a leaf's points: their mean, the normal of their best-fit plane, and the
    /// radii that hold every point.
    fn of_points(pts: &[[f32; 3]]) -> Disc {
        let inv = 1.0 / pts.len().max(1) as f64;
        let mut m = [0.0f64; 3];
        for p in pts {
            for k in 0..3 {
                m[k] += p[k] as f64 * inv;
            }
        }
        let mut s = [0.0f64; 6]; // xx xy xz yy yz zz
        for p in pts {
            let d = [p[0] as f64 - m[0], p[1] as f64 - m[1], p[2] as f64 - m[2]];
            s[0] += d[0] * d[0];
            s[1] += d[0] * d[1];
            s[2] += d[0] * d[2];
            s[3] += d[1] * d[1];
            s[4] += d[1] * d[2];
            s[5] += d[2] * d[2];
        }
        let [xx, xy, xz, yy, yz, zz] = s;
        // The adjugate's columns: for a (near) rank-2 scatter each is parallel to the normal;
        // the longest is the best conditioned. Any unit vector gives a valid disc.
        let cols = [
            [yy * zz - yz * yz, xz * yz - xy * zz, xy * yz - xz * yy],
            [xz * yz - xy * zz, xx * zz - xz * xz, xy * xz - xx * yz],
            [xy * yz - xz * yy, xy * xz - xx * yz, xx * yy - xy * xy],
        ];
        let mut col = cols[0];
        for c in &cols[1..] {
            if dot(c, c) > dot(&col, &col) {
                col = *c;
            }
        }
        let mut disc = Disc::frame(&m, &normalized(col).unwrap_or([0.0, 0.0, 1.0]));
        let (mut r, mut t) = (0.0f64, 0.0f64);
        for p in pts {
            let (h, rho) = disc.coords(&f64s(p));
            t = t.max(h.abs());
            r = r.max(rho);
        }
        disc.r = f32_up(r);
        disc.t = f32_up(t);
        disc
    }

    /// A disc holding two child discs with `na` and `nb` points: centre and normal are the
    /// count-weighted means of theirs; the radii bound every point either child's cylinder
    /// can hold.
    fn of_children(a: &Disc, na: usize, b: &Disc, nb: usize) -> Disc {
        let (wa, wb) = (na as f64, nb as f64);
        let (ca, cb) = (f64s(&a.c), f64s(&b.c));
        let (ma, mb) = (f64s(&a.n), f64s(&b.n));
        let c: [f64; 3] = std::array::from_fn(|k| (wa * ca[k] + wb * cb[k]) / (wa + wb));
        let sign = if dot(&ma, &mb) < 0.0 { -1.0 } else { 1.0 };
        let n = normalized(std::array::from_fn(|k| wa * ma[k] + sign * wb * mb[k])).unwrap_or(ma);
        let mut disc = Disc::frame(&c, &n);
        let (mut r, mut t) = (0.0f64, 0.0f64);
        for (ch, cc, mc) in [(a, ca, ma), (b, cb, mb)] {
            // A child point is cc + h·mc + v with |h| <= ch.t, v ⊥ mc, |v| <= ch.r.
            let (h, rho) = disc.coords(&cc);
            let cos = dot(&f64s(&disc.n), &mc).abs().min(1.0);
            let sin = (1.0 - cos * cos).max(0.0).sqrt();
            let (ct, cr) = (ch.t as f64, ch.r as f64);
            t = t.max(h.abs() + ct * cos + cr * sin);
            r = r.max(rho + (ct * ct + cr * cr).sqrt());
        }
        // the f32 centre and normal moved the frame: a relative margin covers them
        disc.r = f32_up(r * (1.0 + 1e-6));
        disc.t = f32_up(t * (1.0 + 1e-6) + 1e-6 * r);
        disc
    }

    /// Height of `q` above the plane and its distance from the normal line.
    #[inline(always)]
    fn coords(&self, q: &[f64; 3]) -> (f64, f64) {
        let c = &self.c;
        let d = [q[0] - c[0] as f64, q[1] - c[1] as f64, q[2] - c[2] as f64];
        let h = self.n[0] as f64 * d[0] + self.n[1] as f64 * d[1] + self.n[2] as f64 * d[2];
        (h, (dot(&d, &d) - h * h).max(0.0).sqrt())
    }

    /// A lower bound on the squared distance from `q` to any point the disc holds. The margin
    /// covers the normal's f32 rounding (|n| = 1 within 1e-7) and the f64 arithmetic.
    #[inline(always)]
    fn d2_lower(&self, q: &[f64; 3]) -> f64 {
        let (h, rho) = self.coords(q);
        let e = 1e-6 * (h.abs() + rho + self.r as f64 + self.t as f64);
        let a = (h.abs() - self.t as f64 - e).max(0.0);
        let b = (rho - self.r as f64 - e).max(0.0);
        a * a + b * b
    }
}

/// Everything the search reads of a node, in one 64-byte cache line: its tight box, its disc
/// and (internal nodes) the plane between its children: every point of the left child on or
/// below `x[split_dim] = split_val`, every point of the right child on or above it.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Node {
    lo: [f32; 3],
    hi: [f32; 3],
    disc: Disc,
    split_val: f32,
    split_dim: u8,
}

const EMPTY_NODE: Node = Node {
    lo: [f32::INFINITY; 3],
    hi: [f32::NEG_INFINITY; 3],
    disc: Disc {
        c: [0.0; 3],
        n: [0.0; 3],
        r: 0.0,
        t: 0.0,
    },
    split_val: 0.0,
    split_dim: 0,
};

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
    if lo == hi {
        // every point is the same point: any order is a tree order
        return;
    }
    let mid = items.len() / 2;
    // Lexicographic from the split axis on: identical points compare equal only to each
    // other, so a run of coincident points is cut only where it holds the median itself
    // (at most two children of a node hold it); the tree collapses each run into
    // [`PURE`] nodes that the search reads as one point.
    let (d1, d2) = ((dim + 1) % 3, (dim + 2) % 3);
    items.select_nth_unstable_by(mid, |a, b| {
        let (a, b) = (a.p(), b.p());
        a[dim]
            .total_cmp(&b[dim])
            .then(a[d1].total_cmp(&b[d1]))
            .then(a[d2].total_cmp(&b[d2]))
    });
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
        Self::finish(points, None, depth)
    }

    /// Build over points already in tree order, as [`spatial_sort`] leaves them and
    /// [`KdTree::into_points`] returns them: no sorting, only the node boxes. The order is
    /// checked (every two siblings must lie on either side of a plane); if it is not a tree
    /// order, the points are sorted as [`KdTree::from_points`] sorts them.
    pub fn from_sorted_points(points: Vec<[f32; 3]>) -> Result<Self, AlignError> {
        let depth = Self::check(&points)?;
        match Self::try_finish(points, None, depth) {
            Ok(tree) => Ok(tree),
            Err(points) => Self::from_points(points),
        }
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
        Self::finish(pts, Some(idx), depth)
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

    /// [`KdTree::try_finish`] over points that `split_rec` has just ordered, which are always
    /// separable.
    fn finish(
        pts: Vec<[f32; 3]>,
        indices: Option<Vec<u32>>,
        depth: usize,
    ) -> Result<Self, AlignError> {
        Self::try_finish(pts, indices, depth).map_err(|_| {
            AlignError::InvalidOptions("k-d tree build: siblings overlap on every axis".into())
        })
    }

    /// Node boxes and split planes over points in tree order; gives the points back if two
    /// siblings' boxes overlap on every axis (the order is not a tree order).
    fn try_finish(
        pts: Vec<[f32; 3]>,
        indices: Option<Vec<u32>>,
        depth: usize,
    ) -> Result<Self, Vec<[f32; 3]>> {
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
        let mut nodes = vec![EMPTY_NODE; num_nodes];
        nodes[first_leaf..]
            .par_iter_mut()
            .zip(leaf_start.par_windows(2))
            .for_each(|(node, w)| {
                let leaf = &pts[w[0] as usize..w[1] as usize];
                (node.lo, node.hi) = bbox(leaf);
                node.disc = Disc::of_points(leaf);
                if node.lo == node.hi {
                    node.split_dim = PURE;
                }
            });
        let count = |k: usize| node_points(k, first_leaf, &leaf_start).len();
        // Level by level upwards: nodes `parent_start..level_start` from their children.
        let mut level_start = first_leaf;
        while level_start > 0 {
            let parent_start = (level_start - 1) / 2;
            let (upper, lower) = nodes.split_at_mut(level_start);
            let lower = &*lower;
            let separable = upper[parent_start..]
                .par_iter_mut()
                .enumerate()
                .map(|(i, node)| {
                    let k = parent_start + i;
                    let (a, b) = (2 * k + 1, 2 * k + 2);
                    let (l, r) = (&lower[a - level_start], &lower[b - level_start]);
                    for d in 0..3 {
                        node.lo[d] = l.lo[d].min(r.lo[d]);
                        node.hi[d] = l.hi[d].max(r.hi[d]);
                    }
                    node.disc = Disc::of_children(&l.disc, count(a), &r.disc, count(b));
                    let Some((val, dim)) = separating_plane(&l.hi, &r.lo) else {
                        return false;
                    };
                    (node.split_val, node.split_dim) = (val, dim);
                    if node.lo == node.hi {
                        node.split_dim = PURE;
                    }
                    true
                })
                .all(|ok| ok);
            if !separable {
                return Err(pts);
            }
            level_start = parent_start;
        }
        let leaves = &nodes[first_leaf..];
        let mean_r = leaves.iter().map(|n| n.disc.r as f64).sum::<f64>() / leaves.len() as f64;
        Ok(Self {
            far_d2: 4.0 * mean_r * mean_r,
            points: pts,
            indices,
            nodes,
            leaf_start,
            first_leaf,
        })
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
            + nodes * std::mem::size_of::<Node>()
            + (leaves + 1) * 4
    }

    /// Heap bytes this tree holds (its vectors' capacities).
    pub fn heap_bytes(&self) -> usize {
        self.points.capacity() * 12
            + self.indices.as_ref().map_or(0, |v| v.capacity() * 4)
            + self.nodes.capacity() * std::mem::size_of::<Node>()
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
        let (lo, hi) = (&self.nodes[k].lo, &self.nodes[k].hi);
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
        self.nearest_with_work(q, max_d2).0
    }

    /// [`KdTree::nearest_f64`] and the number of points whose distance it computed.
    fn nearest_with_work(&self, q: &[f64; 3], max_d2: f64) -> (Option<NnHit>, usize) {
        let mut best = Best {
            d2: max_d2,
            pos: usize::MAX,
            evals: 0,
        };
        if self.box_d2(0, q) <= best.d2 {
            self.search(q, &mut best);
        }
        let evals = best.evals;
        (self.hit(&best), evals)
    }

    fn hit(&self, best: &Best) -> Option<NnHit> {
        if best.pos == usize::MAX {
            return None;
        }
        Some(NnHit {
            d2: best.d2,
            point: self.points[best.pos],
            index: self.indices.as_ref().map(|ix| ix[best.pos]),
        })
    }

    /// Depth-first search from the root, iterative: the near child by the split plane first;
    /// each far child is pushed with the plane's squared distance as its lower bound and
    /// visited only if that and its tight box are within the best distance when popped. A
    /// query whose first leaf leaves it beyond `far_d2` finishes in [`KdTree::search_far`].
    fn search(&self, q: &[f64; 3], best: &mut Best) {
        // One entry per level of the current path: the depth is at most 27 (u32 points).
        let mut stack = [(0usize, 0.0f64); 32];
        let mut top = 0usize;
        let mut k = 0usize;
        let mut first = true;
        loop {
            while k < self.first_leaf {
                let node = &self.nodes[k];
                if node.split_dim == PURE {
                    break;
                }
                let diff = q[node.split_dim as usize] - node.split_val as f64;
                let (near, far_child) = if diff <= 0.0 {
                    (2 * k + 1, 2 * k + 2)
                } else {
                    (2 * k + 2, 2 * k + 1)
                };
                stack[top] = (far_child, diff * diff);
                top += 1;
                k = near;
            }
            self.visit(k, q, best);
            if first && best.d2 > self.far_d2 {
                return self.search_far(q, best);
            }
            first = false;
            loop {
                if top == 0 {
                    return;
                }
                top -= 1;
                let (f, lb) = stack[top];
                if lb <= best.d2 && self.box_d2(f, q) <= best.d2 {
                    k = f;
                    break;
                }
            }
        }
    }

    /// The search for a far query: depth-first again from the root, but each node's
    /// children in the order of their lower bounds (the larger of box and disc), so that the
    /// bound tightens before the farther subtrees are reached.
    fn search_far(&self, q: &[f64; 3], best: &mut Best) {
        let bound = |k: usize| self.box_d2(k, q).max(self.nodes[k].disc.d2_lower(q));
        let mut stack = [(0usize, 0.0f64); 32];
        let mut top = 1usize;
        stack[0] = (0, bound(0));
        while top > 0 {
            top -= 1;
            let (mut k, lb) = stack[top];
            if lb > best.d2 {
                continue;
            }
            loop {
                if k >= self.first_leaf || self.nodes[k].split_dim == PURE {
                    self.visit(k, q, best);
                    break;
                }
                let (a, b) = (2 * k + 1, 2 * k + 2);
                let (la, lb) = (bound(a), bound(b));
                let (near, ln, far, lf) = if la <= lb {
                    (a, la, b, lb)
                } else {
                    (b, lb, a, la)
                };
                if lf <= best.d2 {
                    stack[top] = (far, lf);
                    top += 1;
                }
                if ln > best.d2 {
                    break;
                }
                k = near;
            }
        }
    }

    /// Reads node `k`, a leaf or a [`PURE`] node: a pure node is one point, at its first
    /// position (which wins the tie against its copies).
    #[inline(always)]
    fn visit(&self, k: usize, q: &[f64; 3], best: &mut Best) {
        if self.nodes[k].split_dim != PURE {
            return self.scan_leaf(k - self.first_leaf, q, best);
        }
        let s = node_points(k, self.first_leaf, &self.leaf_start).start;
        let p = &self.points[s];
        let (dx, dy, dz) = (q[0] - p[0] as f64, q[1] - p[1] as f64, q[2] - p[2] as f64);
        let d2 = dx * dx + dy * dy + dz * dz;
        best.evals += 1;
        if d2 < best.d2 || (d2 == best.d2 && s < best.pos) {
            best.d2 = d2;
            best.pos = s;
        }
    }

    #[inline(always)]
    fn scan_leaf(&self, j: usize, q: &[f64; 3], best: &mut Best) {
        let s = self.leaf_start[j] as usize;
        let e = self.leaf_start[j + 1] as usize;
        best.evals += e - s;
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
    }
}

/// The range of tree-ordered points under node `k`: from its leftmost leaf's start to its
/// rightmost leaf's end.
fn node_points(k: usize, first_leaf: usize, leaf_start: &[u32]) -> std::ops::Range<usize> {
    let (mut a, mut b) = (k, k);
    while a < first_leaf {
        a = 2 * a + 1;
        b = 2 * b + 2;
    }
    leaf_start[a - first_leaf] as usize..leaf_start[b - first_leaf + 1] as usize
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
/// top and the right box's bottom, and a value inside that gap; `None` if the boxes overlap
/// on every axis (after a median split there is always one: the axis split on).
fn separating_plane(left_hi: &[f32; 3], right_lo: &[f32; 3]) -> Option<(f32, u8)> {
    let mut dim = 0;
    for d in 1..3 {
        if right_lo[d] - left_hi[d] > right_lo[dim] - left_hi[dim] {
            dim = d;
        }
    }
    let (a, b) = (left_hi[dim], right_lo[dim]);
    if a > b {
        return None;
    }
    let mid = (0.5 * (a as f64 + b as f64)) as f32;
    Some((mid.clamp(a, b), dim as u8))
}

struct Best {
    d2: f64,
    pos: usize,
    /// Points whose distance was computed (the work of a query, for the tests).
    evals: usize,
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
    fn sorted_build_reuses_a_tree_order_and_sorts_any_other() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for &n in &[1usize, 16, 17, 1000, 4097] {
            let pts: Vec<[f32; 3]> = (0..n)
                .map(|_| {
                    [
                        rng.random_range(-1.0f32..1.0),
                        rng.random_range(-1.0f32..1.0),
                        rng.random_range(0.0f32..0.1),
                    ]
                })
                .collect();
            let reference = KdTree::new(&pts).expect("tree");
            // a tree order is kept as it is
            let mut sorted = pts.clone();
            spatial_sort(&mut sorted).expect("sort");
            assert_eq!(sorted, reference.points());
            let again = KdTree::from_sorted_points(sorted).expect("tree");
            assert_eq!(again.points(), reference.points());
            // another order (reversed) is sorted, and the answers stay exact
            let reversed: Vec<[f32; 3]> = reference.points().iter().rev().copied().collect();
            let t = KdTree::from_sorted_points(reversed).expect("tree");
            for _ in 0..200 {
                let q = [
                    rng.random_range(-2.0f32..2.0),
                    rng.random_range(-2.0f32..2.0),
                    rng.random_range(-1.0f32..1.0),
                ];
                let hit = t.nearest(&q, f64::INFINITY).expect("hit");
                assert_eq!(hit.d2, brute(&pts, &q).0, "n = {n}");
            }
        }
    }

    /// Points on two planes tilted against every axis, with f32 rounding noise, a rotation
    /// that makes every node box thick: the case the discs are for.
    fn tilted_planes(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f32; 3]> {
        let (u, v, w) = (
            [0.8f64, 0.36, 0.48],
            [-0.6f64, 0.48, 0.64],
            [0.0f64, -0.8, 0.6],
        );
        (0..n)
            .map(|i| {
                let (a, b) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
                let off = if i % 2 == 0 { 0.0 } else { 0.3 };
                std::array::from_fn(|k| (a * u[k] + b * v[k] + off * w[k]) as f32)
            })
            .collect()
    }

    #[test]
    fn discs_hold_their_points_and_bound_far_queries() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        for &n in &[20usize, 300, 5000] {
            let pts = tilted_planes(&mut rng, n);
            let tree = KdTree::new(&pts).expect("tree");
            // every disc's lower bound is at most the true distance to its node's points
            for (k, d) in tree.nodes.iter().map(|n| &n.disc).enumerate() {
                let node = &tree.points[node_points(k, tree.first_leaf, &tree.leaf_start)];
                for _ in 0..20 {
                    let q: [f32; 3] = std::array::from_fn(|_| rng.random_range(-4.0f32..4.0));
                    let lb = d.d2_lower(&f64s(&q));
                    assert!(
                        lb <= brute(node, &q).0,
                        "node {k}: bound {lb} above the truth"
                    );
                }
            }
            // far queries (up to 20 plane sizes away) are exact
            for _ in 0..300 {
                let q: [f32; 3] = std::array::from_fn(|_| rng.random_range(-20.0f32..20.0));
                let hit = tree.nearest(&q, f64::INFINITY).expect("hit");
                assert_eq!(hit.d2, brute(&pts, &q).0, "n = {n}, q = {q:?}");
            }
        }
    }

    /// 90 % of the points at one location, the rest in a few clusters of coincident points
    /// and some scattered ones: every answer equals brute force, and a query costs a few
    /// leaves, not one distance per copy (before the pure nodes, a query near the big
    /// cluster computed the distance to every copy: the ties had to be resolved by position).
    #[test]
    fn heavy_duplicates_match_brute_force_in_logarithmic_work() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let clusters = [[1.0f32, 2.0, 3.0], [-0.5, 0.25, 0.0], [0.0, 0.0, 0.0]];
        for &n in &[1usize, 40, 1000, 20_000] {
            let pts: Vec<[f32; 3]> = (0..n)
                .map(|i| match i % 20 {
                    0 => [
                        rng.random_range(-2.0f32..2.0),
                        rng.random_range(-2.0f32..2.0),
                        rng.random_range(-2.0f32..2.0),
                    ],
                    1 => clusters[i / 20 % 3],
                    _ => [0.5, -0.5, 0.125],
                })
                .collect();
            let tree = KdTree::new_with_indices(&pts).expect("tree");
            let mut max_work = 0;
            for t in 0..400 {
                let q: [f32; 3] = if t % 2 == 0 {
                    // near (or at) the big cluster and the small ones
                    let c = [[0.5f32, -0.5, 0.125], clusters[t / 2 % 3]][t / 2 % 2];
                    std::array::from_fn(|k| {
                        c[k] + rng.random_range(-0.01f32..0.01) * (t % 3) as f32
                    })
                } else {
                    std::array::from_fn(|_| rng.random_range(-3.0f32..3.0))
                };
                let (bd, _) = brute(&pts, &q);
                let (hit, work) = tree.nearest_with_work(&f64s(&q), f64::INFINITY);
                let hit = hit.expect("hit");
                assert_eq!(hit.d2, bd, "n = {n}, q = {q:?}");
                assert_eq!(pts[hit.index.expect("index") as usize], hit.point);
                assert_eq!(pts_d2(&hit.point, &q), bd);
                // bounded queries agree
                assert_eq!(tree.nearest(&q, bd).map(|h| h.d2), Some(bd));
                max_work = max_work.max(work);
            }
            // 20 000 points: 1024 leaves, depth 10; the big cluster alone is 18 000 copies
            assert!(
                max_work <= 40 * LEAF_SIZE,
                "n = {n}: {max_work} distances for one query"
            );
        }
        // all points coincident: the root is one point
        let same = vec![[0.0f32; 3]; 100_000];
        for tree in [
            KdTree::new(&same).expect("tree"),
            KdTree::from_sorted_points(same.clone()).expect("tree"),
        ] {
            let (hit, work) = tree.nearest_with_work(&[1.0, 0.0, 0.0], f64::INFINITY);
            assert_eq!(hit.expect("hit").d2, 1.0);
            // the root once, and once more by the far search (the discs have radius 0)
            assert!(work <= 2, "{work} distances");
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
