//! The consistency check and the ordered, deterministic merge.

// `!(a <= b)` is deliberate: it is also true when a value is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::{FuseError, FuseOptions, FuseStats, FuseView, FusedCloud, ViewFuseStats, voxel};
use rayon::prelude::*;
use retrofit_core::nalgebra::Matrix3;
use retrofit_core::{Camera, Map2, Rigid3, Vec3};
use std::sync::atomic::{AtomicU64, Ordering};

/// A rigid transform as a plain matrix and vector (faster than a quaternion per point).
#[derive(Debug, Clone, Copy)]
struct Affine {
    r: Matrix3<f64>,
    t: Vec3,
}

impl Affine {
    fn from_rigid(x: &Rigid3) -> Self {
        Self {
            r: x.rotation_matrix(),
            t: x.translation,
        }
    }
    #[inline(always)]
    fn apply(&self, p: &Vec3) -> Vec3 {
        self.r * p + self.t
    }
}

/// Pinhole intrinsics and size.
#[derive(Debug, Clone, Copy)]
struct Intr {
    w: usize,
    h: usize,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

impl Intr {
    fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }
    fn inverse_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            1.0 / self.fx,
            0.0,
            -self.cx / self.fx,
            0.0,
            1.0 / self.fy,
            -self.cy / self.fy,
            0.0,
            0.0,
            1.0,
        )
    }
}

/// A view prepared for fusion.
struct Prepared<'a> {
    k: Intr,
    depth: &'a [f32],
    confidence: Option<&'a [f32]>,
    colors: Option<&'a [[u8; 3]]>,
    world_from_cam: Affine,
    /// `Some` only when the view has a confidence map and a threshold is set.
    min_conf: Option<(f32, &'a [f32])>,
    /// One bit per pixel: used by an earlier view's point.
    used: &'a [AtomicU64],
}

impl Prepared<'_> {
    /// Whether pixel `idx` has a valid depth (finite, > 0) and enough confidence.
    #[inline(always)]
    fn depth_at(&self, idx: usize) -> Option<f64> {
        let d = self.depth[idx];
        // false for NaN too
        if !(d > 0.0 && d < f32::INFINITY) {
            return None;
        }
        if let Some((min, conf)) = self.min_conf
            && !(conf[idx] >= min)
        {
            return None;
        }
        Some(f64::from(d))
    }
    #[inline(always)]
    fn conf_at(&self, idx: usize) -> f32 {
        self.confidence.map_or(1.0, |c| c[idx])
    }
    #[inline(always)]
    fn color_at(&self, idx: usize) -> Option<[u8; 3]> {
        self.colors.map(|c| c[idx])
    }
    #[inline(always)]
    fn is_used(&self, idx: usize) -> bool {
        self.used[idx / 64].load(Ordering::Relaxed) & (1u64 << (idx % 64)) != 0
    }
    #[inline(always)]
    fn mark_used(&self, idx: usize) {
        self.used[idx / 64].fetch_or(1u64 << (idx % 64), Ordering::Relaxed);
    }
}

/// Seed view `i` against neighbour `j`, as homographies on homogeneous pixel coordinates:
/// a seed `(u, v)` at depth `d` lands at `d · H·(u, v, 1) + e` in `j` (the third coordinate is
/// its depth in `j`), and `j`'s pixel `(x, y)` at depth `z` lands at `z · G·(x, y, 1) + f` in
/// `i`.
struct Pair {
    j: usize,
    h: Matrix3<f64>,
    e: Vec3,
    g: Matrix3<f64>,
    f: Vec3,
}

impl Pair {
    fn new(j: usize, ki: &Intr, kj: &Intr, j_from_i: &Rigid3) -> Self {
        let i_from_j = j_from_i.inverse();
        let (ki_m, ki_inv) = (ki.matrix(), ki.inverse_matrix());
        let (kj_m, kj_inv) = (kj.matrix(), kj.inverse_matrix());
        Self {
            j,
            h: kj_m * j_from_i.rotation_matrix() * ki_inv,
            e: kj_m * j_from_i.translation,
            g: ki_m * i_from_j.rotation_matrix() * kj_inv,
            f: ki_m * i_from_j.translation,
        }
    }
}

/// Output of one row of seeds.
#[derive(Default)]
struct RowOut {
    positions: Vec<[f32; 3]>,
    colors: Vec<[u8; 3]>,
    confidence: Vec<f32>,
    support: Vec<u16>,
    tested: usize,
    used_before: usize,
}

