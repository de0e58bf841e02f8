//! A Rerun recording (`.rrd`) of a reconstruction or an evaluation, written with the Rerun SDK's
//! file encoder (no viewer, no network, no analytics).
//!
//! Entity layout (everything is static, there is no timeline):
//!
//! - `world/cameras/<view>`: the view's `cam_from_world` pose as it is (COLMAP's convention), a
//!   `Transform3D` with `relation = ChildFromParent`: translation = `t_cam_from_world`, rotation =
//!   `q_cam_from_world` (xyzw); Rerun inverts it to place the camera in the world.
//! - `world/cameras/<view>/image`: `Pinhole` at the recording resolution, with the `Image` (RGB)
//!   and, as children, `depth` (final, `DepthImage`), `refined_depth` (`DepthImage`), `selected`
//!   (`SegmentationImage`, class 1) and `error` (relative error against GT depth, an RGB `Image`
//!   coloured as the report's error thumbnail: [`crate::layers::ERROR_RANGE`], 0–5 %, over the
//!   depth colour map, black where there is no GT or no depth) where the scene has GT depth.
//! - `world/cameras/<view>/backbone`: a second `Pinhole` at the backbone's resolution with
//!   `coarse_depth` (`DepthImage`), `entropy` and `score` (f32 `Image`s).
//! - `world/cloud`: the fused cloud, coloured `Points3D`, subsampled to at most `max_points`.
//! - `world/points3d`: the calibration's sparse points.
//! - `world/eval/<tolerance>/{accurate,inaccurate,unobserved}`: an ETH3D evaluation's classes.
//!
//! The file is written next to its destination under a temporary name and renamed when complete.

pub use crate::RrdOptions;
use crate::VizError;
use crate::thumbs::{fit, resample_nearest};
use re_sdk::{RecordingStream, RecordingStreamBuilder};
use re_sdk_types::archetypes::{
    AnnotationContext, DepthImage, Image, Pinhole, Points3D, SegmentationImage, Transform3D,
};
use re_sdk_types::components::{ImageFormat, TransformRelation};
use re_sdk_types::datatypes::{ChannelDatatype, ColorModel, Quaternion, Rgba32};
use retrofit_core::{Camera, Map2, Rigid3, SparseModel};
use retrofit_eval::AccuracyClass;
use retrofit_pipeline::Reconstruction;
use std::path::{Path, PathBuf};

/// What a recording holds, for the caller's summary.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RrdStats {
    pub cameras: usize,
    pub points: usize,
    pub bytes: u64,
}

/// A recording being written to a temporary file next to `path`.
struct Writer {
    rec: RecordingStream,
    tmp: PathBuf,
    path: PathBuf,
}

fn rerun_err(path: &Path, e: impl std::fmt::Display) -> VizError {
    VizError::Rerun {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

impl Writer {
    fn create(path: &Path) -> Result<Self, VizError> {
        let name = path
            .file_name()
            .ok_or_else(|| rerun_err(path, "the path has no file name"))?;
        let mut tmp_name = std::ffi::OsString::from(".");
        tmp_name.push(name);
        tmp_name.push(format!(".tmp-{}", std::process::id()));
        let tmp = path.with_file_name(tmp_name);
        let rec = RecordingStreamBuilder::new("retrofit")
            .default_enabled(true)
            .save(&tmp)
            .map_err(|e| rerun_err(path, e))?;
        if !rec.is_enabled() {
            let _ = std::fs::remove_file(&tmp);
            return Err(rerun_err(
                path,
                "the Rerun SDK is disabled by the environment (RERUN=off?)",
            ));
        }
        Ok(Self {
            rec,
            tmp,
            path: path.to_path_buf(),
        })
    }

    fn log(&self, entity: &str, what: &impl re_sdk::AsComponents) -> Result<(), VizError> {
        self.rec
            .log_static(entity, what)
            .map_err(|e| rerun_err(&self.path, e))
    }

    fn finish(self) -> Result<u64, VizError> {
        let Self { rec, tmp, path } = self;
        let flushed = rec.flush_blocking();
        drop(rec);
        if let Err(e) = flushed {
            let _ = std::fs::remove_file(&tmp);
            return Err(rerun_err(&path, e));
        }
        std::fs::rename(&tmp, &path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            rerun_err(&path, e)
        })?;
        Ok(std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0))
    }
}

/// A name usable as one entity path part.
fn entity_part(name: &str) -> String {
    let stem = Path::new(name)
        .file_stem()
        .map_or_else(|| name.to_string(), |s| s.to_string_lossy().into_owned());
    let s: String = stem
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() { "view".into() } else { s }
}

