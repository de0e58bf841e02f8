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
    let keys: Vec<([i32; 3], u32)> = cloud
        .positions
        .par_iter()
        .enumerate()
        .filter(|(_, p)| p.iter().all(|x| x.is_finite()))
        .map(|(k, p)| (p.map(|x| floor_i32(f64::from(x) * inv)), k as u32))
        .collect();
    // Sort by cell. When the occupied cells span less than 2^21 per axis (e.g. 20 km at 1 cm),
    // sort packed 64-bit keys (x in the high bits: the same order as the tuples), which is
    // faster; otherwise sort the tuples.
    let (lo, hi) = keys
        .par_iter()
        .fold(
            || ([i32::MAX; 3], [i32::MIN; 3]),
            |(mut lo, mut hi), (c, _)| {
                for a in 0..3 {
                    lo[a] = lo[a].min(c[a]);
                    hi[a] = hi[a].max(c[a]);
                }
                (lo, hi)
            },
        )
        .reduce(
            || ([i32::MAX; 3], [i32::MIN; 3]),
            |a, b| {
                (
                    std::array::from_fn(|k| a.0[k].min(b.0[k])),
                    std::array::from_fn(|k| a.1[k].max(b.1[k])),
                )
            },
        );
    let packable =
        !keys.is_empty() && (0..3).all(|a| i64::from(hi[a]) - i64::from(lo[a]) < (1i64 << 21));
    let (order, starts) = if packable {
        let packed: Vec<(u64, u32)> = keys
            .par_iter()
            .map(|(c, k)| {
                let f = |a: usize| (i64::from(c[a]) - i64::from(lo[a])) as u64;
                ((f(0) << 42) | (f(1) << 21) | f(2), *k)
            })
            .collect();
        drop(keys);
        sorted_groups(packed)
    } else {
        sorted_groups(keys)
    };

    let has_colors = !cloud.colors.is_empty();
    let groups: Vec<([f32; 3], [u8; 3], f32, u16)> = starts
        .par_windows(2)
        .map(|g| {
            let members = &order[g[0]..g[1]];
            let mut pos = [0.0f64; 3];
            let mut rgb = [0u32; 3];
            let mut conf = 0.0f64;
            let mut support = 0u16;
            for &k in members {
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

/// `floor(x)` as an i32, saturating (no libm call on baseline x86-64).
#[inline(always)]
fn floor_i32(x: f64) -> i32 {
    let t = x as i32; // truncates toward zero, saturates
    if f64::from(t) > x {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// Sort `(key, index)` pairs (unique, so the unstable sort is one total order) and return the
/// indices in key order with the group boundaries (both ends included; empty for no keys).
fn sorted_groups<K: Ord + Copy + Send + Sync>(mut keys: Vec<(K, u32)>) -> (Vec<u32>, Vec<usize>) {
    keys.par_sort_unstable();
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
    (keys.into_iter().map(|(_, k)| k).collect(), starts)
}

#[cfg(test)]
mod tests {
    use super::floor_i32;

    #[test]
    fn floor_matches_std() {
        for x in [
            0.0f64, -0.0, 0.5, -0.5, 1.0, -1.0, 2.999, -2.999, -3.0, 1e12, -1e12, 123456.7,
        ] {
            let want = (x.floor() as i64).clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32;
            assert_eq!(floor_i32(x), want, "{x}");
        }
    }
}
