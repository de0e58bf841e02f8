//! Plane-sweep homographies for fronto-parallel planes of the reference camera, and bilinear
//! warping.
//!
//! For the plane `z = d` in the reference camera, a reference pixel `x = (u, v, 1)` (continuous
//! COLMAP coordinates, pixel centres at +0.5) maps to the source pixel
//! `x_src ∝ K_s (R + t e₃ᵀ / d) K_r⁻¹ x = A x + b / d`, with `A = K_s R K_r⁻¹`, `b = K_s t` and
//! `(R, t) = src_from_ref`. Because the continuous coordinates already carry the 0.5 pixel
//! centre, no half-pixel shift appears anywhere except when turning a continuous source
//! coordinate into array indices for sampling (`index = coordinate − 0.5`).

use retrofit_core::nalgebra::{Matrix3, Vector3};
use retrofit_core::{Camera, Map2, Rigid3};

/// The homography that maps reference continuous pixel coordinates (homogeneous) to source
/// continuous pixel coordinates for the fronto-parallel plane at depth `depth` (along the
/// reference optical axis). `src_from_ref` maps reference-camera to source-camera coordinates
/// (`src_cam_from_world * ref_cam_from_world⁻¹`).
pub fn plane_sweep_homography(
    ref_cam: &Camera,
    src_cam: &Camera,
    src_from_ref: &Rigid3,
    depth: f64,
) -> Matrix3<f64> {
    let r = src_from_ref.rotation_matrix();
    let t = src_from_ref.translation;
    let k_r_inv = ref_cam.k().try_inverse().unwrap_or_else(Matrix3::identity);
    let n_over_d = Vector3::new(0.0, 0.0, 1.0 / depth);
    src_cam.k() * (r + t * n_over_d.transpose()) * k_r_inv
}

/// The fronto-parallel plane-sweep warp from one reference camera into one source camera, in
/// the form `x_src ∝ A x + ρ b` with `ρ = 1 / depth` (inverse depth), precomputed in `f32` for
/// row loops. `homography(d)` equals [`plane_sweep_homography`] at `d`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrontoParallelWarp {
    /// `A = K_s R K_r⁻¹`, row-major.
    pub a: [[f64; 3]; 3],
    /// `b = K_s t`.
    pub b: [f64; 3],
    /// Source image size (for validity).
    pub src_width: u32,
    pub src_height: u32,
}

impl FrontoParallelWarp {
    /// From the two calibrated cameras and their `cam_from_world` poses.
    pub fn new(
        ref_cam: &Camera,
        ref_cam_from_world: &Rigid3,
        src_cam: &Camera,
        src_cam_from_world: &Rigid3,
    ) -> Self {
        let src_from_ref = src_cam_from_world.compose(&ref_cam_from_world.inverse());
        Self::from_relative(ref_cam, src_cam, &src_from_ref)
    }

    /// From `src_from_ref`.
    pub fn from_relative(ref_cam: &Camera, src_cam: &Camera, src_from_ref: &Rigid3) -> Self {
        let k_r_inv = ref_cam.k().try_inverse().unwrap_or_else(Matrix3::identity);
        let a = src_cam.k() * src_from_ref.rotation_matrix() * k_r_inv;
        let b = src_cam.k() * src_from_ref.translation;
        Self {
            a: [
                [a[(0, 0)], a[(0, 1)], a[(0, 2)]],
                [a[(1, 0)], a[(1, 1)], a[(1, 2)]],
                [a[(2, 0)], a[(2, 1)], a[(2, 2)]],
            ],
            b: [b[0], b[1], b[2]],
            src_width: src_cam.width,
            src_height: src_cam.height,
        }
    }

    /// The full homography at depth `depth`.
    pub fn homography(&self, depth: f64) -> Matrix3<f64> {
        let rho = 1.0 / depth;
        let a = &self.a;
        let b = &self.b;
        Matrix3::new(
            a[0][0],
            a[0][1],
            a[0][2] + rho * b[0],
            a[1][0],
            a[1][1],
            a[1][2] + rho * b[1],
            a[2][0],
            a[2][1],
            a[2][2] + rho * b[2],
        )
    }

