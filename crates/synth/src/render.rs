//! Camera placement and rendering: anti-aliased Lambertian images, GT depth from the centre ray.

use crate::SynthOptions;
use crate::mesh::SceneMesh;
use crate::scene::TARGET_IN_SCENE;
use crate::texture::hash_unit;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use retrofit_core::nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use retrofit_core::{Camera, Map2, Rigid3, Vec3};

/// Object id of pixels that see no surface.
pub const NO_OBJECT: u32 = u32::MAX;

/// A posed camera.
#[derive(Debug, Clone)]
pub(crate) struct View {
    pub camera: Camera,
    pub cam_from_world: Rigid3,
}

impl View {
    /// World-frame ray through continuous pixel `(u, v)`, scaled so that its camera-z component is
    /// 1: the ray parameter of a hit is its depth along the optical axis.
    #[inline]
    pub fn ray(&self, u: f64, v: f64, world_from_cam_rot: &Matrix3<f64>) -> Vec3 {
        let c = &self.camera;
        world_from_cam_rot * Vec3::new((u - c.cx) / c.fx, (v - c.cy) / c.fy, 1.0)
    }
}

/// Ring `r` of `rings`, position `j` of `n` on it, for view `i` of `total`: the views fill the
/// rings in order, as evenly as possible (the first rings take one more).
fn ring_of(i: usize, total: usize, rings: usize) -> (usize, usize, usize) {
    let base = total / rings;
    let extra = total % rings;
    let mut start = 0;
    for r in 0..rings {
        let n = base + usize::from(r < extra);
        if i < start + n {
            return (r, i - start, n);
        }
        start += n;
    }
    (rings - 1, i - start, base)
}

/// The views around the scene centre (see [`SynthOptions::num_views`]): one arc at 1.25–1.55 m
/// height when it fits 300°; otherwise rings, the first that arc and ring `r ≥ 1` at
/// `10° + 10°·r` elevation, `1 + 0.08·r` times farther, its azimuths shifted by half a step on
/// odd rings so that they fall between the lower ring's.
pub(crate) fn make_views(opts: &SynthOptions, world_from_scene: &Rigid3) -> Vec<View> {
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0xCA3E_0000_0000_0004);
    let t = Vec3::from(TARGET_IN_SCENE);
    let total = opts.num_views;
    let rings = opts.rings();
    (0..total)
        .map(|i| {
            let (ring, j, n) = ring_of(i, total, rings);
            let camera = view_camera(i, opts);
            let shift = if ring % 2 == 1 {
                0.5 * opts.view_step_deg
            } else {
                0.0
            };
            let az = (-90.0
                + (j as f64 - (n as f64 - 1.0) / 2.0) * opts.view_step_deg
                + shift
                + rng.random_range(-1.5..1.5))
            .to_radians();
            let dist = opts.view_distance_m * (1.0 + rng.random_range(-0.05..0.05));
            let jitter = rng.random_range(-0.05..0.05);
            let (dist, height) = if ring == 0 {
                (dist, 1.25 + 0.3 * (j % 2) as f64 + jitter)
            } else {
                let d = dist * (1.0 + 0.08 * ring as f64);
                let elev = (10.0 + 10.0 * ring as f64).to_radians();
                (d, t.z + d * elev.sin() + 0.15 * (j % 2) as f64 + jitter)
            };
            let dz = height - t.z;
            let rho = (dist * dist - dz * dz).max(0.25).sqrt();
            let centre = Vec3::new(t.x + rho * az.cos(), t.y + rho * az.sin(), height);
            aimed_view(camera, centre, t, world_from_scene, &mut rng)
        })
        .collect()
}

/// The pinhole camera of view `i`: `fx = focal_factor · width`, `fy` slightly different and the
/// principal point slightly off-centre.
fn view_camera(i: usize, opts: &SynthOptions) -> Camera {
    let (w, h) = (f64::from(opts.width), f64::from(opts.height));
    let fx = opts.focal_factor * w;
    Camera::pinhole(
        (i + 1) as u32,
        opts.width,
        opts.height,
        fx,
        fx * 1.0007,
        0.5 * w * 1.0062,
        0.5 * h * 0.9954,
    )
}

