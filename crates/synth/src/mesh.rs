//! The scene's triangle mesh, its objects, and ray casting through parry3d.

use crate::SynthError;
use crate::texture::Material;
use parry3d::math::Vector;
use parry3d::query::{PointQuery, Ray, RayCast};
use parry3d::shape::TriMesh;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::{Rigid3, Vec3};

/// What an object of the scene is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ObjectKind {
    Ground,
    Wall,
    Box,
    Sphere,
    Plane,
    /// A vertical cylinder (thin structure).
    Pole,
    /// A thin tube along a sagging curve (thin structure).
    Cable,
    /// A railing post or rail (thin structure).
    Rail,
}

impl ObjectKind {
    /// Poles, cables and rails: the 5–20 mm structures the paper is about.
    pub fn is_thin(self) -> bool {
        matches!(self, Self::Pole | Self::Cable | Self::Rail)
    }

    /// Its name in lower case, as the scan-label sidecar writes it (`"ground"`, `"pole"`…).
    pub fn name(self) -> &'static str {
        match self {
            Self::Ground => "ground",
            Self::Wall => "wall",
            Self::Box => "box",
            Self::Sphere => "sphere",
            Self::Plane => "plane",
            Self::Pole => "pole",
            Self::Cable => "cable",
            Self::Rail => "rail",
        }
    }
}

/// One object of the scene. Its triangles are those with `triangle_object[t] == id`.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObject {
    /// Index into [`SceneMesh::objects`].
    pub id: u32,
    pub kind: ObjectKind,
    /// A readable name like `"pole1"`.
    pub name: String,
    /// Diameter in metres of a thin structure (pole, cable, rail); `None` for others.
    pub thickness_m: Option<f64>,
    /// For a thin structure, its axis as a polyline in world coordinates; empty otherwise.
    pub axis_in_world: Vec<Vec3>,
    /// Its procedural texture.
    pub material: Material,
}

/// A ray hit on the scene mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit {
    /// Ray parameter of the hit, in units of the ray direction's length.
    pub t: f64,
    /// Triangle index.
    pub triangle: u32,
    /// Object id of that triangle.
    pub object: u32,
    /// Unit geometric normal of the triangle (its winding's orientation, not flipped to the ray).
    pub normal: Vec3,
}

/// The whole scene as one triangle mesh in world coordinates.
#[derive(Debug, Clone)]
pub struct SceneMesh {
    /// Vertex positions in world coordinates (metres).
    pub vertices: Vec<[f32; 3]>,
    /// Vertex indices of each triangle.
    pub triangles: Vec<[u32; 3]>,
    /// Object id of each triangle (index into `objects`).
    pub triangle_object: Vec<u32>,
    /// The objects.
    pub objects: Vec<SceneObject>,
    trimesh: TriMesh,
}

impl SceneMesh {
    /// Build the mesh (and its BVH). `triangle_object` must have one entry per triangle, each a
    /// valid index into `objects`.
    pub fn new(
        vertices: Vec<[f32; 3]>,
        triangles: Vec<[u32; 3]>,
        triangle_object: Vec<u32>,
        objects: Vec<SceneObject>,
    ) -> Result<Self, SynthError> {
        if triangles.is_empty() {
            return Err(SynthError::Mesh("no triangles".into()));
        }
        if triangle_object.len() != triangles.len() {
            return Err(SynthError::Mesh(format!(
                "{} object ids for {} triangles",
                triangle_object.len(),
                triangles.len()
            )));
        }
        if let Some(bad) = triangle_object
            .iter()
            .find(|&&o| o as usize >= objects.len())
        {
            return Err(SynthError::Mesh(format!(
                "object id {bad} out of range ({} objects)",
                objects.len()
            )));
        }
        if vertices.iter().flatten().any(|v| !v.is_finite()) {
            return Err(SynthError::Mesh("non-finite vertex".into()));
        }
        let nv = vertices.len();
        if let Some(t) = triangles
            .iter()
            .find(|t| t.iter().any(|&i| i as usize >= nv))
        {
            return Err(SynthError::Mesh(format!(
                "triangle {t:?} indexes past {nv} vertices"
            )));
        }
        let verts: Vec<Vector> = vertices
            .iter()
            .map(|v| Vector::new(v[0], v[1], v[2]))
            .collect();
        let trimesh = TriMesh::new(verts, triangles.clone())
            .map_err(|e| SynthError::Mesh(format!("{e:?}")))?;
        Ok(Self {
            vertices,
            triangles,
            triangle_object,
            objects,
            trimesh,
        })
    }

