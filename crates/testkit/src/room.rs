//! The synthetic room the evaluation benches use: a 6 × 5 × 2.8 m box room with a box object,
//! two scanners with half the GT rays each, and a reconstruction drawn from the same surfaces
//! with σ ≈ 3 mm noise, a 0.6 m hole and 5 % uniform outliers, all seeded and generated in
//! parallel straight into their final vectors.

use rayon::prelude::*;
use retrofit_core::nalgebra::UnitQuaternion;
use retrofit_core::{Rigid3, Vec3};

pub const ROOM: [f64; 3] = [6.0, 5.0, 2.8];
pub const BOX_LO: [f64; 3] = [3.5, 1.0, 0.0];
pub const BOX_HI: [f64; 3] = [4.5, 2.2, 0.9];

/// Distance along `d` from `o` (inside the room) to the first surface.
pub fn cast(o: &Vec3, d: &Vec3) -> f64 {
    let mut t = f64::INFINITY;
    for k in 0..3 {
        if d[k] > 1e-12 {
            t = t.min((ROOM[k] - o[k]) / d[k]);
        } else if d[k] < -1e-12 {
            t = t.min(-o[k] / d[k]);
        }
    }
    // slab test against the box object
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            if o[k] < BOX_LO[k] || o[k] > BOX_HI[k] {
                return t;
            }
            continue;
        }
        let a = (BOX_LO[k] - o[k]) / d[k];
        let b = (BOX_HI[k] - o[k]) / d[k];
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    if t0 <= t1 && t0 > 0.0 { t.min(t0) } else { t }
}

/// The two scanner positions in the room.
pub const SCANNERS: [[f64; 3]; 2] = [[1.5, 1.3, 1.6], [4.7, 3.9, 1.4]];

/// The room's placement in the global frame (a generic rigid motion).
pub fn global_from_room() -> Rigid3 {
    Rigid3::new(
        UnitQuaternion::from_scaled_axis(Vec3::new(0.3, -0.2, 0.7)),
        Vec3::new(12.3, -4.1, 1.7),
    )
}

/// Ray `i` of `n` of a scanner's azimuth × inclination grid, in the scanner frame.
fn ray(i: usize, n: usize) -> Vec3 {
    let n_inc = ((n as f64 / 2.0).sqrt()) as usize;
    let n_az = n.div_ceil(n_inc);
    let (a, j) = (i / n_inc, i % n_inc);
    let az = -std::f64::consts::PI + (a as f64 + 0.5) * 2.0 * std::f64::consts::PI / n_az as f64;
    let inc = 0.15 + (j as f64 + 0.5) * (std::f64::consts::PI - 0.3) / n_inc as f64;
    Vec3::new(inc.sin() * az.cos(), inc.sin() * az.sin(), inc.cos())
}

/// Surface point `i` of `n` seen from scanner `s`, in the scanner frame.
pub fn scan_point(s: usize, i: usize, n: usize) -> [f32; 3] {
    let c = Vec3::from(SCANNERS[s]);
    let d = ray(i, n);
    let p = d * cast(&c, &d);
    [p.x as f32, p.y as f32, p.z as f32]
}

/// The GT points of the two scanners' grids directly in the global frame (for NN mode).
pub fn gt_global(num_gt: usize) -> Vec<[f32; 3]> {
    let g = global_from_room();
    let mut out = Vec::with_capacity(num_gt);
    for (s, &scanner) in SCANNERS.iter().enumerate().take(2) {
        let n = num_gt / 2 + (s == 0) as usize * (num_gt % 2);
        let c = Vec3::from(scanner);
        out.par_extend((0..n).into_par_iter().map(|i| {
            let p = scan_point(s, i, n);
            let q = g.transform_point(&(c + Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64)));
            [q.x as f32, q.y as f32, q.z as f32]
        }));
    }
    out
}

/// splitmix64: a seeded, stateless uniform in [0, 1) per (seed, i, k).
fn unit(seed: u64, i: usize, k: u64) -> f64 {
    let mut z = seed
        ^ (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ k.wrapping_mul(0xd1b5_4a32_d192_ed03);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// Surface points (other rays than the GT's) with noise, a hole and 5 % outliers.
pub fn recon(num: usize, seed: u64) -> Vec<[f32; 3]> {
    let g = global_from_room();
    let hole = Vec3::new(0.0, 2.5, 1.4);
    let n_out = num / 20;
    let n_surf = num - n_out;
    let mut out = Vec::with_capacity(num);
    out.par_extend((0..num).into_par_iter().map(|i| {
        let u = |k| unit(seed, i, k);
        let p = if i < n_surf {
            // a ray between the GT rays of scanner i % 2
            let s = i % 2;
            let d =
                ray(i / 2, n_surf / 2 + 1) + Vec3::new(2e-4 * u(0) - 1e-4, 2e-4 * u(1) - 1e-4, 0.0);
            let d = d.normalize();
            let c = Vec3::from(SCANNERS[s]);
            let mut p = c + d * cast(&c, &d);
            if (p - hole).norm() < 0.6 {
                // the hole: this point becomes an outlier instead
                p = Vec3::new(u(5) * ROOM[0], u(6) * ROOM[1], u(7) * ROOM[2]);
            }
            p + Vec3::new(
                0.01 * u(2) - 0.005,
                0.01 * u(3) - 0.005,
                0.01 * u(4) - 0.005,
            )
        } else {
            Vec3::new(u(5) * ROOM[0], u(6) * ROOM[1], u(7) * ROOM[2])
        };
        let q = g.transform_point(&p);
        [q.x as f32, q.y as f32, q.z as f32]
    }));
    out
}