/// A `cam_from_world` pose as a Rerun transform of the camera entity below `world`: the pose
/// itself (translation `t`, rotation `q` as xyzw) with the child-from-parent relation, so that
/// the recording holds exactly the calibration's numbers.
pub fn cam_from_world_transform(cam_from_world: &Rigid3) -> Transform3D {
    let q = cam_from_world.rotation.quaternion();
    let t = &cam_from_world.translation;
    Transform3D::from_translation([t.x as f32, t.y as f32, t.z as f32])
        .with_quaternion(Quaternion::from_xyzw([
            q.i as f32, q.j as f32, q.k as f32, q.w as f32,
        ]))
        .with_relation(TransformRelation::ChildFromParent)
}

fn pinhole(c: &Camera) -> Pinhole {
    Pinhole::from_focal_length_and_resolution(
        [c.fx as f32, c.fy as f32],
        [c.width as f32, c.height as f32],
    )
    .with_principal_point([c.cx as f32, c.cy as f32])
}

fn f32_bytes(v: impl Iterator<Item = f32>) -> Vec<u8> {
    v.flat_map(f32::to_le_bytes).collect()
}

fn depth_image(d: &Map2<f32>) -> DepthImage {
    // Rerun reads 0 as "no depth".
    let bytes = f32_bytes(
        d.as_slice()
            .iter()
            .map(|&v| if v.is_finite() && v > 0.0 { v } else { 0.0 }),
    );
    DepthImage::new(
        bytes,
        ImageFormat::depth([d.width() as u32, d.height() as u32], ChannelDatatype::F32),
    )
    .with_meter(1.0)
}

fn scalar_image(m: &Map2<f32>) -> Image {
    let v: Vec<f32> = m
        .as_slice()
        .iter()
        .map(|&v| if v.is_finite() { v } else { 0.0 })
        .collect();
    Image::from_elements(&v, [m.width() as u32, m.height() as u32], ColorModel::L)
}

fn rgb_image(m: &Map2<[u8; 3]>) -> Image {
    let bytes: Vec<u8> = m.as_slice().iter().flatten().copied().collect();
    Image::from_rgb24(bytes, [m.width() as u32, m.height() as u32])
}

fn points(p: &[[f32; 3]], colors: Option<&[[u8; 3]]>, max: usize) -> Points3D {
    let idx = crate::subsample_indices(p.len(), max);
    let pts = Points3D::new(idx.iter().map(|&i| p[i]));
    match colors {
        Some(c) if c.len() == p.len() => pts.with_colors(
            idx.iter()
                .map(|&i| Rgba32::from_rgb(c[i][0], c[i][1], c[i][2])),
        ),
        _ => pts,
    }
}

