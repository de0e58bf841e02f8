//! Geometric consistency of the generated ground truth, determinism and visibility of thin
//! structures, on small scenes.

use retrofit_core::{Camera, Vec2, Vec3};
use retrofit_synth::{NO_OBJECT, ObjectKind, Preset, SynthOptions, SynthScene, generate};
use std::sync::OnceLock;

fn small_opts() -> SynthOptions {
    SynthOptions {
        seed: 7,
        ..SynthOptions::small(256, 171)
    }
}

fn small_scene() -> &'static SynthScene {
    static SCENE: OnceLock<SynthScene> = OnceLock::new();
    SCENE.get_or_init(|| generate(&small_opts()).expect("generate"))
}

fn v3(p: [f32; 3]) -> Vec3 {
    Vec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

/// Möller–Trumbore over every triangle: the brute-force oracle for the BVH ray cast.
fn brute_force_cast(scene: &SynthScene, o: Vec3, d: Vec3) -> Option<f64> {
    brute_force_hit(scene, o, d).map(|(t, _)| t)
}

/// As [`brute_force_cast`], with the index of the triangle hit.
fn brute_force_hit(scene: &SynthScene, o: Vec3, d: Vec3) -> Option<(f64, usize)> {
    let mut best: Option<(f64, usize)> = None;
    for (ti, tri) in scene.mesh.triangles.iter().enumerate() {
        let (a, b, c) = (
            v3(scene.mesh.vertices[tri[0] as usize]),
            v3(scene.mesh.vertices[tri[1] as usize]),
            v3(scene.mesh.vertices[tri[2] as usize]),
        );
        let (e1, e2) = (b - a, c - a);
        let p = d.cross(&e2);
        let det = e1.dot(&p);
        if det.abs() < 1e-15 {
            continue;
        }
        let s = o - a;
        let u = s.dot(&p) / det;
        if !(0.0..=1.0).contains(&u) {
            continue;
        }
        let q = s.cross(&e1);
        let v = d.dot(&q) / det;
        if v < 0.0 || u + v > 1.0 {
            continue;
        }
        let t = e2.dot(&q) / det;
        if t > 0.0 && best.is_none_or(|b| t < b.0) {
            best = Some((t, ti));
        }
    }
    best
}

#[test]
fn gt_depth_unprojects_onto_the_mesh() {
    let scene = small_scene();
    let images = scene.model.images_by_name();
    assert_eq!(images.len(), 4);
    assert_eq!(images[0].name, "dslr_images_undistorted/0000.png");
    for (vi, img) in images.iter().enumerate() {
        let cam = scene.model.camera_of(img).expect("camera");
        let world_from_cam = img.cam_from_world.inverse();
        let depth = &scene.gt_depth[vi];
        assert_eq!((depth.width(), depth.height()), (256, 171));
        let mut valid = 0usize;
        let mut worst = 0.0f64;
        for r in 0..depth.height() {
            for c in 0..depth.width() {
                let z = f64::from(*depth.get(c, r));
                if !z.is_finite() {
                    assert_eq!(*scene.gt_object[vi].get(c, r), NO_OBJECT);
                    continue;
                }
                valid += 1;
                assert!(z > 0.5 && z < 20.0, "depth {z} at ({c},{r})");
                let p =
                    world_from_cam.transform_point(&cam.unproject(&Camera::pixel_center(c, r), z));
                worst = worst.max(scene.mesh.distance_to_point(p));
            }
        }
        assert!(
            worst < 1e-3,
            "view {vi}: worst distance to the mesh {worst} m"
        );
        assert!(
            valid > depth.len() / 2,
            "view {vi}: only {valid} valid pixels"
        );
    }
    // against a brute-force oracle on a sparse set of pixels of view 0 (hits and misses)
    let img = images[0];
    let cam = scene.model.camera_of(img).expect("camera");
    let world_from_cam = img.cam_from_world.inverse();
    let centre = img.center_in_world();
    let mut misses = 0;
    for r in (0..171).step_by(13) {
        for c in (0..256).step_by(11) {
            let dir = world_from_cam.rotation * cam.unproject(&Camera::pixel_center(c, r), 1.0);
            let want = brute_force_cast(scene, centre, dir);
            let got = f64::from(*scene.gt_depth[0].get(c, r));
            match want {
                Some(t) => assert!(
                    (t - got).abs() < 1e-5 * t,
                    "pixel ({c},{r}): depth {got}, brute force {t}"
                ),
                None => {
                    misses += 1;
                    assert!(
                        got.is_infinite(),
                        "pixel ({c},{r}): depth {got}, brute force: no hit"
                    );
                }
            }
        }
    }
    assert!(misses > 0, "the oracle check should see some sky");
}

/// Distance from `p` to the polyline `axis`.
fn distance_to_polyline(p: Vec3, axis: &[Vec3]) -> f64 {
    axis.windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let ab = b - a;
            let s = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
            (a + ab * s - p).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn scan_labels_match_an_independent_check() {
    let scene = small_scene();
    let mut thin = 0usize;
    for scan in &scene.scans {
        assert_eq!(scan.labels.len(), scan.points_in_scan.len());
        let origin = scan.global_from_scan.translation;
        for (p, l) in scan.points_in_world().into_iter().zip(&scan.labels) {
            let obj = &scene.mesh.objects[l.primitive as usize];
            let n = v3(l.normal);
            assert!((n.norm() - 1.0).abs() < 1e-5);
            // oriented towards the scanner
            assert!(
                n.dot(&(origin - p)) > 0.0,
                "normal {n:?} faces away at {p:?}"
            );
            if obj.kind.is_thin() {
                // a point on a thin structure lies within its radius of its axis (and on the
                // tessellated tube, not far inside)
                let r = 0.5 * obj.thickness_m.expect("thin objects have a diameter");
                let d = distance_to_polyline(p, &obj.axis_in_world);
                assert!(
                    d <= r + 1e-4 && d >= 0.8 * r,
                    "{}: {d} m from the axis, radius {r}",
                    obj.name
                );
                thin += 1;
            }
        }
        // a sample re-cast by brute force: the same triangle's object and plane normal
        for (q, l) in scan.points_in_scan.iter().zip(&scan.labels).step_by(1009) {
            let q = v3(*q);
            let dir = scan.global_from_scan.rotation * (q / q.norm());
            let (_, tri) = brute_force_hit(scene, origin, dir).expect("hit");
            assert_eq!(scene.mesh.triangle_object[tri], l.primitive);
            let cos = scene
                .mesh
                .triangle_normal(tri as u32)
                .dot(&v3(l.normal))
                .abs();
            assert!(cos > 1.0 - 1e-6, "normal off by acos({cos})");
        }
    }
    assert!(thin > 50, "only {thin} scan points on thin structures");
}

#[test]
fn scans_points3d_and_depth_maps_agree() {
    let scene = small_scene();
    assert_eq!(scene.scans.len(), 2);
    for (k, scan) in scene.scans.iter().enumerate() {
        assert_eq!(scan.filename, format!("scan{}.ply", k + 1));
        assert!(
            scan.points_in_scan.len() > 3000,
            "scan {k}: {} points",
            scan.points_in_scan.len()
        );
        // a generic rotation: no axis of the scan frame is a world axis
        let m = scan.global_from_scan.rotation_matrix();
        assert!(
            m.iter().all(|v| v.abs() < 0.9999),
            "rotation too close to axis-aligned: {m}"
        );
        let origin = scan.global_from_scan.translation;
        for p in scan.points_in_world() {
            let d = scene.mesh.distance_to_point(p);
            assert!(d < 1e-3, "scan {k}: point {p:?} is {d} m off the mesh");
        }
        // scanner-local: the range along each local ray is the first hit from the scanner
        for q in scan.points_in_scan.iter().step_by(97) {
            let q = v3(*q);
            let range = q.norm();
            let dir = scan.global_from_scan.rotation * (q / range);
            let t = scene.mesh.cast_ray(origin, dir, 100.0).expect("hit");
            assert!((t - range).abs() < 1e-4, "range {range} vs re-cast {t}");
        }
    }

    let model = &scene.model;
    assert!(
        model.points3d.len() > 300,
        "{} points3D",
        model.points3d.len()
    );
    let images = model.images_by_name();
    let view_of = |id: u32| images.iter().position(|i| i.id == id).expect("image id");
    for (id, pt) in &model.points3d {
        assert_eq!(*id, pt.id);
        assert!(pt.track.len() >= 2);
        assert!(scene.mesh.distance_to_point(pt.p_in_world) < 1e-3);
        for &(image_id, idx) in &pt.track {
            let img = &model.images[&image_id];
            let obs = &img.points2d[idx as usize];
            assert_eq!(
                obs.point3d_id,
                Some(*id),
                "track link not mirrored in POINTS2D"
            );
            let cam = model.camera_of(img).expect("camera");
            let pc = img.cam_from_world.transform_point(&pt.p_in_world);
            let xy = cam.project(&pc).expect("in front");
            assert!(
                (xy - obs.xy).norm() < 0.01,
                "reprojection {} px",
                (xy - obs.xy).norm()
            );
            let depth = &scene.gt_depth[view_of(image_id)];
            let z = f64::from(*depth.get(obs.xy.x.floor() as usize, obs.xy.y.floor() as usize));
            assert!(
                (z - pc.z).abs() <= 0.01 * pc.z,
                "GT depth {z} vs point depth {}",
                pc.z
            );
        }
    }
    // and every linked POINTS2D is in its point's track
    let mut links = 0;
    for img in model.images.values() {
        for (idx, p2) in img.points2d.iter().enumerate() {
            if let Some(pid) = p2.point3d_id {
                links += 1;
                assert!(model.points3d[&pid].track.contains(&(img.id, idx as u32)));
            }
        }
    }
    assert_eq!(
        links,
        model
            .points3d
            .values()
            .map(|p| p.track.len())
            .sum::<usize>()
    );
}

#[test]
fn views_are_an_arc_with_stereo_baselines() {
    let scene = small_scene();
    let images = scene.model.images_by_name();
    let target = scene
        .world_from_scene
        .transform_point(&Vec3::new(0.0, 0.6, 0.7));
    let dirs: Vec<Vec3> = images
        .iter()
        .map(|i| i.center_in_world() - target)
        .collect();
    for (img, d) in images.iter().zip(&dirs) {
        let dist = d.norm();
        assert!((2.0..=6.0).contains(&dist), "camera at {dist} m");
        let cam = scene.model.camera_of(img).expect("camera");
        let uv = cam
            .project(&img.cam_from_world.transform_point(&target))
            .expect("in front");
        let centre = Vec2::new(128.0, 85.5);
        assert!((uv - centre).norm() < 40.0, "target projects to {uv:?}");
    }
    for w in dirs.windows(2) {
        let ang = w[0]
            .normalize()
            .dot(&w[1].normalize())
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        assert!((10.0..=25.0).contains(&ang), "neighbour angle {ang}°");
    }
}

#[test]
fn images_are_textured() {
    let scene = small_scene();
    // median local standard deviation of luminance over 5x5 windows of surface pixels
    let img = &scene.images[1];
    let lum = |c: usize, r: usize| {
        let p = img.get(c, r);
        0.3 * f64::from(p[0]) + 0.59 * f64::from(p[1]) + 0.11 * f64::from(p[2])
    };
    let mut stds = Vec::new();
    for r in (2..169).step_by(5) {
        for c in (2..254).step_by(5) {
            if !scene.gt_depth[1].get(c, r).is_finite() {
                continue;
            }
            let vals: Vec<f64> = (r - 2..=r + 2)
                .flat_map(|rr| (c - 2..=c + 2).map(move |cc| (cc, rr)))
                .map(|(cc, rr)| lum(cc, rr))
                .collect();
            let mean = vals.iter().sum::<f64>() / 25.0;
            stds.push((vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 25.0).sqrt());
        }
    }
    stds.sort_by(f64::total_cmp);
    let median = stds[stds.len() / 2];
    assert!(median > 4.0, "median local std {median} grey levels");
}

#[test]
fn generation_is_deterministic_across_thread_counts() {
    let opts = SynthOptions {
        num_views: 2,
        points_per_view: 100,
        scan_step_deg: 1.0,
        scan_noise_m: 0.002,
        seed: 3,
        ..SynthOptions::small(96, 64)
    };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| generate(&opts).expect("generate"))
    };
    let a = run(1);
    let b = run(2);
    let c = generate(&opts).expect("generate");
    for other in [&b, &c] {
        assert_eq!(a.images, other.images);
        assert_eq!(a.model, other.model);
        assert_eq!(a.scans, other.scans);
        for (x, y) in a.gt_depth.iter().zip(&other.gt_depth) {
            let xb: Vec<u32> = x.as_slice().iter().map(|v| v.to_bits()).collect();
            let yb: Vec<u32> = y.as_slice().iter().map(|v| v.to_bits()).collect();
            assert_eq!(xb, yb);
        }
        assert_eq!(a.mesh.vertices, other.mesh.vertices);
    }
    // a different seed changes the output
    let d = generate(&SynthOptions {
        seed: 4,
        ..opts.clone()
    })
    .expect("generate");
    assert_ne!(a.images, d.images);
    // the noise option moves scan points off the surface by about its sigma
    let off: Vec<f64> = a.scans[0]
        .points_in_world()
        .iter()
        .map(|p| a.mesh.distance_to_point(*p))
        .collect();
    let rms = (off.iter().map(|d| d * d).sum::<f64>() / off.len() as f64).sqrt();
    assert!(
        rms > 0.0005 && rms < 0.003,
        "rms offset {rms} for sigma 2 mm"
    );
}

