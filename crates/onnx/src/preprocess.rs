//! VGGT-style preprocessing ("crop" mode) and the exact mapping between input and model pixels.
//!
//! VGGT resizes an image to width 518 with the height rounded to a multiple of 14
//! (`round(h · 518 / w / 14) · 14`), bicubically, and centre-crops the height to 518 only when it
//! is larger. A 3:2 image becomes 518×350.
//!
//! Coordinates: continuous pixel coordinates with the top-left pixel's centre at (0.5, 0.5)
//! (COLMAP) in both images. Resizing scales them exactly (`x_r = x · sx`), cropping shifts them
//! (`y_m = y_r − crop_top`).

use crate::OnnxError;
use fast_image_resize::{self as fr, images::Image, images::ImageRef};
use retrofit_core::{Camera, Map2};

/// How an input image of `input_w × input_h` becomes a `model_w × model_h` model input: resize
/// to `resized_w × resized_h`, then crop `crop_left`, `crop_top` pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResizePlan {
    pub input_w: usize,
    pub input_h: usize,
    pub resized_w: usize,
    pub resized_h: usize,
    pub crop_left: usize,
    pub crop_top: usize,
    pub model_w: usize,
    pub model_h: usize,
}

/// Python's `round` (ties to even), as VGGT's preprocessing uses.
fn py_round(x: f64) -> f64 {
    x.round_ties_even()
}

impl ResizePlan {
    /// VGGT's crop-mode plan for a dynamic-size model: width `target_width`, height rounded to
    /// a multiple of `patch`, centre-cropped to `target_width` only when taller.
    pub fn vggt_crop(
        input_w: usize,
        input_h: usize,
        target_width: usize,
        patch: usize,
    ) -> Result<Self, OnnxError> {
        let rh = rounded_height(input_w, input_h, target_width, patch)?.max(patch);
        Ok(Self::centre_cropped(
            (input_w, input_h),
            target_width,
            rh,
            rh.min(target_width),
        ))
    }

    /// The plan for a model with a fixed `model_h × model_w` input: resize to width `model_w`
    /// with VGGT's height rounding, centre-crop when taller; when the rounded height is
    /// smaller than `model_h` the image is stretched to `model_h` (a warning is logged when the
    /// stretch exceeds 2 %). The intrinsics mapping stays exact either way.
    pub fn for_fixed_model(
        input_w: usize,
        input_h: usize,
        model_h: usize,
        model_w: usize,
        patch: usize,
    ) -> Result<Self, OnnxError> {
        let mut rh = rounded_height(input_w, input_h, model_w, patch)?;
        if model_h == 0 {
            return Err(OnnxError::Input("model height is 0".into()));
        }
        if rh < model_h {
            let natural = input_h as f64 * model_w as f64 / input_w as f64;
            let stretch = model_h as f64 / natural;
            if stretch > 1.02 {
                tracing::warn!(
                    "a {input_w}x{input_h} image is stretched vertically by {:.1} % to fit the model's fixed {model_w}x{model_h} input",
                    (stretch - 1.0) * 100.0
                );
            }
            rh = model_h;
        }
        Ok(Self::centre_cropped(
            (input_w, input_h),
            model_w,
            rh,
            model_h,
        ))
    }

    /// Resized to `width × resized_h`, then the centre `model_h` rows kept (`model_h ≤
    /// resized_h`).
    fn centre_cropped(
        (input_w, input_h): (usize, usize),
        width: usize,
        resized_h: usize,
        model_h: usize,
    ) -> Self {
        Self {
            input_w,
            input_h,
            resized_w: width,
            resized_h,
            crop_left: 0,
            crop_top: (resized_h - model_h) / 2,
            model_w: width,
            model_h,
        }
    }

    /// Horizontal and vertical resize factors (resized / input).
    pub fn scale(&self) -> (f64, f64) {
        (
            self.resized_w as f64 / self.input_w as f64,
            self.resized_h as f64 / self.input_h as f64,
        )
    }

    /// Continuous input coordinates → continuous model coordinates.
    pub fn input_to_model(&self, x: f64, y: f64) -> (f64, f64) {
        let (sx, sy) = self.scale();
        (
            x * sx - self.crop_left as f64,
            y * sy - self.crop_top as f64,
        )
    }

    /// Continuous model coordinates → continuous input coordinates.
    pub fn model_to_input(&self, x: f64, y: f64) -> (f64, f64) {
        let (sx, sy) = self.scale();
        (
            (x + self.crop_left as f64) / sx,
            (y + self.crop_top as f64) / sy,
        )
    }

