//! A model of the reconstruction's memory, for sizing caches and refusing, before any work, a
//! view that cannot fit a budget (issue 14).
//!
//! The figures are bytes per pixel of the arrays the sparse pipeline allocates (counted from the
//! code: `pipeline::run`, `refine`, `fuse`), so the model follows the code's data layout rather
//! than fitted constants; `benchmarks/RESULTS.md` ("Memory baseline (issue 14)", "Per-view stage
//! in strips (issue 14)") compares it with measured peak RSS.
//!
//! **The bounded pipeline** ([`peak_bytes_bounded`]) goes through three phases that do not
//! overlap in time; its peak is the largest of them, plus the base and the fusion's used-mask
//! bits of every view:
//! - *Loading* every view once: a few views' grey images held (f32, [`HELD_IMAGE_BPP`]), and
//!   each loading thread decoding one image ([`DECODE_BPP`] of the file's pixels) into its RGB
//!   and grey at the output resolution ([`LOAD_BPP`]).
//! - *The per-view stage* of one view: the held grey images (the view's and its sources', and
//!   one more), the backbone's cost volume ([`SWEEP_BYTES_PER_HYPOTHESIS`]) while it runs; then
//!   the full-resolution selection ([`SELECT_BPP`]), then the view's final depth and confidence
//!   ([`FINAL_MAPS_BPP`]), its list of selected pixels ([`SELECTED_LIST_BPP`]) and one band of
//!   rows worked at a time ([`BAND_BPP`] a pixel of the band: the polish's and the refiner's
//!   per-pixel lists, the band's upsampled coarse depth and entropy).
//! - *Fusion*: a few views' depth, confidence and colours ([`FUSE_VIEW_BPP`]) and the seed
//!   view's points ([`POINT_BYTES_FUSED`] each, [`SEED_POINTS_BPP`] a seed pixel).
//!
//! **The pipeline before issue 14** ([`peak_bytes_all_resident`]) kept every view's images
//! ([`RESIDENT_IMAGE_BPP`]) and final maps until fusion and the whole cloud in memory
//! (`POINT_BYTES_TODAY` a point); it stays as the baseline the benchmarks compare with.

/// RGB (u8 × 3) and grey (f32) of a loaded view, per output pixel.
pub const RESIDENT_IMAGE_BPP: u64 = 7;
/// Depth and confidence (f32 each) of a finished view, per pixel.
pub const FINAL_MAPS_BPP: u64 = 8;
/// A normal map (f32 × 3), per pixel.
pub const NORMAL_BPP: u64 = 12;
/// The full-resolution temporaries of the view being refined, per pixel, in the pipeline before
/// issue 14 (counted then as five f32 maps; the polish's lists were not counted):
/// [`peak_bytes_all_resident`] only.
pub const REFINE_TRANSIENT_BPP: u64 = 20;
/// A decoded image before it is resized, per pixel of the image file.
pub const DECODE_BPP: u64 = 3;
/// A held view's grey image (f32), per output pixel: the per-view stage reads grey only.
pub const HELD_IMAGE_BPP: u64 = 4;
/// A view being loaded, per output pixel: its RGB (u8 × 3) and grey (f32).
pub const LOAD_BPP: u64 = 7;
/// The selection of one view, per output pixel: the upsampled score (f32), the ranking keys
/// (u32), the chosen indices (u32) and the pixel list (2 × u32) of the default 15 %, rounded up.
pub const SELECT_BPP: u64 = 10;
/// The list of selected pixels (2 × u32) that the per-view stage holds, per output pixel, at
/// the default 15 % (1.2 B, rounded up).
pub const SELECTED_LIST_BPP: u64 = 2;
/// One band of the per-view stage, per pixel of the band: its upsampled coarse depth and
/// entropy (8 B), the polish's pixel list, centres, sort entries with their plane hypotheses,
/// results and outputs (about 165 B a polished pixel), the refiner's on its selected share;
/// measured: a 6144 × 171 band at 25 MP adds about 0.2 GB.
pub const BAND_BPP: u64 = 180;
/// Pixels of a band by default (`pipeline::ReconstructOptions::strip_rows`).
pub const DEFAULT_BAND_PIXELS: u64 = 1 << 20;
/// A view's maps held by fusion, per pixel: depth and confidence (f32 each), colour (u8 × 3).
pub const FUSE_VIEW_BPP: u64 = 11;
/// The points of one seed view held by fusion before they are written, per seed pixel: half a
/// point a pixel of [`POINT_BYTES_FUSED`], twice (the bands' vectors and the seed's, which grow
/// by doubling). Measured: at most 0.21 points a pixel on the 2× fountain (5.3 M of 25.2 M),
/// 0.38 on `synth --preset thin`.
pub const SEED_POINTS_BPP: u64 = POINT_BYTES_FUSED;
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
    /// Rows of a band of the per-view stage.
    pub band_rows: u32,
}

