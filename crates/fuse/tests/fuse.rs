//! Fusion against exact ground truth: analytic depth maps of planar scenes.

use retrofit_testkit::quads as common;

use common::{View, arc_views, single_plane, two_planes, views_as_fuse};
use retrofit_core::{Camera, Map2, Vec3};
use retrofit_fuse::{
    FuseError, FuseOptions, FuseView, FusedCloud, fuse, unproject_view, voxel_downsample,
};

fn small_camera() -> Camera {
    Camera::pinhole(1, 160, 120, 150.0, 152.0, 80.0, 59.5)
}

fn two_plane_views(miss: f32) -> (common::Scene, Vec<View>) {
    let scene = two_planes();
    let views = arc_views(
        &scene,
        5,
        &small_camera(),
        3.0,
        0.6,
        0.4,
        Vec3::new(0.0, 0.0, 0.6),
        miss,
    );
    (scene, views)
}

fn max_surface_distance(scene: &common::Scene, cloud: &FusedCloud) -> f64 {
    cloud
        .positions
        .iter()
        .map(|p| {
            scene.distance(&Vec3::new(
                f64::from(p[0]),
                f64::from(p[1]),
                f64::from(p[2]),
            ))
        })
        .fold(0.0, f64::max)
}

fn assert_all_finite(cloud: &FusedCloud) {
    assert!(
        cloud.positions.iter().flatten().all(|x| x.is_finite()),
        "non-finite position"
    );
    assert!(
        cloud.confidence.iter().all(|x| x.is_finite()),
        "non-finite confidence"
    );
}

#[test]
fn fused_points_lie_on_the_ground_truth_surface() {
    let (scene, views) = two_plane_views(f32::NAN);
    let fv = views_as_fuse(&views);
    for average in [false, true] {
        let opts = FuseOptions {
            average_consistent: average,
            ..FuseOptions::default()
        };
        let cloud = fuse(&fv, &opts).expect("fuse");
        assert_all_finite(&cloud);
        let valid0 = cloud.stats.views[0].valid_pixels;
        assert!(valid0 > 3000, "the scene should cover the view ({valid0})");
        assert!(
            cloud.len() > valid0,
            "five views of two planes must give more points than one view ({} vs {valid0})",
            cloud.len()
        );
        let dmax = max_surface_distance(&scene, &cloud);
        assert!(
            dmax < 1e-4,
            "average={average}: a fused point is {dmax} m off the surface"
        );
        // colours: every observation of a point is on the same rectangle, so the mean colour is
        // exactly that rectangle's colour
        for (p, c) in cloud.positions.iter().zip(&cloud.colors) {
            let p = Vec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let nearest = scene
                .quads
                .iter()
                .min_by(|a, b| a.distance(&p).total_cmp(&b.distance(&p)))
                .expect("quads");
            assert_eq!(*c, nearest.rgb);
        }
        assert_eq!(cloud.colors.len(), cloud.len());
        assert_eq!(cloud.support.len(), cloud.len());
        assert!(cloud.support.iter().all(|&s| (3..=5).contains(&s)));
        // no confidence maps: the confidence of every observation is 1
        assert!(cloud.confidence.iter().all(|&c| c == 1.0));
        assert_eq!(cloud.stats.fused_points, cloud.len());
        assert_eq!(cloud.stats.output_points, cloud.len());
    }
}

#[test]
fn corrupted_region_is_rejected() {
    let (scene, mut views) = two_plane_views(f32::NAN);
    // push a 40×40 block of view 2 20% further away: a gross outlier for every neighbour
    for r in 40..80 {
        for c in 60..100 {
            let d = views[2].depth.get_mut(c, r);
            *d *= 1.2;
        }
    }
    // the corruption is real: view 2 alone has points far off the surface
    let bad = unproject_view(&views_as_fuse(&views)[2])
        .iter()
        .filter(|(p, _)| {
            scene.distance(&Vec3::new(
                f64::from(p[0]),
                f64::from(p[1]),
                f64::from(p[2]),
            )) > 0.1
        })
        .count();
    assert!(
        bad > 1000,
        "corruption should produce many off-surface points ({bad})"
    );
    // even with the weakest check (the seed and one neighbour) nothing off-surface survives
    for average in [false, true] {
        let opts = FuseOptions {
            min_consistent_views: 2,
            average_consistent: average,
            ..FuseOptions::default()
        };
        let cloud = fuse(&views_as_fuse(&views), &opts).expect("fuse");
        let dmax = max_surface_distance(&scene, &cloud);
        assert!(
            dmax < 1e-4,
            "average={average}: outlier survived, {dmax} m off the surface"
        );
    }
    // and with min_consistent_views = 1 (no check at all) the outliers do come through
    let opts = FuseOptions {
        min_consistent_views: 1,
        average_consistent: false,
        ..FuseOptions::default()
    };
    let cloud = fuse(&views_as_fuse(&views), &opts).expect("fuse");
    assert!(max_surface_distance(&scene, &cloud) > 0.1);
}

