//! `fuse_stream` (maps loaded on demand, points emitted view by view) against `fuse` (every
//! map in memory): the same points, bit for bit and in order, for any bound on the maps held;
//! the bound holds; bad maps and the caller's errors stop it.

use retrofit_testkit::quads as common;

use common::{arc_views, two_planes, views_as_fuse};
use retrofit_core::{Camera, Map2, Vec3};
use retrofit_fuse::{
    FuseError, FuseOptions, FuseStats, FuseView, FusedCloud, LoadedMaps, StreamView, fuse,
    fuse_stream,
};
use std::cell::Cell;

fn views(n: usize) -> Vec<common::View> {
    let camera = Camera::pinhole(1, 160, 120, 150.0, 152.0, 80.0, 59.5);
    arc_views(
        &two_planes(),
        n,
        &camera,
        3.0,
        1.0,
        0.4,
        Vec3::new(0.0, 0.0, 0.6),
        f32::NAN,
    )
}

fn bits(c: &FusedCloud) -> Vec<u32> {
    let mut v: Vec<u32> = c.positions.iter().flatten().map(|x| x.to_bits()).collect();
    v.extend(c.confidence.iter().map(|x| x.to_bits()));
    v.extend(c.colors.iter().flatten().map(|&x| u32::from(x)));
    v.extend(c.support.iter().map(|&x| u32::from(x)));
    v
}

/// The views' poses and neighbours for `fuse_stream`, every view with colours.
fn stream_views<'a>(fv: &[FuseView<'a>]) -> Vec<StreamView<'a>> {
    fv.iter()
        .map(|v| StreamView {
            name: v.name,
            camera: v.camera,
            cam_from_world: v.cam_from_world,
            neighbours: v.neighbours,
            has_colors: true,
        })
        .collect()
}

/// A copy of the maps of `v`, as a loader returns them.
fn maps_of(v: &FuseView<'_>) -> LoadedMaps {
    LoadedMaps {
        depth: v.depth.clone(),
        confidence: v.confidence.cloned(),
        colors: v.colors.cloned(),
    }
}

/// What [`streamed`] returns.
struct Streamed {
    /// The emitted points, concatenated.
    got: FusedCloud,
    stats: FuseStats,
    /// How many parts were emitted.
    parts: usize,
    /// How many maps were loaded.
    loads: usize,
}

