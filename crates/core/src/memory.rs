//! A model of the reconstruction's memory, for sizing caches and refusing, before any work, a
//! view that cannot fit a budget (issue 14).
//!
//! The figures are bytes per pixel of the arrays the sparse pipeline allocates (counted from the
//! code: `pipeline::run`, `refine`, `fuse`), so the model follows the code's data layout rather
//! than fitted constants; `benchmarks/RESULTS.md` ("Memory baseline (issue 14)") compares it with
//! measured peak RSS.
//!
//! - Every loaded view keeps its RGB (3 B/px) and grey image (f32, 4 B/px) at the output
//!   resolution: [`RESIDENT_IMAGE_BPP`].
//! - Every finished view keeps its depth and confidence (f32 each) until fusion, plus a normal map
//!   (3 × f32) where the refiner has one: [`FINAL_MAPS_BPP`], [`NORMAL_BPP`].
//! - The view being refined holds, at full resolution, its selection score, the upsampled coarse
//!   depth, entropy and confidence and the depth being written (5 × f32): [`REFINE_TRANSIENT_BPP`].
//! - Loading decodes an image (3 B/px) before any resize: [`DECODE_BPP`].
//! - The plane-sweep backbone holds a cost volume of `num_depths` f32 per backbone pixel, twice
//!   (the volume and its softmax): [`SWEEP_BYTES_PER_HYPOTHESIS`].
//! - Fusion marks used pixels with one bit each, and every fused point costs 21 bytes in the
//!   fused cloud (position, colour, confidence, support) plus 19 in the PLY copy the CLI makes
//!   today: [`POINT_BYTES_TODAY`]; a streaming writer needs neither.

/// RGB (u8 × 3) and grey (f32) of a loaded view, per output pixel.
pub const RESIDENT_IMAGE_BPP: u64 = 7;
/// Depth and confidence (f32 each) of a finished view, per pixel.
pub const FINAL_MAPS_BPP: u64 = 8;
/// A normal map (f32 × 3), per pixel.
pub const NORMAL_BPP: u64 = 12;
/// The full-resolution temporaries of the view being refined, per pixel.
pub const REFINE_TRANSIENT_BPP: u64 = 20;
/// A decoded image before it is resized, per pixel of the image file.
pub const DECODE_BPP: u64 = 3;
/// Cost volume and its softmax, per backbone pixel and depth hypothesis.
pub const SWEEP_BYTES_PER_HYPOTHESIS: u64 = 8;
/// One fused point while the whole cloud is held: `FusedCloud` (21 B) and the PLY copy (19 B).
pub const POINT_BYTES_TODAY: u64 = 40;
/// What the process needs besides the views: code, allocator, thread stacks, the sparse model
/// (measured: the RSS of a run on a tiny scene).
pub const BASE_BYTES: u64 = 40 << 20;

/// What the model needs to know about one view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ViewMemory {
    /// Size of the image file (decoded before any resize).
    pub image_width: u32,
    pub image_height: u32,
    /// Size of the output depth map (the image's unless an output resolution is set).
    pub width: u32,
    pub height: u32,
    /// Size at which the backbone runs.
    pub backbone_width: u32,
    pub backbone_height: u32,
    /// Depth hypotheses of the plane sweep (0 for a backbone without a cost volume).
    pub num_depths: usize,
    /// Source views matched against the view.
    pub num_sources: usize,
    /// Whether the view keeps a normal map.
    pub normals: bool,
}

fn px(w: u32, h: u32) -> u64 {
    u64::from(w) * u64::from(h)
}

impl ViewMemory {
    /// A view of `width × height` with the pipeline's defaults: output at full resolution,
    /// backbone at `backbone_longer_side` on the longer side, `num_depths` hypotheses,
    /// `num_sources` sources, no normals.
    pub fn with_defaults(
        width: u32,
        height: u32,
        backbone_longer_side: u32,
        num_depths: usize,
        num_sources: usize,
    ) -> Self {
        let longer = width.max(height).max(1);
        let scale = |v: u32| {
            ((f64::from(v) * f64::from(backbone_longer_side) / f64::from(longer)).round() as u32)
                .max(1)
        };
        Self {
            image_width: width,
            image_height: height,
            width,
            height,
            backbone_width: scale(width),
            backbone_height: scale(height),
            num_depths,
            num_sources,
            normals: false,
        }
    }

    /// Output pixels.
    pub fn pixels(&self) -> u64 {
        px(self.width, self.height)
    }

    /// What a loaded view keeps while other views are worked on (its images).
    pub fn resident_image_bytes(&self) -> u64 {
        RESIDENT_IMAGE_BPP * self.pixels()
    }

    /// What a finished view keeps until fusion (its final maps).
    pub fn final_map_bytes(&self) -> u64 {
        (FINAL_MAPS_BPP + if self.normals { NORMAL_BPP } else { 0 }) * self.pixels()
    }

    /// The largest transient of working on this view alone: decoding its image, its plane
    /// sweep, or refining it (the three do not overlap in time).
    pub fn transient_bytes(&self) -> u64 {
        let decode = DECODE_BPP * px(self.image_width, self.image_height);
        let sweep = SWEEP_BYTES_PER_HYPOTHESIS
            * self.num_depths as u64
            * px(self.backbone_width, self.backbone_height);
        let refine = REFINE_TRANSIENT_BPP * self.pixels();
        decode.max(sweep).max(refine)
    }