#[test]
fn points_are_not_duplicated_across_views() {
    let scene = single_plane();
    let cam = small_camera();
    // three close views of a plane that fills every image
    let views = arc_views(
        &scene,
        3,
        &cam,
        3.0,
        0.08,
        0.0,
        Vec3::new(0.0, 0.0, 1.0),
        f32::NAN,
    );
    let fv = views_as_fuse(&views);
    let npix = 160 * 120;
    for v in &fv {
        assert_eq!(
            v.depth.as_slice().iter().filter(|d| d.is_finite()).count(),
            npix
        );
    }
    let cloud = fuse(&fv, &FuseOptions::default()).expect("fuse");
    // every emitted point is seen by all three views, so without the used-pixel marking the
    // count would be close to 3 × npix
    let n = cloud.len();
    assert!(
        n > npix * 8 / 10 && n < npix * 13 / 10,
        "{n} fused points for {npix} distinct samples per view"
    );
    assert!(cloud.stats.views[1].seeds_used_before > npix * 7 / 10);
    assert!(cloud.stats.views[2].seeds_used_before > npix * 7 / 10);
    assert!(max_surface_distance(&scene, &cloud) < 1e-4);
}

/// The number of valid (finite, positive) depths of `v`.
fn valid_depths(v: &FuseView<'_>) -> usize {
    v.depth
        .as_slice()
        .iter()
        .filter(|d| d.is_finite() && **d > 0.0)
        .count()
}

#[test]
fn invalid_depths_are_ignored() {
    let (scene, mut views) = two_plane_views(f32::INFINITY);
    let specials = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -1.0, -0.0];
    for (k, v) in views.iter_mut().enumerate() {
        let w = v.depth.width();
        for (i, d) in v.depth.as_mut_slice().iter_mut().enumerate() {
            // stripes of every kind of invalid value over both planes
            if (i % w) % 7 == k % 7 || (i / w) % 11 == 3 {
                *d = specials[(i / 13) % specials.len()];
            }
        }
    }
    let fv = views_as_fuse(&views);
    for v in &fv {
        let pts = unproject_view(v);
        assert_eq!(pts.len(), valid_depths(v));
        assert!(pts.iter().all(|(p, _)| p.iter().all(|x| x.is_finite())));
    }
    for stride in [1, 2] {
        let opts = FuseOptions {
            pixel_stride: stride,
            ..FuseOptions::default()
        };
        let cloud = fuse(&fv, &opts).expect("fuse");
        assert_all_finite(&cloud);
        assert!(cloud.len() > 2000, "stride {stride}: {}", cloud.len());
        assert!(max_surface_distance(&scene, &cloud) < 1e-4);
        for (v, s) in fv.iter().zip(&cloud.stats.views) {
            assert_eq!(s.valid_pixels, valid_depths(v));
        }
    }
    // a view with no valid pixel contributes nothing and breaks nothing
    let empty = Map2::filled(160, 120, f32::NAN);
    let mut fv2 = fv.clone();
    fv2[0].depth = &empty;
    let cloud = fuse(&fv2, &FuseOptions::default()).expect("fuse");
    assert_eq!(cloud.stats.views[0].valid_pixels, 0);
    assert_eq!(cloud.stats.views[0].consistent, 0);
    assert_all_finite(&cloud);
}

