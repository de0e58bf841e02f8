//! Cross-view consistency of coarse depth maps.

use retrofit_core::{BackboneView, Camera, Map2, Vec2};

/// Relative disagreement of `view`'s coarse depth with its neighbours' coarse depths, per pixel
/// of `view.depth`.
///
/// For each pixel with a valid depth `d` (finite, > 0) the point is lifted to the world with
/// `view.camera` / `view.cam_from_world`, moved into every neighbour's camera, and compared with
/// the neighbour's depth at the nearest pixel: `e = |z − d_nb| / d_nb` where `z` is the point's
/// depth in the neighbour. The result is the lower median of `e` over the neighbours that see the
/// point with a valid depth (the minimum with two neighbours, which tolerates one occluding
/// view), capped at 1. NaN where the depth is invalid or no neighbour sees the point.
///
/// All views must share one world frame (the backbone's). The value is scale-free. Depth maps
/// whose size differs from their camera's are read with pixel coordinates scaled accordingly.
pub fn cross_view_consistency(view: &BackboneView, neighbours: &[&BackboneView]) -> Map2<f32> {
    let (w, h) = (view.depth.width(), view.depth.height());
    let (sx, sy) = map_scale(&view.camera, &view.depth);
    let world_from_cam = view.cam_from_world.inverse();
    let nbs: Vec<_> = neighbours
        .iter()
        .filter(|nb| !nb.depth.is_empty())
        .map(|nb| {
            let (nx, ny) = map_scale(&nb.camera, &nb.depth);
            (nb, nx, ny)
        })
        .collect();
    let mut errs: Vec<f32> = Vec::with_capacity(nbs.len());
    Map2::from_fn(w, h, |c, r| {
        let d = *view.depth.get(c, r);
        if !(d.is_finite() && d > 0.0) {
            return f32::NAN;
        }
        // pixel centre in the camera's continuous coordinates
        let xy = Vec2::new((c as f64 + 0.5) / sx, (r as f64 + 0.5) / sy);
        let p_in_world = world_from_cam.transform_point(&view.camera.unproject(&xy, f64::from(d)));
        errs.clear();
        for (nb, nx, ny) in &nbs {
            let p_in_nb = nb.cam_from_world.transform_point(&p_in_world);
            let Some(uv) = nb.camera.project(&p_in_nb) else {
                continue;
            };
            let (u, v) = (uv.x * nx, uv.y * ny);
            if !(u >= 0.0 && v >= 0.0) {
                continue;
            }
            let (cu, rv) = (u as usize, v as usize);
            if cu >= nb.depth.width() || rv >= nb.depth.height() {
                continue;
            }
            let dn = *nb.depth.get(cu, rv);
            if dn.is_finite() && dn > 0.0 {
                let e = ((p_in_nb.z - f64::from(dn)).abs() / f64::from(dn)) as f32;
                errs.push(e.min(1.0));
            }
        }
        if errs.is_empty() {
            return f32::NAN;
        }
        errs.sort_by(f32::total_cmp);
        errs[(errs.len() - 1) / 2]
    })
}

/// Map pixels per camera pixel along x and y.
fn map_scale(cam: &Camera, map: &Map2<f32>) -> (f64, f64) {
    (
        map.width() as f64 / f64::from(cam.width.max(1)),
        map.height() as f64 / f64::from(cam.height.max(1)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use retrofit_core::{Rigid3, UncertaintySource, Vec3};

    fn view(index: usize, depth: Map2<f32>, cam_from_world: Rigid3) -> BackboneView {
        let (w, h) = (depth.width(), depth.height());
        BackboneView {
            index,
            points: Map2::filled(w, h, [f32::NAN; 3]),
            confidence: Map2::filled(w, h, 1.0),
            entropy: Map2::filled(w, h, 0.0),
            uncertainty_source: UncertaintySource::Confidence,
            camera: Camera::pinhole(
                1,
                w as u32,
                h as u32,
                40.0,
                40.0,
                w as f64 / 2.0,
                h as f64 / 2.0,
            ),
            cam_from_world,
            extras: vec![],
            depth,
        }
    }

    #[test]
    fn fronto_parallel_plane_is_consistent_and_a_bump_is_measured() {
        // a plane at z = 5 in front of both cameras; the second camera is shifted 0.5 m along x
        let (w, h) = (48, 32);
        let plane = Map2::filled(w, h, 5.0f32);
        let right = Rigid3::new(Default::default(), Vec3::new(-0.5, 0.0, 0.0));
        let nb = view(1, plane.clone(), right);
        let v = view(0, plane.clone(), Rigid3::identity());
        let c = cross_view_consistency(&v, &[&nb]);
        let mut seen = 0;
        for (i, e) in c.as_slice().iter().enumerate() {
            // pixels whose point falls outside the neighbour are NaN, the rest exactly 0
            let col = i % w;
            // u_nb = u − 40·0.5/5 = u − 4
            if col >= 4 {
                assert!(e.abs() < 1e-6, "pixel {i}: {e}");
                seen += 1;
            } else {
                assert!(e.is_nan(), "pixel {i}: {e}");
            }
        }
        assert_eq!(seen, (w - 4) * h);

        // a patch 10 % too far: its points sit at z = 5.5 in the neighbour, which sees 5
        let bumped = Map2::from_fn(w, h, |c, r| {
            if (20..30).contains(&c) && (10..20).contains(&r) {
                5.5
            } else {
                5.0
            }
        });
        let vb = view(0, bumped, Rigid3::identity());
        let cb = cross_view_consistency(&vb, &[&nb]);
        for r in 10..20 {
            for col in 20..30 {
                assert!((cb.get(col, r) - 0.1).abs() < 1e-5, "{}", cb.get(col, r));
            }
        }
        assert!(cb.get(5, 5).abs() < 1e-6);

        // with two neighbours, one of which disagrees everywhere, the lower median ignores it
        let far = view(2, Map2::filled(w, h, 9.0), right);
        let c2 = cross_view_consistency(&v, &[&nb, &far]);
        assert!(c2.get(10, 10).abs() < 1e-6);
        // invalid depth → NaN
        let mut holes = plane.clone();
        *holes.get_mut(10, 10) = f32::NAN;
        let ch = cross_view_consistency(&view(0, holes, Rigid3::identity()), &[&nb]);
        assert!(ch.get(10, 10).is_nan());
    }
}