    /// Maps the reference continuous coordinate `(x, y)` at inverse depth `rho` to source
    /// continuous coordinates; `None` if the point lies behind the source camera.
    #[inline]
    pub fn map(&self, x: f64, y: f64, rho: f64) -> Option<(f64, f64)> {
        let a = &self.a;
        let h2 = a[2][0] * x + a[2][1] * y + a[2][2] + rho * self.b[2];
        if h2 <= 1e-12 {
            return None;
        }
        let h0 = a[0][0] * x + a[0][1] * y + a[0][2] + rho * self.b[0];
        let h1 = a[1][0] * x + a[1][1] * y + a[1][2] + rho * self.b[1];
        Some((h0 / h2, h1 / h2))
    }

    /// Warps the block of reference pixels with columns `c0 .. c0 + width` and rows
    /// `r0 .. r0 + height` (pixel indices; they may lie outside the reference image) at inverse
    /// depth `rho`: writes the bilinearly sampled source intensity into `values` and 1.0 / 0.0
    /// into `valid` (0 where the point is behind the source or outside its image; the value is
    /// then 0). Both slices are `height` rows of `width`, row-major with row stride `stride`.
    #[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
    pub fn warp_block(
        &self,
        src: &Map2<f32>,
        rho: f64,
        c0: isize,
        r0: isize,
        width: usize,
        height: usize,
        stride: usize,
        values: &mut [f32],
        valid: &mut [f32],
    ) {
        let a = &self.a;
        let sw = src.width();
        let sh = src.height();
        let (wf, hf) = (sw as f32, sh as f32);
        let data = src.as_slice();
        if sw == 0 || sh == 0 {
            for i in 0..height {
                values[i * stride..i * stride + width].fill(0.0);
                valid[i * stride..i * stride + width].fill(0.0);
            }
            return;
        }
        // per-column increments in f32 (continuous x = c + 0.5)
        let (s0, s1, s2) = (a[0][0] as f32, a[1][0] as f32, a[2][0] as f32);
        for i in 0..height {
            let y = (r0 + i as isize) as f64 + 0.5;
            let x0 = c0 as f64 + 0.5;
            let base0 = (a[0][0] * x0 + a[0][1] * y + a[0][2] + rho * self.b[0]) as f32;
            let base1 = (a[1][0] * x0 + a[1][1] * y + a[1][2] + rho * self.b[1]) as f32;
            let base2 = (a[2][0] * x0 + a[2][1] * y + a[2][2] + rho * self.b[2]) as f32;
            let vrow = &mut values[i * stride..i * stride + width];
            let mrow = &mut valid[i * stride..i * stride + width];
            // in chunks: first the projective map (branch-free, vectorisable), then the samples
            const CHUNK: usize = 64;
            let mut sx = [0.0f32; CHUNK];
            let mut sy = [0.0f32; CHUNK];
            let mut ok = [0.0f32; CHUNK];
            let (xmax, ymax) = ((sw - 1) as f32, (sh - 1) as f32);
            for j0 in (0..width).step_by(CHUNK) {
                let n = CHUNK.min(width - j0);
                for j in 0..n {
                    let jf = (j0 + j) as f32;
                    let h2 = base2 + jf * s2;
                    let inv = 1.0 / h2;
                    let u = (base0 + jf * s0) * inv;
                    let w = (base1 + jf * s1) * inv;
                    let inside = h2 > 0.0 && u >= 0.0 && w >= 0.0 && u <= wf && w <= hf;
                    ok[j] = if inside { 1.0 } else { 0.0 };
                    sx[j] = (u - 0.5).clamp(0.0, xmax);
                    sy[j] = (w - 0.5).clamp(0.0, ymax);
                }
                let (vr, mr) = (&mut vrow[j0..j0 + n], &mut mrow[j0..j0 + n]);
                for j in 0..n {
                    mr[j] = ok[j];
                    vr[j] = if ok[j] > 0.0 {
                        bilinear_in_range(data, sw, sh, sx[j], sy[j])
                    } else {
                        0.0
                    };
                }
            }
        }
    }

