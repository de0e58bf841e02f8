use crate::PipelineError;
use std::path::PathBuf;

/// What to compute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Backbone at low resolution, sparse full-resolution refinement of the selected pixels,
    /// gated fusion (the paper's method; the default).
    Sparse,
    /// Backbone only, fused at the backbone's resolution.
    Coarse,
    /// The same plane sweep at full resolution for every pixel (the baseline), every pixel then
    /// polished as sparse mode polishes its unrefined ones ([`ReconstructOptions::polish`]).
    Dense,
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "sparse" => Ok(Self::Sparse),
            "coarse" => Ok(Self::Coarse),
            "dense" => Ok(Self::Dense),
            _ => Err(format!("unknown mode {s:?} (sparse, coarse, dense)")),
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Sparse => "sparse",
            Self::Coarse => "coarse",
            Self::Dense => "dense",
        })
    }
}

/// Which backbone gives the coarse prediction; [`crate::make_backbone`] builds it.
#[derive(Debug, Clone)]
pub enum BackboneKind {
    /// The embedded plane-sweep stereo (metric, needs no weights).
    PlaneSweep,
    /// A VGGT-style ONNX model run through ONNX Runtime (up to scale: aligned by Sim(3)).
    /// Needs the `onnx` feature.
    Onnx { model: PathBuf },
    /// The scene's GT depth (metric; for ablations on scenes with GT depth). The caller fills
    /// the maps: the pipeline reads no file for it.
    Oracle {
        depths: std::sync::Arc<retrofit_backbone::GtDepths>,
    },
}

impl PartialEq for BackboneKind {
    /// Oracles are equal when they share their maps.
    fn eq(&self, other: &Self) -> bool {
        match (self, other) {
            (Self::PlaneSweep, Self::PlaneSweep) => true,
            (Self::Onnx { model: a }, Self::Onnx { model: b }) => a == b,
            (Self::Oracle { depths: a }, Self::Oracle { depths: b }) => {
                std::sync::Arc::ptr_eq(a, b)
            }
            _ => false,
        }
    }
}