    /// A camera at model resolution (pixel coordinates of the model input) expressed for the
    /// input image: undoes the crop and the resize. Rays are unchanged.
    pub fn camera_to_input(&self, model_cam: &Camera) -> Camera {
        let (sx, sy) = self.scale();
        let mut c = model_cam.clone();
        c.width = self.input_w as u32;
        c.height = self.input_h as u32;
        c.fx = model_cam.fx / sx;
        c.fy = model_cam.fy / sy;
        c.cx = (model_cam.cx + self.crop_left as f64) / sx;
        c.cy = (model_cam.cy + self.crop_top as f64) / sy;
        c
    }

    /// For each input column, the model column whose pixel contains its centre (None if
    /// outside); likewise for rows. Used to resample model-resolution maps to the input size.
    pub fn input_to_model_lookup(&self) -> (Vec<Option<usize>>, Vec<Option<usize>>) {
        let (sx, sy) = self.scale();
        let cols = (0..self.input_w)
            .map(|c| {
                let x = (c as f64 + 0.5) * sx - self.crop_left as f64;
                (x >= 0.0 && x < self.model_w as f64).then(|| (x as usize).min(self.model_w - 1))
            })
            .collect();
        let rows = (0..self.input_h)
            .map(|r| {
                let y = (r as f64 + 0.5) * sy - self.crop_top as f64;
                (y >= 0.0 && y < self.model_h as f64).then(|| (y as usize).min(self.model_h - 1))
            })
            .collect();
        (cols, rows)
    }

    /// Whether input and model pixels coincide (no resize, no crop).
    pub fn is_identity(&self) -> bool {
        self.input_w == self.model_w
            && self.input_h == self.model_h
            && self.resized_w == self.input_w
            && self.resized_h == self.input_h
    }
}

/// The height of an `input_w × input_h` image resized to width `target_w`, rounded (ties to
/// even) to a multiple of `patch`, as VGGT's preprocessing does; an error for an empty image
/// or a zero width or patch size.
fn rounded_height(
    input_w: usize,
    input_h: usize,
    target_w: usize,
    patch: usize,
) -> Result<usize, OnnxError> {
    if input_w == 0 || input_h == 0 {
        return Err(OnnxError::Input(format!(
            "image size {input_w}x{input_h} is empty"
        )));
    }
    if patch == 0 || target_w == 0 {
        return Err(OnnxError::Options(format!(
            "target width ({target_w}) and patch size ({patch}) must be positive"
        )));
    }
    Ok(
        py_round(input_h as f64 * (target_w as f64 / input_w as f64) / patch as f64) as usize
            * patch,
    )
}

/// VGGT's intrinsics from the field of view at model resolution `w × h`, in COLMAP's convention.
///
/// VGGT uses `fy = (h/2)/tan(fov_h/2)`, `fx = (w/2)/tan(fov_w/2)` and a principal point
/// `(w/2, h/2)` in coordinates where pixel *centres* are integers. COLMAP puts the centre of
/// pixel `u` at `u + 0.5`, so the same rays have `cx = w/2 + 0.5`, `cy = h/2 + 0.5`.
pub fn vggt_camera(fov_h: f64, fov_w: f64, w: usize, h: usize) -> Result<Camera, OnnxError> {
    let fy = (h as f64 / 2.0) / (fov_h / 2.0).tan();
    let fx = (w as f64 / 2.0) / (fov_w / 2.0).tan();
    let cam = Camera::pinhole(
        0,
        w as u32,
        h as u32,
        fx,
        fy,
        w as f64 / 2.0 + VGGT_PIXEL_CENTRE_SHIFT,
        h as f64 / 2.0 + VGGT_PIXEL_CENTRE_SHIFT,
    );
    cam.validate().map_err(|e| {
        OnnxError::Degenerate(format!(
            "predicted field of view (fov_h = {fov_h}, fov_w = {fov_w}) gives an invalid camera: {e}"
        ))
    })?;
    Ok(cam)
}

/// The shift from VGGT's integer-pixel-centre coordinates to COLMAP's (0.5, 0.5) convention.
pub const VGGT_PIXEL_CENTRE_SHIFT: f64 = 0.5;