#[test]
fn unproject_view_matches_ray_casting() {
    let (scene, views) = two_plane_views(f32::NAN);
    let v = &views_as_fuse(&views)[1];
    let pts = unproject_view(v);
    let valid = v.depth.as_slice().iter().filter(|d| d.is_finite()).count();
    assert_eq!(pts.len(), valid);
    let centre = v.cam_from_world.inverse_translation();
    let world_from_cam = v.cam_from_world.inverse();
    let mut last = None;
    for (p, (c, r)) in &pts {
        // row-major order
        assert!(last < Some((*r, *c)));
        last = Some((*r, *c));
        // the point lies on the ray through the pixel centre and on the surface
        let dir_cam = v
            .camera
            .unproject(&Camera::pixel_center(*c as usize, *r as usize), 1.0);
        let dir = world_from_cam.rotation * dir_cam;
        let (t, _) = scene
            .trace(&centre, &dir)
            .expect("valid pixels hit the scene");
        let want = centre + dir * t;
        let got = Vec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        assert!(
            (got - want).norm() < 1e-5,
            "pixel ({c}, {r}): {got:?} vs {want:?}"
        );
    }
}

#[test]
fn confidence_threshold_and_output_confidence() {
    let (scene, views) = two_plane_views(f32::NAN);
    // confidence 0.2 in the left half of every view, 0.9 elsewhere
    let conf = Map2::from_fn(160, 120, |c, _| if c < 80 { 0.2f32 } else { 0.9 });
    let mut fv = views_as_fuse(&views);
    for v in &mut fv {
        v.confidence = Some(&conf);
    }
    let all = fuse(&fv, &FuseOptions::default()).expect("fuse");
    // averaged confidences are means of 0.2 and 0.9 values
    assert!(
        all.confidence
            .iter()
            .all(|&c| (0.2 - 1e-6..=0.9 + 1e-6).contains(&c))
    );
    assert!(all.confidence.iter().any(|&c| c < 0.5) && all.confidence.iter().any(|&c| c > 0.85));
    let opts = FuseOptions {
        min_confidence: Some(0.5),
        ..FuseOptions::default()
    };
    let high = fuse(&fv, &opts).expect("fuse");
    assert!(!high.is_empty() && high.len() < all.len());
    // only confident pixels take part: every observation has confidence 0.9
    assert!(high.confidence.iter().all(|&c| (c - 0.9).abs() < 1e-6));
    for (s, v) in high.stats.views.iter().zip(&fv) {
        let want = v
            .depth
            .as_slice()
            .iter()
            .enumerate()
            .filter(|(i, d)| d.is_finite() && i % 160 >= 80)
            .count();
        assert_eq!(s.valid_pixels, want);
    }
    assert!(max_surface_distance(&scene, &high) < 1e-4);
}

#[test]
fn neighbour_lists_restrict_the_check() {
    let (_, views) = two_plane_views(f32::NAN);
    let mut fv = views_as_fuse(&views);
    // with one neighbour each, three agreeing views are impossible
    let nb: Vec<Vec<usize>> = (0..fv.len()).map(|i| vec![(i + 1) % fv.len(), i]).collect();
    for (v, n) in fv.iter_mut().zip(&nb) {
        v.neighbours = n;
    }
    let cloud = fuse(&fv, &FuseOptions::default()).expect("fuse");
    assert!(cloud.is_empty());
    let opts = FuseOptions {
        min_consistent_views: 2,
        ..FuseOptions::default()
    };
    let cloud = fuse(&fv, &opts).expect("fuse");
    assert!(cloud.len() > 3000);
    assert!(cloud.support.iter().all(|&s| s == 2));
}