fn px(w: u32, h: u32) -> u64 {
    u64::from(w) * u64::from(h)
}

impl ViewMemory {
    /// A view of `width × height` with the pipeline's defaults: output at full resolution,
    /// backbone at `backbone_longer_side` on the longer side, `num_depths` hypotheses,
    /// `num_sources` sources, no normals, bands of [`DEFAULT_BAND_PIXELS`].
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
            band_rows: default_band_rows(width),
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

    /// Pixels of one band of the per-view stage.
    pub fn band_pixels(&self) -> u64 {
        px(self.width, self.band_rows.clamp(1, self.height.max(1)))
    }

    /// The held grey images of `held_images` views of this size.
    pub fn held_bytes(&self, held_images: usize) -> u64 {
        held_images as u64 * HELD_IMAGE_BPP * self.pixels()
    }

    /// Loading: `held_images` grey images held and `threads` views decoded at once.
    pub fn load_bytes(&self, held_images: usize, threads: usize) -> u64 {
        let decode =
            DECODE_BPP * px(self.image_width, self.image_height) + LOAD_BPP * self.pixels();
        self.held_bytes(held_images) + threads.max(1) as u64 * decode
    }

    /// The per-view stage of this view with `held_images` grey images held: the backbone's
    /// cost volume, the selection, or the final maps with the selected list and one band (one
    /// after the other).
    pub fn stage_bytes(&self, held_images: usize) -> u64 {
        let sweep = SWEEP_BYTES_PER_HYPOTHESIS
            * self.num_depths as u64
            * px(self.backbone_width, self.backbone_height);
        let select = SELECT_BPP * self.pixels();
        let bands =
            (FINAL_MAPS_BPP + SELECTED_LIST_BPP) * self.pixels() + BAND_BPP * self.band_pixels();
        self.held_bytes(held_images) + sweep.max(select).max(bands)
    }

    /// Fusion with `cache_views` views of this size held and this view the seed.
    pub fn fuse_bytes(&self, cache_views: usize) -> u64 {
        (cache_views as u64 * FUSE_VIEW_BPP + SEED_POINTS_BPP) * self.pixels()
    }
}

/// Rows of a band of [`DEFAULT_BAND_PIXELS`] for views `width` pixels wide (at least 1).
pub fn default_band_rows(width: u32) -> u32 {
    DEFAULT_BAND_PIXELS
        .div_ceil(u64::from(width.max(1)))
        .clamp(1, u64::from(u32::MAX)) as u32
}

/// What the bounded pipeline holds, besides the views' sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bounded {
    /// Views' grey images held at once (the per-view stage's view and sources, and more).
    pub held_images: usize,
    /// Views loaded side by side (the loading threads).
    pub load_threads: usize,
    /// Views' maps that fusion holds at once.
    pub fuse_cache_views: usize,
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