/// A camera at `centre` (scene frame) looking at `t` jittered by up to 10 cm per axis, rolled by
/// up to 2°, both drawn from `rng` (in that order), posed in the world frame.
fn aimed_view(
    camera: Camera,
    centre: Vec3,
    t: Vec3,
    world_from_scene: &Rigid3,
    rng: &mut ChaCha8Rng,
) -> View {
    let target = t + Vec3::new(
        rng.random_range(-0.1..0.1),
        rng.random_range(-0.1..0.1),
        rng.random_range(-0.1..0.1),
    );
    let roll = rng.random_range(-2.0f64..2.0).to_radians();
    let f = (target - centre).normalize();
    let x = f.cross(&Vec3::z()).normalize();
    let y = f.cross(&x);
    let scene_from_cam_rot = Matrix3::from_columns(&[x, y, f])
        * Rotation3::from_axis_angle(&Vec3::z_axis(), roll).matrix();
    let rot =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(scene_from_cam_rot));
    let world_from_cam = world_from_scene.compose(&Rigid3::new(rot, centre));
    View {
        camera,
        cam_from_world: world_from_cam.inverse(),
    }
}

/// What [`render_view`] produces for one view.
#[derive(Debug)]
pub(crate) struct Rendered {
    pub image: Map2<[u8; 3]>,
    pub depth: Map2<f32>,
    pub object: Map2<u32>,
}

/// Shading context shared by all views.
#[derive(Debug)]
pub(crate) struct Shader<'a> {
    pub mesh: &'a SceneMesh,
    pub light_in_world: Vec3,
    pub up_in_world: Vec3,
    pub normals: Vec<Vec3>,
}

impl<'a> Shader<'a> {
    pub fn new(mesh: &'a SceneMesh, world_from_scene: &Rigid3) -> Self {
        let light = Vec3::new(0.35, -0.55, 0.76).normalize();
        Self {
            mesh,
            light_in_world: world_from_scene.rotation * light,
            up_in_world: world_from_scene.rotation * Vec3::z(),
            normals: (0..mesh.num_triangles())
                .map(|t| mesh.triangle_normal(t as u32))
                .collect(),
        }
    }

    /// Linear RGB seen along `origin + t·dir`; `px_angle` is the angle (radians) one sample spans.
    fn shade(&self, origin: Vec3, dir: Vec3, px_angle: f64) -> ([f32; 3], Option<(f64, u32, u32)>) {
        let dn = dir.norm();
        let d = dir / dn;
        match self.mesh.cast_ray_hit(origin, dir, f64::INFINITY) {
            None => {
                let s = d.dot(&self.up_in_world).clamp(0.0, 1.0) as f32;
                ([0.78 - 0.3 * s, 0.82 - 0.2 * s, 0.9 - 0.05 * s], None)
            }
            Some(hit) => {
                let p = origin + dir * hit.t;
                let mut n = self.normals[hit.triangle as usize];
                if n.dot(&d) > 0.0 {
                    n = -n;
                }
                let cos_view = (-n.dot(&d)).max(0.2);
                let fp = hit.t * dn * px_angle / cos_view;
                let albedo = self.mesh.objects[hit.object as usize]
                    .material
                    .albedo(p, fp);
                let lambert = (0.3 + 0.7 * n.dot(&self.light_in_world).max(0.0)) as f32;
                (
                    [
                        albedo[0] * lambert,
                        albedo[1] * lambert,
                        albedo[2] * lambert,
                    ],
                    Some((hit.t, hit.triangle, hit.object)),
                )
            }
        }
    }
}

#[inline]
fn to_srgb8(c: [f32; 3]) -> [u8; 3] {
    let f = |x: f32| (x.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0 + 0.5) as u8;
    [f(c[0]), f(c[1]), f(c[2])]
}

