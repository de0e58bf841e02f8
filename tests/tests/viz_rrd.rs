//! `--rrd`, checked by a real client: the `rerun` CLI of the `rerun-sdk` wheel (its version
//! matches the `re_sdk` crate) in the repo-local `.venv`, which `scripts/test.sh` installs. These
//! tests fail (never skip) without it. They are compiled with the `rerun` feature, which
//! `scripts/test.sh` (and so CI) turns on: `cargo test -p retrofit-tests --features rerun`.
#![cfg(feature = "rerun")]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

mod common;
use common::{ok, repo_root, scratch};

/// `.venv/bin/rerun`, the CLI of the `rerun-sdk` wheel, with its configuration in a scratch
/// folder.
fn rerun_cli() -> Command {
    let exe = repo_root().join(".venv/bin/rerun");
    assert!(
        exe.is_file(),
        "{} is missing: run `bash scripts/test.sh` (it installs the rerun-sdk wheel whose version matches the re_sdk crate into .venv)",
        exe.display()
    );
    let home = scratch().join("rerun-home");
    std::fs::create_dir_all(&home).expect("rerun home");
    let mut c = Command::new(exe);
    // The CLI sends no usage data on CI (CI set) and keeps its config under our scratch folder.
    c.env("CI", "1")
        .env("HOME", &home)
        .env("XDG_CONFIG_HOME", home.join("config"))
        .env("XDG_DATA_HOME", home.join("data"))
        .env("XDG_CACHE_HOME", home.join("cache"));
    c
}

/// [`rerun_cli`] with usage data switched off in its scratch configuration (once; the first run
/// of the CLI otherwise prints its analytics notice).
fn rerun() -> Command {
    static OFF: OnceLock<()> = OnceLock::new();
    OFF.get_or_init(|| {
        let o = rerun_cli()
            .args(["analytics", "disable"])
            .output()
            .expect("rerun runs");
        ok(&o, "rerun analytics disable");
    });
    rerun_cli()
}

/// `rerun rrd verify` passes and `rerun rrd print -v` lists the recording's contents.
fn rrd_print(path: &Path) -> String {
    let v = rerun()
        .args(["rrd", "verify"])
        .arg(path)
        .output()
        .expect("rerun runs");
    ok(&v, "rerun rrd verify");
    let p = rerun()
        .args(["rrd", "print", "-v"])
        .arg(path)
        .output()
        .expect("rerun runs");
    ok(&p, "rerun rrd print -v");
    String::from_utf8_lossy(&p.stdout).into_owned()
}

struct Demo {
    dir: PathBuf,
    rrd: PathBuf,
}

/// One small demo with `--rrd`, shared by the tests below.
fn demo() -> &'static Demo {
    static DEMO: OnceLock<Demo> = OnceLock::new();
    DEMO.get_or_init(|| {
        let dir = scratch().join("demo");
        let rrd = scratch().join("demo.rrd");
        let o = common::small_demo(&dir)
            .arg("--rrd")
            .arg(&rrd)
            .output()
            .expect("runs");
        ok(&o, "retrofit demo --rrd");
        let json: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
        assert_eq!(
            json["written"]["recording"]["path"],
            rrd.to_str().expect("utf-8")
        );
        Demo { dir, rrd }
    })
}

#[test]
fn the_demo_recording_verifies_and_holds_pinholes_depth_images_and_points() {
    let d = demo();
    let s = rrd_print(&d.rrd);
    for want in [
        "Pinhole",
        "DepthImage",
        "SegmentationImage",
        "Points3D:positions",
        "Points3D:colors",
        "Transform3D",
        "world/cloud",
        "world/points3d",
    ] {
        assert!(
            s.contains(want),
            "{want} missing from `rerun rrd print -v`:\n{s}"
        );
    }
    // Three cameras, each with its image pinhole and its backbone pinhole, its final depth and
    // (the synthetic scene has GT depth) its error layer.
    for view in ["0000", "0001", "0002"] {
        for part in [
            "image",
            "image/depth",
            "image/error",
            "backbone/coarse_depth",
        ] {
            let e = format!("world/cameras/{view}/{part}");
            assert!(s.contains(&e), "{e} missing:\n{s}");
        }
    }
}

/// The header (column names) and the one data row of `entity`'s chunk in
/// `rerun rrd print -vvv` output.
fn chunk_row<'a>(print: &'a str, entity: &str) -> (&'a str, &'a str) {
    let head = format!("- /{entity} - ");
    let at = print
        .find(&head)
        .unwrap_or_else(|| panic!("no chunk of /{entity} in the print"));
    let rest = &print[at..];
    let row_at = rest
        .find("row_")
        .unwrap_or_else(|| panic!("no data row for /{entity}"));
    let row = rest[row_at..].lines().next().expect("a line");
    (&rest[..row_at], row)
}

/// The numbers of every `[[…]]` group of a printed data row.
fn row_groups(row: &str) -> Vec<Vec<f64>> {
    row.split("[[")
        .skip(1)
        .filter_map(|g| g.split("]]").next())
        .map(|g| {
            g.split(',')
                .filter_map(|x| x.trim().parse::<f64>().ok())
                .collect()
        })
        .collect()
}

