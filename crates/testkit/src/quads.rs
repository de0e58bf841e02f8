//! Synthetic scenes with exact ground truth: planar rectangles, pinhole cameras, depth maps by
//! ray–rectangle intersection. Used by the fusion tests and benchmark.

use rayon::prelude::*;
use retrofit_core::nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use retrofit_core::{Camera, Map2, Rigid3, Vec3};

/// A planar rectangle `centre + a·u + b·v`, `|a| <= half_u`, `|b| <= half_v` (`u ⟂ v`, unit).
#[derive(Debug, Clone, Copy)]
pub struct Quad {
    pub centre: Vec3,
    pub u: Vec3,
    pub v: Vec3,
    pub half_u: f64,
    pub half_v: f64,
    pub rgb: [u8; 3],
}

impl Quad {
    pub fn new(centre: Vec3, u: Vec3, v: Vec3, half_u: f64, half_v: f64, rgb: [u8; 3]) -> Self {
        let u = u.normalize();
        let v = (v - u * u.dot(&v)).normalize();
        Self {
            centre,
            u,
            v,
            half_u,
            half_v,
            rgb,
        }
    }

    pub fn normal(&self) -> Vec3 {
        self.u.cross(&self.v)
    }

    /// Ray parameter `t > 0` of the hit of `o + t·dir`, if any.
    pub fn intersect(&self, o: &Vec3, dir: &Vec3) -> Option<f64> {
        let n = self.normal();
        let den = n.dot(dir);
        if den.abs() < 1e-12 {
            return None;
        }
        let t = n.dot(&(self.centre - o)) / den;
        if t <= 0.0 {
            return None;
        }
        let q = o + dir * t - self.centre;
        (q.dot(&self.u).abs() <= self.half_u && q.dot(&self.v).abs() <= self.half_v).then_some(t)
    }

    /// Euclidean distance from `p` to the rectangle.
    pub fn distance(&self, p: &Vec3) -> f64 {
        let q = p - self.centre;
        let a = q.dot(&self.u).clamp(-self.half_u, self.half_u);
        let b = q.dot(&self.v).clamp(-self.half_v, self.half_v);
        (q - self.u * a - self.v * b).norm()
    }
}

#[derive(Debug, Clone, Default)]
pub struct Scene {
    pub quads: Vec<Quad>,
}

impl Scene {
    pub fn distance(&self, p: &Vec3) -> f64 {
        self.quads
            .iter()
            .map(|q| q.distance(p))
            .fold(f64::INFINITY, f64::min)
    }

    /// Depth along the optical axis of the first hit, and the hit quad's index.
    pub fn trace(&self, o: &Vec3, dir_world: &Vec3) -> Option<(f64, usize)> {
        let mut best: Option<(f64, usize)> = None;
        for (k, q) in self.quads.iter().enumerate() {
            if let Some(t) = q.intersect(o, dir_world)
                && best.is_none_or(|(bt, _)| t < bt)
            {
                best = Some((t, k));
            }
        }
        best
    }

    /// Exact depth map (`miss` where no quad is hit) and colours of `cam` at `cam_from_world`.
    pub fn render(
        &self,
        cam: &Camera,
        cam_from_world: &Rigid3,
        miss: f32,
    ) -> (Map2<f32>, Map2<[u8; 3]>) {
        let (w, h) = (cam.width as usize, cam.height as usize);
        let world_from_cam = cam_from_world.inverse();
        let r = world_from_cam.rotation_matrix();
        let o = world_from_cam.translation;
        let rows: Vec<(Vec<f32>, Vec<[u8; 3]>)> = (0..h)
            .into_par_iter()
            .map(|row| {
                let mut d = Vec::with_capacity(w);
                let mut c = Vec::with_capacity(w);
                for col in 0..w {
                    // camera-frame direction with z = 1: the ray parameter is the depth
                    let dc = Vec3::new(
                        (col as f64 + 0.5 - cam.cx) / cam.fx,
                        (row as f64 + 0.5 - cam.cy) / cam.fy,
                        1.0,
                    );
                    let dw = r * dc;
                    match self.trace(&o, &dw) {
                        Some((t, k)) => {
                            d.push(t as f32);
                            c.push(self.quads[k].rgb);
                        }
                        None => {
                            d.push(miss);
                            c.push([0, 0, 0]);
                        }
                    }
                }
                (d, c)
            })
            .collect();
        let mut depth = Vec::with_capacity(w * h);
        let mut colors = Vec::with_capacity(w * h);
        for (d, c) in rows {
            depth.extend(d);
            colors.extend(c);
        }
        (
            Map2::from_vec(w, h, depth).expect("size"),
            Map2::from_vec(w, h, colors).expect("size"),
        )
    }
}

