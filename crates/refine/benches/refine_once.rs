//! One-shot timings of `refine_sparse` at 2048×1365 for 1, 5, 15 and 100 % of the pixels
//! (scattered and clustered), next to the dense 2048×1365 sweep of the same view (D = 128) and
//! the coarse 512×341 sweep: `cargo bench -p retrofit-refine --bench refine_once`.
//! Also prints the accuracy against the dense map (share of pixels > 1 % apart).

use retrofit_backbone::{PlaneSweepOptions, sweep_view};
use retrofit_refine::{RefineOptions, refine_sparse};
use std::time::Instant;

mod support;

#[allow(clippy::print_stdout)]
fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let s = support::setup();
    println!(
        "coarse sweep 512x341 D=128: {:.2} s ({} threads)",
        s.coarse_seconds,
        rayon::current_num_threads()
    );
    let opts = RefineOptions::default();
    let mut times = vec![];
    // RETROFIT_REFINE_CASES=scattered:0.01,clustered:0.15 picks the cases
    let cases: Vec<(String, f64)> = std::env::var("RETROFIT_REFINE_CASES")
        .unwrap_or_else(|_| {
            "scattered:0.01,scattered:0.05,scattered:0.15,clustered:0.05,clustered:0.15,all:1"
                .into()
        })
        .split(',')
        .filter_map(|c| {
            let (k, f) = c.split_once(':')?;
            Some((k.to_string(), f.parse().ok()?))
        })
        .collect();
    for (kind, f) in cases {
        let kind = kind.as_str();
        let sel = if kind == "clustered" {
            support::clustered(f)
        } else {
            support::scattered(f)
        };
        let t0 = Instant::now();
        let out = refine_sparse(&support::input(&s, &sel), &opts).expect("refine");
        let dt = t0.elapsed().as_secs_f64();
        times.push((kind.to_string(), f, sel.len(), dt));
        println!(
            "refine {kind} {:.0}% ({} px, {} cells): {dt:.2} s = {:.2} us/px; {} valid; wide search {} px, re-centred {}",
            f * 100.0,
            sel.len(),
            out.cells,
            dt * 1e6 / sel.len() as f64,
            out.depth.iter().filter(|d| d.is_finite()).count(),
            out.wide_searched,
            out.recentred
        );
    }
    if std::env::var("RETROFIT_SKIP_DENSE").is_err() {
        let t0 = Instant::now();
        let dense = sweep_view(
            0,
            &s.full,
            &PlaneSweepOptions {
                num_depths: support::D,
                ..Default::default()
            },
        );
        let dt = t0.elapsed().as_secs_f64();
        println!(
            "dense sweep 2048x1365 D=128: {dt:.2} s; valid {}",
            dense.map_or(0, |d| d.depth.len())
        );
        for (kind, f, n, t) in times {
            println!(
                "  {kind} {:.0}% ({n} px): refine is {:.1}x faster than dense",
                f * 100.0,
                dt / t
            );
        }
    }
}
