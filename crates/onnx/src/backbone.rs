//! [`OnnxBackbone`]: a VGGT-style ONNX model as a [`retrofit_core::Backbone`].
//!
//! # Resolutions and cameras
//!
//! Each view's image (`BackboneInput::rgb`, `w × h`, the *input resolution*) is resized and
//! cropped to the *model resolution* (`W × H`, e.g. 518×350) by a [`ResizePlan`]. The model
//! predicts at model resolution. With [`OutputResolution::Input`] (the default) every map of the
//! returned [`BackboneView`] is resampled (nearest) back to the input resolution, and
//! `BackboneView::camera` is the decoded camera mapped to the input image (resize and crop
//! undone), so that `camera.unproject(pixel_center(c, r), depth[(c, r)])` gives `points[(c, r)]`
//! in the camera frame. Input pixels outside the model's crop get NaN depth/points, confidence
//! 0 and entropy 1. With [`OutputResolution::Model`] the maps stay at model resolution and
//! `camera` is the decoded camera at model resolution (`width = W`, `height = H`).
//!
//! # Frames
//!
//! The world is the camera frame of the first view of the first window (VGGT's convention), in
//! the model's normalised scale: `is_metric()` is false, so the pipeline aligns the result with
//! `retrofit_align::align_to_calibration` (called by the pipeline for every backbone that is not metric). Scenes with more views than `chunk_size` run in overlapping
//! windows aligned by Sim(3) ([`crate::chunk`]); a view shared by several windows is taken from
//! the first one.

use crate::OnnxError;
use crate::chunk::{
    ChunkAlignOptions, WindowAlignment, WindowGeometry, align_windows, plan_windows,
};
use crate::contract::{ElemType, FEATURES_OUTPUT, ModelContract, TensorDecl, check_contract};
use crate::decode::{decode_pose_enc, entropy_channel_major, uncertainty_from_confidence};
use crate::preprocess::{Preprocessor, ResizePlan};
use crate::provider::ExecutionProvider;
use crate::runtime::init_runtime;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use rayon::prelude::*;
use retrofit_core::{
    Backbone, BackboneInput, BackboneView, Camera, Map2, Predictions, Rigid3, Sim3,
    UncertaintySource,
};
use std::path::Path;
use std::time::{Duration, Instant};

/// Which prediction gives `BackboneView::points`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PointSource {
    /// Unproject `depth` with the decoded camera and pose (VGGT's README: usually more
    /// accurate than the point head). `confidence` is `depth_conf`.
    #[default]
    DepthAndCamera,
    /// The `world_points` head. `confidence` is `world_points_conf`.
    PointHead,
}

/// The resolution of the returned maps (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OutputResolution {
    /// The size of each `BackboneInput::rgb`, camera mapped to it.
    #[default]
    Input,
    /// The model's size, camera at model resolution.
    Model,
}

/// Options of [`OnnxBackbone`].
#[derive(Debug, Clone, PartialEq)]
pub struct OnnxOptions {
    /// Views per window. Default 16.
    pub chunk_size: usize,
    /// Views shared by consecutive windows (must be `< chunk_size`, and `>= 1` when a scene has
    /// more views than `chunk_size`). Default 4.
    pub overlap: usize,
    /// ONNX Runtime intra-op threads (0: ONNX Runtime's default). Default 2.
    pub intra_threads: usize,
    /// Model input width for models with a dynamic size (VGGT: 518). Default 518.
    pub target_width: usize,
    /// The height is rounded to a multiple of this (VGGT's patch size). Default 14.
    pub patch_size: usize,
    /// Default [`PointSource::DepthAndCamera`].
    pub points_from: PointSource,
    /// Default [`OutputResolution::Input`].
    pub output_resolution: OutputResolution,
    /// Window alignment. Default: δ = 0.1, 5 IRLS iterations, 0.1 × median confidence.
    pub chunk_align: ChunkAlignOptions,
    /// A warning is logged when the estimated attention memory of one window exceeds this.
    /// Default 16 GiB.
    pub memory_budget_bytes: u64,
    /// Tokens per view besides the patches (VGGT: 1 camera + 4 register tokens). Default 5.
    pub extra_tokens_per_view: usize,
    /// Where the model runs. Default [`ExecutionProvider::Cpu`]. A provider the loaded runtime
    /// lacks falls back to the CPU with a warning, unless `provider_strict`.
    pub provider: ExecutionProvider,
    /// Fail ([`OnnxError::ProviderUnavailable`]) instead of falling back to the CPU. Default
    /// false.
    pub provider_strict: bool,
}