/// Resizes views into a model input tensor. Keeps its buffers between calls (reuse one per
/// view slot: a fresh buffer costs page faults on every call).
#[derive(Default)]
pub struct Preprocessor {
    resizer: fr::Resizer,
    /// The resized image (`resized_w × resized_h`, interleaved RGB).
    resized: Vec<[f32; 3]>,
}

impl std::fmt::Debug for Preprocessor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Preprocessor").finish_non_exhaustive()
    }
}

/// Crop `src` (`src_w` wide) at (`left`, `top`), clamp to [0, 1] and write it channel-major.
fn write_planes(
    src: &[[f32; 3]],
    src_w: usize,
    left: usize,
    top: usize,
    (mw, mh): (usize, usize),
    out: &mut [f32],
) {
    let plane = mw * mh;
    let (r_out, rest) = out.split_at_mut(plane);
    let (g_out, b_out) = rest.split_at_mut(plane);
    let rows = r_out
        .chunks_exact_mut(mw)
        .zip(g_out.chunks_exact_mut(mw))
        .zip(b_out.chunks_exact_mut(mw));
    for (r, ((ro, go), bo)) in rows.enumerate() {
        let row = &src[(r + top) * src_w + left..][..mw];
        for (((p, ro), go), bo) in row.iter().zip(ro).zip(go).zip(bo) {
            *ro = p[0].clamp(0.0, 1.0);
            *go = p[1].clamp(0.0, 1.0);
            *bo = p[2].clamp(0.0, 1.0);
        }
    }
}