/// `fuse_stream` of `fv` with at most `bound` views' maps held, counting the loads and the
/// emitted parts.
fn streamed(fv: &[FuseView<'_>], opts: &FuseOptions, bound: usize) -> Streamed {
    let loads = Cell::new(0usize);
    let mut got = FusedCloud::default();
    let mut parts = 0usize;
    let stats = fuse_stream::<FuseError>(
        &stream_views(fv),
        opts,
        bound,
        |i| {
            loads.set(loads.get() + 1);
            Ok(maps_of(&fv[i]))
        },
        |part| {
            parts += 1;
            got.positions.extend_from_slice(&part.positions);
            got.colors.extend_from_slice(&part.colors);
            got.confidence.extend_from_slice(&part.confidence);
            got.support.extend_from_slice(&part.support);
            Ok(())
        },
    )
    .expect("fuse_stream");
    Streamed {
        got,
        stats,
        parts,
        loads: loads.get(),
    }
}

/// Every view's neighbours: the two on each side along the arc.
fn neighbours(n: usize) -> Vec<Vec<usize>> {
    (0..n)
        .map(|i| {
            [i.wrapping_sub(2), i.wrapping_sub(1), i + 1, i + 2]
                .into_iter()
                .filter(|&j| j < n)
                .collect()
        })
        .collect()
}

#[test]
fn streamed_fusion_equals_fusion_in_memory_for_any_bound() {
    let n = 8;
    let vs = views(n);
    let nb = neighbours(n);
    let mut fv = views_as_fuse(&vs);
    // a confidence map on every other view, thresholded
    let conf: Vec<Map2<f32>> = (0..n)
        .map(|k| Map2::from_fn(160, 120, |x, y| ((x * 7 + y * 3 + k) % 10) as f32 / 10.0))
        .collect();
    for (i, (v, nbs)) in fv.iter_mut().zip(&nb).enumerate() {
        v.neighbours = nbs;
        if i % 2 == 0 {
            v.confidence = Some(&conf[i]);
        }
    }
    for opts in [
        FuseOptions::default(),
        FuseOptions {
            min_confidence: Some(0.25),
            min_consistent_views: 2,
            pixel_stride: 2,
            ..FuseOptions::default()
        },
    ] {
        let want = fuse(&fv, &opts).expect("fuse");
        assert!(want.len() > 1000, "{}", want.len());
        for bound in [1usize, 3, 5, 100] {
            let Streamed {
                got,
                stats,
                parts,
                loads,
            } = streamed(&fv, &opts, bound);
            assert_eq!(bits(&got), bits(&want), "bound {bound}");
            assert_eq!(stats.views, want.stats.views, "bound {bound}");
            assert_eq!(stats.fused_points, want.stats.fused_points);
            assert_eq!(parts, n);
            // the arc's neighbourhoods slide along it: every view is loaded once, whatever
            // the bound (a view is dropped only when no later seed view needs it)
            assert_eq!(loads, n, "bound {bound}");
        }
    }
}

#[test]
fn views_needed_again_are_loaded_again_within_the_bound() {
    // view i's one neighbour is the view opposite on the arc: with room for two views, the
    // second half's seeds load both of theirs again; with room for all, each once
    let n = 8;
    let vs = views(n);
    let nb: Vec<[usize; 1]> = (0..n).map(|i| [(i + n / 2) % n]).collect();
    let mut fv = views_as_fuse(&vs);
    for (v, nbs) in fv.iter_mut().zip(&nb) {
        v.neighbours = nbs;
    }
    let opts = FuseOptions {
        min_consistent_views: 2,
        ..FuseOptions::default()
    };
    let want = fuse(&fv, &opts).expect("fuse");
    for (bound, want_loads) in [(1usize, 16usize), (2, 16), (n, n)] {
        let Streamed { got, loads, .. } = streamed(&fv, &opts, bound);
        assert_eq!(bits(&got), bits(&want), "bound {bound}");
        assert_eq!(loads, want_loads, "bound {bound}");
    }
}

#[test]
fn streamed_fusion_stops_on_bad_maps_and_the_callers_errors() {
    let vs = views(4);
    let fv = views_as_fuse(&vs);
    let sv = stream_views(&fv);
    let opts = FuseOptions::default();
    let good = |i: usize| maps_of(&fv[i]);
    // a depth map of the wrong size: the view is named
    let e = fuse_stream::<FuseError>(
        &sv,
        &opts,
        2,
        |i| {
            let mut m = good(i);
            if i == 2 {
                m.depth = Map2::filled(10, 10, 1.0);
            }
            Ok(m)
        },
        |_| Ok(()),
    )
    .expect_err("wrong size");
    assert!(matches!(e, FuseError::Size { view: 2, .. }), "{e:?}");
    // the loader's and the sink's errors come back as they are
    #[derive(Debug)]
    enum E {
        Fuse(FuseError),
        Load,
        Emit,
    }
    impl From<FuseError> for E {
        fn from(e: FuseError) -> Self {
            Self::Fuse(e)
        }
    }
    let e = fuse_stream(&sv, &opts, 2, |_| Err::<LoadedMaps, _>(E::Load), |_| Ok(()));
    assert!(matches!(e, Err(E::Load)), "{e:?}");
    let e = fuse_stream(&sv, &opts, 2, |i| Ok(good(i)), |_| Err(E::Emit));
    assert!(matches!(e, Err(E::Emit)), "{e:?}");
    // bad options before any load
    let bad = FuseOptions {
        pixel_stride: 0,
        ..FuseOptions::default()
    };
    let e = fuse_stream(&sv, &bad, 2, |_| Err::<LoadedMaps, _>(E::Load), |_| Ok(()));
    assert!(
        matches!(e, Err(E::Fuse(FuseError::InvalidOptions(_)))),
        "{e:?}"
    );
}