/// Options of `reconstruct`. Every stage keeps its own documented options struct.
#[derive(Debug, Clone)]
pub struct ReconstructOptions {
    pub mode: Mode,
    pub backbone: BackboneKind,
    /// Longer image side at which the backbone runs (default 512).
    pub backbone_longer_side: u32,
    /// Longer side of the output depth maps; `None` keeps the images' own resolution.
    pub output_longer_side: Option<u32>,
    /// Depth range (near, far) in metres for every view, overriding the sparse points.
    pub depth_range: Option<(f64, f64)>,
    /// Number of source views per reference view.
    pub num_sources: usize,
    pub plane_sweep: retrofit_backbone::PlaneSweepOptions,
    /// Depth hypotheses of the dense baseline at full resolution.
    pub dense_num_depths: usize,
    /// ZNCC window side of the dense baseline (odd, 3..=31); `None` keeps the backbone's
    /// window in pixels, as running one model at a higher resolution does.
    pub dense_window: Option<usize>,
    #[cfg(feature = "onnx")]
    pub onnx: retrofit_onnx::OnnxOptions,
    /// Align an up-to-scale backbone to the calibration on the prediction at the sparse
    /// keypoints against their `points3D` as well as on the camera centres (default true;
    /// false uses the centres only, which needs at least 3 non-collinear views).
    pub align_keypoints: bool,
    pub select: retrofit_select::SelectOptions,
    pub refine: retrofit_refine::RefineOptions,
    pub fusion: retrofit_select::FusionMode,
    /// Sparse mode: the unrefined pixels' coarse depth is upsampled bilinearly in inverse depth
    /// where the four surrounding low-resolution depths agree to within this relative
    /// tolerance, and nearest elsewhere ([`crate::upsample_depth_smooth`]); `None` upsamples
    /// nearest everywhere. In [0, 1). Default `None`: 0.06 helps the synthetic thin scene but
    /// costs fountain-P11 1.5 points of points3D recall at 1 cm (issue 13, `benchmarks/RESULTS.md`).
    pub coarse_smooth_tolerance: Option<f64>,
    /// Sparse mode: re-match every unrefined pixel at full resolution over a few planes around
    /// its coarse depth (dense mode: every pixel, around the sweep's depth) and keep the result
    /// where the minimum is clear
    /// ([`retrofit_refine::polish_sparse`]; by default the other unrefined pixels are dropped);
    /// `None` keeps the coarse depth. Default on: on `synth --preset thin` at 2048×1365 it
    /// raises ETH3D accuracy at 2 cm from 0.89–0.90 to 0.96–0.97, and fountain-P11's points3D
    /// recall, for about 1.7× the sparse mode's CPU (issue 13, `benchmarks/RESULTS.md`). Its
    /// slanted windows ([`retrofit_refine::PolishOptions::slanted`]) add 2 points of accuracy
    /// at 1 cm there, and its edge limit (`edge_max_cost`) 0.5–0.7 more. After a view's bands,
    /// its fill ([`retrofit_refine::PolishOptions::fill_radius`]) polishes the pixels left
    /// without depth around their in-front neighbours' depths (the thin structures).
    pub polish: Option<retrofit_refine::PolishOptions>,
    /// Fusion. The defaults are [`retrofit_fuse::FuseOptions`]'s but for a reprojection
    /// tolerance of [`DEFAULT_FUSE_REPROJ_PX`] instead of 2 px: the forward–backward check then
    /// drops the points that other views do not see at the same pixel, most of them the
    /// depth-edge points that spill across an edge (issue 13, `benchmarks/RESULTS.md`).
    pub fuse: retrofit_fuse::FuseOptions,
    /// How many views' full-resolution grey images are held at once (the per-view stage reads
    /// grey only; colours are loaded where fusion or the kept maps need them); the others are
    /// loaded again when a stage needs them (bit-identical), so that memory does not grow with
    /// the number of views. `None` (default): the views one view's per-view stage reads, that
    /// is [`Self::num_sources`] + 1, and one more. At least 1; `Some(usize::MAX)` holds every
    /// view (benchmarks that run many variants on one preparation).
    pub images_in_memory: Option<usize>,
    /// Sparse mode: the per-view stage (upsampling, polish, refinement, gate) works on bands of
    /// this many full-resolution rows at a time, so that its per-pixel lists are a band's, not
    /// the view's; every pixel's result is the same at any height (they depend on the pixel,
    /// not on the other pixels worked on), so this changes memory and time only. `None`
    /// (default): [`DEFAULT_STRIP_PIXELS`] pixels a band (the whole view up to 1 MP; 171 rows
    /// of a 6144-px-wide view). At least 1.
    pub strip_rows: Option<usize>,
    /// Keep the per-view maps in the result (for `--dump` and benchmarks).
    pub keep_maps: bool,
    /// Fuse the depth maps into a cloud (default); false stops at the per-view depth maps
    /// (benchmarks of per-pixel metrics), leaving the cloud empty.
    pub fuse_cloud: bool,
    /// Selector model (learned selector and calibrations) instead of the committed
    /// `weights/selector.json`.
    pub selector_model: Option<retrofit_select::LearnedModel>,
    /// Fusion gate instead of the committed `weights/gate.json`.
    pub gate: Option<retrofit_select::Gate>,
}

/// The pipeline's fusion reprojection tolerance in pixels ([`ReconstructOptions::fuse`]): on
/// `synth --preset thin` at 2048×1365 (three seeds) it raises ETH3D accuracy from 0.924–0.929
/// to 0.952–0.955 at 1 cm and from 0.973–0.976 to 0.982–0.985 at 2 cm, for 2.5–2.6 / 1.1–1.3 /
/// 0.5 points of completeness at 1 / 2 / 5 cm (issue 13, `benchmarks/RESULTS.md`; 0.75 px, the
/// default before, left seed 3 at 0.94997 at 1 cm).
pub const DEFAULT_FUSE_REPROJ_PX: f64 = 0.7;

