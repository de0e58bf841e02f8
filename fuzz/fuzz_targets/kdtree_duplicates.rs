//! The k-d tree against brute force on clouds with many coincident points: each 3 bytes are a
//! point on a coarse 4×4×4 lattice (so most points repeat), the tail's bytes are queries. Every
//! answer's distance equals brute force exactly, and its point is a nearest one.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retrofit_align::kdtree::KdTree;

fn lattice(b: &[u8]) -> [f32; 3] {
    [0, 1, 2].map(|k| f32::from(b[k] % 4) * 0.5 - f32::from(b[k] >> 6) * 1e-3)
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    let n = (usize::from(data[0]) * 16).min((data.len() - 1) / 3).max(1);
    let body = &data[1..];
    if body.len() < 3 {
        return;
    }
    let pts: Vec<[f32; 3]> = body.chunks_exact(3).take(n).map(lattice).collect();
    // every point many times over: the duplicates are the case under test
    let cloud: Vec<[f32; 3]> = pts.iter().cycle().take(pts.len() * 40).copied().collect();
    let tree = KdTree::new_with_indices(&cloud).expect("finite points");
    for q in body.chunks_exact(3).rev().take(64) {
        let q = lattice(q).map(|v| v * 1.3 + 0.1);
        let d2 = |p: &[f32; 3]| -> f64 { (0..3).map(|k| (f64::from(q[k]) - f64::from(p[k])).powi(2)).sum() };
        let best = cloud.iter().map(d2).fold(f64::INFINITY, f64::min);
        let hit = tree.nearest(&q, f64::INFINITY).expect("a hit");
        assert_eq!(hit.d2, best);
        assert_eq!(d2(&hit.point), best);
        assert_eq!(cloud[hit.index.expect("index") as usize], hit.point);
    }
});