#[test]
fn bad_inputs_are_errors() {
    let (_, views) = two_plane_views(f32::NAN);
    let fv = views_as_fuse(&views);
    let bad_opts = [
        FuseOptions {
            max_reproj_error_px: 0.0,
            ..FuseOptions::default()
        },
        FuseOptions {
            max_reproj_error_px: f64::NAN,
            ..FuseOptions::default()
        },
        FuseOptions {
            max_relative_depth_error: 1.5,
            ..FuseOptions::default()
        },
        FuseOptions {
            min_consistent_views: 0,
            ..FuseOptions::default()
        },
        FuseOptions {
            pixel_stride: 0,
            ..FuseOptions::default()
        },
        FuseOptions {
            voxel_size: Some(-1.0),
            ..FuseOptions::default()
        },
        FuseOptions {
            min_confidence: Some(f32::NAN),
            ..FuseOptions::default()
        },
    ];
    for o in &bad_opts {
        assert!(
            matches!(o.validate(), Err(FuseError::InvalidOptions(_))),
            "{o:?}"
        );
        assert!(matches!(fuse(&fv, o), Err(FuseError::InvalidOptions(_))));
    }
    assert!(FuseOptions::default().validate().is_ok());

    // a map of the wrong size: the view and the map are named
    let small = Map2::filled(10, 10, 1.0f32);
    let small_rgb = Map2::filled(10, 10, [0u8; 3]);
    let mut depth = fv.clone();
    depth[3].depth = &small;
    let mut colors = fv.clone();
    colors[1].colors = Some(&small_rgb);
    let mut confidence = fv.clone();
    confidence[1].confidence = Some(&small);
    for (f, want_view, want_what) in [
        (&depth, 3, "depth"),
        (&colors, 1, "colors"),
        (&confidence, 1, "confidence"),
    ] {
        assert!(
            matches!(
                fuse(f, &FuseOptions::default()),
                Err(FuseError::Size { view, what, .. }) if view == want_view && what == want_what
            ),
            "{want_what}"
        );
    }
    let nb = [7usize];
    let mut f = fv.clone();
    f[2].neighbours = &nb;
    assert!(matches!(
        fuse(&f, &FuseOptions::default()),
        Err(FuseError::NeighbourOutOfRange {
            view: 2,
            neighbour: 7,
            num_views: 5,
            ..
        })
    ));
    let mut cam = small_camera();
    cam.fx = 0.0;
    let mut f = fv.clone();
    f[0].camera = &cam;
    assert!(matches!(
        fuse(&f, &FuseOptions::default()),
        Err(FuseError::Camera { view: 0, .. })
    ));
    let mut pose = views[0].cam_from_world;
    pose.translation.x = f64::NAN;
    let mut f = fv.clone();
    f[0].cam_from_world = &pose;
    assert!(matches!(
        fuse(&f, &FuseOptions::default()),
        Err(FuseError::NonFinitePose { view: 0, .. })
    ));
    // no views: an empty cloud
    let empty: Vec<FuseView<'_>> = Vec::new();
    assert!(
        fuse(&empty, &FuseOptions::default())
            .expect("empty")
            .is_empty()
    );
}

#[test]
fn fusion_is_bit_identical_across_thread_counts() {
    let (_, views) = two_plane_views(f32::NAN);
    let fv = views_as_fuse(&views);
    let opts = FuseOptions {
        min_consistent_views: 2,
        voxel_size: None,
        ..FuseOptions::default()
    };
    let run = |threads: usize, opts: &FuseOptions| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| fuse(&fv, opts).expect("fuse"))
    };
    let bits = |c: &FusedCloud| -> Vec<u32> {
        c.positions
            .iter()
            .flatten()
            .chain(&c.confidence)
            .map(|x| x.to_bits())
            .collect()
    };
    for opts in [
        opts.clone(),
        FuseOptions {
            voxel_size: Some(0.02),
            ..opts.clone()
        },
    ] {
        let a = run(1, &opts);
        let b = run(2, &opts);
        let c = run(3, &opts);
        assert!(a.len() > 3000);
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(bits(&a), bits(&c));
        assert_eq!(a.colors, b.colors);
        assert_eq!(a.support, b.support);
        assert_eq!(a.stats, b.stats);
    }
}

#[test]
fn fuse_applies_the_voxel_option() {
    let (scene, views) = two_plane_views(f32::NAN);
    let fv = views_as_fuse(&views);
    let full = fuse(&fv, &FuseOptions::default()).expect("fuse");
    let opts = FuseOptions {
        voxel_size: Some(0.05),
        ..FuseOptions::default()
    };
    let down = fuse(&fv, &opts).expect("fuse");
    assert_eq!(down, voxel_downsample(&full, 0.05));
    assert_eq!(down.stats.fused_points, full.len());
    assert_eq!(down.stats.output_points, down.len());
    assert!(down.len() < full.len() / 4);
    // voxel means of points on a plane stay on it (the rectangles are far apart)
    assert!(max_surface_distance(&scene, &down) < 1e-4);
}
