//! Voxel-grid downsampling of a fused cloud.

use crate::FusedCloud;
use rayon::prelude::*;

/// Average the points of every occupied voxel of an axis-aligned grid with cell size `voxel`
/// (metres, cells `[k·voxel, (k+1)·voxel)` per axis) into one point: mean position (f64
/// accumulation), rounded mean colour, mean confidence and the maximum support.
///
/// The output is ordered by voxel index (x, then y, then z, lexicographically) and each
/// voxel's mean is accumulated in input order, so the result is deterministic and independent
/// of the thread count. Points with a non-finite coordinate are dropped. Voxel indices are
/// clamped to the `i32` range. A `voxel` that is not finite and positive returns a copy of the
/// input.
pub fn voxel_downsample(cloud: &FusedCloud, voxel: f64) -> FusedCloud {
    if !(voxel.is_finite() && voxel > 0.0) {
        return cloud.clone();
    }
    let inv = 1.0 / voxel;
    let mut keys: Vec<([i32; 3], u32)> = cloud
        .positions
        .par_iter()
        .enumerate()
        .filter(|(_, p)| p.iter().all(|x| x.is_finite()))
        .map(|(k, p)| {
            // `as` saturates at the i32 range
            let cell = p.map(|x| (f64::from(x) * inv).floor() as i32);
            (cell, k as u32)
        })
        .collect();
    // (cell, index) pairs are unique, so the unstable sort gives one total order.
    keys.par_sort_unstable();

    // Group boundaries: every index where the cell changes, plus both ends.
    let mut starts: Vec<usize> = Vec::new();
    if !keys.is_empty() {
        starts.push(0);
        starts.extend(
            keys.windows(2)
                .enumerate()
                .filter(|(_, w)| w[0].0 != w[1].0)
                .map(|(s, _)| s + 1),
        );
        starts.push(keys.len());
    }

    let has_colors = !cloud.colors.is_empty();
    let groups: Vec<([f32; 3], [u8; 3], f32, u16)> = starts
        .par_windows(2)
        .map(|g| {
            let members = &keys[g[0]..g[1]];
            let mut pos = [0.0f64; 3];
            let mut rgb = [0u32; 3];
            let mut conf = 0.0f64;
            let mut support = 0u16;
            for &(_, k) in members {
                let k = k as usize;
                for (s, &x) in pos.iter_mut().zip(&cloud.positions[k]) {
                    *s += f64::from(x);
                }
                if has_colors {
                    for (s, &x) in rgb.iter_mut().zip(&cloud.colors[k]) {
                        *s += u32::from(x);
                    }
                }
                conf += f64::from(cloud.confidence.get(k).copied().unwrap_or(1.0));
                support = support.max(cloud.support.get(k).copied().unwrap_or(1));
            }
            let n = members.len();
            let nf = n as f64;
            let nu = n as u32;
            (
                pos.map(|s| (s / nf) as f32),
                rgb.map(|s| ((s + nu / 2) / nu).min(255) as u8),
                (conf / nf) as f32,
                support,
            )
        })
        .collect();

    let mut out = FusedCloud {
        positions: Vec::with_capacity(groups.len()),
        colors: Vec::with_capacity(if has_colors { groups.len() } else { 0 }),
        confidence: Vec::with_capacity(groups.len()),
        support: Vec::with_capacity(groups.len()),
        stats: cloud.stats.clone(),
    };
    for (p, c, f, s) in groups {
        out.positions.push(p);
        if has_colors {
            out.colors.push(c);
        }
        out.confidence.push(f);
        out.support.push(s);
    }
    out.stats.output_points = out.positions.len();
    out
}