    /// The peak working memory of this view in a bounded pipeline that holds only the images of
    /// the view and its sources: their images, the view's transient and its final maps (until
    /// they are written to the depth folder), and one fusion used-mask bit per pixel for it and
    /// its sources. Bytes.
    pub fn working_bytes(&self) -> u64 {
        let views = 1 + self.num_sources as u64;
        views * self.resident_image_bytes()
            + self.transient_bytes()
            + self.final_map_bytes()
            + views * self.pixels().div_ceil(8)
    }
}

/// Bytes of one point in the fused cloud (`FusedCloud`: position, colour, confidence, support).
pub const POINT_BYTES_FUSED: u64 = 21;

/// The model of today's pipeline, which keeps every view's images and final maps (and one
/// used-mask bit per pixel) until fusion ends: base + the largest of (all resident + the largest
/// per-view transient) while refining, (all resident + the fused cloud) at the end of fusion, and
/// the cloud plus the CLI's PLY copy after the maps are dropped (`POINT_BYTES_TODAY` a point).
/// For fountain-P11 upsampled 2× (11 views of 6144×4096, 63.5 M points) this gives 5.56 GB; the
/// issue measured 5.7 GB peak RSS. Bytes.
pub fn peak_bytes_all_resident(views: &[ViewMemory], points: u64) -> u64 {
    let resident: u64 = views
        .iter()
        .map(|v| v.resident_image_bytes() + v.final_map_bytes() + v.pixels().div_ceil(8))
        .sum();
    let transient = views
        .iter()
        .map(ViewMemory::transient_bytes)
        .max()
        .unwrap_or(0);
    BASE_BYTES
        + (resident + transient)
            .max(resident + points * POINT_BYTES_FUSED)
            .max(points * POINT_BYTES_TODAY)
}

/// The model of the bounded pipeline of issue 14: base + the `concurrent` largest views'
/// [`ViewMemory::working_bytes`] (views worked on at the same time) + a fusion cache of
/// `fuse_cache_views` views' depth, confidence and colour (11 B/px) and used-mask bits, counted
/// as if both stages peaked together (an upper bound). The streaming PLY writer's buffers are a
/// few MiB, in the base. Nothing grows with the number of views or points. Bytes.
pub fn peak_bytes_bounded(views: &[ViewMemory], concurrent: usize, fuse_cache_views: usize) -> u64 {
    let mut w: Vec<u64> = views.iter().map(ViewMemory::working_bytes).collect();
    w.sort_unstable_by(|a, b| b.cmp(a));
    let work: u64 = w.iter().take(concurrent.max(1)).sum();
    let mut p: Vec<u64> = views.iter().map(ViewMemory::pixels).collect();
    p.sort_unstable_by(|a, b| b.cmp(a));
    let cache: u64 = p
        .iter()
        .take(fuse_cache_views)
        .map(|n| 11 * n + n.div_ceil(8))
        .sum();
    BASE_BYTES + work + cache
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eth3d_view_by_hand() {
        // 6048x4032 (24.39 MP), backbone 512x341, 128 hypotheses, 4 sources
        let v = ViewMemory::with_defaults(6048, 4032, 512, 128, 4);
        assert_eq!((v.backbone_width, v.backbone_height), (512, 341));
        let p = 6048u64 * 4032;
        assert_eq!(v.pixels(), p);
        assert_eq!(v.resident_image_bytes(), 7 * p);
        assert_eq!(v.final_map_bytes(), 8 * p);
        // refinement (20 B/px) dominates decoding (3) and the sweep (8·128·512·341 = 179 MB)
        assert_eq!(v.transient_bytes(), 20 * p);
        assert_eq!(
            v.working_bytes(),
            5 * 7 * p + 20 * p + 8 * p + 5 * p.div_ceil(8)
        );
        // about 1.55 GB for one view with four sources
        assert!((1.5e9..1.6e9).contains(&(v.working_bytes() as f64)));
        let n = ViewMemory { normals: true, ..v };
        assert_eq!(n.final_map_bytes(), 20 * p);
    }

    #[test]
    fn today_grows_with_views_bounded_does_not() {
        let v = ViewMemory::with_defaults(1024, 683, 512, 128, 4);
        let ten = vec![v; 10];
        let forty = vec![v; 40];
        let a = peak_bytes_all_resident(&ten, 0);
        let b = peak_bytes_all_resident(&forty, 0);
        assert_eq!(b - a, 30 * (15 * v.pixels() + v.pixels().div_ceil(8)));
        assert_eq!(
            peak_bytes_bounded(&ten, 2, 5),
            peak_bytes_bounded(&forty, 2, 5)
        );
        // the measurement: fountain-P11 at 2x, 11 views, 63.5 M points, 5.7 GB peak RSS
        let f = ViewMemory::with_defaults(6144, 4096, 512, 128, 4);
        let est = peak_bytes_all_resident(&[f; 11], 63_500_000) as f64;
        assert!((est / 5.7e9 - 1.0).abs() < 0.05, "{est}");
        // the backbone's volume dominates at small output sizes
        let small = ViewMemory::with_defaults(320, 240, 512, 128, 4);
        assert_eq!(
            small.transient_bytes(),
            SWEEP_BYTES_PER_HYPOTHESIS * 128 * 512 * 384
        );
    }
}