/// The model of the bounded pipeline of issue 14: the base, the fusion's used-mask bits of
/// every view (the one thing that grows with the number of views: 1 bit a pixel), and the
/// largest of its three phases (see the module docs), each sized by the largest view: loading,
/// one view's per-view stage, fusion. The phases do not overlap: `reconstruct` drops the
/// per-view stage's images before it fuses. The streaming PLY writer's buffers are a few MiB,
/// in the base. Bytes.
pub fn peak_bytes_bounded(views: &[ViewMemory], b: &Bounded) -> u64 {
    let max_of = |f: &dyn Fn(&ViewMemory) -> u64| views.iter().map(f).max().unwrap_or(0);
    let load = max_of(&|v| v.load_bytes(b.held_images, b.load_threads));
    let stage = max_of(&|v| v.stage_bytes(b.held_images));
    let fuse = max_of(&|v| v.fuse_bytes(b.fuse_cache_views));
    let masks: u64 = views.iter().map(|v| v.pixels().div_ceil(8)).sum();
    BASE_BYTES + masks + load.max(stage).max(fuse)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEFAULTS: Bounded = Bounded {
        held_images: 6,
        load_threads: 2,
        fuse_cache_views: 6,
    };

    #[test]
    fn eth3d_view_by_hand() {
        // 6048x4032 (24.39 MP), backbone 512x341, 128 hypotheses, 4 sources
        let v = ViewMemory::with_defaults(6048, 4032, 512, 128, 4);
        assert_eq!((v.backbone_width, v.backbone_height), (512, 341));
        let p = 6048u64 * 4032;
        assert_eq!(v.pixels(), p);
        assert_eq!(v.resident_image_bytes(), 7 * p);
        assert_eq!(v.final_map_bytes(), 8 * p);
        // 1 MiB a band: 174 rows of 6048
        assert_eq!(v.band_rows, 174);
        assert_eq!(v.band_pixels(), 6048 * 174);
        // the stage: 6 grey images, then the final maps, the selected list and one band
        // (more than the selection's 10 B/px and the sweep's 179 MB)
        let band = 180 * 6048 * 174;
        assert_eq!(v.stage_bytes(6), 6 * 4 * p + 10 * p + band);
        assert_eq!(v.load_bytes(6, 2), 6 * 4 * p + 2 * (3 + 7) * p);
        assert_eq!(v.fuse_bytes(6), (6 * 11 + 21) * p);
        // fusion's six views' maps set the peak: about 2.2 GB for one such view
        let peak = peak_bytes_bounded(&[v], &DEFAULTS);
        assert_eq!(peak, BASE_BYTES + p.div_ceil(8) + v.fuse_bytes(6));
        assert!((2.1e9..2.2e9).contains(&(peak as f64)), "{peak}");
        // bands of one row: the stage is the held images, the maps and a row's lists
        let thin = ViewMemory { band_rows: 1, ..v };
        assert_eq!(thin.stage_bytes(6), 6 * 4 * p + 10 * p + 180 * 6048);
        // a band is never taller than the view
        let tall = ViewMemory {
            band_rows: 99_999,
            ..v
        };
        assert_eq!(tall.band_pixels(), p);
        let n = ViewMemory { normals: true, ..v };
        assert_eq!(n.final_map_bytes(), 20 * p);
    }

    #[test]
    fn the_measured_2x_fountain_view_fits_the_model() {
        // benchmarks/RESULTS.md, "Per-view stage in strips": one 6144x4096 view's per-view
        // stage peaked at 1.17 GB (1 170 936 kB) with 6 images held, bands of 171 rows
        let v = ViewMemory::with_defaults(6144, 4096, 512, 128, 4);
        assert_eq!(v.band_rows, 171);
        let stage = (BASE_BYTES + v.stage_bytes(6)) as f64;
        let measured = 1_170_936.0 * 1024.0;
        assert!(
            (stage / measured - 1.0).abs() < 0.15,
            "{stage} vs {measured}"
        );
        // the whole run of its 11 views peaked in fusion at 1.98 GB (1 980 988 kB): the model
        // is above it, by less than a fifth
        let run = peak_bytes_bounded(&[v; 11], &DEFAULTS) as f64;
        let measured = 1_980_988.0 * 1024.0;
        assert!(
            run > measured && run < 1.2 * measured,
            "{run} vs {measured}"
        );
    }

    #[test]
    fn today_grows_with_views_bounded_does_not() {
        let v = ViewMemory::with_defaults(1024, 683, 512, 128, 4);
        let ten = vec![v; 10];
        let forty = vec![v; 40];
        let a = peak_bytes_all_resident(&ten, 0);
        let b = peak_bytes_all_resident(&forty, 0);
        assert_eq!(b - a, 30 * (15 * v.pixels() + v.pixels().div_ceil(8)));
        // bounded: only the used-mask bits grow, 1 bit a pixel
        let a = peak_bytes_bounded(&ten, &DEFAULTS);
        let b = peak_bytes_bounded(&forty, &DEFAULTS);
        assert_eq!(b - a, 30 * v.pixels().div_ceil(8));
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
        assert_eq!(
            small.stage_bytes(6),
            small.held_bytes(6) + SWEEP_BYTES_PER_HYPOTHESIS * 128 * 512 * 384
        );
    }
}