impl Default for OnnxOptions {
    fn default() -> Self {
        Self {
            chunk_size: 16,
            overlap: 4,
            intra_threads: 2,
            target_width: 518,
            patch_size: 14,
            points_from: PointSource::default(),
            output_resolution: OutputResolution::default(),
            chunk_align: ChunkAlignOptions::default(),
            memory_budget_bytes: 16 << 30,
            extra_tokens_per_view: 5,
            provider: ExecutionProvider::Cpu,
            provider_strict: false,
        }
    }
}

impl OnnxOptions {
    pub fn validate(&self) -> Result<(), OnnxError> {
        let bad = |m: String| Err(OnnxError::Options(m));
        if self.chunk_size == 0 {
            return bad("chunk_size must be >= 1".into());
        }
        if self.overlap >= self.chunk_size {
            return bad(format!(
                "overlap ({}) must be smaller than chunk_size ({})",
                self.overlap, self.chunk_size
            ));
        }
        if self.patch_size == 0
            || self.target_width == 0
            || !self.target_width.is_multiple_of(self.patch_size)
        {
            return bad(format!(
                "target_width ({}) must be a positive multiple of patch_size ({})",
                self.target_width, self.patch_size
            ));
        }
        self.chunk_align.validate()
    }
}

/// Estimated bytes of one global-attention score tensor `[16, S·P, S·P]` (f32) for `s` views
/// at `h × w` with `patch`-pixel patches, `P = (h/patch)·(w/patch) + extra` tokens per view.
/// VGGT at 518×350: `P = 930`, about 3.5 GB for `S = 8`.
pub fn estimate_attention_bytes(s: usize, h: usize, w: usize, patch: usize, extra: usize) -> u64 {
    let p = (h / patch.max(1)) * (w / patch.max(1)) + extra;
    let t = (s * p) as u64;
    16 * t * t * 4
}

/// Where the time of the last [`Backbone::predict`] went.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Timings {
    /// Resizing and packing the input tensors.
    pub preprocess: Duration,
    /// Inside `Session::run`.
    pub run: Duration,
    /// Reading outputs, decoding poses, entropy, unprojection, resampling, frame changes.
    pub postprocess: Duration,
    /// Window alignment.
    pub align: Duration,
    /// The whole call.
    pub total: Duration,
    /// Windows run.
    pub windows: usize,
}

impl Timings {
    /// The share of the total spent outside `Session::run`.
    pub fn outside_fraction(&self) -> f64 {
        let t = self.total.as_secs_f64();
        if t > 0.0 {
            (t - self.run.as_secs_f64()).max(0.0) / t
        } else {
            0.0
        }
    }
}

/// One view's decoded prediction at model resolution, in its window's frame.
struct ViewRaw {
    depth: Vec<f32>,
    other_conf: Vec<f32>,
    entropy: Vec<f32>,
    cam_from_window: Rigid3,
    camera: Camera,
}

/// The decoded outputs of one window.
struct WindowOut {
    points: Vec<Vec<[f32; 3]>>,
    confidence: Vec<Vec<f32>>,
    raws: Vec<ViewRaw>,
    channels: Option<usize>,
}

/// One view's decoded output.
struct ViewOut {
    points: Vec<[f32; 3]>,
    confidence: Vec<f32>,
    raw: ViewRaw,
}

/// One view's points, confidence and other maps, waiting to be assembled.
type Slot = Option<(Vec<[f32; 3]>, Vec<f32>, ViewRaw)>;

/// A VGGT-style ONNX backbone (see the module docs).
#[derive(Debug)]
pub struct OnnxBackbone {
    session: Session,
    contract: ModelContract,
    opts: OnnxOptions,
    name: String,
    timings: Timings,
    alignment: Vec<WindowAlignment>,
    /// The input tensor's buffer, kept between calls (a fresh one page-faults every call).
    input: Vec<f32>,
    /// One resizer (with its buffers) per view slot of a window, kept between calls.
    pre: Vec<Preprocessor>,
}