fn check_view(idx: usize, v: &FuseView<'_>, n: usize) -> Result<(), FuseError> {
    check_meta(idx, v.name, v.camera, v.cam_from_world, v.neighbours, n)?;
    let (w, h) = (v.camera.width as usize, v.camera.height as usize);
    let size_err = |what: &'static str| {
        move |source| FuseError::Size {
            view: idx,
            name: v.name.to_string(),
            what,
            source,
        }
    };
    v.depth.check_size(w, h).map_err(size_err("depth"))?;
    if let Some(c) = v.confidence {
        c.check_size(w, h).map_err(size_err("confidence"))?;
    }
    if let Some(c) = v.colors {
        c.check_size(w, h).map_err(size_err("colors"))?;
    }
    Ok(())
}

/// The checks of a view that need none of its maps: camera, pose, neighbour indices.
fn check_meta(
    idx: usize,
    name: &str,
    camera: &Camera,
    cam_from_world: &Rigid3,
    neighbours: &[usize],
    n: usize,
) -> Result<(), FuseError> {
    camera.validate().map_err(|source| FuseError::Camera {
        view: idx,
        name: name.to_string(),
        source,
    })?;
    let q = cam_from_world.rotation.quaternion();
    let finite = [q.w, q.i, q.j, q.k]
        .iter()
        .chain(cam_from_world.translation.iter())
        .all(|x| x.is_finite());
    if !finite {
        return Err(FuseError::NonFinitePose {
            view: idx,
            name: name.to_string(),
        });
    }
    if let Some(&bad) = neighbours.iter().find(|&&j| j >= n) {
        return Err(FuseError::NeighbourOutOfRange {
            view: idx,
            name: name.to_string(),
            neighbour: bad,
            num_views: n,
        });
    }
    Ok(())
}

fn intrinsics(c: &Camera) -> Intr {
    Intr {
        w: c.width as usize,
        h: c.height as usize,
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
    }
}

/// A used-mask of one bit per pixel of `c`, all clear.
fn used_mask(c: &Camera) -> Vec<AtomicU64> {
    (0..(c.width as usize * c.height as usize).div_ceil(64))
        .map(|_| AtomicU64::new(0))
        .collect()
}

fn prepare<'a>(v: &FuseView<'a>, used: &'a [AtomicU64], opts: &FuseOptions) -> Prepared<'a> {
    Prepared {
        k: intrinsics(v.camera),
        depth: v.depth.as_slice(),
        confidence: v.confidence.map(|c| c.as_slice()),
        colors: v.colors.map(|c| c.as_slice()),
        world_from_cam: Affine::from_rigid(&v.cam_from_world.inverse()),
        min_conf: opts.min_confidence.zip(v.confidence.map(|c| c.as_slice())),
        used,
    }
}

/// The neighbours of view `i`: `list`, or every view when it is empty; without `i` and
/// without repeats, in order.
fn neighbours_of(i: usize, list: &[usize], n: usize) -> Vec<usize> {
    let mut nbrs: Vec<usize> = Vec::new();
    let candidates: Box<dyn Iterator<Item = usize>> = if list.is_empty() {
        Box::new(0..n)
    } else {
        Box::new(list.iter().copied())
    };
    for j in candidates {
        if j != i && !nbrs.contains(&j) {
            nbrs.push(j);
        }
    }
    nbrs
}