/// Writes the recording of a reconstruction: cameras, per-view maps (with `errors[i]`, the
/// relative error of view `i` against GT depth, where there is one), the fused cloud and the
/// sparse points. `rec.maps` must have been kept (`ReconstructOptions::keep_maps`); without maps
/// only the cameras of the model, the cloud and the sparse points are recorded.
pub fn write_reconstruction(
    path: &Path,
    model: &SparseModel,
    rec: &Reconstruction,
    errors: &[Option<Map2<f32>>],
    opts: &RrdOptions,
) -> Result<RrdStats, VizError> {
    opts.validate()?;
    let w = Writer::create(path)?;
    w.log(
        "world/cameras",
        &AnnotationContext::new([(1, "selected", Rgba32::from_rgb(255, 0, 255))]),
    )?;
    let mut cameras = 0usize;
    let mut used = std::collections::BTreeSet::new();
    let mut unique = |name: &str| {
        let base = entity_part(name);
        let mut s = base.clone();
        let mut k = 1;
        while !used.insert(s.clone()) {
            k += 1;
            s = format!("{base}_{k}");
        }
        s
    };
    if rec.maps.is_empty() {
        for image in model.images.values() {
            let Some(cam) = model.camera_of(image) else {
                continue;
            };
            let base = format!("world/cameras/{}", unique(&image.name));
            w.log(&base, &cam_from_world_transform(&image.cam_from_world))?;
            w.log(&format!("{base}/image"), &pinhole(cam))?;
            cameras += 1;
        }
    }
    for (i, m) in rec.maps.iter().enumerate() {
        let base = format!("world/cameras/{}", unique(&m.name));
        w.log(&base, &cam_from_world_transform(&m.image.cam_from_world))?;
        // The image's own pinhole, at the recording resolution.
        let (iw, ih) = fit(m.rgb.width(), m.rgb.height(), opts.max_image_side);
        let img_cam = m.camera.rescaled(iw as u32, ih as u32);
        let img = format!("{base}/image");
        w.log(&img, &pinhole(&img_cam))?;
        w.log(&img, &rgb_image(&resample_nearest(&m.rgb, iw, ih)))?;
        // Full-resolution layers go under the image's pinhole, backbone-resolution layers under
        // a second pinhole at their own size.
        let low = format!("{base}/backbone");
        let (bw, bh) = fit(
            m.coarse_depth.width(),
            m.coarse_depth.height(),
            opts.max_image_side,
        );
        w.log(&low, &pinhole(&m.camera.rescaled(bw as u32, bh as u32)))?;
        let at = |map_w: usize| if map_w == m.rgb.width() { &img } else { &low };
        let size = |map_w: usize, map_h: usize| {
            if map_w == m.rgb.width() {
                (iw, ih)
            } else {
                fit(map_w, map_h, opts.max_image_side)
            }
        };
        let scaled_depth = |d: &Map2<f32>| {
            let (sw, sh) = size(d.width(), d.height());
            depth_image(&resample_nearest(d, sw, sh))
        };
        let scaled_scalar = |d: &Map2<f32>| {
            let (sw, sh) = size(d.width(), d.height());
            scalar_image(&resample_nearest(d, sw, sh))
        };
        w.log(
            &format!("{}/coarse_depth", at(m.coarse_depth.width())),
            &scaled_depth(&m.coarse_depth),
        )?;
        w.log(
            &format!("{}/entropy", at(m.entropy.width())),
            &scaled_scalar(&m.entropy),
        )?;
        if let Some(s) = &m.score {
            w.log(&format!("{}/score", at(s.width())), &scaled_scalar(s))?;
        }
        if let Some(sel) = &m.selected {
            let (sw, sh) = size(sel.width(), sel.height());
            let s = resample_nearest(sel, sw, sh);
            let bytes: Vec<u8> = s.as_slice().iter().map(|&b| u8::from(b)).collect();
            w.log(
                &format!("{}/selected", at(sel.width())),
                &SegmentationImage::new(
                    bytes,
                    ImageFormat::segmentation([sw as u32, sh as u32], ChannelDatatype::U8),
                ),
            )?;
        }
        if let Some(r) = &m.refined {
            w.log(
                &format!("{}/refined_depth", at(r.width())),
                &scaled_depth(r),
            )?;
        }
        w.log(
            &format!("{}/depth", at(m.depth.width())),
            &scaled_depth(&m.depth),
        )?;
        if let Some(Some(e)) = errors.get(i) {
            let (sw, sh) = size(e.width(), e.height());
            let coloured = crate::thumbs::colour(
                &resample_nearest(e, sw, sh),
                crate::layers::ERROR_RANGE,
                f32::is_finite,
            );
            w.log(&format!("{}/error", at(e.width())), &rgb_image(&coloured))?;
        }
        cameras += 1;
    }
    let cloud = &rec.cloud;
    let colors = (!cloud.colors.is_empty()).then_some(cloud.colors.as_slice());
    w.log(
        "world/cloud",
        &points(&cloud.positions, colors, opts.max_points),
    )?;
    let sparse = model.points_in_world_f32();
    let sparse_rgb: Vec<[u8; 3]> = model.points3d.values().map(|p| p.rgb).collect();
    if !sparse.is_empty() {
        w.log(
            "world/points3d",
            &points(&sparse, Some(&sparse_rgb), opts.max_points),
        )?;
    }
    let n_points = cloud.positions.len().min(opts.max_points);
    let bytes = w.finish()?;
    Ok(RrdStats {
        cameras,
        points: n_points,
        bytes,
    })
}

/// Writes the recording of an ETH3D evaluation: for each tolerance, the reconstruction's
/// accurate (green), inaccurate (red) and unobserved (blue) points, thinned together to at most
/// `max_points` per tolerance (the same points for every tolerance).
pub fn write_eval(
    path: &Path,
    recon: &[[f32; 3]],
    tolerances: &[f64],
    classes: &[Vec<AccuracyClass>],
    opts: &RrdOptions,
) -> Result<RrdStats, VizError> {
    opts.validate()?;
    if classes.len() != tolerances.len() || classes.iter().any(|c| c.len() != recon.len()) {
        return Err(rerun_err(
            path,
            "the per-point classes do not match the points and tolerances",
        ));
    }
    let w = Writer::create(path)?;
    let idx = crate::subsample_indices(recon.len(), opts.max_points);
    for (t, c) in tolerances.iter().zip(classes) {
        let tol = crate::plot::tolerance_label(*t);
        for (class, name, rgb) in [
            (AccuracyClass::Accurate, "accurate", [0u8, 200, 0]),
            (AccuracyClass::Inaccurate, "inaccurate", [220, 0, 0]),
            (AccuracyClass::Unobserved, "unobserved", [40, 80, 255]),
        ] {
            let pts: Vec<[f32; 3]> = idx
                .iter()
                .filter(|&&i| c[i] == class)
                .map(|&i| recon[i])
                .collect();
            let n = pts.len();
            w.log(
                &format!("world/eval/{tol}/{name}"),
                &Points3D::new(pts).with_colors(std::iter::repeat_n(
                    Rgba32::from_rgb(rgb[0], rgb[1], rgb[2]),
                    n,
                )),
            )?;
        }
    }
    let bytes = w.finish()?;
    Ok(RrdStats {
        cameras: 0,
        points: idx.len(),
        bytes,
    })
}