fn decl(name: &str, t: &ValueType) -> TensorDecl {
    let elem = match t.tensor_type() {
        Some(TensorElementType::Float32) => ElemType::F32,
        _ => ElemType::Other,
    };
    TensorDecl {
        name: name.to_string(),
        elem,
        shape: t.tensor_shape().map(|s| s.to_vec()),
    }
}

impl OnnxBackbone {
    /// Load ONNX Runtime ([`crate::init_runtime`]) and the model at `model_path`, and check
    /// it against the contract ([`crate::contract`]).
    pub fn new(model_path: impl AsRef<Path>, opts: OnnxOptions) -> Result<Self, OnnxError> {
        opts.validate()?;
        let path = model_path.as_ref();
        // the operating system's reason (missing, not readable) rather than ONNX Runtime's
        if let Err(source) = std::fs::File::open(path) {
            return Err(OnnxError::Model {
                path: path.to_path_buf(),
                source,
            });
        }
        let rt = init_runtime()?;
        let ctx = format!("loading {}", path.display());
        // no spinning: ONNX Runtime's idle workers would busy-wait on the cores our own
        // (rayon) pre- and post-processing runs on
        let mut builder = Session::builder(&rt.env)
            .map_err(|e| OnnxError::ort(&ctx, e))?
            .with_intra_op_spinning(false)
            .map_err(|e| OnnxError::ort(&ctx, e))?
            .with_inter_op_spinning(false)
            .map_err(|e| OnnxError::ort(&ctx, e))?;
        if opts.intra_threads > 0 {
            builder = builder
                .with_intra_threads(opts.intra_threads)
                .map_err(|e| OnnxError::ort(&ctx, e))?;
        }
        let provider =
            crate::provider::register(&mut builder, opts.provider, opts.provider_strict)?;
        tracing::debug!(
            "{}: execution provider {}",
            path.display(),
            provider.ort_name()
        );
        let session = builder
            .commit_from_file(path)
            .map_err(|e| OnnxError::ort(&ctx, e))?;
        let inputs: Vec<TensorDecl> = session
            .inputs()
            .iter()
            .map(|o| decl(o.name(), o.dtype()))
            .collect();
        let outputs: Vec<TensorDecl> = session
            .outputs()
            .iter()
            .map(|o| decl(o.name(), o.dtype()))
            .collect();
        let contract = check_contract(&path.display().to_string(), &inputs, &outputs)?;
        let stem = path
            .file_stem()
            .map_or_else(|| "model".into(), |s| s.to_string_lossy().into_owned());
        tracing::info!(
            "ONNX backbone {}: {}, {}",
            path.display(),
            contract.fixed_size.map_or_else(
                || "dynamic size".to_string(),
                |(h, w)| format!("fixed {w}x{h}")
            ),
            if contract.has_features {
                "with head features (entropy)"
            } else {
                "no head features (uncertainty from confidence)"
            }
        );
        Ok(Self {
            session,
            contract,
            opts,
            name: format!("onnx:{stem}"),
            timings: Timings::default(),
            alignment: Vec::new(),
            input: Vec::new(),
            pre: Vec::new(),
        })
    }

    /// What the contract check found.
    pub fn contract(&self) -> &ModelContract {
        &self.contract
    }

    pub fn options(&self) -> &OnnxOptions {
        &self.opts
    }

    /// Timings of the last `predict`.
    pub fn last_timings(&self) -> &Timings {
        &self.timings
    }

    /// The window alignments of the last `predict` (one per window).
    pub fn last_window_alignment(&self) -> &[WindowAlignment] {
        &self.alignment
    }

    /// The uncertainty source this model gives.
    pub fn uncertainty_source(&self) -> UncertaintySource {
        match (self.contract.has_features, self.contract.feature_channels) {
            (true, Some(c)) => UncertaintySource::LogitEntropy { channels: c },
            (true, None) => UncertaintySource::LogitEntropy { channels: 0 },
            (false, _) => UncertaintySource::Confidence,
        }
    }

