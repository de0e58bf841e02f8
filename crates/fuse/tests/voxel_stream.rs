//! The out-of-core voxel downsampling gives exactly `voxel_downsample`'s cloud (same points,
//! same bits, same order) for any slab width, bucket cap, buffer size and batching.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::{MemorySpill, SpillStore};
use retrofit_fuse::{FusedCloud, VoxelStream, VoxelStreamOptions, voxel_downsample};

/// A seeded cloud: clusters (so voxels get several members) spread over ±`extent` metres,
/// some uniform noise and a few non-finite points.
fn cloud(seed: u64, n: usize, extent: f32, colors: bool) -> FusedCloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centres: Vec<[f32; 3]> = (0..40)
        .map(|_| std::array::from_fn(|_| rng.random_range(-extent..extent)))
        .collect();
    let mut c = FusedCloud::default();
    for k in 0..n {
        let p: [f32; 3] = if k % 10 == 0 {
            std::array::from_fn(|_| rng.random_range(-extent..extent))
        } else {
            let m = centres[rng.random_range(0..centres.len())];
            std::array::from_fn(|a| m[a] + rng.random_range(-0.2f32..0.2))
        };
        let p = match k % 997 {
            5 => [f32::NAN, p[1], p[2]],
            6 => [p[0], f32::INFINITY, p[2]],
            _ => p,
        };
        c.positions.push(p);
        if colors {
            c.colors
                .push(std::array::from_fn(|_| rng.random_range(0..=255u8)));
        }
        c.confidence.push(rng.random_range(0.0f32..1.0));
        c.support.push(rng.random_range(1..12u16));
    }
    c
}

fn slice(c: &FusedCloud, r: std::ops::Range<usize>) -> FusedCloud {
    FusedCloud {
        positions: c.positions[r.clone()].to_vec(),
        colors: if c.colors.is_empty() {
            Vec::new()
        } else {
            c.colors[r.clone()].to_vec()
        },
        confidence: c.confidence[r.clone()].to_vec(),
        support: c.support[r].to_vec(),
        stats: Default::default(),
    }
}

/// Stream `c` in batches of `batch` points through a stream with `opts` into `store`.
fn stream<S: SpillStore>(
    c: &FusedCloud,
    opts: VoxelStreamOptions,
    batch: usize,
    store: S,
) -> (FusedCloud, retrofit_fuse::VoxelStreamStats) {
    let mut s = VoxelStream::new(opts, !c.colors.is_empty(), store).expect("options");
    let mut at = 0;
    while at < c.len() {
        let end = (at + batch).min(c.len());
        s.push(&slice(c, at..end)).expect("push");
        at = end;
    }
    s.finish_to_cloud().expect("finish")
}

fn assert_same(got: &FusedCloud, want: &FusedCloud, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: point count");
    // bit-exact comparisons (no NaN in the outputs)
    assert!(got.positions == want.positions, "{what}: positions differ");
    assert_eq!(got.colors, want.colors, "{what}: colours");
    assert!(got.confidence == want.confidence, "{what}: confidence");
    assert_eq!(got.support, want.support, "{what}: support");
}

#[test]
fn equals_in_memory_for_every_setting() {
    for (seed, n, extent, voxel, colors) in [
        (1u64, 20_000usize, 3.0f32, 0.05f64, true),
        (2, 30_000, 20.0, 0.1, true),
        (3, 10_000, 1.0, 0.01, false),
        (4, 5_000, 0.5, 0.3, true),
    ] {
        let c = cloud(seed, n, extent, colors);
        let want = voxel_downsample(&c, voxel);
        assert!(want.len() > 100 && want.len() < c.len(), "{}", want.len());
        for (slab_voxels, max_bucket_bytes, buffer_bytes, batch) in [
            (1024u32, 256u64 << 20, 64usize << 20, usize::MAX),
            (7, 1 << 30, 1 << 20, 1000),
            (1, 1 << 30, 21, 333),
            (64, 20_000, 4096, 777),  // forces splits down to narrow slabs
            (1024, 21, 10_000, 5000), // forces splits down to one-voxel slabs
        ] {
            let opts = VoxelStreamOptions {
                voxel,
                slab_voxels,
                max_bucket_bytes,
                buffer_bytes,
            };
            let (got, stats) = stream(&c, opts.clone(), batch, MemorySpill::new());
            let what = format!("seed {seed}, {opts:?}, batch {batch}");
            assert_same(&got, &want, &what);
            assert_eq!(stats.points_in, n as u64, "{what}");
            assert_eq!(stats.points_out, want.len() as u64, "{what}");
            assert_eq!(
                stats.dropped,
                c.positions
                    .iter()
                    .filter(|p| !p.iter().all(|x| x.is_finite()))
                    .count() as u64,
                "{what}"
            );
            if max_bucket_bytes < (n as u64) * 21 / 4 {
                assert!(stats.splits > 0, "{what}: expected splits, {stats:?}");
            }
        }
    }
}

