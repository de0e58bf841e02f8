//! PLY throughput on 10M-vertex float32 clouds: reading (xyz; xyz+rgb+confidence) and writing
//! (encoding to memory, and the full atomic write with fsync).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_io::ply::{self, PointCloud};
use std::hint::black_box;
use std::time::Duration;

const N: usize = 10_000_000;

fn cloud(with_attrs: bool) -> PointCloud {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let positions = (0..N)
        .map(|_| {
            [
                rng.random_range(-10.0..10.0),
                rng.random_range(-10.0..10.0),
                rng.random_range(0.0..5.0),
            ]
        })
        .collect();
    PointCloud {
        positions,
        colors: with_attrs.then(|| (0..N).map(|i| [i as u8, (i >> 8) as u8, 7]).collect()),
        confidence: with_attrs.then(|| (0..N).map(|i| (i % 1000) as f32 / 1000.0).collect()),
        normals: None,
    }
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut g = c.benchmark_group("ply_10M");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4));
    g.throughput(Throughput::Elements(N as u64));
    for (label, attrs) in [("xyz", false), ("xyz_rgb_conf", true)] {
        let cl = cloud(attrs);
        let path = dir.path().join(format!("{label}.ply"));
        ply::write_ply(&path, &cl).expect("write");
        if !attrs {
            // the floor: reading the same bytes into a Vec<u8>
            g.bench_function("baseline_fs_read/xyz", |b| {
                b.iter(|| black_box(std::fs::read(&path).expect("read")))
            });
            g.bench_function(format!("read_positions/{label}"), |b| {
                b.iter(|| black_box(ply::read_ply_positions(&path).expect("read")))
            });
        }
        g.bench_function(format!("read/{label}"), |b| {
            b.iter(|| black_box(ply::read_ply(&path).expect("read")))
        });
        let mut buf = Vec::with_capacity(N * 20 + 1024);
        g.bench_function(format!("encode/{label}"), |b| {
            b.iter(|| {
                buf.clear();
                ply::write_ply_to(&mut buf, &cl).expect("encode");
                black_box(buf.len())
            })
        });
        let out = dir.path().join(format!("out_{label}.ply"));
        g.bench_function(format!("write_atomic_fsync/{label}"), |b| {
            b.iter(|| ply::write_ply(&out, &cl).expect("write"))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
