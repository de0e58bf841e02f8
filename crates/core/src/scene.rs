//! A COLMAP sparse model: cameras, images (with `cam_from_world` and 2D points) and 3D points.

use crate::{Camera, Rigid3, Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A 2D keypoint of an image, optionally linked to a 3D point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Point2D {
    /// Continuous pixel coordinates (top-left pixel centre at (0.5, 0.5)).
    pub xy: Vec2,
    pub point3d_id: Option<u64>,
}

/// A registered image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Image {
    pub id: u32,
    pub camera_id: u32,
    /// Relative to the scene's `images/` folder (ETH3D) or COLMAP's image path.
    pub name: String,
    pub cam_from_world: Rigid3,
    pub points2d: Vec<Point2D>,
}

impl Image {
    /// The projection centre in world coordinates.
    pub fn center_in_world(&self) -> Vec3 {
        self.cam_from_world.inverse_translation()
    }
}

/// A triangulated 3D point with its track of `(image_id, point2d_idx)` observations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Point3D {
    pub id: u64,
    pub p_in_world: Vec3,
    pub rgb: [u8; 3],
    pub error: f64,
    pub track: Vec<(u32, u32)>,
}

/// A COLMAP reconstruction. Keyed maps keep the ids' order deterministic.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SparseModel {
    pub cameras: BTreeMap<u32, Camera>,
    pub images: BTreeMap<u32, Image>,
    pub points3d: BTreeMap<u64, Point3D>,
}

impl SparseModel {
    /// The points' `p_in_world` in id order, in single precision (as point clouds hold them).
    pub fn points_in_world_f32(&self) -> Vec<[f32; 3]> {
        self.points3d
            .values()
            .map(|p| p.p_in_world.map(|x| x as f32).into())
            .collect()
    }
}

impl SparseModel {
    /// The camera of an image.
    pub fn camera_of(&self, image: &Image) -> Option<&Camera> {
        self.cameras.get(&image.camera_id)
    }

    /// Images sorted by name (ETH3D's convention for view order; ids are database ids).
    pub fn images_by_name(&self) -> Vec<&Image> {
        let mut v: Vec<&Image> = self.images.values().collect();
        v.sort_by(|a, b| a.name.cmp(&b.name));
        v
    }

    /// Depths along the optical axis of the 3D points observed by `image`, from its track
    /// links (or, when it has none, from every point that projects into it).
    pub fn point_depths_in(&self, image: &Image) -> Vec<f64> {
        let camera = self.camera_of(image);
        let linked: Vec<f64> = image
            .points2d
            .iter()
            .filter_map(|p| p.point3d_id)
            .filter_map(|id| self.points3d.get(&id))
            .map(|p| image.cam_from_world.transform_point(&p.p_in_world).z)
            .filter(|z| *z > 0.0)
            .collect();
        if !linked.is_empty() {
            return linked;
        }
        self.points3d
            .values()
            .filter_map(|p| {
                let pc = image.cam_from_world.transform_point(&p.p_in_world);
                let cam = camera?;
                let uv = cam.project(&pc)?;
                cam.contains(&uv).then_some(pc.z)
            })
            .collect()
    }
}

/// The `lo`-th and `hi`-th percentiles (0–100) of `values`, by nearest rank. `None` if empty.
pub fn percentile_range(values: &[f64], lo: f64, hi: f64) -> Option<(f64, f64)> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[(((p / 100.0) * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
    Some((at(lo), at(hi)))
}