/// Fuse seed view `i` of `views` (every view in `nbrs` prepared with its maps) and append its
/// points to `cloud`.
fn fuse_seed_view(
    prepared: &[Prepared<'_>],
    views: &[impl ViewMeta],
    i: usize,
    nbrs: &[usize],
    opts: &FuseOptions,
    any_colors: bool,
    cloud: &mut FusedCloud,
) -> ViewFuseStats {
    let seed = &prepared[i];
    let pairs: Vec<Pair> = nbrs
        .iter()
        .map(|&j| {
            let j_from_i = views[j]
                .cam_from_world()
                .compose(&views[i].cam_from_world().inverse());
            Pair::new(j, &seed.k, &prepared[j].k, &j_from_i)
        })
        .collect();

    let valid_pixels = (0..seed.k.h)
        .into_par_iter()
        .map(|r| {
            (0..seed.k.w)
                .filter(|&c| seed.depth_at(r * seed.k.w + c).is_some())
                .count()
        })
        .sum::<usize>();

    let rows: Vec<usize> = (0..seed.k.h).step_by(opts.pixel_stride).collect();
    let outs: Vec<RowOut> = rows
        .par_chunks(BAND)
        .map(|band| fuse_band(prepared, i, &pairs, band, opts, any_colors))
        .collect();

    let mut vs = ViewFuseStats {
        name: views[i].name().to_string(),
        valid_pixels,
        ..Default::default()
    };
    for o in outs {
        vs.seeds_tested += o.tested;
        vs.seeds_used_before += o.used_before;
        vs.consistent += o.positions.len();
        cloud.positions.extend_from_slice(&o.positions);
        cloud.colors.extend_from_slice(&o.colors);
        cloud.confidence.extend_from_slice(&o.confidence);
        cloud.support.extend_from_slice(&o.support);
    }
    tracing::debug!(
        view = %vs.name,
        valid = vs.valid_pixels,
        tested = vs.seeds_tested,
        used_before = vs.seeds_used_before,
        consistent = vs.consistent,
        "fused view"
    );
    vs
}

/// Fuse the depth maps of `views` into one cloud (see the crate documentation for the method).
///
/// The result is deterministic and independent of the rayon thread count. Invalid depths
/// (NaN, ±inf, `<= 0`) are ignored and never produce points.
pub fn fuse(views: &[FuseView<'_>], opts: &FuseOptions) -> Result<FusedCloud, FuseError> {
    opts.validate()?;
    let n = views.len();
    for (i, v) in views.iter().enumerate() {
        check_view(i, v, n)?;
    }
    let used: Vec<Vec<AtomicU64>> = views.iter().map(|v| used_mask(v.camera)).collect();
    let prepared: Vec<Prepared<'_>> = views
        .iter()
        .zip(&used)
        .map(|(v, u)| prepare(v, u, opts))
        .collect();
    let any_colors = views.iter().any(|v| v.colors.is_some());

    let mut cloud = FusedCloud::default();
    for i in 0..n {
        let nbrs = neighbours_of(i, views[i].neighbours, n);
        let vs = fuse_seed_view(&prepared, views, i, &nbrs, opts, any_colors, &mut cloud);
        cloud.stats.views.push(vs);
    }
    cloud.stats.fused_points = cloud.positions.len();
    cloud.stats.output_points = cloud.positions.len();
    if let Some(voxel) = opts.voxel_size {
        cloud = voxel::voxel_downsample(&cloud, voxel);
    }
    tracing::info!(
        views = n,
        fused = cloud.stats.fused_points,
        output = cloud.stats.output_points,
        "fusion done"
    );
    Ok(cloud)
}

/// One view of [`fuse_stream`]: what fusion knows of it before its maps are loaded.
#[derive(Debug, Clone, Copy)]
pub struct StreamView<'a> {
    pub name: &'a str,
    /// The camera at the depth map's resolution.
    pub camera: &'a Camera,
    pub cam_from_world: &'a Rigid3,
    /// As [`FuseView::neighbours`] (empty: every other view, all loaded at once).
    pub neighbours: &'a [usize],
    /// Whether its loaded maps have colours.
    pub has_colors: bool,
}

impl<'a> StreamView<'a> {
    /// The view with its loaded maps, as [`fuse`] takes it.
    fn with_maps<'m>(&self, m: &'m LoadedMaps) -> FuseView<'m>
    where
        'a: 'm,
    {
        FuseView {
            name: self.name,
            camera: self.camera,
            cam_from_world: self.cam_from_world,
            depth: &m.depth,
            confidence: m.confidence.as_ref(),
            colors: m.colors.as_ref(),
            neighbours: self.neighbours,
        }
    }
}

/// What fusing a seed view needs of the views besides their maps.
trait ViewMeta {
    fn name(&self) -> &str;
    fn cam_from_world(&self) -> &Rigid3;
}

impl ViewMeta for FuseView<'_> {
    fn name(&self) -> &str {
        self.name
    }
    fn cam_from_world(&self) -> &Rigid3 {
        self.cam_from_world
    }
}

impl ViewMeta for StreamView<'_> {
    fn name(&self) -> &str {
        self.name
    }
    fn cam_from_world(&self) -> &Rigid3 {
        self.cam_from_world
    }
}