/// Mark pixels near the projection of every thin structure's axis (conservatively, ignoring
/// occlusion): they get supersampled even where the centre rays miss a sub-pixel structure.
fn thin_structure_mask(shader: &Shader<'_>, view: &View, mask: &mut [bool]) {
    let cam = &view.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    for obj in shader.mesh.objects.iter().filter(|o| o.kind.is_thin()) {
        let radius = 0.5 * obj.thickness_m.unwrap_or(0.02);
        for seg in obj.axis_in_world.windows(2) {
            let mut a = view.cam_from_world.transform_point(&seg[0]);
            let mut b = view.cam_from_world.transform_point(&seg[1]);
            let near = 0.05;
            if a.z < near && b.z < near {
                continue;
            }
            if a.z < near {
                a = b + (a - b) * ((b.z - near) / (b.z - a.z));
            } else if b.z < near {
                b = a + (b - a) * ((a.z - near) / (a.z - b.z));
            }
            let (Some(pa), Some(pb)) = (cam.project(&a), cam.project(&b)) else {
                continue;
            };
            let r_px = (radius * cam.fx.max(cam.fy) / a.z.min(b.z) + 2.0).min(64.0);
            let len = (pb - pa).norm();
            if !len.is_finite() {
                continue;
            }
            let steps = ((len / 0.5).ceil() as usize).clamp(1, 200_000);
            let ri = r_px.ceil() as i64;
            for s in 0..=steps {
                let q = pa + (pb - pa) * (s as f64 / steps as f64);
                let (qc, qr) = (q.x.floor() as i64, q.y.floor() as i64);
                if qc < -ri || qr < -ri || qc >= w as i64 + ri || qr >= h as i64 + ri {
                    continue;
                }
                for r in (qr - ri).max(0)..=(qr + ri).min(h as i64 - 1) {
                    for c in (qc - ri).max(0)..=(qc + ri).min(w as i64 - 1) {
                        mask[r as usize * w + c as usize] = true;
                    }
                }
            }
        }
    }
}