    /// The resize plan for an input image of `w × h`.
    /// Estimated bytes of one global-attention tensor for a window of `s` views under `plan`.
    fn attention_bytes(&self, s: usize, plan: &ResizePlan) -> u64 {
        estimate_attention_bytes(
            s,
            plan.model_h,
            plan.model_w,
            self.opts.patch_size,
            self.opts.extra_tokens_per_view,
        )
    }

    /// The warning `predict` logs before running `num_views` views of `width × height` when a
    /// window's attention tensor is estimated above `memory_budget_bytes` (`None` if it fits).
    pub fn memory_warning_for(
        &self,
        num_views: usize,
        width: usize,
        height: usize,
    ) -> Result<Option<String>, OnnxError> {
        let plan = self.plan_for(width, height)?;
        let windows = plan_windows(num_views, self.opts.chunk_size, self.opts.overlap);
        let s_max = windows.iter().map(|r| r.len()).max().unwrap_or(0);
        Ok(self.memory_warning(s_max, &plan))
    }

    fn memory_warning(&self, s_max: usize, plan: &ResizePlan) -> Option<String> {
        let est = self.attention_bytes(s_max, plan);
        let gib = |b: u64| b as f64 / f64::from(1u32 << 30);
        (est > self.opts.memory_budget_bytes).then(|| {
            format!(
                "{s_max} views per window at {}x{} need about {:.1} GiB for one global-attention tensor [16, S·P, S·P] \
                 (budget {:.1} GiB); lower chunk_size if the model runs out of memory",
                plan.model_w,
                plan.model_h,
                gib(est),
                gib(self.opts.memory_budget_bytes)
            )
        })
    }

    pub fn plan_for(&self, w: usize, h: usize) -> Result<ResizePlan, OnnxError> {
        match self.contract.fixed_size {
            Some((mh, mw)) => ResizePlan::for_fixed_model(w, h, mh, mw, self.opts.patch_size),
            None => ResizePlan::vggt_crop(w, h, self.opts.target_width, self.opts.patch_size),
        }
    }