/// `cam_from_world` of a camera at `centre` looking at `target` (OpenCV axes, `up` ≈ −y).
pub fn look_at(centre: Vec3, target: Vec3, up: Vec3) -> Rigid3 {
    let z = (target - centre).normalize();
    let x = z.cross(&up).normalize();
    let y = z.cross(&x);
    // rows of cam_from_world's rotation are the camera axes in world coordinates
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Rigid3::new(rot, -(rot * centre))
}

/// One rendered view.
#[derive(Debug, Clone)]
pub struct View {
    pub name: String,
    pub camera: Camera,
    pub cam_from_world: Rigid3,
    pub depth: Map2<f32>,
    pub colors: Map2<[u8; 3]>,
}

/// Cameras on a horizontal arc of `radius` around the origin (height `y = -height`, world y
/// down), from `-spread/2` to `+spread/2` radians, all looking at `target`.
#[allow(clippy::too_many_arguments)]
pub fn arc_views(
    scene: &Scene,
    n: usize,
    cam: &Camera,
    radius: f64,
    spread: f64,
    height: f64,
    target: Vec3,
    miss: f32,
) -> Vec<View> {
    (0..n)
        .map(|k| {
            let a = if n > 1 {
                -spread / 2.0 + spread * k as f64 / (n - 1) as f64
            } else {
                0.0
            };
            let centre = Vec3::new(radius * a.sin(), -height, -radius * a.cos());
            let pose = look_at(centre, target, Vec3::new(0.0, -1.0, 0.0));
            let (depth, colors) = scene.render(cam, &pose, miss);
            View {
                name: format!("view{k:02}"),
                camera: cam.clone(),
                cam_from_world: pose,
                depth,
                colors,
            }
        })
        .collect()
}

/// A scene of two disjoint planar rectangles at clearly different depths (no creases): a
/// tilted board in front on the left and a larger tilted wall behind on the right.
pub fn two_planes() -> Scene {
    Scene {
        quads: vec![
            Quad::new(
                Vec3::new(-0.6, 0.0, 0.0),
                Vec3::new(1.0, 0.0, 0.3),
                Vec3::new(0.0, 1.0, 0.1),
                0.5,
                0.7,
                [200, 30, 30],
            ),
            Quad::new(
                Vec3::new(0.8, 0.0, 1.5),
                Vec3::new(1.0, 0.0, -0.2),
                Vec3::new(0.0, 1.0, 0.0),
                0.7,
                1.0,
                [30, 30, 200],
            ),
        ],
    }
}

/// A fronto-parallel-ish plane that fills every view of a narrow arc.
pub fn single_plane() -> Scene {
    Scene {
        quads: vec![Quad::new(
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(1.0, 0.0, 0.1),
            Vec3::new(0.0, 1.0, 0.0),
            20.0,
            20.0,
            [90, 160, 40],
        )],
    }
}
pub fn views_as_fuse<'a>(views: &'a [View]) -> Vec<retrofit_fuse::FuseView<'a>> {
    views
        .iter()
        .map(|v| retrofit_fuse::FuseView {
            name: &v.name,
            camera: &v.camera,
            cam_from_world: &v.cam_from_world,
            depth: &v.depth,
            confidence: None,
            colors: Some(&v.colors),
            neighbours: &[],
        })
        .collect()
}