#[test]
fn thin_structures_are_visible_with_their_width() {
    let opts = SynthOptions {
        num_views: 3,
        points_per_view: 0,
        num_scanners: 1,
        scan_step_deg: 3.0,
        ..SynthOptions::small(768, 512)
    };
    let scene = generate(&opts).expect("generate");
    let thin: Vec<_> = scene
        .mesh
        .objects
        .iter()
        .filter(|o| o.kind.is_thin())
        .collect();
    assert!(thin.iter().any(|o| o.kind == ObjectKind::Pole));
    assert!(thin.iter().any(|o| o.kind == ObjectKind::Cable));
    assert!(thin.iter().any(|o| o.kind == ObjectKind::Rail));
    for o in &thin {
        let d = o.thickness_m.expect("thin structures have a thickness");
        assert!((0.005..=0.020).contains(&d), "{}: {d} m", o.name);
    }
    let images = scene.model.images_by_name();
    let mut poles_checked = 0;
    for pole in thin.iter().filter(|o| o.kind == ObjectKind::Pole) {
        let d = pole.thickness_m.expect("thickness");
        for (vi, img) in images.iter().enumerate() {
            let cam = scene.model.camera_of(img).expect("camera");
            let obj = &scene.gt_object[vi];
            let depth = &scene.gt_depth[vi];
            // horizontal runs of pole pixels bounded by other pixels on both sides
            let (mut sum_ratio, mut runs) = (0.0, 0usize);
            for r in 0..obj.height() {
                let row = obj.row(r);
                let mut c = 0;
                while c < row.len() {
                    if row[c] != pole.id {
                        c += 1;
                        continue;
                    }
                    let start = c;
                    while c < row.len() && row[c] == pole.id {
                        c += 1;
                    }
                    if start == 0 || c == row.len() {
                        continue;
                    }
                    let z = f64::from(*depth.get((start + c - 1) / 2, r));
                    let expected_px = d * cam.fx / z;
                    sum_ratio += (c - start) as f64 / expected_px;
                    runs += 1;
                }
            }
            if runs >= 20 {
                let mean = sum_ratio / runs as f64;
                assert!(
                    (0.8..=1.25).contains(&mean),
                    "{} in view {vi}: measured/expected width {mean} over {runs} rows",
                    pole.name
                );
                poles_checked += 1;
            }
        }
    }
    assert!(
        poles_checked >= 3,
        "only {poles_checked} (pole, view) pairs had enough rows"
    );
    // cables show up too
    let cable_px: usize = scene
        .gt_object
        .iter()
        .map(|m| {
            m.as_slice()
                .iter()
                .filter(|&&o| {
                    thin.iter()
                        .any(|t| t.kind == ObjectKind::Cable && t.id == o)
                })
                .count()
        })
        .sum();
    assert!(cable_px > 50, "{cable_px} cable pixels");
}

#[test]
fn every_preset_generates() {
    for p in Preset::all() {
        let opts = SynthOptions {
            preset: *p,
            num_views: 2,
            points_per_view: 50,
            scan_step_deg: 2.0,
            ..SynthOptions::small(64, 48)
        };
        let s = generate(&opts).expect("generate");
        assert_eq!(s.images.len(), 2);
        let valid = s.gt_depth[0]
            .as_slice()
            .iter()
            .filter(|z| z.is_finite())
            .count();
        assert!(valid > 64 * 48 / 2, "{p}: {valid} valid pixels");
        assert!(!s.scans[0].points_in_scan.is_empty());
    }
}
