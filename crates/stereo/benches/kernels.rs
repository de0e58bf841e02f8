//! Benchmarks of the shared kernels.
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use retrofit_core::nalgebra::UnitQuaternion;
use retrofit_core::{Camera, Map2, Rigid3, Vec3};
use retrofit_stereo::{FrontoParallelWarp, resize_area};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let img = Map2::from_fn(3072, 2048, |x, y| ((x * 7 + y * 13) % 255) as f32 / 255.0);
    c.bench_function("resize_area 3072x2048 -> 512x341", |b| {
        b.iter(|| resize_area(black_box(&img), 512, 341))
    });
    let cam = Camera::pinhole(1, 3072, 2048, 2700.0, 2700.0, 1536.0, 1024.0);
    let rp = Rigid3::identity();
    let sp = Rigid3::new(
        UnitQuaternion::from_scaled_axis(Vec3::new(0.0, 0.05, 0.0)),
        Vec3::new(-0.5, 0.0, 0.0),
    );
    let warp = FrontoParallelWarp::new(&cam, &rp, &cam, &sp);
    let (w, h) = (3072usize, 32usize);
    let mut vals = vec![0.0f32; w * h];
    let mut valid = vec![0.0f32; w * h];
    c.bench_function("warp_block 3072x32 (98k px)", |b| {
        b.iter(|| warp.warp_block(&img, 0.2, 0, 1000, w, h, w, &mut vals, &mut valid))
    });
    // the refiner's and the polish's unit of work: a 16-pixel tile grown by a 7-pixel window's
    // half, fronto-parallel and slanted
    let pw = 22usize;
    let mut g = c.benchmark_group("warp_patch 22x22");
    g.throughput(Throughput::Elements((pw * pw) as u64));
    for (name, slope) in [("fronto", (0.0, 0.0)), ("slanted", (4e-6, -2e-6))] {
        g.bench_function(name, |b| {
            b.iter(|| {
                warp.warp_patch(
                    &img,
                    black_box(slope),
                    black_box(0.2),
                    (1500, 1000),
                    pw,
                    (0, pw),
                    (0, pw),
                    &mut vals,
                    &mut valid,
                )
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
