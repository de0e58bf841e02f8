//! Source-view selection and depth ranges from a sparse model.

use retrofit_core::scene::percentile_range;
use retrofit_core::{Camera, Image, SparseModel, Vec2, Vec3};
use std::collections::BTreeSet;

/// Weight of a triangulation angle (degrees): rises from 0 at 0° to 1 at 5°, stays 1 up to 30°,
/// then decays (Gaussian, σ = 15°). Very small angles carry little depth information, very
/// large ones suffer from appearance change.
fn angle_weight(deg: f64) -> f64 {
    if deg < 5.0 {
        (deg / 5.0).powi(2)
    } else if deg <= 30.0 {
        1.0
    } else {
        (-((deg - 30.0) / 15.0).powi(2) / 2.0).exp()
    }
}

fn angle_deg(p: &Vec3, c1: &Vec3, c2: &Vec3) -> f64 {
    let a = c1 - p;
    let b = c2 - p;
    let d = a.norm() * b.norm();
    if d <= 0.0 {
        return 0.0;
    }
    (a.dot(&b) / d).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The ids of the 3D points seen by `image`: its 2D points' links, plus any point whose track
/// names it.
fn points_of(model: &SparseModel, image: &Image) -> BTreeSet<u64> {
    let mut s: BTreeSet<u64> = image
        .points2d
        .iter()
        .filter_map(|p| p.point3d_id)
        .filter(|id| model.points3d.contains_key(id))
        .collect();
    for p in model.points3d.values() {
        if p.track.iter().any(|&(img, _)| img == image.id) {
            s.insert(p.id);
        }
    }
    s
}

/// Score of the candidate from camera geometry alone: sample the reference frustum (a 9×7 grid
/// of rays at three depths around the scale of the camera layout) and sum, over the samples
/// that the candidate sees, the triangulation-angle weight.
fn geometry_score(model: &SparseModel, reference: &Image, cand: &Image, scale: f64) -> f64 {
    let (Some(rc), Some(cc)) = (model.camera_of(reference), model.camera_of(cand)) else {
        return 0.0;
    };
    let ref_world_from_cam = reference.cam_from_world.inverse();
    let c_ref = reference.center_in_world();
    let c_cand = cand.center_in_world();
    let mut score = 0.0;
    for &depth_factor in &[1.0, 2.0, 4.0] {
        let z = scale * depth_factor;
        for gy in 0..7 {
            for gx in 0..9 {
                let xy = Vec2::new(
                    (gx as f64 + 0.5) / 9.0 * f64::from(rc.width),
                    (gy as f64 + 0.5) / 7.0 * f64::from(rc.height),
                );
                let p_world = ref_world_from_cam.transform_point(&rc.unproject(&xy, z));
                let p_cand = cand.cam_from_world.transform_point(&p_world);
                if let Some(uv) = Camera::project(cc, &p_cand)
                    && cc.contains(&uv)
                {
                    score += angle_weight(angle_deg(&p_world, &c_ref, &c_cand));
                }
            }
        }
    }
    score
}

/// Picks up to `k` source views for `ref_image_id` among `candidates` (image ids; the reference
/// itself and ids not in the model are ignored), best first.
///
/// Primary score: over the 3D points the reference shares with the candidate, the sum of the
/// triangulation-angle weight (rising to 1 at 5°, flat to 30°, decaying after), so that many
/// well-conditioned shared points win and near-zero baselines lose. Candidates that share no
/// point (or when the model has no points) are ranked after, by a camera-geometry score: how
/// many samples of the reference frustum they see, weighted by the same angle weight.
/// Ties are broken by image id, so the result is deterministic.
pub fn select_source_views(
    model: &SparseModel,
    ref_image_id: u32,
    candidates: &[u32],
    k: usize,
) -> Vec<u32> {
    let Some(reference) = model.images.get(&ref_image_id) else {
        return Vec::new();
    };
    let c_ref = reference.center_in_world();
    let ref_points = points_of(model, reference);
    let mut cands: Vec<&Image> = candidates
        .iter()
        .copied()
        .collect::<BTreeSet<u32>>()
        .into_iter()
        .filter(|&id| id != ref_image_id)
        .filter_map(|id| model.images.get(&id))
        .collect();
    // scale of the layout for the geometry fallback: median distance to the candidates, or the
    // median depth of the sparse points when there are some
    let depths = model.point_depths_in(reference);
    let scale = percentile_range(&depths, 50.0, 50.0)
        .map(|r| r.0)
        .unwrap_or_else(|| {
            let d: Vec<f64> = cands
                .iter()
                .map(|c| (c.center_in_world() - c_ref).norm())
                .collect();
            percentile_range(&d, 50.0, 50.0).map_or(1.0, |r| r.0 * 3.0)
        });
    let mut scored: Vec<(f64, f64, u32)> = cands
        .drain(..)
        .map(|cand| {
            let c_cand = cand.center_in_world();
            let cand_points = points_of(model, cand);
            let sparse: f64 = ref_points
                .intersection(&cand_points)
                .filter_map(|id| model.points3d.get(id))
                .map(|p| angle_weight(angle_deg(&p.p_in_world, &c_ref, &c_cand)))
                .sum();
            let geom = geometry_score(model, reference, cand, scale.max(1e-9));
            (sparse, geom, cand.id)
        })
        .collect();
    scored.sort_by(|a, b| {
        b.0.total_cmp(&a.0)
            .then(b.1.total_cmp(&a.1))
            .then(a.2.cmp(&b.2))
    });
    scored.into_iter().take(k).map(|s| s.2).collect()
}

/// The depth range `(near, far)` of `image` from the sparse points it observes (its track links,
/// or the points that project into it): the 2nd–98th percentile of their depths, widened to
/// `×0.9 / ×1.1`. `None` when it sees no point in front of it.
pub fn depth_range_from_points(model: &SparseModel, image: &Image) -> Option<(f64, f64)> {
    let depths: Vec<f64> = model
        .point_depths_in(image)
        .into_iter()
        .filter(|z| z.is_finite() && *z > 0.0)
        .collect();
    let (lo, hi) = percentile_range(&depths, 2.0, 98.0)?;
    let (near, far) = (lo * 0.9, hi * 1.1);
    (near > 0.0 && far > near).then_some((near, far))
}

#[cfg(test)]
mod tests {
    use super::*;
    use retrofit_core::nalgebra::UnitQuaternion;
    use retrofit_core::{Point2D, Point3D, Rigid3};

    /// Cameras on the x axis at `xs`, all looking down +z; points on a grid at z = 5.
    fn model(xs: &[f64], with_points: bool) -> SparseModel {
        let mut m = SparseModel::default();
        m.cameras
            .insert(1, Camera::pinhole(1, 200, 150, 150.0, 150.0, 100.0, 75.0));
        for (i, &x) in xs.iter().enumerate() {
            let id = i as u32 + 1;
            let pose = Rigid3::new(UnitQuaternion::identity(), Vec3::new(-x, 0.0, 0.0));
            m.images.insert(
                id,
                Image {
                    id,
                    camera_id: 1,
                    name: format!("{id:03}.png"),
                    cam_from_world: pose,
                    points2d: vec![],
                },
            );
        }
        if with_points {
            let mut pid = 0u64;
            for gy in -3..=3 {
                for gx in -3..=3 {
                    pid += 1;
                    let p = Vec3::new(
                        f64::from(gx) * 0.5,
                        f64::from(gy) * 0.4,
                        5.0 + 0.1 * f64::from(gx),
                    );
                    let mut track = vec![];
                    for img in m.images.values_mut() {
                        let cam = &m.cameras[&1];
                        if let Some(uv) = cam.project(&img.cam_from_world.transform_point(&p))
                            && cam.contains(&uv)
                        {
                            track.push((img.id, img.points2d.len() as u32));
                            img.points2d.push(Point2D {
                                xy: uv,
                                point3d_id: Some(pid),
                            });
                        }
                    }
                    m.points3d.insert(
                        pid,
                        Point3D {
                            id: pid,
                            p_in_world: p,
                            rgb: [0; 3],
                            error: 0.5,
                            track,
                        },
                    );
                }
            }
        }
        m
    }

    #[test]
    fn prefers_moderate_triangulation_angles() {
        // reference at x = 0; candidates at 0.01 m (angle ≈ 0.1°), 1 m (≈ 11°), 2 m (≈ 22°),
        // 8 m (far off, sees few points at a large angle)
        let m = model(&[0.0, 0.01, 1.0, 2.0, 8.0], true);
        let sel = select_source_views(&m, 1, &[1, 2, 3, 4, 5], 2);
        assert_eq!(sel, vec![3, 4]);
        let all = select_source_views(&m, 1, &[5, 4, 3, 2, 1, 99], 10);
        assert_eq!(all.len(), 4);
        assert!(!all.contains(&1));
        assert_eq!(&all[..2], &[3, 4]);
        // deterministic
        assert_eq!(all, select_source_views(&m, 1, &[2, 3, 4, 5], 10));
    }

    #[test]
    fn falls_back_to_geometry_without_points() {
        let m = model(&[0.0, 0.01, 1.0, 2.0, 40.0], false);
        let sel = select_source_views(&m, 1, &[2, 3, 4, 5], 3);
        // the camera 40 m away sees nothing of the reference frustum
        assert_eq!(sel.len(), 3);
        assert!(!sel.contains(&5), "{sel:?}");
        assert_eq!(sel[0], 4, "{sel:?}");
    }

    #[test]
    fn depth_range_percentiles() {
        let m = model(&[0.0, 1.0], true);
        let img = &m.images[&1];
        let (near, far) = depth_range_from_points(&m, img).expect("points");
        // depths span 4.7 .. 5.3; 2nd/98th percentile of 49 values by nearest rank
        let mut d = m.point_depths_in(img);
        d.sort_by(f64::total_cmp);
        let lo = d[(0.02 * (d.len() - 1) as f64).round() as usize];
        let hi = d[(0.98 * (d.len() - 1) as f64).round() as usize];
        assert!((near - 0.9 * lo).abs() < 1e-12 && (far - 1.1 * hi).abs() < 1e-12);
        assert!(near < 4.7 * 0.9 + 1e-9 && far > 5.3 * 1.1 - 1e-9);
        let empty = model(&[0.0], false);
        assert_eq!(depth_range_from_points(&empty, &empty.images[&1]), None);
    }
}
