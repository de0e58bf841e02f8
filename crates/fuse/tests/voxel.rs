//! Voxel downsampling against a brute-force oracle.
#![allow(clippy::needless_range_loop)]

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_fuse::{FusedCloud, voxel_downsample};
use std::collections::{BTreeMap, HashSet};

fn random_cloud(n: usize, seed: u64, colors: bool) -> FusedCloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut c = FusedCloud::default();
    for _ in 0..n {
        c.positions.push([
            rng.random_range(-1.0f32..1.0),
            rng.random_range(-0.5f32..0.5),
            rng.random_range(2.0f32..3.0),
        ]);
        if colors {
            c.colors.push([
                rng.random_range(0..=255u8),
                rng.random_range(0..=255u8),
                rng.random_range(0..=255u8),
            ]);
        }
        c.confidence.push(rng.random_range(0.0f32..1.0));
        c.support.push(rng.random_range(2..9u16));
    }
    c.stats.fused_points = n;
    c.stats.output_points = n;
    c
}

/// One group per voxel, built independently with a BTreeMap.
fn oracle(c: &FusedCloud, voxel: f64) -> BTreeMap<[i64; 3], Vec<usize>> {
    let mut m: BTreeMap<[i64; 3], Vec<usize>> = BTreeMap::new();
    for (k, p) in c.positions.iter().enumerate() {
        let key = p.map(|x| (f64::from(x) / voxel).floor() as i64);
        m.entry(key).or_default().push(k);
    }
    m
}

#[test]
fn one_point_per_voxel_with_exact_means() {
    // the last case spans more than 2^21 cells on x: the unpacked sort path
    for (seed, voxel, colors) in [
        (1u64, 0.1, true),
        (2, 0.037, true),
        (3, 0.5, false),
        (4, 0.01, true),
        (5, 5e-7, true),
    ] {
        let cloud = random_cloud(20_000, seed, colors);
        let down = voxel_downsample(&cloud, voxel);
        let groups = oracle(&cloud, voxel);
        assert_eq!(down.len(), groups.len(), "voxel {voxel}");
        assert_eq!(down.confidence.len(), down.len());
        assert_eq!(down.support.len(), down.len());
        assert_eq!(down.colors.len(), if colors { down.len() } else { 0 });
        assert_eq!(down.stats.output_points, down.len());
        assert_eq!(down.stats.fused_points, 20_000);
        // output order is the voxel order, which is the BTreeMap's order
        let mut seen = HashSet::new();
        for (k, (key, members)) in groups.iter().enumerate() {
            let p = down.positions[k];
            // the mean lies in its voxel (a voxel is convex) and each voxel appears once
            let cell = p.map(|x| (f64::from(x) / voxel).floor() as i64);
            assert_eq!(&cell, key);
            assert!(seen.insert(cell));
            let n = members.len() as f64;
            for a in 0..3 {
                let mean = members
                    .iter()
                    .map(|&i| f64::from(cloud.positions[i][a]))
                    .sum::<f64>()
                    / n;
                assert!(
                    (f64::from(p[a]) - mean).abs() < 1e-6,
                    "axis {a}: {} vs {mean}",
                    p[a]
                );
            }
            let conf = members
                .iter()
                .map(|&i| f64::from(cloud.confidence[i]))
                .sum::<f64>()
                / n;
            assert!((f64::from(down.confidence[k]) - conf).abs() < 1e-6);
            let support = members.iter().map(|&i| cloud.support[i]).max();
            assert_eq!(Some(down.support[k]), support);
            if colors {
                for a in 0..3 {
                    let mean = members
                        .iter()
                        .map(|&i| f64::from(cloud.colors[i][a]))
                        .sum::<f64>()
                        / n;
                    assert!((f64::from(down.colors[k][a]) - mean).abs() <= 0.5 + 1e-9);
                }
            }
        }
    }
}

#[test]
fn hand_made_voxels() {
    // two points in voxel (0,0,0), one in (1,0,0), one in (-1,0,0) for a 1 m grid
    let c = FusedCloud {
        positions: vec![
            [0.25, 0.5, 0.5],
            [1.5, 0.5, 0.5],
            [0.75, 0.1, 0.3],
            [-0.5, 0.0, 0.0],
        ],
        colors: vec![[10, 20, 30], [255, 255, 255], [20, 31, 40], [0, 0, 0]],
        confidence: vec![1.0, 0.5, 0.0, 0.25],
        support: vec![3, 4, 5, 2],
        ..FusedCloud::default()
    };
    let d = voxel_downsample(&c, 1.0);
    assert_eq!(
        d.positions,
        vec![[-0.5, 0.0, 0.0], [0.5, 0.3, 0.4], [1.5, 0.5, 0.5]]
    );
    assert_eq!(d.colors, vec![[0, 0, 0], [15, 26, 35], [255, 255, 255]]);
    assert_eq!(d.confidence, vec![0.25, 0.5, 0.5]);
    assert_eq!(d.support, vec![2, 5, 4]);
}

#[test]
fn degenerate_inputs() {
    let c = random_cloud(100, 5, true);
    // a bad voxel size leaves the cloud unchanged
    assert_eq!(voxel_downsample(&c, 0.0), c);
    assert_eq!(voxel_downsample(&c, f64::NAN), c);
    assert!(voxel_downsample(&FusedCloud::default(), 0.1).is_empty());
    // non-finite points are dropped
    let mut c = random_cloud(3, 6, false);
    c.positions[1] = [f32::NAN, 0.0, 0.0];
    let d = voxel_downsample(&c, 1e-3);
    assert_eq!(d.len(), 2);
    assert!(d.positions.iter().flatten().all(|x| x.is_finite()));
}

#[test]
fn deterministic_across_thread_counts() {
    let cloud = random_cloud(50_000, 9, true);
    let run = |t: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .expect("pool")
            .install(|| voxel_downsample(&cloud, 0.03))
    };
    let a = run(1);
    let b = run(2);
    let bits = |c: &FusedCloud| -> Vec<u32> {
        c.positions.iter().flatten().map(|x| x.to_bits()).collect()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.colors, b.colors);
}