    /// Run one window. Returns its geometry (points/confidence per view) and the other per-view
    /// data, and the number of feature channels when there are features.
    fn run_window(
        &mut self,
        views: &[BackboneInput],
        plan: &ResizePlan,
        t: &mut Timings,
    ) -> Result<WindowOut, OnnxError> {
        let t0 = Instant::now();
        let (w, h) = (plan.model_w, plan.model_h);
        let (s, hw) = (views.len(), plan.model_w * plan.model_h);
        self.input.resize(s * 3 * hw, 0.0);
        if self.pre.len() < s {
            self.pre.resize_with(s, Preprocessor::default);
        }
        self.input
            .par_chunks_mut(3 * hw)
            .zip(self.pre.par_iter_mut())
            .zip(views.par_iter())
            .try_for_each(|((out, pre), v)| pre.write_chw(&v.rgb, plan, out))?;
        let tensor = TensorRef::from_array_view(([s, 3, h, w], &self.input[..]))
            .map_err(|e| OnnxError::ort("creating the input tensor", e))?;
        t.preprocess += t0.elapsed();

        let t1 = Instant::now();
        let outputs = self
            .session
            .run(ort::inputs!["images" => tensor])
            .map_err(|e| OnnxError::ort(format!("running the model on {s} views at {w}x{h}"), e))?;
        t.run += t1.elapsed();

        let t2 = Instant::now();
        let get = |name: &str, tail: &[i64]| -> Result<&[f32], OnnxError> {
            let v = outputs.get(name).ok_or_else(|| OnnxError::Contract {
                model: self.name.clone(),
                problem: format!("no output `{name}` at run time"),
            })?;
            let (shape, data) = v
                .try_extract_tensor::<f32>()
                .map_err(|e| OnnxError::ort(format!("reading output `{name}`"), e))?;
            let mut want = vec![1, s as i64];
            want.extend_from_slice(tail);
            if shape[..] != want[..] {
                return Err(OnnxError::OutputShape {
                    name: name.into(),
                    got: shape.to_vec(),
                    expected: format!("{want:?}"),
                });
            }
            Ok(data)
        };
        let (hi, wi) = (h as i64, w as i64);
        let depth = get("depth", &[hi, wi, 1])?;
        let dconf = get("depth_conf", &[hi, wi])?;
        let wpts = get("world_points", &[hi, wi, 3])?;
        let pconf = get("world_points_conf", &[hi, wi])?;
        let pose = get("pose_enc", &[9])?;
        let feats = if self.contract.has_features {
            let v = outputs
                .get(FEATURES_OUTPUT)
                .ok_or_else(|| OnnxError::Contract {
                    model: self.name.clone(),
                    problem: format!("no output `{FEATURES_OUTPUT}` at run time"),
                })?;
            let (shape, data) = v
                .try_extract_tensor::<f32>()
                .map_err(|e| OnnxError::ort(format!("reading output `{FEATURES_OUTPUT}`"), e))?;
            let ok = shape.len() == 5
                && shape[0] == 1
                && shape[1] == s as i64
                && shape[2] >= 2
                && shape[3] == hi
                && shape[4] == wi;
            if !ok {
                return Err(OnnxError::OutputShape {
                    name: FEATURES_OUTPUT.into(),
                    got: shape.to_vec(),
                    expected: format!("[1, {s}, C >= 2, {h}, {w}]"),
                });
            }
            Some((shape[2] as usize, data))
        } else {
            None
        };

        let poses = (0..s)
            .map(|i| decode_pose_enc(&pose[i * 9..i * 9 + 9], w, h))
            .collect::<Result<Vec<_>, _>>()?;
        let points_from = self.opts.points_from;
        // one task per view; the long loops inside are parallel too (rayon balances both)
        let decoded = poses
            .into_par_iter()
            .enumerate()
            .map(|(i, (cam_from_window, camera))| {
                let px = i * hw..(i + 1) * hw;
                let (conf, other) = match points_from {
                    PointSource::DepthAndCamera => (&dconf[px.clone()], &pconf[px.clone()]),
                    PointSource::PointHead => (&pconf[px.clone()], &dconf[px.clone()]),
                };
                let depth_v = par_map(&depth[px.clone()], w, valid_depth);
                let points = match points_from {
                    PointSource::DepthAndCamera => {
                        unproject_to_window(&depth_v, w, &camera, &cam_from_window)
                    }
                    PointSource::PointHead => {
                        let mut p = vec![[0.0f32; 3]; hw];
                        p.par_chunks_mut(ROWS_PER_TASK * w)
                            .zip(
                                wpts[i * hw * 3..(i + 1) * hw * 3]
                                    .par_chunks(ROWS_PER_TASK * w * 3),
                            )
                            .for_each(|(o, src)| {
                                for (o, q) in o.iter_mut().zip(src.chunks_exact(3)) {
                                    *o = [q[0], q[1], q[2]];
                                }
                            });
                        p
                    }
                };
                let entropy = match feats {
                    Some((c, data)) => {
                        let mut e = vec![0.0f32; hw];
                        entropy_channel_major(&data[i * c * hw..(i + 1) * c * hw], c, &mut e)?;
                        e
                    }
                    None => par_map(conf, w, uncertainty_from_confidence),
                };
                Ok(ViewOut {
                    points,
                    confidence: conf.to_vec(),
                    raw: ViewRaw {
                        depth: depth_v,
                        other_conf: other.to_vec(),
                        entropy,
                        cam_from_window,
                        camera,
                    },
                })
            })
            .collect::<Result<Vec<ViewOut>, OnnxError>>()?;
        let mut all_points = Vec::with_capacity(s);
        let mut all_conf = Vec::with_capacity(s);
        let mut raws = Vec::with_capacity(s);
        for v in decoded {
            all_points.push(v.points);
            all_conf.push(v.confidence);
            raws.push(v.raw);
        }
        t.postprocess += t2.elapsed();
        Ok(WindowOut {
            points: all_points,
            confidence: all_conf,
            raws,
            channels: feats.map(|f| f.0),
        })
    }
}

/// Rows of a model-resolution map per parallel task.
const ROWS_PER_TASK: usize = 16;

/// `f` of every element of a map `w` wide, in parallel over row bands.
fn par_map(src: &[f32], w: usize, f: impl Fn(f32) -> f32 + Sync) -> Vec<f32> {
    let mut out = vec![0.0f32; src.len()];
    out.par_chunks_mut(ROWS_PER_TASK * w.max(1))
        .zip(src.par_chunks(ROWS_PER_TASK * w.max(1)))
        .for_each(|(o, s)| {
            for (o, &v) in o.iter_mut().zip(s) {
                *o = f(v);
            }
        });
    out
}