/// A view's maps, loaded on demand by [`fuse_stream`] (sizes as in [`FuseView`]).
#[derive(Debug, Clone)]
pub struct LoadedMaps {
    pub depth: Map2<f32>,
    pub confidence: Option<Map2<f32>>,
    pub colors: Option<Map2<[u8; 3]>>,
}

/// [`fuse`] in bounded memory: view `i`'s maps are loaded with `load(i)` when view `i` or a
/// view it is a neighbour of is fused, and at most `max_loaded` views' maps are held at once
/// (more only while one seed view and its neighbours need more), the least recently used
/// dropped first; each seed view's points are handed to `emit` as soon as the view is fused
/// (its stats empty). Besides the maps, fusion keeps one bit per pixel of every view.
///
/// The points, in emission order, are exactly [`fuse`]'s before its voxel downsampling, which
/// is the caller's here (`opts.voxel_size` is ignored; see [`crate::VoxelStream`]). Returns
/// the statistics (`output_points` = `fused_points`).
pub fn fuse_stream<E: From<FuseError>>(
    views: &[StreamView<'_>],
    opts: &FuseOptions,
    max_loaded: usize,
    mut load: impl FnMut(usize) -> Result<LoadedMaps, E>,
    mut emit: impl FnMut(&FusedCloud) -> Result<(), E>,
) -> Result<FuseStats, E> {
    opts.validate()?;
    let n = views.len();
    for (i, v) in views.iter().enumerate() {
        check_meta(i, v.name, v.camera, v.cam_from_world, v.neighbours, n)?;
    }
    let used: Vec<Vec<AtomicU64>> = views.iter().map(|v| used_mask(v.camera)).collect();
    let any_colors = views.iter().any(|v| v.has_colors);
    let mut loaded: Vec<Option<LoadedMaps>> = (0..n).map(|_| None).collect();
    let mut last_use = vec![0usize; n];
    let mut stats = FuseStats::default();
    for i in 0..n {
        let nbrs = neighbours_of(i, views[i].neighbours, n);
        let need: Vec<usize> = std::iter::once(i).chain(nbrs.iter().copied()).collect();
        for &j in &need {
            last_use[j] = i + 1;
            if loaded[j].is_some() {
                continue;
            }
            // make room: the least recently used view that this seed does not need
            while loaded.iter().filter(|m| m.is_some()).count() >= max_loaded.max(1) {
                let Some(old) = (0..n)
                    .filter(|&k| loaded[k].is_some() && !need.contains(&k))
                    .min_by_key(|&k| (last_use[k], k))
                else {
                    break;
                };
                loaded[old] = None;
            }
            let m = load(j)?;
            let v = &views[j];
            check_view(j, &v.with_maps(&m), n)?;
            loaded[j] = Some(m);
        }
        let prepared: Vec<Prepared<'_>> = (0..n)
            .map(|j| {
                let v = &views[j];
                match &loaded[j] {
                    Some(m) => prepare(&v.with_maps(m), &used[j], opts),
                    // never read: only the seed and its neighbours are
                    None => Prepared {
                        k: intrinsics(v.camera),
                        depth: &[],
                        confidence: None,
                        colors: None,
                        world_from_cam: Affine::from_rigid(&v.cam_from_world.inverse()),
                        min_conf: None,
                        used: &used[j],
                    },
                }
            })
            .collect();
        let mut part = FusedCloud::default();
        let vs = fuse_seed_view(&prepared, views, i, &nbrs, opts, any_colors, &mut part);
        drop(prepared);
        stats.fused_points += part.positions.len();
        stats.views.push(vs);
        emit(&part)?;
    }
    stats.output_points = stats.fused_points;
    tracing::info!(views = n, fused = stats.fused_points, "fusion done");
    Ok(stats)
}

/// Running means of one seed's observations.
struct Acc {
    pos: Vec3,
    conf: f64,
    rgb: [u32; 3],
    n_rgb: u32,
}

impl Acc {
    fn add(&mut self, p: &Vec3, conf: f32, rgb: Option<[u8; 3]>) {
        self.pos += p;
        self.conf += f64::from(conf);
        if let Some(c) = rgb {
            for (s, v) in self.rgb.iter_mut().zip(c) {
                *s += u32::from(v);
            }
            self.n_rgb += 1;
        }
    }
    fn color(&self) -> [u8; 3] {
        if self.n_rgb == 0 {
            return [128; 3];
        }
        let n = self.n_rgb;
        // rounded mean; the mean of u8 values fits in u8
        self.rgb.map(|s| ((s + n / 2) / n).min(255) as u8)
    }
}

/// A neighbour's measurement at a projected location.
struct Sample {
    /// Where the measurement is: the projected location itself (bilinear) or the centre of the
    /// nearest pixel.
    x: f64,
    y: f64,
    /// The neighbour's depth there.
    depth: f64,
    /// The nearest pixel (for colour, confidence and marking).
    nearest: usize,
}

/// Read view `v`'s depth at continuous coordinates `(qx, qy)` (inside the image): bilinear in
/// inverse depth where the four surrounding pixel centres are valid and agree to within the
/// relative tolerance `smooth` (so no interpolation across depth discontinuities), else the
/// nearest pixel's own measurement.
#[inline(always)]
fn sample(v: &Prepared<'_>, qx: f64, qy: f64, smooth: f64) -> Option<Sample> {
    let k = &v.k;
    let nc = (qx as usize).min(k.w - 1);
    let nr = (qy as usize).min(k.h - 1);
    let nearest = nr * k.w + nc;
    let u = qx - 0.5;
    let w = qy - 0.5;
    if u >= 0.0 && w >= 0.0 {
        let c0 = u as usize;
        let r0 = w as usize;
        if c0 + 1 < k.w && r0 + 1 < k.h {
            let i00 = r0 * k.w + c0;
            if let (Some(d00), Some(d01), Some(d10), Some(d11)) = (
                v.depth_at(i00),
                v.depth_at(i00 + 1),
                v.depth_at(i00 + k.w),
                v.depth_at(i00 + k.w + 1),
            ) && d00.max(d01).max(d10).max(d11)
                <= d00.min(d01).min(d10).min(d11) * (1.0 + smooth)
            {
                let ax = u - c0 as f64;
                let ay = w - r0 as f64;
                // 1 / Σ w_k / d_k with a single division: Π d / Σ w_k Π_{l≠k} d_l
                let (p0, p1) = (d00 * d01, d10 * d11);
                let den = (1.0 - ay) * ((1.0 - ax) * d01 + ax * d00) * p1
                    + ay * ((1.0 - ax) * d11 + ax * d10) * p0;
                return Some(Sample {
                    x: qx,
                    y: qy,
                    depth: p0 * p1 / den,
                    nearest,
                });
            }
        }
    }
    let depth = v.depth_at(nearest)?;
    Some(Sample {
        x: nc as f64 + 0.5,
        y: nr as f64 + 0.5,
        depth,
        nearest,
    })
}

/// Index of the stride-grid pixel nearest to `(qx, qy)` in a `w × h` image.
#[inline(always)]
fn grid_index(qx: f64, qy: f64, w: usize, h: usize, stride: usize) -> usize {
    let snap = |q: f64, size: usize| {
        let s = stride as f64;
        // round((q − 0.5) / s) without libm: truncation of a non-negative value is floor
        let mut g = (((q - 0.5) / s + 0.5).max(0.0) as usize) * stride;
        while g >= size && g >= stride {
            g -= stride;
        }
        g
    };
    snap(qy, h) * w + snap(qx, w)
}

/// Seeds are processed in bands of `BAND` stride rows, and within a band in tiles of `TILE`
/// columns (row-major inside a tile), so that the neighbours' pixels they read stay in cache.
const BAND: usize = 16;
const TILE: usize = 256;

fn fuse_band(
    prepared: &[Prepared<'_>],
    i: usize,
    pairs: &[Pair],
    rows: &[usize],
    opts: &FuseOptions,
    any_colors: bool,
) -> RowOut {
    let w = prepared[i].k.w;
    let tile = TILE.div_ceil(opts.pixel_stride) * opts.pixel_stride;
    let mut out = RowOut::default();
    let mut marks: Vec<(usize, usize)> = Vec::with_capacity(pairs.len());
    for c0 in (0..w).step_by(tile) {
        for &r in rows {
            fuse_span(
                prepared,
                i,
                pairs,
                r,
                c0..(c0 + tile).min(w),
                opts,
                any_colors,
                &mut out,
                &mut marks,
            );
        }
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn fuse_span(
    prepared: &[Prepared<'_>],
    i: usize,
    pairs: &[Pair],
    r: usize,
    cols: std::ops::Range<usize>,
    opts: &FuseOptions,
    any_colors: bool,
    out: &mut RowOut,
    marks: &mut Vec<(usize, usize)>,
) {
    let seed = &prepared[i];
    let k = seed.k;
    let stride = opts.pixel_stride;
    let min_views = opts.min_consistent_views;
    let max_err2 = opts.max_reproj_error_px * opts.max_reproj_error_px;
    let max_rel = opts.max_relative_depth_error;
    let v = r as f64 + 0.5;
    for c in cols.step_by(stride) {
        let idx = r * k.w + c;
        let Some(d) = seed.depth_at(idx) else {
            continue;
        };
        if seed.is_used(idx) {
            out.used_before += 1;
            continue;
        }
        out.tested += 1;
        let u = c as f64 + 0.5;
        let x_i = Vec3::new((u - k.cx) / k.fx * d, (v - k.cy) / k.fy * d, d);
        let p_i = Vec3::new(u, v, 1.0);
        let seed_conf = seed.conf_at(idx);
        let seed_rgb = seed.color_at(idx);
        let mut acc = Acc {
            pos: Vec3::zeros(),
            conf: 0.0,
            rgb: [0; 3],
            n_rgb: 0,
        };
        acc.add(&x_i, seed_conf, seed_rgb);
        let mut count = 1usize;
        marks.clear();
        for (kk, pair) in pairs.iter().enumerate() {
            if count + (pairs.len() - kk) < min_views {
                break; // cannot reach the threshold any more
            }
            let nb = &prepared[pair.j];
            let kj = &nb.k;
            // the seed in j: homogeneous pixel, third coordinate = depth in j
            let qh = (pair.h * p_i) * d + pair.e;
            if !(qh.z > 0.0) {
                continue;
            }
            let iz = 1.0 / qh.z;
            let qx = qh.x * iz;
            let qy = qh.y * iz;
            if !(qx >= 0.0 && qy >= 0.0 && qx < kj.w as f64 && qy < kj.h as f64) {
                continue;
            }
            let Some(s) = sample(nb, qx, qy, max_rel) else {
                continue;
            };
            if !((qh.z - s.depth).abs() <= max_rel * s.depth) {
                continue;
            }
            // j's point back in i
            let yh = (pair.g * Vec3::new(s.x, s.y, 1.0)) * s.depth + pair.f;
            if !(yh.z > 0.0) {
                continue;
            }
            let iy = 1.0 / yh.z;
            let (px, py) = (yh.x * iy, yh.y * iy);
            let du = px - u;
            let dv = py - v;
            if !(du * du + dv * dv <= max_err2) {
                continue;
            }
            let y = Vec3::new((px - k.cx) / k.fx * yh.z, (py - k.cy) / k.fy * yh.z, yh.z);
            count += 1;
            acc.add(&y, nb.conf_at(s.nearest), nb.color_at(s.nearest));
            marks.push((pair.j, grid_index(qx, qy, kj.w, kj.h, stride)));
        }
        if count < min_views {
            continue;
        }
        for &(j, m) in marks.iter() {
            prepared[j].mark_used(m);
        }
        let (p_cam, conf, rgb) = if opts.average_consistent {
            let inv = 1.0 / count as f64;
            (acc.pos * inv, (acc.conf * inv) as f32, acc.color())
        } else {
            (x_i, seed_conf, seed_rgb.unwrap_or([128; 3]))
        };
        let p = seed.world_from_cam.apply(&p_cam);
        out.positions.push([p.x as f32, p.y as f32, p.z as f32]);
        out.confidence.push(conf);
        if any_colors {
            out.colors.push(rgb);
        }
        out.support.push(count.min(usize::from(u16::MAX)) as u16);
    }
}

/// Every valid pixel of `view` (finite depth `> 0`) in world coordinates with its
/// `(col, row)`, in row-major order. The pixel centre is `(col + 0.5, row + 0.5)`.
/// A depth map whose size differs from the camera's is read at the overlapping pixels.
pub fn unproject_view(view: &FuseView<'_>) -> Vec<([f32; 3], (u32, u32))> {
    let cam = view.camera;
    let world_from_cam = Affine::from_rigid(&view.cam_from_world.inverse());
    (0..view.depth.height())
        .into_par_iter()
        .flat_map_iter(|r| {
            let row = view.depth.row(r);
            let v = r as f64 + 0.5;
            row.iter().enumerate().filter_map(move |(c, &d)| {
                if !(d.is_finite() && d > 0.0) {
                    return None;
                }
                let d = f64::from(d);
                let p_cam = Vec3::new(
                    (c as f64 + 0.5 - cam.cx) / cam.fx * d,
                    (v - cam.cy) / cam.fy * d,
                    d,
                );
                let p = world_from_cam.apply(&p_cam);
                let p = [p.x as f32, p.y as f32, p.z as f32];
                p.iter()
                    .all(|x| x.is_finite())
                    .then_some((p, (c as u32, r as u32)))
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prepared(w: usize, h: usize, depth: &[f32]) -> Prepared<'_> {
        Prepared {
            k: Intr {
                w,
                h,
                fx: 100.0,
                fy: 110.0,
                cx: w as f64 / 2.0,
                cy: h as f64 / 2.0,
            },
            depth,
            confidence: None,
            colors: None,
            world_from_cam: Affine::from_rigid(&Rigid3::identity()),
            min_conf: None,
            used: &[],
        }
    }

    #[test]
    fn bilinear_inverse_depth_is_exact_on_a_plane() {
        // plane n·X = 1 with n = (0.1, -0.05, 0.4): depth at pixel (x, y) is 1 / (n·K⁻¹(x, y, 1))
        let (w, h) = (40, 30);
        let n = Vec3::new(0.1, -0.05, 0.4);
        let inv_depth =
            |x: f64, y: f64| n.dot(&Vec3::new((x - 20.0) / 100.0, (y - 15.0) / 110.0, 1.0));
        let depth: Vec<f64> = (0..w * h)
            .map(|i| 1.0 / inv_depth((i % w) as f64 + 0.5, (i / w) as f64 + 0.5))
            .collect();
        let d32: Vec<f32> = depth.iter().map(|&d| d as f32).collect();
        let v = prepared(w, h, &d32);
        for (qx, qy) in [(3.3, 4.9), (10.5, 10.5), (20.01, 7.77), (38.9, 28.6)] {
            let s = sample(&v, qx, qy, 0.05).expect("valid");
            assert_eq!((s.x, s.y), (qx, qy), "interpolated at the point itself");
            let want = 1.0 / inv_depth(qx, qy);
            assert!(
                (s.depth - want).abs() < 1e-6 * want,
                "{} vs {want}",
                s.depth
            );
            assert_eq!(s.nearest, (qy as usize) * w + qx as usize);
        }
        // at the border (no four neighbours) and next to an invalid pixel: the nearest pixel
        let s = sample(&v, 0.2, 0.3, 0.05).expect("valid");
        assert_eq!((s.x, s.y, s.depth), (0.5, 0.5, f64::from(d32[0])));
        let mut holes = d32.clone();
        holes[5 * w + 6] = f32::NAN;
        let v = prepared(w, h, &holes);
        let s = sample(&v, 7.2, 5.2, 0.05).expect("valid");
        assert_eq!((s.x, s.y, s.depth), (7.5, 5.5, f64::from(holes[5 * w + 7])));
        assert!(
            sample(&v, 6.4, 5.8, 0.05).is_none(),
            "the nearest pixel is invalid"
        );
        // across a depth discontinuity: no interpolation
        let mut step = d32.clone();
        step[5 * w + 7] *= 1.5;
        let v = prepared(w, h, &step);
        let s = sample(&v, 6.9, 5.2, 0.05).expect("valid");
        assert_eq!((s.x, s.y, s.depth), (6.5, 5.5, f64::from(step[5 * w + 6])));
    }

    #[test]
    fn grid_index_snaps_to_the_nearest_seed() {
        assert_eq!(grid_index(0.0, 0.0, 10, 8, 1), 0);
        assert_eq!(grid_index(9.99, 7.99, 10, 8, 1), 7 * 10 + 9);
        assert_eq!(grid_index(3.2, 2.7, 10, 8, 1), 2 * 10 + 3);
        // stride 3: seeds at columns 0, 3, 6, 9 (centres 0.5, 3.5, 6.5, 9.5)
        assert_eq!(grid_index(1.9, 0.5, 10, 8, 3), 0);
        assert_eq!(grid_index(2.1, 0.5, 10, 8, 3), 3);
        assert_eq!(grid_index(9.9, 7.9, 10, 8, 3), 6 * 10 + 9);
        // stride 4 in a 10-wide image: seeds 0, 4, 8; 9.9 is nearest to 8 (12 is outside)
        assert_eq!(grid_index(9.9, 0.0, 10, 8, 4), 8);
    }
}
