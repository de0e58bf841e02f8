//! The consistency check and the ordered, deterministic merge.

// `!(a <= b)` is deliberate: it is also true when a value is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::{FuseError, FuseOptions, FuseView, FusedCloud, ViewFuseStats, voxel};
use rayon::prelude::*;
use retrofit_core::nalgebra::Matrix3;
use retrofit_core::{Rigid3, Vec3};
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

/// A view prepared for fusion.
struct Prepared<'v, 'a> {
    view: &'v FuseView<'a>,
    k: Intr,
    world_from_cam: Affine,
    min_conf: Option<f32>,
    /// One bit per pixel: used by an earlier view's point.
    used: Vec<AtomicU64>,
}

impl Prepared<'_, '_> {
    /// Whether pixel `idx` has a valid depth (finite, > 0) and enough confidence.
    #[inline(always)]
    fn depth_at(&self, idx: usize) -> Option<f64> {
        let d = self.view.depth.as_slice()[idx];
        if !(d.is_finite() && d > 0.0) {
            return None;
        }
        if let (Some(min), Some(conf)) = (self.min_conf, self.view.confidence)
            && !(conf.as_slice()[idx] >= min)
        {
            return None;
        }
        Some(f64::from(d))
    }
    #[inline(always)]
    fn conf_at(&self, idx: usize) -> f32 {
        self.view.confidence.map_or(1.0, |c| c.as_slice()[idx])
    }
    #[inline(always)]
    fn color_at(&self, idx: usize) -> Option<[u8; 3]> {
        self.view.colors.map(|c| c.as_slice()[idx])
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

/// Seed view `i` against neighbour `j`.
struct Pair {
    j: usize,
    j_from_i: Affine,
    i_from_j: Affine,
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
    let name = || v.name.to_string();
    v.camera.validate().map_err(|source| FuseError::Camera {
        view: idx,
        name: name(),
        source,
    })?;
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
    let q = v.cam_from_world.rotation.quaternion();
    let finite = [q.w, q.i, q.j, q.k]
        .iter()
        .chain(v.cam_from_world.translation.iter())
        .all(|x| x.is_finite());
    if !finite {
        return Err(FuseError::NonFinitePose {
            view: idx,
            name: name(),
        });
    }
    if let Some(&bad) = v.neighbours.iter().find(|&&j| j >= n) {
        return Err(FuseError::NeighbourOutOfRange {
            view: idx,
            name: name(),
            neighbour: bad,
            num_views: n,
        });
    }
    Ok(())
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
    let prepared: Vec<Prepared<'_, '_>> = views
        .iter()
        .map(|v| {
            let c = v.camera;
            let k = Intr {
                w: c.width as usize,
                h: c.height as usize,
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
            };
            Prepared {
                view: v,
                k,
                world_from_cam: Affine::from_rigid(&v.cam_from_world.inverse()),
                min_conf: opts.min_confidence,
                used: (0..(k.w * k.h).div_ceil(64))
                    .map(|_| AtomicU64::new(0))
                    .collect(),
            }
        })
        .collect();
    let any_colors = views.iter().any(|v| v.colors.is_some());

    let mut cloud = FusedCloud::default();
    for i in 0..n {
        let seed = &prepared[i];
        let view = &views[i];
        // Neighbour list: explicit or all, without the view itself and without repeats.
        let mut nbrs: Vec<usize> = Vec::new();
        let candidates: Box<dyn Iterator<Item = usize>> = if view.neighbours.is_empty() {
            Box::new(0..n)
        } else {
            Box::new(view.neighbours.iter().copied())
        };
        for j in candidates {
            if j != i && !nbrs.contains(&j) {
                nbrs.push(j);
            }
        }
        let pairs: Vec<Pair> = nbrs
            .iter()
            .map(|&j| {
                let j_from_i = views[j]
                    .cam_from_world
                    .compose(&view.cam_from_world.inverse());
                Pair {
                    j,
                    j_from_i: Affine::from_rigid(&j_from_i),
                    i_from_j: Affine::from_rigid(&j_from_i.inverse()),
                }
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
            .par_iter()
            .map(|&r| fuse_row(&prepared, i, &pairs, r, opts, any_colors))
            .collect();

        let mut vs = ViewFuseStats {
            name: view.name.to_string(),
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
    /// The neighbour's 3D point in its own camera frame.
    p: Vec3,
    /// The neighbour's depth at the location.
    depth: f64,
    /// The nearest pixel (for colour, confidence and marking).
    nearest: usize,
}

/// Read view `v`'s depth at continuous coordinates `(qx, qy)` (inside the image): bilinear in
/// inverse depth where the four surrounding pixel centres are valid and agree to within the
/// relative tolerance `smooth` (so no interpolation across depth discontinuities), else the
/// nearest pixel's own measurement.
#[inline(always)]
fn sample(v: &Prepared<'_, '_>, qx: f64, qy: f64, smooth: f64) -> Option<Sample> {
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
                let inv =
                    (1.0 - ay) * ((1.0 - ax) / d00 + ax / d01) + ay * ((1.0 - ax) / d10 + ax / d11);
                let depth = 1.0 / inv;
                let p = Vec3::new(
                    (qx - k.cx) / k.fx * depth,
                    (qy - k.cy) / k.fy * depth,
                    depth,
                );
                return Some(Sample { p, depth, nearest });
            }
        }
    }
    let depth = v.depth_at(nearest)?;
    let p = Vec3::new(
        (nc as f64 + 0.5 - k.cx) / k.fx * depth,
        (nr as f64 + 0.5 - k.cy) / k.fy * depth,
        depth,
    );
    Some(Sample { p, depth, nearest })
}

/// Index of the stride-grid pixel nearest to `(qx, qy)` in a `w × h` image.
#[inline(always)]
fn grid_index(qx: f64, qy: f64, w: usize, h: usize, stride: usize) -> usize {
    let snap = |q: f64, size: usize| {
        let s = stride as f64;
        let mut g = ((q - 0.5) / s).round().max(0.0) as usize * stride;
        while g >= size && g >= stride {
            g -= stride;
        }
        g
    };
    snap(qy, h) * w + snap(qx, w)
}

fn fuse_row(
    prepared: &[Prepared<'_, '_>],
    i: usize,
    pairs: &[Pair],
    r: usize,
    opts: &FuseOptions,
    any_colors: bool,
) -> RowOut {
    let seed = &prepared[i];
    let k = seed.k;
    let stride = opts.pixel_stride;
    let min_views = opts.min_consistent_views;
    let max_err2 = opts.max_reproj_error_px * opts.max_reproj_error_px;
    let max_rel = opts.max_relative_depth_error;
    let mut out = RowOut::default();
    let mut marks: Vec<(usize, usize)> = Vec::with_capacity(pairs.len());
    let v = r as f64 + 0.5;
    for c in (0..k.w).step_by(stride) {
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
            let x_j = pair.j_from_i.apply(&x_i);
            if !(x_j.z > 0.0) {
                continue;
            }
            let qx = kj.fx * x_j.x / x_j.z + kj.cx;
            let qy = kj.fy * x_j.y / x_j.z + kj.cy;
            if !(qx >= 0.0 && qy >= 0.0 && qx < kj.w as f64 && qy < kj.h as f64) {
                continue;
            }
            let Some(s) = sample(nb, qx, qy, max_rel) else {
                continue;
            };
            if !((x_j.z - s.depth).abs() <= max_rel * s.depth) {
                continue;
            }
            let y = pair.i_from_j.apply(&s.p);
            if !(y.z > 0.0) {
                continue;
            }
            let du = k.fx * y.x / y.z + k.cx - u;
            let dv = k.fy * y.y / y.z + k.cy - v;
            if !(du * du + dv * dv <= max_err2) {
                continue;
            }
            count += 1;
            acc.add(&y, nb.conf_at(s.nearest), nb.color_at(s.nearest));
            marks.push((pair.j, grid_index(qx, qy, kj.w, kj.h, stride)));
        }
        if count < min_views {
            continue;
        }
        for &(j, m) in &marks {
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
    out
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
