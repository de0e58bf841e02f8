//! retrofit-synth: deterministic synthetic ETH3D-format scenes with exact ground truth.
//!
//! [`generate`] lays out a procedural scene (ground, walls, boxes, a sphere, and the thin
//! structures the paper is about: 5–20 mm poles, cables and railings) as one triangle mesh, puts
//! cameras on an arc around it, and ray-casts (parry3d) everything in memory:
//! - anti-aliased, procedurally textured Lambertian images;
//! - GT depth along the optical axis from the ray through each pixel centre (`+inf` on misses);
//! - GT laser scans from 1–2 scanners over an azimuth/inclination grid, in scanner-local
//!   coordinates with a generic `global_from_scan`;
//! - GT sparse points (points3D) with tracks consistent with the images' POINTS2D.
//!
//! The scene is moved to a generic world frame so that no plane lies on a voxel face. Output is
//! bit-identical for a given seed, whatever the number of rayon threads. [`write_eth3d`] writes it
//! in the ETH3D high-res layout through `retrofit-io`.

mod error;
mod mesh;
mod options;
mod points;
mod render;
mod scan;
mod scene;
mod texture;
mod write;

pub use error::SynthError;
pub use mesh::{ObjectKind, RayHit, SceneMesh, SceneObject};
pub use options::{ImageFormat, MAX_RINGS, Preset, SynthOptions};
pub use render::NO_OBJECT;
pub use scan::SynthScan;
pub use texture::{Material, Pattern};
pub use write::{CALIBRATION_DIR, GT_DEPTH_DIR, SCAN_EVAL_DIR, write_eth3d};

use retrofit_core::{Image, Map2, Rigid3, SparseModel};
use std::collections::BTreeMap;

/// A generated scene, all in memory.
#[derive(Debug, Clone)]
pub struct SynthScene {
    /// PINHOLE cameras (one per image), images (`cam_from_world`, names like
    /// `"dslr_images_undistorted/0000.png"`, relative to `<root>/images/`) and points3D (GT surface
    /// points with their tracks; each image's POINTS2D link back to them).
    pub model: SparseModel,
    /// The rendered images, in the model's image order sorted by name (image id `i + 1`).
    pub images: Vec<Map2<[u8; 3]>>,
    /// GT depth along the optical axis (metres), `+inf` where the pixel-centre ray hits nothing.
    pub gt_depth: Vec<Map2<f32>>,
    /// The object id seen by each pixel-centre ray ([`NO_OBJECT`] on misses), per view.
    pub gt_object: Vec<Map2<u32>>,
    /// GT laser scans.
    pub scans: Vec<SynthScan>,
    /// The scene mesh in world coordinates, with per-triangle object ids.
    pub mesh: SceneMesh,
    /// The z-up frame the scene was laid out in (ground plane at z = 0 there).
    pub world_from_scene: Rigid3,
}

impl SynthScene {
    /// The scan-label sidecar's content: the objects as primitives, and every scan's labels.
    pub fn scan_labels(&self) -> retrofit_io::ScanLabels {
        retrofit_io::ScanLabels {
            primitives: self
                .mesh
                .objects
                .iter()
                .map(|o| retrofit_io::Primitive {
                    id: o.id,
                    name: o.name.clone(),
                    kind: o.kind.name().to_string(),
                    thin: o.kind.is_thin(),
                    diameter_m: o.thickness_m,
                })
                .collect(),
            scans: self
                .scans
                .iter()
                .map(|s| (s.filename.clone(), s.labels.clone()))
                .collect(),
        }
    }

    /// The image names, in view order.
    pub fn image_names(&self) -> Vec<String> {
        self.model
            .images_by_name()
            .iter()
            .map(|i| i.name.clone())
            .collect()
    }
}

/// Generate a scene. Deterministic for `opts.seed`.
pub fn generate(opts: &SynthOptions) -> Result<SynthScene, SynthError> {
    opts.validate()?;
    let start = std::time::Instant::now();
    let layout = scene::build(opts.preset, opts.seed)?;
    let mesh = layout.mesh;
    let world_from_scene = layout.world_from_scene;
    let views = render::make_views(opts, &world_from_scene);
    let shader = render::Shader::new(&mesh, &world_from_scene);

    let mut images = Vec::with_capacity(views.len());
    let mut gt_depth = Vec::with_capacity(views.len());
    let mut gt_object = Vec::with_capacity(views.len());
    for (i, view) in views.iter().enumerate() {
        let r = render::render_view(&shader, view, opts.samples_per_axis, i as u32);
        images.push(r.image);
        gt_depth.push(r.depth);
        gt_object.push(r.object);
    }
    tracing::debug!(
        views = views.len(),
        secs = start.elapsed().as_secs_f64(),
        "synth: rendered"
    );

    let ext = opts.image_format.extension();
    let mut model_images: Vec<Image> = views
        .iter()
        .enumerate()
        .map(|(i, v)| Image {
            id: (i + 1) as u32,
            camera_id: v.camera.id,
            name: format!("dslr_images_undistorted/{i:04}.{ext}"),
            cam_from_world: v.cam_from_world,
            points2d: Vec::new(),
        })
        .collect();
    let points3d = points::make_points(
        &mesh,
        &views,
        &gt_depth,
        &images,
        &mut model_images,
        opts.points_per_view,
        opts.seed,
    );

    let scans = scan::scanner_poses(opts, &world_from_scene)
        .iter()
        .enumerate()
        .map(|(k, pose)| scan::cast_scan(&mesh, pose, opts, k, &world_from_scene))
        .collect::<Vec<_>>();
    tracing::info!(
        preset = %opts.preset,
        views = views.len(),
        points3d = points3d.len(),
        scan_points = scans.iter().map(|s| s.points_in_scan.len()).sum::<usize>(),
        secs = start.elapsed().as_secs_f64(),
        "synth: scene generated"
    );

    let model = SparseModel {
        cameras: views
            .iter()
            .map(|v| (v.camera.id, v.camera.clone()))
            .collect::<BTreeMap<_, _>>(),
        images: model_images.into_iter().map(|i| (i.id, i)).collect(),
        points3d,
    };
    Ok(SynthScene {
        model,
        images,
        gt_depth,
        gt_object,
        scans,
        mesh,
        world_from_scene,
    })
}
