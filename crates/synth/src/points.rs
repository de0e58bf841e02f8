//! GT sparse points (points3D) with tracks, from keypoints cast in each view.

use crate::mesh::SceneMesh;
use crate::render::View;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::{Image, Map2, Point2D, Point3D, Vec2, Vec3};
use std::collections::BTreeMap;

/// A candidate 3D point and where it is seen.
#[derive(Debug)]
struct Candidate {
    p: Vec3,
    rgb: [u8; 3],
    /// (view index, xy)
    obs: Vec<(usize, Vec2)>,
}

/// Relative tolerance between a point's depth and the GT depth of the pixel it falls in.
pub(crate) const DEPTH_REL_TOL: f64 = 0.01;

/// Whether `p` is seen by `view`: it projects inside the image, the ray from the camera centre
/// to it hits nothing closer (to 1 mm), and the GT depth of the pixel it falls in agrees to
/// [`DEPTH_REL_TOL`] (no observation right on a depth edge).
fn observe(mesh: &SceneMesh, view: &View, depth: &Map2<f32>, p: &Vec3) -> Option<Vec2> {
    let pc = view.cam_from_world.transform_point(p);
    let xy = view.camera.project(&pc)?;
    if !view.camera.contains(&xy) {
        return None;
    }
    let centre = view.cam_from_world.inverse_translation();
    let dist = (p - centre).norm();
    let dir = (p - centre) / dist;
    let t = mesh.cast_ray(centre, dir, dist + 1.0)?;
    if t < dist - 1e-3 {
        return None;
    }
    let (c, r) = (xy.x.floor() as usize, xy.y.floor() as usize);
    let z = f64::from(*depth.get(c, r));
    if !z.is_finite() || (z - pc.z).abs() > DEPTH_REL_TOL * pc.z {
        return None;
    }
    Some(xy)
}

/// Cast `per_view` keypoints (one random pixel centre per cell of a regular grid) in each view,
/// keep the points seen by at least two views, and fill the model's points3D and POINTS2D
/// (both directions of the track links consistent).
pub(crate) fn make_points(
    mesh: &SceneMesh,
    views: &[View],
    depths: &[Map2<f32>],
    images_rgb: &[Map2<[u8; 3]>],
    images: &mut [Image],
    per_view: usize,
    seed: u64,
) -> BTreeMap<u64, Point3D> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9017_0000_0000_0006);
    let mut candidates = Vec::new();
    for (vi, view) in views.iter().enumerate() {
        if per_view == 0 {
            break;
        }
        let (w, h) = (view.camera.width as usize, view.camera.height as usize);
        let cell = ((w * h) as f64 / per_view as f64).sqrt().max(1.0);
        let (nc, nr) = (
            ((w as f64 / cell).floor() as usize).max(1),
            ((h as f64 / cell).floor() as usize).max(1),
        );
        let centre = view.cam_from_world.inverse_translation();
        let rot = view.cam_from_world.inverse().rotation_matrix();
        for gr in 0..nr {
            for gc in 0..nc {
                let c0 = gc * w / nc;
                let c1 = ((gc + 1) * w / nc).max(c0 + 1);
                let r0 = gr * h / nr;
                let r1 = ((gr + 1) * h / nr).max(r0 + 1);
                let c = rng.random_range(c0..c1);
                let r = rng.random_range(r0..r1);
                let z = f64::from(*depths[vi].get(c, r));
                if !z.is_finite() {
                    continue;
                }
                let xy = retrofit_core::Camera::pixel_center(c, r);
                let d = view.ray(xy.x, xy.y, &rot);
                let Some(t) = mesh.cast_ray(centre, d, f64::INFINITY) else {
                    continue;
                };
                let p = centre + d * t;
                let mut obs = vec![(vi, xy)];
                for (vj, other) in views.iter().enumerate() {
                    if vj != vi
                        && let Some(q) = observe(mesh, other, &depths[vj], &p)
                    {
                        obs.push((vj, q));
                    }
                }
                if obs.len() >= 2 {
                    candidates.push(Candidate {
                        p,
                        rgb: *images_rgb[vi].get(c, r),
                        obs,
                    });
                }
            }
        }
    }
    let mut points = BTreeMap::new();
    for (k, cand) in candidates.into_iter().enumerate() {
        let id = k as u64 + 1;
        let mut track = Vec::with_capacity(cand.obs.len());
        for (vi, xy) in cand.obs {
            let img = &mut images[vi];
            track.push((img.id, img.points2d.len() as u32));
            img.points2d.push(Point2D {
                xy,
                point3d_id: Some(id),
            });
        }
        points.insert(
            id,
            Point3D {
                id,
                p_in_world: cand.p,
                rgb: cand.rgb,
                error: 0.0,
                track,
            },
        );
    }
    points
}