/// Render one view. Every pixel gets the ray through its centre (GT depth and object id, plus a
/// band-limited shading sample); pixels on edges, creases and near thin structures are then
/// re-shaded with `samples_per_axis²` stratified, hash-jittered samples.
pub(crate) fn render_view(
    shader: &Shader<'_>,
    view: &View,
    samples_per_axis: u32,
    view_index: u32,
) -> Rendered {
    let cam = &view.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let world_from_cam = view.cam_from_world.inverse();
    let rot = world_from_cam.rotation_matrix();
    let origin = world_from_cam.translation;
    let px_angle = 1.0 / cam.fx.min(cam.fy);

    // pass 1: centre rays
    // per pixel: colour, depth along the ray, triangle and object hit
    type Hit = ([f32; 3], f32, u32, u32);
    let rows: Vec<Vec<Hit>> = (0..h)
        .into_par_iter()
        .map(|r| {
            (0..w)
                .map(|c| {
                    let d = view.ray(c as f64 + 0.5, r as f64 + 0.5, &rot);
                    let (rgb, hit) = shader.shade(origin, d, px_angle);
                    match hit {
                        Some((t, tri, obj)) => (rgb, t as f32, tri, obj),
                        None => (rgb, f32::INFINITY, u32::MAX, NO_OBJECT),
                    }
                })
                .collect()
        })
        .collect();
    let mut color = Vec::with_capacity(w * h);
    let mut depth = Vec::with_capacity(w * h);
    let mut tri = Vec::with_capacity(w * h);
    let mut object = Vec::with_capacity(w * h);
    for row in rows {
        for (c, d, t, o) in row {
            color.push(c);
            depth.push(d);
            tri.push(t);
            object.push(o);
        }
    }

    // pass 2: which pixels to supersample
    let mut mask = vec![false; w * h];
    if samples_per_axis > 1 {
        thin_structure_mask(shader, view, &mut mask);
        let normal_of = |t: u32| {
            if t == u32::MAX {
                Vec3::zeros()
            } else {
                shader.normals[t as usize]
            }
        };
        for r in 0..h {
            for c in 0..w {
                let i = r * w + c;
                if mask[i] {
                    continue;
                }
                let (o, z, n) = (object[i], depth[i], normal_of(tri[i]));
                'nb: for dr in -1i64..=1 {
                    for dc in -1i64..=1 {
                        let (rr, cc) = (r as i64 + dr, c as i64 + dc);
                        if rr < 0
                            || cc < 0
                            || rr >= h as i64
                            || cc >= w as i64
                            || (dr == 0 && dc == 0)
                        {
                            continue;
                        }
                        let j = rr as usize * w + cc as usize;
                        let differs = object[j] != o
                            || (o != NO_OBJECT
                                && (tri[j] != tri[i] && normal_of(tri[j]).dot(&n).abs() < 0.98
                                    || (depth[j] - z).abs() > 0.01 * z));
                        if differs {
                            mask[i] = true;
                            break 'nb;
                        }
                    }
                }
            }
        }
    }

    // pass 3: supersampling
    let n = samples_per_axis.max(1);
    let inv = 1.0 / f64::from(n);
    let sub_angle = px_angle * inv;
    let resampled: Vec<Vec<(usize, [f32; 3])>> = (0..h)
        .into_par_iter()
        .map(|r| {
            let mut out = Vec::new();
            for c in 0..w {
                if !mask[r * w + c] {
                    continue;
                }
                let mut acc = [0.0f32; 3];
                for sj in 0..n {
                    for si in 0..n {
                        let k = sj * n + si;
                        let jx = hash_unit(view_index, c as u32, r as u32, 2 * k);
                        let jy = hash_unit(view_index, c as u32, r as u32, 2 * k + 1);
                        let u = c as f64 + (f64::from(si) + jx) * inv;
                        let v = r as f64 + (f64::from(sj) + jy) * inv;
                        let (rgb, _) = shader.shade(origin, view.ray(u, v, &rot), sub_angle);
                        for q in 0..3 {
                            acc[q] += rgb[q];
                        }
                    }
                }
                let s = 1.0 / (n * n) as f32;
                out.push((r * w + c, [acc[0] * s, acc[1] * s, acc[2] * s]));
            }
            out
        })
        .collect();
    for (i, rgb) in resampled.into_iter().flatten() {
        color[i] = rgb;
    }

    let image: Vec<[u8; 3]> = color.into_iter().map(to_srgb8).collect();
    Rendered {
        image: Map2::from_vec(w, h, image).unwrap_or_else(|_| Map2::filled(w, h, [0; 3])),
        depth: Map2::from_vec(w, h, depth).unwrap_or_else(|_| Map2::filled(w, h, f32::INFINITY)),
        object: Map2::from_vec(w, h, object).unwrap_or_else(|_| Map2::filled(w, h, NO_OBJECT)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::world_from_scene;

    /// The placement before rings existed (its azimuths and heights kept verbatim; the camera
    /// and the aiming are [`view_camera`] and [`aimed_view`]), as the oracle of "N views on one
    /// arc are unchanged".
    fn make_views_single_arc_as_before(
        opts: &SynthOptions,
        world_from_scene: &Rigid3,
    ) -> Vec<View> {
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0xCA3E_0000_0000_0004);
        let t = Vec3::from(TARGET_IN_SCENE);
        let n = opts.num_views;
        (0..n)
            .map(|i| {
                let camera = view_camera(i, opts);
                let az = (-90.0
                    + (i as f64 - (n as f64 - 1.0) / 2.0) * opts.view_step_deg
                    + rng.random_range(-1.5..1.5))
                .to_radians();
                let dist = opts.view_distance_m * (1.0 + rng.random_range(-0.05..0.05));
                let height = 1.25 + 0.3 * (i % 2) as f64 + rng.random_range(-0.05..0.05);
                let dz = height - t.z;
                let rho = (dist * dist - dz * dz).max(0.25).sqrt();
                let centre = Vec3::new(t.x + rho * az.cos(), t.y + rho * az.sin(), height);
                aimed_view(camera, centre, t, world_from_scene, &mut rng)
            })
            .collect()
    }

    fn bits(v: &View) -> Vec<u64> {
        let t = &v.cam_from_world;
        let q = t.rotation.quaternion();
        [
            q.i,
            q.j,
            q.k,
            q.w,
            t.translation.x,
            t.translation.y,
            t.translation.z,
        ]
        .iter()
        .chain(&v.camera.params())
        .map(|x| x.to_bits())
        .collect()
    }

    #[test]
    fn one_arc_is_bit_identical_to_before() {
        for seed in [0u64, 1, 7] {
            let wfs = world_from_scene(seed);
            for step in [15.0, 10.0, 25.0, 45.0] {
                for n in 2..=24 {
                    let opts = SynthOptions {
                        num_views: n,
                        view_step_deg: step,
                        seed,
                        ..SynthOptions::small(320, 200)
                    };
                    if step * (n as f64 - 1.0) > 300.0 {
                        continue;
                    }
                    assert_eq!(opts.rings(), 1);
                    let new = make_views(&opts, &wfs);
                    let old = make_views_single_arc_as_before(&opts, &wfs);
                    assert_eq!(new.len(), old.len());
                    for (a, b) in new.iter().zip(&old) {
                        assert_eq!(bits(a), bits(b), "seed {seed}, step {step}, {n} views");
                    }
                }
            }
        }
    }

    #[test]
    fn rings_of_40_and_110_views_are_valid() {
        for (n, rings) in [(22usize, 2usize), (40, 2), (64, 4), (110, 6)] {
            let opts = SynthOptions {
                num_views: n,
                seed: 3,
                ..SynthOptions::small(1024, 683)
            };
            assert!(opts.validate().is_ok(), "{n} views");
            assert_eq!(opts.rings(), rings, "{n} views");
            let wfs = world_from_scene(opts.seed);
            let views = make_views(&opts, &wfs);
            assert_eq!(views.len(), n);
            let target = wfs.transform_point(&Vec3::from(TARGET_IN_SCENE));
            let centres: Vec<Vec3> = views
                .iter()
                .map(|v| v.cam_from_world.inverse_translation())
                .collect();
            for (i, v) in views.iter().enumerate() {
                // the scene centre is in front, near the image centre
                let p = v.cam_from_world.transform_point(&target);
                let px = v.camera.project(&p).expect("in front");
                let (w, h) = (f64::from(opts.width), f64::from(opts.height));
                assert!(
                    (px.x - w / 2.0).abs() < 0.15 * w && (px.y - h / 2.0).abs() < 0.15 * h,
                    "{n} views: view {i} sees the centre at {px:?}"
                );
                // at 3.5-6 m from it, above the ground
                let d = (centres[i] - target).norm();
                assert!((3.5..6.0).contains(&d), "{n} views: view {i} at {d} m");
                let in_scene = wfs.inverse().transform_point(&centres[i]);
                assert!(in_scene.z > 1.0, "view {i} below 1 m: {in_scene:?}");
                // its nearest neighbour: no duplicate, a sensible baseline
                let nn = centres
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| *k != i)
                    .map(|(_, c)| (c - centres[i]).norm())
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    (0.25..2.0).contains(&nn),
                    "{n} views: view {i}'s nearest neighbour at {nn} m"
                );
                // and the angle it makes at the centre
                let a = (centres[i] - target).normalize();
                let nn_angle = centres
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| *k != i)
                    .map(|(_, c)| a.angle(&(c - target).normalize()).to_degrees())
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    (3.0..25.0).contains(&nn_angle),
                    "{n} views: view {i}'s nearest neighbour {nn_angle}° away"
                );
            }
            // rings rise: the mean height of each ring is above the previous one's
            let mut heights = vec![Vec::new(); rings];
            for (i, c) in centres.iter().enumerate() {
                let (r, _, _) = ring_of(i, n, rings);
                heights[r].push(wfs.inverse().transform_point(c).z);
            }
            let means: Vec<f64> = heights
                .iter()
                .map(|h| h.iter().sum::<f64>() / h.len() as f64)
                .collect();
            assert!(means.windows(2).all(|m| m[1] > m[0] + 0.3), "{means:?}");
            let sizes: Vec<usize> = heights.iter().map(Vec::len).collect();
            assert!(sizes.iter().max().expect("rings") - sizes.iter().min().expect("rings") <= 1);
        }
    }

    #[test]
    fn ring_assignment_covers_every_view_once() {
        for (total, rings) in [(40, 2), (110, 6), (43, 3), (7, 1)] {
            let mut seen = vec![Vec::new(); rings];
            for i in 0..total {
                let (r, j, n) = ring_of(i, total, rings);
                assert!(j < n);
                seen[r].push(j);
            }
            for (r, s) in seen.iter().enumerate() {
                assert_eq!(*s, (0..s.len()).collect::<Vec<_>>(), "ring {r}");
            }
            assert_eq!(seen.iter().map(Vec::len).sum::<usize>(), total);
        }
    }
}