/// Pixels of a band of the per-view stage by default ([`ReconstructOptions::strip_rows`]):
/// about 180 MB of the polish's and the refiner's per-pixel lists at 24 MP
/// (`retrofit_core::memory::BAND_BPP`).
pub const DEFAULT_STRIP_PIXELS: usize = retrofit_core::memory::DEFAULT_BAND_PIXELS as usize;

impl Default for ReconstructOptions {
    fn default() -> Self {
        Self {
            mode: Mode::Sparse,
            backbone: BackboneKind::PlaneSweep,
            backbone_longer_side: 512,
            output_longer_side: None,
            depth_range: None,
            num_sources: 4,
            plane_sweep: retrofit_backbone::PlaneSweepOptions::default(),
            dense_num_depths: 192,
            dense_window: None,
            #[cfg(feature = "onnx")]
            onnx: retrofit_onnx::OnnxOptions::default(),
            align_keypoints: true,
            select: retrofit_select::SelectOptions::default(),
            refine: retrofit_refine::RefineOptions::default(),
            fusion: retrofit_select::FusionMode::Gated,
            coarse_smooth_tolerance: None,
            polish: Some(retrofit_refine::PolishOptions::default()),
            fuse: retrofit_fuse::FuseOptions {
                max_reproj_error_px: DEFAULT_FUSE_REPROJ_PX,
                ..retrofit_fuse::FuseOptions::default()
            },
            images_in_memory: None,
            strip_rows: None,
            keep_maps: false,
            fuse_cloud: true,
            selector_model: None,
            gate: None,
        }
    }
}

impl ReconstructOptions {
    /// How many views' images are held at once ([`Self::images_in_memory`]).
    pub fn images_held(&self) -> usize {
        self.images_in_memory.unwrap_or(self.num_sources + 2)
    }

    /// Rows of a band of the per-view stage for views `width` pixels wide
    /// ([`Self::strip_rows`]).
    pub fn strip_rows_for(&self, width: usize) -> usize {
        let width = width.min(u32::MAX as usize) as u32;
        self.strip_rows
            .unwrap_or_else(|| retrofit_core::memory::default_band_rows(width) as usize)
            .max(1)
    }

    /// The selector `select` describes, with [`Self::selector_model`] or else the committed
    /// weights.
    pub fn selector_with(
        &self,
        select: retrofit_select::SelectOptions,
    ) -> Result<retrofit_select::Selector, retrofit_select::SelectError> {
        match &self.selector_model {
            Some(m) => retrofit_select::Selector::with_model(select, m.clone()),
            None => retrofit_select::Selector::new(select),
        }
    }

