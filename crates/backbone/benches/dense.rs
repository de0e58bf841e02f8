//! One-shot timing of the dense full-resolution sweep (the `dense` baseline), which is too slow
//! for criterion's 10 samples: `cargo bench -p retrofit-backbone --bench dense`. Prints the wall
//! time of one reference view (4 sources, D = 128) and the process's peak resident memory.
//! `RETROFIT_DENSE_SIZES=1536x1024,3072x2048` (the default) picks the sizes.

use retrofit_backbone::{PlaneSweepOptions, sweep_view};
use std::time::Instant;

use retrofit_testkit::bench_views as support;

fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

#[allow(clippy::print_stdout)]
fn main() {
    let sizes =
        std::env::var("RETROFIT_DENSE_SIZES").unwrap_or_else(|_| "1536x1024,3072x2048".into());
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let opts = PlaneSweepOptions::default();
    for s in sizes.split(',') {
        let Some((w, h)) = s.split_once('x') else {
            continue;
        };
        let (Ok(w), Ok(h)) = (w.parse::<u32>(), h.parse::<u32>()) else {
            continue;
        };
        let views = support::inputs(w, h);
        let before = peak_rss_mb().unwrap_or(f64::NAN);
        let t0 = Instant::now();
        let out = sweep_view(0, &views, &opts);
        let dt = t0.elapsed().as_secs_f64();
        let valid = out.as_ref().map_or(0, |v| {
            v.depth.as_slice().iter().filter(|d| d.is_finite()).count()
        });
        println!(
            "dense sweep {w}x{h} D={} 4 sources: {dt:.2} s on {} rayon threads; {valid} valid depths; peak RSS {:.0} MB (before the sweep {before:.0} MB)",
            opts.num_depths,
            rayon::current_num_threads(),
            peak_rss_mb().unwrap_or(f64::NAN)
        );
    }
}