    /// Warps the inside part (`rows` × `cols`, patch coordinates) of the patch whose top-left
    /// pixel is `origin` (reference pixel indices) into `val` / `valid` (row stride `pw`), for
    /// the plane whose inverse depth at the reference continuous coordinate `(x, y)` is
    /// `rho + slope.0 · x + slope.1 · y` (a plane in the reference camera has an inverse depth
    /// affine in the pixel coordinates, so the homography is `A + b mᵀ` with
    /// `m = (slope.0, slope.1, rho)`). A zero slope is the fronto-parallel plane at `rho`, and
    /// takes the arithmetic without slope terms.
    ///
    /// The map is evaluated at absolute reference coordinates, so a pixel's sample does not
    /// depend on the patch (the refiner's tiles share warps this way; `warp_block` steps from
    /// the block's own first column, which the plane sweep needs, and rounds differently).
    /// Returns true when every warped pixel is valid (the corners map well inside the source
    /// and in front of it; the map is projective, so by convexity every pixel of the patch
    /// does).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn warp_patch(
        &self,
        src: &Map2<f32>,
        slope: (f64, f64),
        rho: f64,
        origin: (isize, isize),
        pw: usize,
        rows: (usize, usize),
        cols: (usize, usize),
        val: &mut [f32],
        valid: &mut [f32],
    ) -> bool {
        // zero slope: the fronto-parallel arithmetic, without slope terms
        let slope = (slope != (0.0, 0.0)).then_some(slope);
        let (sw, sh) = (src.width(), src.height());
        let (i0, i1) = rows;
        let (j0, j1) = cols;
        if i0 >= i1 || j0 >= j1 {
            return true;
        }
        if sw < 2 || sh < 2 {
            for i in i0..i1 {
                val[i * pw + j0..i * pw + j1].fill(0.0);
                valid[i * pw + j0..i * pw + j1].fill(0.0);
            }
            return false;
        }
        let data = src.as_slice();
        let a = &self.a;
        let (wf, hf) = (sw as f32, sh as f32);
        let (xmax, ymax) = ((sw - 1) as f32, (sh - 1) as f32);
        // per row: the map at absolute column 0 (continuous x = 0.5), in f64, then f32 steps
        // (a slanted plane adds `slope.0 · b` to the column step and its row's inverse depth at
        // x = 0.5 to the base)
        let (s0, s1, s2) = match slope {
            None => (a[0][0] as f32, a[1][0] as f32, a[2][0] as f32),
            Some((gx, _)) => (
                (a[0][0] + gx * self.b[0]) as f32,
                (a[1][0] + gx * self.b[1]) as f32,
                (a[2][0] + gx * self.b[2]) as f32,
            ),
        };
        let row_base = |r: isize| {
            let y = r as f64 + 0.5;
            let rho = match slope {
                None => rho,
                Some((gx, gy)) => rho + gx * 0.5 + gy * y,
            };
            let b = |k: usize| (a[k][0] * 0.5 + a[k][1] * y + a[k][2] + rho * self.b[k]) as f32;
            (b(0), b(1), b(2))
        };
        let at = |base: (f32, f32, f32), c: f32| map_at(base, (s0, s1, s2), c);
        // corner test with a one-pixel margin (f32 rounding cannot cross it)
        let (cl, cr) = (
            (origin.0 + j0 as isize) as f32,
            (origin.0 + j1 as isize - 1) as f32,
        );
        let mut all = true;
        for r in [origin.1 + i0 as isize, origin.1 + i1 as isize - 1] {
            let base = row_base(r);
            for c in [cl, cr] {
                let (h2, u, w) = at(base, c);
                all &= h2 > 1e-6 && u >= 1.0 && w >= 1.0 && u <= wf - 1.0 && w <= hf - 1.0;
            }
        }
        // the inside rows' chunk buffers, once per patch (the rows are short)
        let mut chunk = Chunk::default();
        for i in i0..i1 {
            let base = row_base(origin.1 + i as isize);
            let vrow = &mut val[i * pw + j0..i * pw + j1];
            let mrow = &mut valid[i * pw + j0..i * pw + j1];
            let cstart = (origin.0 + j0 as isize) as f32;
            if all {
                // every sample maps at least a pixel inside the source (corner test): the clamps of
                // the general path below are no-ops, so this gives the same bits
                inside_row(data, sw, base, (s0, s1, s2), cstart, vrow, &mut chunk);
                mrow.fill(1.0);
                continue;
            }
            for (j, (v, m)) in vrow.iter_mut().zip(mrow.iter_mut()).enumerate() {
                let (h2, u, w) = at(base, cstart + j as f32);
                let inside = h2 > 0.0 && u >= 0.0 && w >= 0.0 && u <= wf && w <= hf;
                if inside {
                    let sx = (u - 0.5).clamp(0.0, xmax);
                    let sy = (w - 0.5).clamp(0.0, ymax);
                    *v = bilinear_in_range(data, sw, sh, sx, sy);
                    *m = 1.0;
                } else {
                    *v = 0.0;
                    *m = 0.0;
                }
            }
        }
        all
    }
}