    /// Checks every stage's options.
    pub fn validate(&self) -> Result<(), PipelineError> {
        let bad = |m: String| Err(PipelineError::InvalidOptions(m));
        if self.backbone_longer_side < 32 {
            return bad(format!(
                "backbone resolution {} is below 32 px",
                self.backbone_longer_side
            ));
        }
        if let Some(o) = self.output_longer_side
            && o < self.backbone_longer_side
        {
            return bad(format!(
                "output resolution {o} is below the backbone resolution {}",
                self.backbone_longer_side
            ));
        }
        if let Some((a, b)) = self.depth_range
            && !(a.is_finite() && b.is_finite() && a > 0.0 && b > a)
        {
            return bad(format!("depth range {a},{b} must satisfy 0 < near < far"));
        }
        if self.mode == Mode::Dense && self.backbone != BackboneKind::PlaneSweep {
            return bad(
                "dense mode is the full-resolution plane sweep; use the plane-sweep backbone"
                    .into(),
            );
        }
        if self.num_sources == 0 {
            return bad("at least one source view is needed".into());
        }
        if self.images_in_memory == Some(0) {
            return bad("at least one view's image must be held in memory".into());
        }
        if self.strip_rows == Some(0) {
            return bad("a band of the per-view stage needs at least one row".into());
        }
        if self.dense_num_depths < 2 {
            return bad("the dense sweep needs at least 2 depth hypotheses".into());
        }
        if let Some(w) = self.dense_window
            && (w.is_multiple_of(2) || !(3..=31).contains(&w))
        {
            return bad(format!("dense window = {w} must be odd in 3..=31"));
        }
        if let Some(p) = &self.polish {
            p.validate()
                .map_err(|e| PipelineError::InvalidOptions(e.to_string()))?;
        }
        if let Some(t) = self.coarse_smooth_tolerance
            && !(t.is_finite() && (0.0..1.0).contains(&t))
        {
            return bad(format!(
                "coarse smoothing tolerance = {t} must be in [0, 1)"
            ));
        }
        fn stage<E: std::error::Error + Send + Sync + 'static>(
            stage: &'static str,
        ) -> impl FnOnce(E) -> PipelineError {
            move |e| PipelineError::StageOptions {
                stage,
                source: Box::new(e),
            }
        }
        self.plane_sweep.validate().map_err(stage("plane-sweep"))?;
        self.select.validate().map_err(stage("selector"))?;
        self.refine.validate().map_err(stage("refiner"))?;
        self.fuse.validate().map_err(stage("fusion"))?;
        Ok(())
    }

    /// Checks the resolutions against the images of a scene whose cameras are `(width,
    /// height)`, before anything is allocated: the output resolution never exceeds an image's
    /// longer side (the output is never upsampled), and the backbone resolution not the
    /// larger of the images' longer side and the default 512 (small images keep running the
    /// backbone at 512, as they always did; a backbone never needs more than the image).
    pub fn check_against_images(
        &self,
        cameras: impl IntoIterator<Item = (u32, u32)>,
    ) -> Result<(), PipelineError> {
        let bad = |m: String| Err(PipelineError::InvalidOptions(m));
        let longest = cameras
            .into_iter()
            .map(|(w, h)| w.max(h))
            .max()
            .unwrap_or(0);
        if longest == 0 {
            return Ok(());
        }
        if let Some(o) = self.output_longer_side
            && o > longest
        {
            return bad(format!(
                "output resolution {o} is above the images' longer side {longest} px (the \
                 output is never upsampled)"
            ));
        }
        let cap = longest.max(Self::default().backbone_longer_side);
        if self.backbone_longer_side > cap {
            return bad(format!(
                "backbone resolution {} is above the images' longer side {longest} px (the \
                 backbone is never run above the image's resolution, nor above 512 for smaller \
                 images)",
                self.backbone_longer_side
            ));
        }
        Ok(())
    }

    /// A lower bound on the heap bytes a reconstruction of views with cameras `(width, height)`
    /// holds at once: every view's image at the output resolution (RGB and grey: 7 bytes a
    /// pixel) and every view's backbone prediction (seven f32 maps: 28 bytes a pixel) at the
    /// backbone resolution, or the output resolution in dense mode. For refusing a run that
    /// cannot fit before it starts; the real peak is higher.
    pub fn memory_lower_bound(&self, cameras: &[(u32, u32)]) -> u128 {
        let px = |(w, h): (u32, u32), side: Option<u32>| -> u128 {
            let (w, h) = match side {
                Some(s) => size_with_longer_side(w, h, s),
                None => (w, h),
            };
            u128::from(w) * u128::from(h)
        };
        let backbone = if self.mode == Mode::Dense {
            self.output_longer_side
        } else {
            Some(self.backbone_longer_side)
        };
        cameras
            .iter()
            .map(|&c| 7 * px(c, self.output_longer_side) + 28 * px(c, backbone))
            .sum()
    }
}