/// A model depth, or NaN where it is not a positive finite number.
#[inline(always)]
fn valid_depth(z: f32) -> f32 {
    if z.is_finite() && z > 0.0 {
        z
    } else {
        f32::NAN
    }
}

/// Points in the window frame from depth at model resolution (COLMAP pixel centres), in f32
/// (the model's own precision). NaN depth gives NaN points (no branch: it propagates).
fn unproject_to_window(
    depth: &[f32],
    w: usize,
    cam: &Camera,
    cam_from_window: &Rigid3,
) -> Vec<[f32; 3]> {
    let window_from_cam = cam_from_window.inverse();
    let rm = window_from_cam.rotation_matrix();
    let r: [[f32; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| rm[(i, j)] as f32));
    let t = window_from_cam.translation.map(|v| v as f32);
    let xs: Vec<f32> = (0..w)
        .map(|c| ((c as f64 + 0.5 - cam.cx) / cam.fx) as f32)
        .collect();
    let (ify, cy) = (1.0 / cam.fy, cam.cy);
    let mut out = vec![[0.0f32; 3]; depth.len()];
    out.par_chunks_mut(ROWS_PER_TASK * w)
        .zip(depth.par_chunks(ROWS_PER_TASK * w))
        .enumerate()
        .for_each(|(band, (o, d))| {
            for (k, (o, d)) in o.chunks_exact_mut(w).zip(d.chunks_exact(w)).enumerate() {
                let row = band * ROWS_PER_TASK + k;
                let y = ((row as f64 + 0.5 - cy) * ify) as f32;
                let ry = [r[0][1] * y, r[1][1] * y, r[2][1] * y];
                for ((p, &z), &x) in o.iter_mut().zip(d).zip(&xs) {
                    *p = [
                        (r[0][0] * x + ry[0] + r[0][2]) * z + t.x,
                        (r[1][0] * x + ry[1] + r[1][2]) * z + t.y,
                        (r[2][0] * x + ry[2] + r[2][2]) * z + t.z,
                    ];
                }
            }
        });
    out
}

/// Resample a model-resolution map to the input resolution with the plan's lookup tables.
fn resample<T: Copy + Send + Sync>(
    src: &[T],
    model_w: usize,
    cols: &[Option<usize>],
    rows: &[Option<usize>],
    fill: T,
) -> Vec<T> {
    let iw = cols.len();
    let mut out = vec![fill; iw * rows.len()];
    out.par_chunks_mut(iw)
        .zip(rows.par_iter())
        .for_each(|(o, r)| {
            if let Some(r) = r {
                let srow = &src[r * model_w..(r + 1) * model_w];
                for (v, c) in o.iter_mut().zip(cols) {
                    if let Some(c) = c {
                        *v = srow[*c];
                    }
                }
            }
        });
    out
}

/// `p ← s R p + t` for every point, in f32 (NaN points stay NaN), in parallel.
fn sim3_in_place(t: &Sim3, points: &mut [[f32; 3]]) {
    let m = t.rotation.to_rotation_matrix().into_inner() * t.scale;
    let m: [[f32; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32));
    let tr = t.translation.map(|v| v as f32);
    points.par_chunks_mut(1 << 14).for_each(|c| {
        for p in c {
            let [x, y, z] = *p;
            *p = [
                m[0][0] * x + m[0][1] * y + m[0][2] * z + tr.x,
                m[1][0] * x + m[1][1] * y + m[1][2] * z + tr.y,
                m[2][0] * x + m[2][1] * y + m[2][2] * z + tr.z,
            ];
        }
    });
}

impl Backbone for OnnxBackbone {
    fn name(&self) -> &str {
        &self.name
    }

    /// Up to scale, in the model's own frame: the pipeline aligns it to the calibration.
    fn is_metric(&self) -> bool {
        false
    }

    /// All views in one run (windows of `chunk_size`); a failure fails every view.
    fn predict(&mut self, views: &[BackboneInput], done: &retrofit_core::Done) -> Predictions {
        let out = OnnxBackbone::predict(self, views)?;
        done(views.len() as u64);
        Ok(out.into_iter().map(Ok).collect())
    }
}