/// `warp_patch`'s map of the reference column `c` of a row whose homogeneous source
/// coordinates are `base + c · step`: the homogeneous depth and the continuous source
/// coordinates.
#[inline]
fn map_at(base: (f32, f32, f32), step: (f32, f32, f32), c: f32) -> (f32, f32, f32) {
    let h2 = base.2 + c * step.2;
    let inv = 1.0 / h2;
    (h2, (base.0 + c * step.0) * inv, (base.1 + c * step.1) * inv)
}

/// Samples of [`inside_row`] per chunk.
const CHUNK: usize = 32;

/// [`inside_row`]'s per-chunk map: the taps' top-left corners and the bilinear weights.
#[derive(Default)]
struct Chunk {
    xs: [i32; CHUNK],
    ys: [i32; CHUNK],
    fxs: [f32; CHUNK],
    fys: [f32; CHUNK],
}

/// One row of samples that all lie at least a pixel inside the source (`warp_patch`'s corner
/// test): sample `j` is the bilinear value at the map of the reference column `cstart + j`,
/// whose homogeneous source coordinates are `base + c · step`. In chunks: first the projective
/// map and the bilinear weights of the chunk (branch-free, so they vectorise), then its taps;
/// the same operations in the same order as one loop over both, so the same bits.
#[inline]
fn inside_row(
    data: &[f32],
    sw: usize,
    base: (f32, f32, f32),
    step: (f32, f32, f32),
    cstart: f32,
    out: &mut [f32],
    ch: &mut Chunk,
) {
    for (k, out) in out.chunks_mut(CHUNK).enumerate() {
        let j0 = k * CHUNK;
        let n = out.len();
        for j in 0..n {
            // (j0 + j) < 2^31: through i32, which converts to f32 in vector registers, to the
            // same value as from usize
            let (_, u, w) = map_at(base, step, cstart + ((j0 + j) as i32) as f32);
            let (sx, sy) = (u - 0.5, w - 0.5);
            // sx, sy ≥ 0.5 here, so truncation is the floor
            let (x0, y0) = (sx as i32, sy as i32);
            ch.xs[j] = x0;
            ch.ys[j] = y0;
            ch.fxs[j] = sx - x0 as f32;
            ch.fys[j] = sy - y0 as f32;
        }
        for (j, v) in out.iter_mut().enumerate() {
            let r0 = ch.ys[j] as usize * sw + ch.xs[j] as usize;
            let r1 = r0 + sw;
            let (fx, fy) = (ch.fxs[j], ch.fys[j]);
            let top = data[r0] + fx * (data[r0 + 1] - data[r0]);
            let bot = data[r1] + fx * (data[r1 + 1] - data[r1]);
            *v = top + fy * (bot - top);
        }
    }
}

