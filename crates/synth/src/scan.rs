//! GT laser scans: rays over an azimuth/inclination grid from 1–2 scanner positions.

use crate::SynthOptions;
use crate::mesh::SceneMesh;
use crate::scene::TARGET_IN_SCENE;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use retrofit_core::nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use retrofit_core::{Rigid3, Vec3};
use retrofit_io::PointLabel;

/// One GT laser scan, as the ETH3D evaluator reads it.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthScan {
    /// File name in `dslr_scan_eval/`, e.g. `"scan1.ply"`.
    pub filename: String,
    /// The scan frame in world coordinates (the scanner sits at the scan frame's origin).
    pub global_from_scan: Rigid3,
    /// Hit points in scanner-local coordinates, in grid order (inclination-major).
    pub points_in_scan: Vec<[f32; 3]>,
    /// Per point (same order): the object id ([`crate::SceneObject::id`]) of the hit triangle
    /// and its unit normal in world coordinates, oriented towards the scanner.
    pub labels: Vec<PointLabel>,
}

impl SynthScan {
    /// The points in world coordinates.
    pub fn points_in_world(&self) -> Vec<Vec3> {
        self.points_in_scan
            .iter()
            .map(|p| {
                self.global_from_scan.transform_point(&Vec3::new(
                    f64::from(p[0]),
                    f64::from(p[1]),
                    f64::from(p[2]),
                ))
            })
            .collect()
    }
}

/// Scanner poses in world coordinates (`global_from_scan`): at the ends of the camera arc,
/// somewhat closer to the scene than the cameras, z roughly up and x towards the scene centre,
/// tilted by a generic small rotation.
pub(crate) fn scanner_poses(opts: &SynthOptions, world_from_scene: &Rigid3) -> Vec<Rigid3> {
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5CA2_0000_0000_0005);
    let t = Vec3::from(TARGET_IN_SCENE);
    let azimuths: &[f64] = if opts.num_scanners == 1 {
        &[-90.0]
    } else {
        &[-118.0, -62.0]
    };
    azimuths
        .iter()
        .take(opts.num_scanners)
        .map(|az_deg| {
            let az = (az_deg + rng.random_range(-3.0..3.0)).to_radians();
            let rho = 0.8 * opts.view_distance_m;
            let pos = Vec3::new(
                t.x + rho * az.cos(),
                t.y + rho * az.sin(),
                1.5 + rng.random_range(-0.1..0.1),
            );
            let to_t = t - pos;
            let x = Vec3::new(to_t.x, to_t.y, 0.0).normalize();
            let z = Vec3::z();
            let y = z.cross(&x);
            let level = Matrix3::from_columns(&[x, y, z]);
            let tilt_axis = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let tilt =
                Rotation3::from_scaled_axis(tilt_axis.normalize() * rng.random_range(0.02..0.05));
            let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                level * tilt.matrix(),
            ));
            world_from_scene.compose(&Rigid3::new(rot, pos))
        })
        .collect()
}

/// Unit direction of azimuth `az` (atan2(y, x)) and inclination `inc` (acos(z)), radians.
#[inline]
fn direction(az: f64, inc: f64) -> Vec3 {
    Vec3::new(inc.sin() * az.cos(), inc.sin() * az.sin(), inc.cos())
}

/// Cast one scan. The grid is centred on the scene centre as seen from the scanner.
pub(crate) fn cast_scan(
    mesh: &SceneMesh,
    global_from_scan: &Rigid3,
    opts: &SynthOptions,
    index: usize,
    world_from_scene: &Rigid3,
) -> SynthScan {
    let scan_from_global = global_from_scan.inverse();
    let target = scan_from_global
        .transform_point(&world_from_scene.transform_point(&Vec3::from(TARGET_IN_SCENE)));
    let r = target.norm();
    let az0 = target.y.atan2(target.x);
    let inc0 = (target.z / r).clamp(-1.0, 1.0).acos();
    let step = opts.scan_step_deg.to_radians();
    let n_az = ((opts.scan_fov_deg[0] / opts.scan_step_deg).round() as usize).max(1);
    let n_inc = ((opts.scan_fov_deg[1] / opts.scan_step_deg).round() as usize).max(1);
    let origin = global_from_scan.translation;
    let rot = global_from_scan.rotation;
    let rows: Vec<Vec<([f32; 3], PointLabel)>> = (0..n_inc)
        .into_par_iter()
        .map(|i| {
            let inc = (inc0 + (i as f64 - (n_inc as f64 - 1.0) / 2.0) * step)
                .clamp(1e-6, std::f64::consts::PI - 1e-6);
            let mut row = Vec::new();
            for a in 0..n_az {
                let az = az0 + (a as f64 - (n_az as f64 - 1.0) / 2.0) * step;
                let d = direction(az, inc);
                let dir = rot * d;
                if let Some(hit) = mesh.cast_ray_hit(origin, dir, 1.0e3) {
                    let p = d * hit.t;
                    let n = if hit.normal.dot(&dir) > 0.0 {
                        -hit.normal
                    } else {
                        hit.normal
                    };
                    let label = PointLabel {
                        primitive: hit.object,
                        normal: [n.x as f32, n.y as f32, n.z as f32],
                    };
                    row.push(([p.x as f32, p.y as f32, p.z as f32], label));
                }
            }
            row
        })
        .collect();
    let (mut points, labels): (Vec<[f32; 3]>, Vec<PointLabel>) = rows.into_iter().flatten().unzip();
    if opts.scan_noise_m > 0.0 {
        // Gaussian range noise (Box–Muller), sequential so it does not depend on threads
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ (0x0015_E000_0000_0000 + index as u64));
        for p in &mut points {
            let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
            let u2: f64 = rng.random_range(0.0..1.0);
            let g = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            let v = Vec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let range = v.norm();
            let q = v * ((range + g * opts.scan_noise_m) / range);
            *p = [q.x as f32, q.y as f32, q.z as f32];
        }
    }
    SynthScan {
        filename: format!("scan{}.ply", index + 1),
        global_from_scan: *global_from_scan,
        points_in_scan: points,
        labels,
    }
}