/// As [`retrofit_core::Camera::size_with_longer_side`], for a bare size.
fn size_with_longer_side(w: u32, h: u32, longer: u32) -> (u32, u32) {
    let (w, h) = (f64::from(w), f64::from(h));
    let s = f64::from(longer) / w.max(h).max(1.0);
    (
        ((w * s).round() as u32).max(1),
        ((h * s).round() as u32).max(1),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_window_is_validated() {
        let ok = |w| {
            ReconstructOptions {
                dense_window: w,
                ..Default::default()
            }
            .validate()
            .is_ok()
        };
        assert!(ok(None) && ok(Some(3)) && ok(Some(15)) && ok(Some(31)));
        assert!(!ok(Some(8)) && !ok(Some(1)) && !ok(Some(33)));
    }

    #[test]
    fn coarse_smooth_tolerance_is_validated() {
        let ok = |t| {
            ReconstructOptions {
                coarse_smooth_tolerance: t,
                ..Default::default()
            }
            .validate()
            .is_ok()
        };
        assert!(ok(None) && ok(Some(0.0)) && ok(Some(0.03)));
        assert!(!ok(Some(-0.01)) && !ok(Some(1.0)) && !ok(Some(f64::NAN)));
    }

    #[test]
    fn polish_options_are_validated() {
        let ok = |p| {
            ReconstructOptions {
                polish: p,
                ..Default::default()
            }
            .validate()
            .is_ok()
        };
        let p = retrofit_refine::PolishOptions::default;
        assert!(ok(None) && ok(Some(p())));
        for bad in [
            retrofit_refine::PolishOptions { radius: 0, ..p() },
            retrofit_refine::PolishOptions { window: 4, ..p() },
            retrofit_refine::PolishOptions {
                max_cost: -1.0,
                ..p()
            },
            retrofit_refine::PolishOptions {
                max_recentre: 9,
                ..p()
            },
            retrofit_refine::PolishOptions {
                slope_quantum: 0.0,
                ..p()
            },
            retrofit_refine::PolishOptions {
                max_slant_deg: 90.0,
                ..p()
            },
            retrofit_refine::PolishOptions {
                fit_tolerance: f64::NAN,
                ..p()
            },
            retrofit_refine::PolishOptions {
                keep_margin: Some(-1.0),
                ..p()
            },
            retrofit_refine::PolishOptions {
                edge_max_cost: Some(1.0),
                ..p()
            },
            retrofit_refine::PolishOptions {
                edge_tolerance: 0.0,
                ..p()
            },
            retrofit_refine::PolishOptions {
                edge_neighbours: 3,
                ..p()
            },
            retrofit_refine::PolishOptions {
                fill_radius: 9,
                ..p()
            },
            retrofit_refine::PolishOptions {
                fill_rounds: 0,
                ..p()
            },
            retrofit_refine::PolishOptions {
                fill_window: 2,
                ..p()
            },
            retrofit_refine::PolishOptions {
                fill_extend_max_cost: Some(f32::NAN),
                ..p()
            },
        ] {
            assert!(!ok(Some(bad.clone())), "{bad:?}");
        }
    }

    #[test]
    fn resolutions_are_checked_against_the_images() {
        let with = |b: u32, o: Option<u32>| ReconstructOptions {
            backbone_longer_side: b,
            output_longer_side: o,
            ..Default::default()
        };
        let cams = [(2048, 1365), (1000, 1500)];
        assert!(with(512, None).check_against_images(cams).is_ok());
        assert!(with(2048, Some(2048)).check_against_images(cams).is_ok());
        let e = with(100_000, None)
            .check_against_images(cams)
            .expect_err("too big");
        assert!(e.to_string().contains("backbone resolution 100000"), "{e}");
        let e = with(512, Some(50_000))
            .check_against_images(cams)
            .expect_err("too big");
        assert!(e.to_string().contains("output resolution 50000"), "{e}");
        // small images keep the default backbone resolution
        assert!(with(512, None).check_against_images([(320, 214)]).is_ok());
        assert!(with(513, None).check_against_images([(320, 214)]).is_err());
        // the estimate grows with the resolution and the views
        let small = with(512, None).memory_lower_bound(&cams);
        assert!(small >= 7 * (2048 * 1365 + 1000 * 1500));
        assert!(with(2048, None).memory_lower_bound(&cams) > small);
        assert!(with(512, None).memory_lower_bound(&[(2048, 1365); 10]) > small);
    }
}