/// Bilinear interpolation at array coordinates already clamped to `[0, w − 1] × [0, h − 1]`
/// (NaN coordinates, from a degenerate map, read pixel (0, 0)).
#[inline]
fn bilinear_in_range(data: &[f32], w: usize, h: usize, sx: f32, sy: f32) -> f32 {
    let x0 = (sx as usize).min(w.saturating_sub(2));
    let y0 = (sy as usize).min(h.saturating_sub(2));
    let fx = (sx - x0 as f32).clamp(0.0, 1.0);
    let fy = (sy - y0 as f32).clamp(0.0, 1.0);
    let x1 = (x0 + 1).min(w - 1);
    let r0 = y0 * w;
    let r1 = (y0 + 1).min(h - 1) * w;
    let top = data[r0 + x0] + fx * (data[r0 + x1] - data[r0 + x0]);
    let bot = data[r1 + x0] + fx * (data[r1 + x1] - data[r1 + x0]);
    top + fy * (bot - top)
}

/// Bilinear interpolation at array coordinates `(sx, sy)` (pixel index space, i.e. continuous
/// coordinate − 0.5), clamping the taps to the image.
#[inline]
fn bilinear_clamped(data: &[f32], w: usize, h: usize, sx: f32, sy: f32) -> f32 {
    let sx = sx.clamp(0.0, (w - 1) as f32);
    let sy = sy.clamp(0.0, (h - 1) as f32);
    let x0 = (sx as usize).min(w.saturating_sub(2));
    let y0 = (sy as usize).min(h.saturating_sub(2));
    let fx = sx - x0 as f32;
    let fy = sy - y0 as f32;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let r0 = y0 * w;
    let r1 = y1 * w;
    let top = data[r0 + x0] + fx * (data[r0 + x1] - data[r0 + x0]);
    let bot = data[r1 + x0] + fx * (data[r1 + x1] - data[r1 + x0]);
    top + fy * (bot - top)
}

/// Bilinear sample of `img` at continuous coordinates `(x, y)` (pixel centres at +0.5).
/// `None` outside the image (`x ∉ [0, width]` or `y ∉ [0, height]`); within half a pixel of the
/// border the edge pixels are replicated.
pub fn sample_bilinear(img: &Map2<f32>, x: f64, y: f64) -> Option<f32> {
    let (w, h) = (img.width(), img.height());
    if w == 0 || h == 0 || !(x >= 0.0 && y >= 0.0 && x <= w as f64 && y <= h as f64) {
        return None;
    }
    Some(bilinear_clamped(
        img.as_slice(),
        w,
        h,
        (x - 0.5) as f32,
        (y - 0.5) as f32,
    ))
}

