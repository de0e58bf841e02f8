//! Tiny analytic scenes for tests: textured planes rendered exactly (ray–plane intersection and
//! a procedural texture of the hit point) into pinhole views with known poses. Used by the
//! tests of retrofit-stereo, retrofit-backbone and retrofit-refine.

use retrofit_core::nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use retrofit_core::{BackboneInput, Camera, Map2, Rigid3, Vec3};

/// A plane `n · X = offset` (world frame), optionally clipped to the half-space
/// `clip.0 · X <= clip.1`, with a constant (untextured) region where `flat.0 · X > flat.1`.
#[derive(Debug, Clone)]
pub struct Plane {
    pub n: Vec3,
    pub offset: f64,
    pub clip: Option<(Vec3, f64)>,
    pub flat: Option<(Vec3, f64)>,
    pub seed: u32,
    /// Texture feature size in world units.
    pub scale: f64,
}

impl Plane {
    /// The fronto-parallel plane z = `z`.
    pub fn z(z: f64, seed: u32) -> Self {
        Self {
            n: Vec3::new(0.0, 0.0, 1.0),
            offset: z,
            clip: None,
            flat: None,
            seed,
            scale: 0.1,
        }
    }
}

fn hash(i: i64, j: i64, seed: u32) -> f64 {
    let mut h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ u64::from(seed).wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    h = h.wrapping_mul(0xC4CE_B9FE_1A85_EC53);
    h ^= h >> 33;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

fn value_noise(u: f64, v: f64, seed: u32) -> f64 {
    let (i, j) = (u.floor(), v.floor());
    let (fu, fv) = (u - i, v - j);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (su, sv) = (s(fu), s(fv));
    let (i, j) = (i as i64, j as i64);
    let a = hash(i, j, seed);
    let b = hash(i + 1, j, seed);
    let c = hash(i, j + 1, seed);
    let d = hash(i + 1, j + 1, seed);
    a + (b - a) * su + (c - a) * sv + (a - b - c + d) * su * sv
}

impl Plane {
    fn texture(&self, p: &Vec3) -> f64 {
        if let Some((m, o)) = self.flat
            && m.dot(p) > o
        {
            return 0.5;
        }
        // two in-plane axes
        let helper = if self.n.x.abs() < 0.9 {
            Vec3::x()
        } else {
            Vec3::y()
        };
        let e1 = self.n.cross(&helper).normalize();
        let e2 = self.n.cross(&e1);
        let (u, v) = (p.dot(&e1) / self.scale, p.dot(&e2) / self.scale);
        let t = 0.55 * value_noise(u, v, self.seed)
            + 0.3 * value_noise(2.1 * u, 2.1 * v, self.seed + 1)
            + 0.15 * value_noise(4.3 * u, 4.3 * v, self.seed + 2);
        0.1 + 0.8 * t
    }
}

/// `cam_from_world` of a camera at `center` looking at `target` (y down, OpenCV axes).
pub fn look_at(center: Vec3, target: Vec3) -> Rigid3 {
    let z = (target - center).normalize();
    let x = Vec3::y().cross(&z).normalize();
    let y = z.cross(&x);
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Rigid3::new(rot, -(rot * center))
}

/// Renders gray intensities and the GT depth (along the optical axis; NaN where nothing is hit)
/// with `ss × ss` supersampling of the intensity (depth at the pixel centre).
pub fn render(
    planes: &[Plane],
    cam: &Camera,
    cam_from_world: &Rigid3,
    ss: usize,
) -> (Map2<f32>, Map2<f32>) {
    let world_from_cam = cam_from_world.inverse();
    let origin = world_from_cam.translation;
    let hit = |x: f64, y: f64| -> Option<(f64, f64)> {
        let dir_cam = cam.unproject(&retrofit_core::Vec2::new(x, y), 1.0);
        let dir = world_from_cam.rotation * dir_cam;
        let mut best: Option<(f64, f64)> = None;
        for pl in planes {
            let den = pl.n.dot(&dir);
            if den.abs() < 1e-12 {
                continue;
            }
            let t = (pl.offset - pl.n.dot(&origin)) / den;
            if t <= 1e-9 {
                continue;
            }
            let p = origin + dir * t;
            if let Some((m, o)) = pl.clip
                && m.dot(&p) > o
            {
                continue;
            }
            if best.is_none_or(|b| t < b.0) {
                best = Some((t, pl.texture(&p)));
            }
        }
        best
    };
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut gray = Map2::filled(w, h, 0.0f32);
    let mut depth = Map2::filled(w, h, f32::NAN);
    for r in 0..h {
        for c in 0..w {
            let mut acc = 0.0;
            for sy in 0..ss {
                for sx in 0..ss {
                    let x = c as f64 + (sx as f64 + 0.5) / ss as f64;
                    let y = r as f64 + (sy as f64 + 0.5) / ss as f64;
                    acc += hit(x, y).map_or(0.0, |v| v.1);
                }
            }
            *gray.get_mut(c, r) = (acc / (ss * ss) as f64) as f32;
            // t is the distance along a ray with unit z in camera coordinates: t = depth
            if let Some((t, _)) = hit(c as f64 + 0.5, r as f64 + 0.5) {
                *depth.get_mut(c, r) = t as f32;
            }
        }
    }
    (gray, depth)
}

/// A gray map as RGB (all channels equal).
pub fn to_rgb(g: &Map2<f32>) -> Map2<[f32; 3]> {
    g.map(|&v| [v, v, v])
}

/// The centres of [`cross_views`]: the reference at the origin and four sources 0.35 m left and
/// right and 0.3 m up and down.
pub fn cross_centers() -> [Vec3; 5] {
    [
        Vec3::zeros(),
        Vec3::new(0.35, 0.0, 0.0),
        Vec3::new(-0.35, 0.0, 0.0),
        Vec3::new(0.0, 0.3, 0.0),
        Vec3::new(0.0, -0.3, 0.0),
    ]
}

/// Five views of `planes` with camera `cam` from [`cross_centers`], all looking at `target`,
/// rendered with `ss × ss` supersampling: view 0 is the reference with sources 1–4, each source
/// has view 0. Returns the views and the reference's GT depth.
pub fn cross_views(
    planes: &[Plane],
    cam: &Camera,
    target: Vec3,
    depth_range: (f64, f64),
    ss: usize,
) -> (Vec<BackboneInput>, Map2<f32>) {
    let mut gt = None;
    let views = cross_centers()
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let pose = look_at(*c, target);
            let (g, d) = render(planes, cam, &pose, ss);
            if i == 0 {
                gt = Some(d);
            }
            BackboneInput {
                index: i,
                name: format!("view{i}"),
                rgb: to_rgb(&g),
                camera: Some(cam.clone()),
                cam_from_world: Some(pose),
                depth_range: Some(depth_range),
                source_views: if i == 0 { vec![1, 2, 3, 4] } else { vec![0] },
            }
        })
        .collect();
    (views, gt.unwrap_or_else(|| Map2::filled(0, 0, f32::NAN)))
}