impl OnnxBackbone {
    /// Predicts every view (the model's frame and scale), as [`Backbone::predict`] without the
    /// per-view results: the ONNX backbone fails or succeeds for all views at once.
    pub fn predict(&mut self, views: &[BackboneInput]) -> Result<Vec<BackboneView>, OnnxError> {
        let start = Instant::now();
        let mut t = Timings::default();
        if views.is_empty() {
            return Err(OnnxError::Input("no views given (need at least 1)".into()));
        }
        let (iw, ih) = (views[0].rgb.width(), views[0].rgb.height());
        if let Some(v) = views
            .iter()
            .find(|v| v.rgb.width() != iw || v.rgb.height() != ih)
        {
            return Err(OnnxError::Input(format!(
                "view {} ({}) is {}x{} but view 0 is {iw}x{ih}: all views must have the same size",
                v.index,
                v.name,
                v.rgb.width(),
                v.rgb.height()
            )));
        }
        let plan = self.plan_for(iw, ih)?;
        let n = views.len();
        if n > self.opts.chunk_size && self.opts.overlap == 0 {
            return Err(OnnxError::Options(format!(
                "{n} views need chunking (chunk_size {}), which needs overlap >= 1",
                self.opts.chunk_size
            )));
        }
        let windows = plan_windows(n, self.opts.chunk_size, self.opts.overlap);
        let s_max = windows.iter().map(|r| r.len()).max().unwrap_or(0);
        match self.memory_warning(s_max, &plan) {
            Some(w) => tracing::warn!("{w}"),
            None => tracing::debug!(
                "attention memory estimate per window: {:.2} GiB",
                self.attention_bytes(s_max, &plan) as f64 / f64::from(1u32 << 30)
            ),
        }
        tracing::info!(
            "{}: {n} views, {}x{} → {}x{}, {} window(s) of <= {s_max}",
            self.name,
            iw,
            ih,
            plan.model_w,
            plan.model_h,
            windows.len()
        );

        let mut geos = Vec::with_capacity(windows.len());
        let mut raws = Vec::with_capacity(windows.len());
        let mut channels = None;
        for r in &windows {
            let wo = self.run_window(&views[r.clone()], &plan, &mut t)?;
            channels = wo.channels;
            geos.push(WindowGeometry {
                views: r.clone(),
                points: wo.points,
                confidence: wo.confidence,
            });
            raws.push(wo.raws);
        }
        t.windows = windows.len();

        let ta = Instant::now();
        let alignment = if windows.len() > 1 {
            align_windows(&geos, &self.opts.chunk_align)?
        } else {
            vec![WindowAlignment {
                world_from_window: Sim3::identity(),
                prev_from_window: Sim3::identity(),
                report: None,
            }]
        };
        t.align += ta.elapsed();

        let tp = Instant::now();
        let source = match channels {
            Some(c) => UncertaintySource::LogitEntropy { channels: c },
            None => UncertaintySource::Confidence,
        };
        let (conf_name, other_name) = match self.opts.points_from {
            PointSource::DepthAndCamera => ("depth_conf", "world_points_conf"),
            PointSource::PointHead => ("world_points_conf", "depth_conf"),
        };
        tracing::debug!("confidence = {conf_name}; uncertainty = {source:?}");
        let lookup = (self.opts.output_resolution == OutputResolution::Input
            && !plan.is_identity())
        .then(|| plan.input_to_model_lookup());
        // a view is taken from the first window that contains it
        let mut per_view: Vec<Option<(usize, usize)>> = vec![None; n];
        for (wi, r) in windows.iter().enumerate() {
            for (k, v) in r.clone().enumerate() {
                if per_view[v].is_none() {
                    per_view[v] = Some((wi, k));
                }
            }
        }
        let mut slots: Vec<Vec<Slot>> = geos
            .into_iter()
            .zip(raws)
            .map(|(g, r)| {
                g.points
                    .into_iter()
                    .zip(g.confidence)
                    .zip(r)
                    .map(|((p, c), r)| Some((p, c, r)))
                    .collect()
            })
            .collect();
        let mut result = Vec::with_capacity(n);
        for (v, input) in views.iter().enumerate() {
            let (wi, k) =
                per_view[v].ok_or_else(|| OnnxError::Input(format!("view {v} is in no window")))?;
            let (points, conf, raw) = slots[wi][k]
                .take()
                .ok_or_else(|| OnnxError::Input(format!("view {v} taken twice")))?;
            let world_from_window = alignment[wi].world_from_window;
            let (mut points, mut depth) = (points, raw.depth);
            if wi != 0 {
                sim3_in_place(&world_from_window, &mut points);
                let s = world_from_window.scale as f32;
                depth
                    .par_chunks_mut(1 << 14)
                    .for_each(|d| d.iter_mut().for_each(|z| *z *= s));
            }
            // cam_from_world = cam_from_window ∘ window_from_world, the camera frame scaled with it
            let cam_from_world = world_from_window.transform_cam_from_world(&raw.cam_from_window);
            let w = plan.model_w;
            let (camera, depth, points, confidence, entropy, other) = match &lookup {
                None => {
                    let cam = match self.opts.output_resolution {
                        OutputResolution::Model => raw.camera.clone(),
                        OutputResolution::Input => plan.camera_to_input(&raw.camera),
                    };
                    (cam, depth, points, conf, raw.entropy, raw.other_conf)
                }
                Some((cols, rows)) => (
                    plan.camera_to_input(&raw.camera),
                    resample(&depth, w, cols, rows, f32::NAN),
                    resample(&points, w, cols, rows, [f32::NAN; 3]),
                    resample(&conf, w, cols, rows, 0.0),
                    resample(&raw.entropy, w, cols, rows, 1.0),
                    resample(&raw.other_conf, w, cols, rows, 0.0),
                ),
            };
            let (mw, mh) = (camera.width as usize, camera.height as usize);
            let mut camera = camera;
            camera.id = input.camera.as_ref().map_or(v as u32, |c| c.id);
            result.push(BackboneView {
                index: input.index,
                depth: Map2::from_vec(mw, mh, depth)?,
                points: Map2::from_vec(mw, mh, points)?,
                confidence: Map2::from_vec(mw, mh, confidence)?,
                entropy: Map2::from_vec(mw, mh, entropy)?,
                uncertainty_source: source,
                camera,
                cam_from_world,
                extras: vec![(other_name.to_string(), Map2::from_vec(mw, mh, other)?)],
            });
        }
        t.postprocess += tp.elapsed();
        t.total = start.elapsed();
        self.timings = t;
        self.alignment = alignment;
        Ok(result)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attention_memory_estimate_matches_vggt() {
        // 518×350: 37·25 = 925 patches + 5 tokens = 930 per view; S = 8 → 16·7440²·4 B ≈ 3.54 GB
        let b = estimate_attention_bytes(8, 350, 518, 14, 5);
        assert_eq!(b, 16 * 7440 * 7440 * 4);
        assert!((b as f64 / 1e9 - 3.54).abs() < 0.01);
        assert_eq!(estimate_attention_bytes(0, 350, 518, 14, 5), 0);
    }

    #[test]
    fn options_validation() {
        assert!(OnnxOptions::default().validate().is_ok());
        for bad in [
            OnnxOptions {
                chunk_size: 0,
                ..Default::default()
            },
            OnnxOptions {
                overlap: 16,
                ..Default::default()
            },
            OnnxOptions {
                target_width: 500,
                ..Default::default()
            },
            OnnxOptions {
                patch_size: 0,
                ..Default::default()
            },
        ] {
            assert!(
                matches!(bad.validate(), Err(OnnxError::Options(_))),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn resample_reads_the_containing_model_pixel() {
        let plan = ResizePlan::vggt_crop(8, 4, 4, 2).expect("plan");
        assert_eq!((plan.model_w, plan.model_h), (4, 2));
        let (cols, rows) = plan.input_to_model_lookup();
        let src: Vec<u32> = (0..8).collect();
        let out = resample(&src, 4, &cols, &rows, 99);
        assert_eq!(
            out,
            vec![
                0, 0, 1, 1, 2, 2, 3, 3, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 4, 4, 5, 5,
                6, 6, 7, 7
            ]
        );
    }
}