/// Warps `src` into a `width × height` reference grid with `homography` (reference continuous
/// coordinates → source continuous coordinates, e.g. from [`plane_sweep_homography`]). Pixels
/// that map outside the source image, or behind it, are NaN.
pub fn warp_bilinear(
    src: &Map2<f32>,
    homography: &Matrix3<f64>,
    width: usize,
    height: usize,
) -> Map2<f32> {
    Map2::from_fn(width, height, |c, r| {
        let p = homography * Vector3::new(c as f64 + 0.5, r as f64 + 0.5, 1.0);
        if p.z <= 1e-12 {
            return f32::NAN;
        }
        sample_bilinear(src, p.x / p.z, p.y / p.z).unwrap_or(f32::NAN)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use retrofit_core::Vec3;
    use retrofit_core::nalgebra::UnitQuaternion;

    fn setup() -> (Camera, Camera, Rigid3, Rigid3) {
        let rc = Camera::pinhole(1, 320, 240, 300.0, 310.0, 161.0, 119.0);
        let sc = Camera::pinhole(2, 300, 200, 280.0, 280.0, 150.0, 100.0);
        let ref_pose = Rigid3::new(
            UnitQuaternion::from_scaled_axis(Vec3::new(0.02, -0.05, 0.01)),
            Vec3::new(0.1, 0.0, 0.2),
        );
        let src_pose = Rigid3::new(
            UnitQuaternion::from_scaled_axis(Vec3::new(-0.03, 0.08, 0.0)),
            Vec3::new(-0.4, 0.05, 0.1),
        );
        (rc, sc, ref_pose, src_pose)
    }

    /// A smooth textured source image of `setup()`'s source camera size.
    fn source() -> Map2<f32> {
        Map2::from_fn(300, 200, |c, r| {
            ((c as f32 * 0.13).sin() + (r as f32 * 0.07).cos()) * 0.5
        })
    }

    /// `warp_patch` over a whole `pw × ph` patch at `origin`: (all valid, samples, validity).
    fn whole_patch(
        warp: &FrontoParallelWarp,
        src: &Map2<f32>,
        slope: (f64, f64),
        rho: f64,
        origin: (isize, isize),
        (pw, ph): (usize, usize),
    ) -> (bool, Vec<f32>, Vec<f32>) {
        let mut val = vec![0.0f32; pw * ph];
        let mut valid = vec![0.0f32; pw * ph];
        let all = warp.warp_patch(
            src,
            slope,
            rho,
            origin,
            pw,
            (0, ph),
            (0, pw),
            &mut val,
            &mut valid,
        );
        (all, val, valid)
    }

    #[test]
    fn homography_agrees_with_point_projection() {
        let (rc, sc, rp, sp) = setup();
        let src_from_ref = sp.compose(&rp.inverse());
        let warp = FrontoParallelWarp::new(&rc, &rp, &sc, &sp);
        for &d in &[1.5, 3.0, 7.0] {
            let h = plane_sweep_homography(&rc, &sc, &src_from_ref, d);
            let h2 = warp.homography(d);
            assert!((h - h2).abs().max() < 1e-9);
            for &(c, r) in &[(0usize, 0usize), (100, 50), (319, 239), (200, 10)] {
                let xy = Camera::pixel_center(c, r);
                let p_ref = rc.unproject(&xy, d);
                let p_world = rp.inverse().transform_point(&p_ref);
                let uv = sc.project(&sp.transform_point(&p_world)).expect("in front");
                let q = h * Vector3::new(xy.x, xy.y, 1.0);
                assert!((q.x / q.z - uv.x).abs() < 1e-9 && (q.y / q.z - uv.y).abs() < 1e-9);
                let (mx, my) = warp.map(xy.x, xy.y, 1.0 / d).expect("in front");
                assert!((mx - uv.x).abs() < 1e-9 && (my - uv.y).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn bilinear_reproduces_linear_functions_and_pixel_centres() {
        let img = Map2::from_fn(10, 8, |c, r| 2.0 * c as f32 + 3.0 * r as f32);
        // centre of pixel (4, 5) is (4.5, 5.5)
        assert_eq!(sample_bilinear(&img, 4.5, 5.5), Some(8.0 + 15.0));
        let v = sample_bilinear(&img, 4.75, 5.5).expect("inside");
        assert!((v - 23.5).abs() < 1e-5);
        assert_eq!(sample_bilinear(&img, -0.1, 3.0), None);
        assert_eq!(sample_bilinear(&img, 3.0, 8.1), None);
        // edge replication within half a pixel
        assert_eq!(sample_bilinear(&img, 0.1, 0.5), Some(0.0));
    }

    #[test]
    fn warp_block_matches_warp_bilinear() {
        let (rc, sc, rp, sp) = setup();
        let src = source();
        let warp = FrontoParallelWarp::new(&rc, &rp, &sc, &sp);
        let d = 4.0;
        let full = warp_bilinear(&src, &warp.homography(d), 320, 240);
        let (c0, r0, w, h) = (-3isize, 100isize, 330usize, 20usize);
        let mut vals = vec![0.0f32; w * h];
        let mut valid = vec![0.0f32; w * h];
        warp.warp_block(&src, 1.0 / d, c0, r0, w, h, w, &mut vals, &mut valid);
        let mut n_valid = 0;
        for i in 0..h {
            for j in 0..w {
                let c = c0 + j as isize;
                let r = r0 + i as isize;
                let (v, m) = (vals[i * w + j], valid[i * w + j]);
                if c >= 0 && (c as usize) < 320 && r >= 0 {
                    let want = *full.get(c as usize, r as usize);
                    if want.is_nan() {
                        // right at the border f32 vs f64 may disagree; otherwise invalid
                        assert!(m == 0.0 || v.abs() < 2.0);
                    } else if m == 1.0 {
                        n_valid += 1;
                        assert!((v - want).abs() < 2e-3, "({c},{r}) {v} vs {want}");
                    }
                }
            }
        }
        assert!(n_valid > 3000, "{n_valid}");
    }

    #[test]
    fn warp_patch_samples_do_not_depend_on_the_patch() {
        // a wide patch (several of the inside path's chunks) against one-pixel patches of each
        // of its pixels, bit for bit; fronto-parallel and slanted, inside and across the border
        let (rc, sc, rp, sp) = setup();
        let src = source();
        let warp = FrontoParallelWarp::new(&rc, &rp, &sc, &sp);
        let (pw, ph) = (150usize, 3usize);
        for (slope, rho, origin, want_all) in [
            ((0.0, 0.0), 0.25, (60isize, 100isize), true),
            ((4e-4, -2.5e-4), 0.2, (60, 100), true),
            ((0.0, 0.0), 0.25, (200, 100), false),
        ] {
            let (all, val, valid) = whole_patch(&warp, &src, slope, rho, origin, (pw, ph));
            assert_eq!(all, want_all);
            let mut both = 0;
            for i in 0..ph {
                for j in 0..pw {
                    let (mut v, mut m) = ([0.0f32], [0.0f32]);
                    let o = (origin.0 + j as isize, origin.1 + i as isize);
                    warp.warp_patch(&src, slope, rho, o, 1, (0, 1), (0, 1), &mut v, &mut m);
                    assert_eq!(m[0], valid[i * pw + j], "({i}, {j})");
                    assert_eq!(v[0].to_bits(), val[i * pw + j].to_bits(), "({i}, {j})");
                    both += usize::from(m[0] == 1.0);
                }
            }
            assert!(both > pw, "{both}");
        }
    }

    #[test]
    fn warp_patch_is_the_plane_homography_with_and_without_slope() {
        let (rc, sc, rp, sp) = setup();
        let src = source();
        let warp = FrontoParallelWarp::new(&rc, &rp, &sc, &sp);
        let (pw, ph) = (24usize, 18usize);
        let origin = (140isize, 100isize);
        let patch =
            |slope: (f64, f64), rho: f64| whole_patch(&warp, &src, slope, rho, origin, (pw, ph));
        // the largest difference from the full-image warp by the plane's homography A + b mᵀ
        let worst_against_homography = |(gx, gy, rho): (f64, f64, f64)| {
            let (all, v, m) = patch((gx, gy), rho);
            assert!(all);
            let h = Matrix3::from_fn(|i, j| warp.a[i][j] + warp.b[i] * [gx, gy, rho][j]);
            let full = warp_bilinear(&src, &h, 320, 240);
            let mut worst = 0.0f32;
            for i in 0..ph {
                for j in 0..pw {
                    let (c, r) = (origin.0 as usize + j, origin.1 as usize + i);
                    assert_eq!(m[i * pw + j], 1.0);
                    worst = worst.max((v[i * pw + j] - *full.get(c, r)).abs());
                }
            }
            (worst, v)
        };
        // fronto-parallel (zero slope) and slanted
        let (worst_fronto, _) = worst_against_homography((0.0, 0.0, 0.25));
        assert!(worst_fronto < 2e-3, "{worst_fronto}");
        let (gx, gy, rho) = (4e-4, -2.5e-4, 0.2);
        let (worst, v) = worst_against_homography((gx, gy, rho));
        assert!(worst < 2e-3, "{worst}");
        // and the slanted patch differs from the fronto-parallel one at the patch centre's
        // inverse depth
        let centre = rho + gx * (origin.0 as f64 + 12.5) + gy * (origin.1 as f64 + 9.5);
        let (_, vf, _) = patch((0.0, 0.0), centre);
        let diff = v
            .iter()
            .zip(&vf)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        assert!(diff > 10.0 * worst.max(2e-3), "{diff}");
    }
}