    /// Number of triangles.
    pub fn num_triangles(&self) -> usize {
        self.triangles.len()
    }

    #[inline]
    fn vertex(&self, i: u32) -> Vec3 {
        let v = self.vertices[i as usize];
        Vec3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]))
    }

    /// The three corners of triangle `t`, in f64.
    pub fn triangle_corners(&self, t: u32) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[t as usize];
        [self.vertex(a), self.vertex(b), self.vertex(c)]
    }

    /// Unit normal of triangle `t` (by its winding).
    pub fn triangle_normal(&self, t: u32) -> Vec3 {
        let [a, b, c] = self.triangle_corners(t);
        (b - a).cross(&(c - a)).normalize()
    }

    /// Area of triangle `t` (m²).
    pub fn triangle_area(&self, t: u32) -> f64 {
        let [a, b, c] = self.triangle_corners(t);
        0.5 * (b - a).cross(&(c - a)).norm()
    }

    /// First hit of the ray `origin + t·dir`, `0 ≤ t ≤ max_t` (`t` in units of `|dir|`), with
    /// triangle, object and normal. The BVH traversal runs in f32; the hit parameter is then
    /// recomputed in f64 against the hit triangle's plane, so the hit point lies on the mesh to
    /// well below a micrometre.
    pub fn cast_ray_hit(&self, origin: Vec3, dir: Vec3, max_t: f64) -> Option<RayHit> {
        if !(origin.iter().all(|v| v.is_finite()) && dir.iter().all(|v| v.is_finite())) {
            return None;
        }
        let ray = Ray::new(
            Vector::new(origin.x as f32, origin.y as f32, origin.z as f32),
            Vector::new(dir.x as f32, dir.y as f32, dir.z as f32),
        );
        let max = if max_t.is_finite() {
            max_t as f32
        } else {
            f32::MAX
        };
        let hit = self
            .trimesh
            .cast_local_ray_and_get_normal(&ray, max, false)?;
        let tri = hit.subshape;
        if tri as usize >= self.triangles.len() {
            return None;
        }
        let [a, b, c] = self.triangle_corners(tri);
        let n = (b - a).cross(&(c - a));
        let nn = n.norm();
        let normal = if nn > 0.0 { n / nn } else { Vec3::z() };
        let denom = n.dot(&dir);
        let t32 = f64::from(hit.time_of_impact);
        let mut t = t32;
        if denom.abs() > 1e-12 * nn * dir.norm() {
            let t64 = n.dot(&(a - origin)) / denom;
            // keep the f32 answer if the refinement is far off (degenerate configurations)
            if t64.is_finite() && (t64 - t32).abs() <= 1e-3 * (1.0 + t32.abs()) {
                t = t64;
            }
        }
        if t < 0.0 || t > max_t {
            return None;
        }
        Some(RayHit {
            t,
            triangle: tri,
            object: self.triangle_object[tri as usize],
            normal,
        })
    }

    /// The ray parameter of the first hit of `origin + t·dir` with `0 ≤ t ≤ max_t`, or `None`.
    /// With a unit `dir`, `t` is the distance in metres.
    pub fn cast_ray(&self, origin: Vec3, dir: Vec3, max_t: f64) -> Option<f64> {
        self.cast_ray_hit(origin, dir, max_t).map(|h| h.t)
    }

    /// Distance from `p` to the nearest point of the mesh surface (metres).
    pub fn distance_to_point(&self, p: Vec3) -> f64 {
        let q = Vector::new(p.x as f32, p.y as f32, p.z as f32);
        let proj = self.trimesh.project_local_point(q, false);
        let c = Vec3::new(
            f64::from(proj.point.x),
            f64::from(proj.point.y),
            f64::from(proj.point.z),
        );
        (c - p).norm()
    }

    /// `n` points uniformly distributed (by area) over the surface, deterministic for `seed`.
    pub fn sample_surface(&self, n: usize, seed: u64) -> Vec<[f32; 3]> {
        let mut cum = Vec::with_capacity(self.triangles.len());
        let mut total = 0.0;
        for t in 0..self.triangles.len() {
            total += self.triangle_area(t as u32);
            cum.push(total);
        }
        if n == 0 || total <= 0.0 {
            return Vec::new();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let x: f64 = rng.random_range(0.0..total);
                let t = cum.partition_point(|&c| c <= x).min(cum.len() - 1);
                let [a, b, c] = self.triangle_corners(t as u32);
                let mut u: f64 = rng.random_range(0.0..1.0);
                let mut v: f64 = rng.random_range(0.0..1.0);
                if u + v > 1.0 {
                    u = 1.0 - u;
                    v = 1.0 - v;
                }
                let p = a + (b - a) * u + (c - a) * v;
                [p.x as f32, p.y as f32, p.z as f32]
            })
            .collect()
    }

    /// Object by id.
    pub fn object(&self, id: u32) -> Option<&SceneObject> {
        self.objects.get(id as usize)
    }
}

