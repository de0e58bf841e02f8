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
// The benchmark's result is one JSON line on stdout.
#![allow(clippy::print_stdout)]

use rayon::prelude::*;
use retrofit_core::nalgebra::UnitQuaternion;
use retrofit_core::{Rigid3, Vec3};
use retrofit_eval::{Eth3dOptions, GtScan, NnOptions, evaluate_eth3d_owned, evaluate_nn_owned};
use std::time::Instant;

use retrofit_testkit::room::{SCANNERS, global_from_room, gt_global, recon, scan_point};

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