impl Preprocessor {
    /// Resize `rgb` (bicubic, Catmull-Rom, on f32 pixels: no quantisation) per `plan`, crop,
    /// clamp to [0, 1], and write it channel-major into `out` (`3 × model_h × model_w`
    /// floats).
    pub fn write_chw(
        &mut self,
        rgb: &Map2<[f32; 3]>,
        plan: &ResizePlan,
        out: &mut [f32],
    ) -> Result<(), OnnxError> {
        let (mw, mh) = (plan.model_w, plan.model_h);
        if out.len() != 3 * mw * mh {
            return Err(OnnxError::Input(format!(
                "tensor slice has {} floats, expected {}",
                out.len(),
                3 * mw * mh
            )));
        }
        rgb.check_size(plan.input_w, plan.input_h)?;
        let (left, top) = (plan.crop_left, plan.crop_top);
        if plan.resized_w == plan.input_w && plan.resized_h == plan.input_h {
            write_planes(rgb.as_slice(), plan.input_w, left, top, (mw, mh), out);
            return Ok(());
        }
        let err = |e: &dyn std::fmt::Display| OnnxError::Resize(e.to_string());
        // the pixels are read and written in place, as bytes (no conversion copies)
        let src = ImageRef::new(
            plan.input_w as u32,
            plan.input_h as u32,
            bytemuck::cast_slice(rgb.as_slice()),
            fr::PixelType::F32x3,
        )
        .map_err(|e| err(&e))?;
        self.resized
            .resize(plan.resized_w * plan.resized_h, [0.0; 3]);
        let mut dst = Image::from_slice_u8(
            plan.resized_w as u32,
            plan.resized_h as u32,
            bytemuck::cast_slice_mut(&mut self.resized),
            fr::PixelType::F32x3,
        )
        .map_err(|e| err(&e))?;
        let opts = fr::ResizeOptions::new()
            .resize_alg(fr::ResizeAlg::Convolution(fr::FilterType::CatmullRom));
        self.resizer
            .resize(&src, &mut dst, &opts)
            .map_err(|e| err(&e))?;
        write_planes(&self.resized, plan.resized_w, left, top, (mw, mh), out);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use retrofit_core::Vec3;

    #[test]
    fn vggt_plans_match_the_reference_sizes() {
        // 3:2 → 518×350 (ETH3D 6048×4032, Strecha 3072×2048)
        for (w, h) in [(6048, 4032), (3072, 2048), (518, 345)] {
            let p = ResizePlan::vggt_crop(w, h, 518, 14).expect("plan");
            assert_eq!((p.model_w, p.model_h, p.crop_top), (518, 350, 0), "{w}x{h}");
        }
        // portrait 2:3 → resized 518×770 (777 / 14 = 55.5 → 56·14 = 784? check by hand)
        let p = ResizePlan::vggt_crop(2000, 3000, 518, 14).expect("plan");
        // 3000·518/2000 = 777; 777/14 = 55.5 → ties-to-even 56 → 784; crop (784−518)/2 = 133
        assert_eq!((p.resized_h, p.model_h, p.crop_top), (784, 518, 133));
        // fixed model: same rounding, stretched when short
        let p = ResizePlan::for_fixed_model(640, 400, 350, 518, 14).expect("plan");
        // 400·518/640 = 323.75 → 23.1 → 23·14 = 322 < 350 → stretched to 350
        assert_eq!((p.resized_h, p.crop_top), (350, 0));
        assert!(ResizePlan::vggt_crop(0, 10, 518, 14).is_err());
        assert!(ResizePlan::vggt_crop(10, 10, 518, 0).is_err());
    }

    #[test]
    fn camera_mapping_preserves_rays_through_resize_and_crop() {
        let p = ResizePlan::vggt_crop(2000, 3000, 518, 14).expect("plan");
        let model = Camera::pinhole(0, 518, 518, 420.0, 430.0, 259.5, 259.5);
        let input = p.camera_to_input(&model);
        // a 3D point projects to corresponding pixels in both images
        for pt in [Vec3::new(0.1, -0.2, 2.0), Vec3::new(-0.3, 0.25, 1.5)] {
            let a = model.project(&pt).expect("front");
            let b = input.project(&pt).expect("front");
            let (x, y) = p.input_to_model(b.x, b.y);
            assert!((x - a.x).abs() < 1e-9 && (y - a.y).abs() < 1e-9);
            let (bx, by) = p.model_to_input(a.x, a.y);
            assert!((bx - b.x).abs() < 1e-9 && (by - b.y).abs() < 1e-9);
        }
        assert_eq!((input.width, input.height), (2000, 3000));
    }

    #[test]
    fn vggt_camera_convention() {
        // a ray through the centre of integer pixel u in VGGT has x = (u − w/2)/fx
        let cam = vggt_camera(0.9, 1.2, 42, 28).expect("cam");
        let fx = 21.0 / 0.6f64.tan();
        assert!((cam.fx - fx).abs() < 1e-12);
        let u = 5usize;
        let ray = cam.unproject(&Camera::pixel_center(u, 0), 1.0);
        assert!((ray.x - (u as f64 - 21.0) / fx).abs() < 1e-12);
        assert!(vggt_camera(0.0, 1.0, 10, 10).is_err());
    }

    #[test]
    fn lookup_and_chw_identity() {
        let p = ResizePlan::vggt_crop(14, 28, 14, 14).expect("plan");
        // 28 rows → resized 28 > 14 → cropped 7 rows on top
        assert_eq!((p.model_h, p.crop_top), (14, 7));
        let (cols, rows) = p.input_to_model_lookup();
        assert!(cols.iter().enumerate().all(|(i, c)| *c == Some(i)));
        assert_eq!(rows[6], None);
        assert_eq!(rows[7], Some(0));
        assert_eq!(rows[20], Some(13));
        assert_eq!(rows[21], None);
        let rgb = Map2::from_fn(14, 28, |c, r| [c as f32 / 14.0, r as f32 / 28.0, 0.5]);
        let mut out = vec![0.0f32; 3 * 14 * 14];
        Preprocessor::default()
            .write_chw(&rgb, &p, &mut out)
            .expect("write");
        // model pixel (3, 0) = input pixel (3, 7)
        assert_eq!(out[3], 3.0 / 14.0);
        assert_eq!(out[14 * 14 + 3], 7.0 / 28.0);
        assert_eq!(out[2 * 14 * 14 + 3], 0.5);
    }

    #[test]
    fn bicubic_resize_keeps_smooth_images() {
        // a linear ramp in x stays (nearly) linear after bicubic upsampling, away from borders
        let p = ResizePlan::vggt_crop(20, 14, 42, 14).expect("plan");
        assert_eq!((p.model_w, p.model_h), (42, 28));
        let rgb = Map2::from_fn(20, 14, |c, _| {
            let x = (c as f32 + 0.5) / 20.0;
            [x, 1.0 - x, 0.25]
        });
        let mut out = vec![0.0f32; 3 * 42 * 28];
        Preprocessor::default()
            .write_chw(&rgb, &p, &mut out)
            .expect("write");
        for c in 4..38 {
            let want = (c as f32 + 0.5) / 42.0;
            let got = out[10 * 42 + c];
            assert!((got - want).abs() < 2e-3, "col {c}: {got} vs {want}");
            assert!((out[2 * 42 * 28 + 10 * 42 + c] - 0.25).abs() < 1e-5);
        }
    }
}