/// Builds a scene mesh object by object, in a local "scene" frame (z up), and moves it to world
/// coordinates with `world_from_scene` at the end.
#[derive(Debug, Default)]
pub(crate) struct MeshBuilder {
    vertices: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    triangle_object: Vec<u32>,
    objects: Vec<ObjectRecord>,
}

/// One object of a [`MeshBuilder`]: its kind, name, thickness (thin objects), axis points and
/// material, as given to `begin`.
type ObjectRecord = (ObjectKind, String, Option<f64>, Vec<Vec3>, Material);

impl MeshBuilder {
    fn begin(
        &mut self,
        kind: ObjectKind,
        name: &str,
        thickness: Option<f64>,
        axis: Vec<Vec3>,
        material: Material,
    ) -> u32 {
        self.objects
            .push((kind, name.to_string(), thickness, axis, material));
        (self.objects.len() - 1) as u32
    }

    fn vert(&mut self, p: Vec3) -> u32 {
        self.vertices.push(p);
        (self.vertices.len() - 1) as u32
    }

    fn tri(&mut self, obj: u32, a: u32, b: u32, c: u32) {
        self.triangles.push([a, b, c]);
        self.triangle_object.push(obj);
    }

    fn quad(&mut self, obj: u32, a: Vec3, b: Vec3, c: Vec3, d: Vec3) {
        let (ia, ib, ic, id) = (self.vert(a), self.vert(b), self.vert(c), self.vert(d));
        self.tri(obj, ia, ib, ic);
        self.tri(obj, ia, ic, id);
    }

    /// A flat rectangle `centre ± u ± v` (u, v are half-extent vectors).
    pub fn plane(
        &mut self,
        kind: ObjectKind,
        name: &str,
        centre: Vec3,
        u: Vec3,
        v: Vec3,
        material: Material,
    ) -> u32 {
        let o = self.begin(kind, name, None, Vec::new(), material);
        self.quad(
            o,
            centre - u - v,
            centre + u - v,
            centre + u + v,
            centre - u + v,
        );
        o
    }

    /// A box with half sizes `half`, rotated by `yaw` about z, centred at `centre`.
    pub fn cuboid(
        &mut self,
        kind: ObjectKind,
        name: &str,
        centre: Vec3,
        half: Vec3,
        yaw: f64,
        material: Material,
    ) -> u32 {
        let o = self.begin(kind, name, None, Vec::new(), material);
        let (s, c) = yaw.sin_cos();
        let ex = Vec3::new(c, s, 0.0) * half.x;
        let ey = Vec3::new(-s, c, 0.0) * half.y;
        let ez = Vec3::z() * half.z;
        let p = |sx: f64, sy: f64, sz: f64| centre + ex * sx + ey * sy + ez * sz;
        // six outward-facing faces
        self.quad(
            o,
            p(-1., -1., -1.),
            p(-1., 1., -1.),
            p(1., 1., -1.),
            p(1., -1., -1.),
        );
        self.quad(
            o,
            p(-1., -1., 1.),
            p(1., -1., 1.),
            p(1., 1., 1.),
            p(-1., 1., 1.),
        );
        self.quad(
            o,
            p(-1., -1., -1.),
            p(1., -1., -1.),
            p(1., -1., 1.),
            p(-1., -1., 1.),
        );
        self.quad(
            o,
            p(1., 1., -1.),
            p(-1., 1., -1.),
            p(-1., 1., 1.),
            p(1., 1., 1.),
        );
        self.quad(
            o,
            p(-1., 1., -1.),
            p(-1., -1., -1.),
            p(-1., -1., 1.),
            p(-1., 1., 1.),
        );
        self.quad(
            o,
            p(1., -1., -1.),
            p(1., 1., -1.),
            p(1., 1., 1.),
            p(1., -1., 1.),
        );
        o
    }