#[test]
fn camera_poses_read_back_as_cam_from_world() {
    let d = demo();
    let p = rerun()
        .args(["rrd", "print", "-vvv"])
        .arg(&d.rrd)
        .output()
        .expect("rerun runs");
    ok(&p, "rerun rrd print -vvv");
    let s = String::from_utf8_lossy(&p.stdout);
    let model = retrofit_io::colmap::read_model(&d.dir.join("scene/dslr_calibration_undistorted"))
        .expect("model");
    assert_eq!(model.images.len(), 3);
    for im in model.images.values() {
        let stem = Path::new(&im.name)
            .file_stem()
            .expect("stem")
            .to_string_lossy()
            .into_owned();
        let entity = format!("world/cameras/{stem}");
        let (header, row) = chunk_row(&s, &entity);
        // The pose is recorded as it is, child (camera) from parent (world): relation
        // ChildFromParent, which Rerun stores as 2.
        assert!(
            header.contains("Transform3D:relation"),
            "{entity}: no relation:\n{header}"
        );
        assert!(
            row.contains("┆ [2]"),
            "{entity}: relation is not ChildFromParent: {row}"
        );
        let groups = row_groups(row);
        let t = groups.iter().find(|g| g.len() == 3).expect("a translation");
        let q = groups
            .iter()
            .find(|g| g.len() == 4)
            .expect("a quaternion (xyzw)");
        // t_cam_from_world and q_cam_from_world, as the calibration has them ...
        let tw = im.cam_from_world.translation;
        for (k, want) in [tw.x, tw.y, tw.z].into_iter().enumerate() {
            assert!(
                (t[k] - want).abs() < 1e-4 * (1.0 + want.abs()),
                "{entity}: translation {t:?} vs t_cam_from_world {tw:?}"
            );
        }
        let r = im.cam_from_world.rotation.quaternion();
        let want = [r.i, r.j, r.k, r.w];
        let dot: f64 = (0..4).map(|k| q[k] * want[k]).sum();
        assert!(
            dot.abs() > 1.0 - 1e-5,
            "{entity}: quaternion {q:?} vs cam_from_world {want:?}"
        );
        // ... so that inverting the recorded numbers (what Rerun does for ChildFromParent)
        // puts the camera at its centre, looking along its optical axis: computed here from
        // the printed numbers alone, without the code under test.
        let q_inv = [-q[0], -q[1], -q[2], q[3]];
        let rt = rotate(&q_inv, [t[0], t[1], t[2]]);
        let centre = [-rt[0], -rt[1], -rt[2]];
        let c = im.center_in_world();
        for (k, want) in [c.x, c.y, c.z].into_iter().enumerate() {
            assert!(
                (centre[k] - want).abs() < 1e-3 * (1.0 + want.abs()),
                "{entity}: centre {centre:?} vs {c:?}"
            );
        }
        let z_world = im.cam_from_world.rotation.inverse() * retrofit_core::Vec3::z();
        let z_rec = rotate(&q_inv, [0.0, 0.0, 1.0]);
        for k in 0..3 {
            assert!(
                (z_rec[k] - z_world[k]).abs() < 1e-4,
                "{entity}: axis {z_rec:?} vs {z_world:?}"
            );
        }
    }
}

/// Rotates `v` by the unit quaternion `q` (xyzw), written out so that the check does not reuse
/// the code under test.
fn rotate(q: &[f64], v: [f64; 3]) -> [f64; 3] {
    let (x, y, z, w) = (q[0], q[1], q[2], q[3]);
    // v' = v + 2w (u × v) + 2 u × (u × v), u = (x, y, z)
    let u = [x, y, z];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let uv = cross(u, v);
    let uuv = cross(u, uv);
    [0, 1, 2].map(|k| v[k] + 2.0 * w * uv[k] + 2.0 * uuv[k])
}

#[test]
fn a_scene_without_gt_depth_records_no_error_layers() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rrd = dir.path().join("r.rrd");
    let o = common::reconstruct_without_gt_depth(dir.path())
        .args(["--rrd-max-points", "1000", "--rrd"])
        .arg(&rrd)
        .output()
        .expect("runs");
    ok(&o, "reconstruct --rrd without GT depth");
    let s = rrd_print(&rrd);
    assert!(s.contains("world/cameras/0000/image/depth"), "{s}");
    assert!(!s.contains("/error"), "an error layer without GT:\n{s}");
}

#[test]
fn eval_records_accurate_inaccurate_and_unobserved_points() {
    let d = demo();
    let dir = tempfile::tempdir().expect("tempdir");
    let rrd = dir.path().join("e.rrd");
    let o = common::eval_demo(&d.dir)
        .args(["-q", "--rrd"])
        .arg(&rrd)
        .output()
        .expect("runs");
    ok(&o, "eval --rrd");
    let s = rrd_print(&rrd);
    for t in ["0.010", "0.050"] {
        for class in ["accurate", "inaccurate", "unobserved"] {
            let e = format!("world/eval/{t}/{class}");
            assert!(s.contains(&e), "{e} missing:\n{s}");
        }
    }
}