#[test]
fn memory_is_bounded_by_the_bucket_cap() {
    // a cloud spread along x: every one-voxel slab is small, so no bucket read whole may hold
    // more than the cap
    let c = cloud(9, 60_000, 30.0, true);
    let want = voxel_downsample(&c, 0.02);
    let cap = 40_000u64; // bytes, about 1900 points
    let opts = VoxelStreamOptions {
        voxel: 0.02,
        slab_voxels: 4096,
        max_bucket_bytes: cap,
        buffer_bytes: 1 << 16,
    };
    let (got, stats) = stream(&c, opts, 4096, MemorySpill::new());
    assert_same(&got, &want, "bounded");
    assert!(stats.buckets > 20, "{stats:?}");
    assert!(
        stats.max_bucket_points * 21 <= cap,
        "largest bucket {} points ({} bytes) above the cap {cap}: {stats:?}",
        stats.max_bucket_points,
        stats.max_bucket_points * 21
    );
}

#[test]
fn spills_to_files_and_removes_them() {
    let parent = tempfile_dir();
    let c = cloud(5, 25_000, 5.0, true);
    let want = voxel_downsample(&c, 0.04);
    let store = retrofit_io::spill::SpillDir::new_in(&parent).expect("spill dir");
    let dir = store.path().to_path_buf();
    let opts = VoxelStreamOptions {
        voxel: 0.04,
        slab_voxels: 16,
        max_bucket_bytes: 50_000,
        buffer_bytes: 8192,
    };
    let (got, _) = stream(&c, opts, 3000, store);
    assert_same(&got, &want, "spill dir");
    assert!(!dir.exists(), "spill folder left behind");
    let _ = std::fs::remove_dir_all(&parent);
}

fn tempfile_dir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("retrofit-voxel-stream-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

#[test]
fn bad_options_and_batches_are_refused() {
    for opts in [
        VoxelStreamOptions::new(0.0),
        VoxelStreamOptions::new(f64::NAN),
        VoxelStreamOptions {
            slab_voxels: 0,
            ..VoxelStreamOptions::new(0.01)
        },
        VoxelStreamOptions {
            max_bucket_bytes: 3,
            ..VoxelStreamOptions::new(0.01)
        },
        VoxelStreamOptions {
            buffer_bytes: 0,
            ..VoxelStreamOptions::new(0.01)
        },
    ] {
        let e = VoxelStream::new(opts.clone(), true, MemorySpill::new()).expect_err("bad");
        assert!(
            e.to_string().contains("invalid voxel stream options"),
            "{opts:?}: {e}"
        );
    }
    let mut s =
        VoxelStream::new(VoxelStreamOptions::new(0.1), true, MemorySpill::new()).expect("options");
    let no_colors = FusedCloud {
        positions: vec![[0.0; 3]; 2],
        ..FusedCloud::default()
    };
    let e = s.push(&no_colors).expect_err("colours missing");
    assert!(e.to_string().contains("colours"), "{e}");
    let mut s =
        VoxelStream::new(VoxelStreamOptions::new(0.1), false, MemorySpill::new()).expect("options");
    let with_colors = FusedCloud {
        positions: vec![[0.0; 3]; 2],
        colors: vec![[1; 3]; 2],
        ..FusedCloud::default()
    };
    assert!(s.push(&with_colors).is_err());
    // an empty stream gives an empty cloud
    let (out, stats) = s.finish_to_cloud().expect("finish");
    assert!(out.is_empty());
    assert_eq!(stats.points_out, 0);
}