    /// A UV sphere.
    pub fn sphere(&mut self, name: &str, centre: Vec3, radius: f64, material: Material) -> u32 {
        let o = self.begin(ObjectKind::Sphere, name, None, Vec::new(), material);
        let (nu, nv) = (48usize, 24usize);
        let base = self.vertices.len() as u32;
        for j in 0..=nv {
            let th = std::f64::consts::PI * j as f64 / nv as f64;
            for i in 0..nu {
                let ph = std::f64::consts::TAU * i as f64 / nu as f64;
                self.vert(
                    centre + radius * Vec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()),
                );
            }
        }
        let idx = |i: usize, j: usize| base + (j * nu + i % nu) as u32;
        for j in 0..nv {
            for i in 0..nu {
                let (a, b, c, d) = (idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1));
                if j != 0 {
                    self.tri(o, a, c, b);
                }
                if j != nv - 1 {
                    self.tri(o, a, d, c);
                }
            }
        }
        o
    }

    /// A tube of diameter `diameter` along the polyline `axis` (at least two points), closed with
    /// flat caps. Used for poles, cables and rails.
    pub fn tube(
        &mut self,
        kind: ObjectKind,
        name: &str,
        axis: &[Vec3],
        diameter: f64,
        material: Material,
    ) -> u32 {
        let o = self.begin(kind, name, Some(diameter), axis.to_vec(), material);
        if axis.len() < 2 {
            return o;
        }
        let r = 0.5 * diameter;
        let seg = 16usize;
        // parallel-transport frames along the polyline
        let tangent = |k: usize| -> Vec3 {
            let a = axis[k.saturating_sub(1)];
            let b = axis[(k + 1).min(axis.len() - 1)];
            (b - a).normalize()
        };
        let t0 = tangent(0);
        let helper = if t0.z.abs() < 0.9 {
            Vec3::z()
        } else {
            Vec3::x()
        };
        let mut n = t0.cross(&helper).normalize();
        let mut rings = Vec::with_capacity(axis.len());
        for (k, &centre) in axis.iter().enumerate() {
            let t = tangent(k);
            n = (n - t * n.dot(&t)).normalize();
            let b = t.cross(&n);
            let first = self.vertices.len() as u32;
            for i in 0..seg {
                let ph = std::f64::consts::TAU * i as f64 / seg as f64;
                self.vert(centre + r * (n * ph.cos() + b * ph.sin()));
            }
            rings.push(first);
        }
        for k in 0..axis.len() - 1 {
            let (r0, r1) = (rings[k], rings[k + 1]);
            for i in 0..seg {
                let j = (i + 1) % seg;
                let (a, b, c, d) = (r0 + i as u32, r0 + j as u32, r1 + j as u32, r1 + i as u32);
                self.tri(o, a, b, c);
                self.tri(o, a, c, d);
            }
        }
        for (k, ring) in [(0usize, rings[0]), (axis.len() - 1, rings[axis.len() - 1])] {
            let c = self.vert(axis[k]);
            for i in 0..seg {
                let j = (i + 1) % seg;
                if k == 0 {
                    self.tri(o, c, ring + j as u32, ring + i as u32);
                } else {
                    self.tri(o, c, ring + i as u32, ring + j as u32);
                }
            }
        }
        o
    }

    /// Move everything to world coordinates and build the BVH.
    pub fn build(self, world_from_scene: &Rigid3) -> Result<SceneMesh, SynthError> {
        let vertices = self
            .vertices
            .iter()
            .map(|p| {
                let q = world_from_scene.transform_point(p);
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        let objects = self
            .objects
            .into_iter()
            .enumerate()
            .map(
                |(i, (kind, name, thickness_m, axis, material))| SceneObject {
                    id: i as u32,
                    kind,
                    name,
                    thickness_m,
                    axis_in_world: axis
                        .iter()
                        .map(|p| world_from_scene.transform_point(p))
                        .collect(),
                    material,
                },
            )
            .collect();
        SceneMesh::new(vertices, self.triangles, self.triangle_object, objects)
    }
}

/// Points along a sagging cable from `a` to `b` (parabolic sag of `sag` metres at the middle,
/// along −z), `n` segments.
pub(crate) fn sagging_curve(a: Vec3, b: Vec3, sag: f64, n: usize) -> Vec<Vec3> {
    (0..=n)
        .map(|k| {
            let s = k as f64 / n as f64;
            a + (b - a) * s - Vec3::z() * (4.0 * sag * s * (1.0 - s))
        })
        .collect()
}
