//! Evaluation at scale: time and peak memory of ETH3D and NN mode on tens of millions of
//! points, against the raw size of the point data (12 bytes per point).
//!
//! ```text
//! cargo bench -p retrofit-eval --bench scale -- eth3d 50000000 50000000
//! cargo bench -p retrofit-eval --bench scale -- nn 10000000 5000000     # GT, recon
//! ```
//!
//! Scene: the box room of `benches/eval.rs` (6 × 5 × 2.8 m, a box object, a generic rigid
//! motion), two scanners with half the GT rays each; the reconstruction is drawn from the
//! same surfaces with σ ≈ 3 mm noise, a 0.6 m hole and 5 % uniform outliers. Points are
//! generated straight into their final vectors, so the resident set before the evaluation is
//! the raw data. Prints one line per stage and a JSON summary with the peak resident set
//! (`VmHWM`), which includes the inputs.

use rayon::prelude::*;
use retrofit_core::nalgebra::UnitQuaternion;
use retrofit_core::{Rigid3, Vec3};
use retrofit_eval::{Eth3dOptions, GtScan, NnOptions, evaluate_eth3d_owned, evaluate_nn_owned};
use std::time::Instant;

#[path = "support/room.rs"]
mod room;
use room::{ROOM, cast};

const SCANNERS: [[f64; 3]; 2] = [[1.5, 1.3, 1.6], [4.7, 3.9, 1.4]];

fn global_from_room() -> Rigid3 {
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
fn scan_point(s: usize, i: usize, n: usize) -> [f32; 3] {
    let c = Vec3::from(SCANNERS[s]);
    let d = ray(i, n);
    let p = d * cast(&c, &d);
    [p.x as f32, p.y as f32, p.z as f32]
}

fn scans(num_gt: usize) -> Vec<GtScan> {
    let g = global_from_room();
    (0..2)
        .map(|s| {
            let n = num_gt / 2 + (s == 0) as usize * (num_gt % 2);
            let points_in_scan = (0..n)
                .into_par_iter()
                .map(|i| scan_point(s, i, n))
                .collect();
            GtScan {
                global_from_scan: g * Rigid3::new(
                    UnitQuaternion::identity(),
                    Vec3::from(SCANNERS[s]),
                ),
                points_in_scan,
            }
        })
        .collect()
}

/// The GT points of [`scans`] directly in the global frame (for NN mode).
fn gt_global(num_gt: usize) -> Vec<[f32; 3]> {
    let g = global_from_room();
    let mut out = Vec::with_capacity(num_gt);
    for s in 0..2 {
        let n = num_gt / 2 + (s == 0) as usize * (num_gt % 2);
        let c = Vec3::from(SCANNERS[s]);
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
fn recon(num: usize, seed: u64) -> Vec<[f32; 3]> {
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

fn status_kib(field: &str) -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with(field))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let mode = args.first().map(String::as_str).unwrap_or("nn").to_string();
    let num_gt: usize = args
        .get(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000_000);
    let num_recon: usize = args
        .get(2)
        .and_then(|v| v.parse().ok())
        .unwrap_or(5_000_000);
    let t = Instant::now();
    let (scans, gt) = if mode == "eth3d" {
        (scans(num_gt), Vec::new())
    } else {
        (Vec::new(), gt_global(num_gt))
    };
    let recon = recon(num_recon, 5);
    let gen_s = t.elapsed().as_secs_f64();
    let raw_mib = 12.0 * (num_gt + num_recon) as f64 / (1 << 20) as f64;
    let rss_before = status_kib("VmRSS:") as f64 / 1024.0;
    let hwm_before = status_kib("VmHWM:") as f64 / 1024.0;
    eprintln!(
        "{mode}: {num_gt} GT × {num_recon} recon generated in {gen_s:.1} s; raw {raw_mib:.0} MiB, RSS {rss_before:.0} MiB (peak so far {hwm_before:.0} MiB)"
    );
    let t = Instant::now();
    let (summary, extra) = match mode.as_str() {
        "eth3d" => {
            let est = retrofit_eval::eth3d_memory_bytes(num_recon, num_gt);
            let r =
                evaluate_eth3d_owned(recon, scans, &Eth3dOptions::default(), false).expect("eth3d");
            (
                format!(
                    "completeness {:?} accuracy {:?}",
                    r.completeness, r.accuracy
                ),
                est,
            )
        }
        _ => {
            let est = retrofit_eval::nn_memory_bytes(num_recon, num_gt);
            drop(scans);
            let r = evaluate_nn_owned(recon, gt, &NnOptions::default()).expect("nn");
            (
                format!(
                    "precision {:?} recall {:?} acc mean {:.5} comp mean {:.5}",
                    r.precision, r.recall, r.accuracy_mean, r.completeness_mean
                ),
                est,
            )
        }
    };
    let eval_s = t.elapsed().as_secs_f64();
    let hwm = status_kib("VmHWM:") as f64 / 1024.0;
    eprintln!("{summary}");
    println!(
        "{{\"mode\":\"{mode}\",\"num_gt\":{num_gt},\"num_recon\":{num_recon},\"generate_s\":{gen_s:.2},\"eval_s\":{eval_s:.2},\"raw_mib\":{raw_mib:.0},\"rss_before_eval_mib\":{rss_before:.0},\"peak_rss_mib\":{hwm:.0},\"peak_over_raw\":{:.2},\"estimated_extra_mib\":{:.0}}}",
        hwm / raw_mib,
        extra as f64 / (1 << 20) as f64
    );
}
