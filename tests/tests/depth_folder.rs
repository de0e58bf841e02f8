//! The depth folder (`reconstruct --depth-dir`, `retrofit fuse`, `--shard I/N --no-fuse`),
//! through the binary: the one-process cloud, the depth-folder run + `fuse`, a run killed with
//! SIGKILL (during the per-view stage and during fusion) and resumed, and the sharded runs for
//! N = 1, 2, 3 and 7 all give the same PLY bytes; damaged, foreign and incomplete folders are
//! recomputed or refused as documented.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{retrofit, run, stderr};

fn ok(c: &mut Command) {
    let o = run(c);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// Exit 1; returns stderr.
fn refused(c: &mut Command) -> String {
    let o = run(c);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    stderr(&o)
}

/// Small, fast options: the sparse pipeline at a low backbone resolution.
const OPTS: [&str; 6] = [
    "--backbone-resolution",
    "128",
    "--num-depths",
    "48",
    "--fraction",
    "0.2",
];

fn synth(dir: &Path, name: &str, seed: u64, views: usize) -> PathBuf {
    common::synth(&dir.join(name), "thin", (320, 214), views, seed)
}

fn reconstruct(scene: &Path) -> Command {
    let mut c = retrofit();
    c.args(["-q", "reconstruct"]).arg(scene).args(OPTS);
    c
}

/// `reconstruct` of `scene` through the depth folder `depth`, fused into `out`.
fn reconstruct_via(scene: &Path, depth: &Path, out: &Path) -> Command {
    let mut c = reconstruct(scene);
    c.arg("--depth-dir").arg(depth).arg("--out").arg(out);
    c
}

/// The 6-view thin scene of `seed` under `t`, and its one-process cloud `t/one.ply`.
fn scene_and_one_process_cloud(t: &Path, seed: u64) -> (PathBuf, PathBuf) {
    let scene = synth(t, "thin", seed, 6);
    let one = t.join("one.ply");
    ok(reconstruct(&scene).arg("--out").arg(&one));
    (scene, one)
}

fn fuse(scene: &Path, depth: &Path, out: &Path) -> Command {
    let mut c = retrofit();
    c.args(["-q", "fuse"])
        .arg(scene)
        .arg("--depth-dir")
        .arg(depth)
        .arg("--out")
        .arg(out);
    c
}

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn assert_same(a: &Path, b: &Path) {
    let (x, y) = (bytes(a), bytes(b));
    assert!(x.len() > 1000, "{} is nearly empty", a.display());
    assert!(x == y, "{} and {} differ", a.display(), b.display());
}

/// The views' sidecars (`*.json`, not the failure markers) under `dir`.
fn sidecars(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.to_string_lossy().ends_with(".json")
                && !p.to_string_lossy().ends_with(".failed.json")
            {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// The coarse-depth cache files (`.coarse/**.coarse.bin`) of a depth folder.
fn coarse_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.join(".coarse")];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.to_string_lossy().ends_with(".coarse.bin") {
                out.push(p);
            }
        }
    }
    out
}

/// The one view file of `dir` ending in `suffix` (sorted, the `k`-th).
fn view_file(dir: &Path, suffix: &str, k: usize) -> PathBuf {
    let mut v: Vec<PathBuf> = sidecars(dir)
        .into_iter()
        .map(|s| PathBuf::from(s.to_string_lossy().trim_end_matches(".json").to_string() + suffix))
        .collect();
    v.sort();
    v.swap_remove(k)
}

#[test]
fn depth_folder_runs_equal_the_one_process_run_and_bad_folders_are_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let t = tmp.path();
    let (scene, one) = scene_and_one_process_cloud(t, 1);
    // one process (a temporary depth folder, removed)
    let left: Vec<String> = std::fs::read_dir(t)
        .expect("dir")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".retrofit-depth"))
        .collect();
    assert!(left.is_empty(), "temporary depth folders left: {left:?}");

    // --depth-dir --no-fuse, then fuse
    let d = t.join("depth");
    ok(reconstruct(&scene)
        .arg("--depth-dir")
        .arg(&d)
        .arg("--no-fuse"));
    assert_eq!(sidecars(&d).len(), 6);
    let fused = t.join("fused.ply");
    ok(&mut fuse(&scene, &d, &fused));
    assert_same(&one, &fused);

    // a rerun with the folder complete skips every view (the sidecars stay as they are)
    let before: Vec<Vec<u8>> = sidecars(&d).iter().map(|p| bytes(p)).collect();
    let again = t.join("again.ply");
    ok(&mut reconstruct_via(&scene, &d, &again));
    assert_same(&one, &again);
    let after: Vec<Vec<u8>> = sidecars(&d).iter().map(|p| bytes(p)).collect();
    assert_eq!(before, after, "a complete view was written again");

    // a truncated depth map and a corrupted confidence map: fuse refuses, naming the file ...
    let trunc = view_file(&d, ".depth.bin", 1);
    let len = bytes(&trunc).len();
    std::fs::write(&trunc, &bytes(&trunc)[..len / 2]).expect("truncate");
    let err = refused(&mut fuse(&scene, &d, &t.join("x.ply")));
    let tname = trunc
        .file_name()
        .expect("name")
        .to_string_lossy()
        .into_owned();
    assert!(err.contains(&tname) && err.contains("truncated"), "{err}");
    std::fs::write(&trunc, &bytes(&trunc)[..10]).expect("truncate");
    let corrupt = view_file(&d, ".conf.bin", 4);
    let mut b = bytes(&corrupt);
    let mid = b.len() / 2;
    b[mid] ^= 0x40;
    std::fs::write(&corrupt, &b).expect("corrupt");
    let err = refused(&mut fuse(&scene, &d, &t.join("x.ply")));
    assert!(err.contains("damaged"), "{err}");
    assert!(!t.join("x.ply").exists());
    // ... and reconstruct recomputes both, leaving the other views alone
    let untouched = view_file(&d, ".json", 2);
    let untouched_before = bytes(&untouched);
    let repaired = t.join("repaired.ply");
    ok(&mut reconstruct_via(&scene, &d, &repaired));
    assert_same(&one, &repaired);
    assert_eq!(bytes(&untouched), untouched_before);
    ok(&mut fuse(&scene, &d, &fused));
    assert_same(&one, &fused);

    // other options: refused with the option named, nothing written
    let err = refused(
        retrofit()
            .args(["-q", "reconstruct"])
            .arg(&scene)
            .args([
                "--backbone-resolution",
                "160",
                "--num-depths",
                "48",
                "--fraction",
                "0.2",
            ])
            .arg("--depth-dir")
            .arg(&d)
            .arg("--out")
            .arg(t.join("y.ply")),
    );
    assert!(
        err.contains("backbone-resolution") && err.contains("160"),
        "{err}"
    );
    assert!(!t.join("y.ply").exists());
    // another scene: refused, the calibration named
    let other = synth(t, "other", 2, 6);
    let err = refused(&mut reconstruct_via(&other, &d, &t.join("y.ply")));
    assert!(err.contains("calibration"), "{err}");
    // fuse of another scene's folder: refused too
    let err = refused(&mut fuse(&other, &d, &t.join("y.ply")));
    assert!(err.contains("calibration"), "{err}");

    // a missing view: fuse lists it and exits 1; --allow-missing fuses the others
    let gone = view_file(&d, ".json", 3);
    let gone_view = gone
        .strip_prefix(&d)
        .expect("in the folder")
        .to_string_lossy()
        .trim_end_matches(".json")
        .to_string();
    std::fs::remove_file(&gone).expect("remove");
    let err = refused(&mut fuse(&scene, &d, &t.join("z.ply")));
    assert!(err.contains("missing") && err.contains(&gone_view), "{err}");
    let o = run(retrofit()
        .arg("fuse")
        .arg(&scene)
        .arg("--depth-dir")
        .arg(&d)
        .arg("--out")
        .arg(t.join("z.ply"))
        .arg("--allow-missing"));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains(&gone_view), "{}", stderr(&o));
    assert!(t.join("z.ply").exists());
    assert_ne!(bytes(&t.join("z.ply")), bytes(&one));

    // bad shard values and flags: exit 1
    for shard in ["6/6", "0/0", "auto", "x"] {
        let err = refused(reconstruct(&scene).arg("--depth-dir").arg(&d).args([
            "--no-fuse",
            "--shard",
            shard,
        ]));
        assert!(
            err.contains("shard") || err.contains("scheduler"),
            "{shard}: {err}"
        );
    }
    refused(reconstruct(&scene).arg("--no-fuse"));
}

/// `fuse` replays the options a folder's sidecars record: every flag that changes the maps must
/// be among them, or the replayed fingerprint differs and the folder is refused.
#[test]
fn a_folder_made_with_non_default_polish_flags_is_fused_to_the_one_process_bits_at_any_fusion_tolerance()
 {
    let tmp = tempfile::tempdir().expect("tempdir");
    let t = tmp.path();
    let scene = synth(t, "thin", 3, 6);
    let flags = [
        "--polish-planes",
        "slanted",
        "--polish-fit-tolerance",
        "0.5",
        "--polish-edge-max-cost",
        "0.2",
    ];
    let one = t.join("one.ply");
    ok(reconstruct(&scene).args(flags).arg("--out").arg(&one));
    let d = t.join("depth");
    ok(reconstruct(&scene)
        .args(flags)
        .arg("--depth-dir")
        .arg(&d)
        .arg("--no-fuse"));
    let fused = t.join("fused.ply");
    ok(&mut fuse(&scene, &d, &fused));
    assert_same(&one, &fused);
    // fusion's own tolerances are not the folder's: `fuse` takes them as `reconstruct` does
    let strict = [
        "--fuse-max-depth-error",
        "0.005",
        "--fuse-max-reproj-error",
        "1",
    ];
    let one_strict = t.join("one-strict.ply");
    ok(reconstruct(&scene)
        .args(flags)
        .args(strict)
        .arg("--out")
        .arg(&one_strict));
    let fused_strict = t.join("fused-strict.ply");
    ok(fuse(&scene, &d, &fused_strict).args(strict));
    assert_same(&one_strict, &fused_strict);
    assert_ne!(bytes(&one_strict), bytes(&one));
    // the same folder with the default polish: refused, the flag named
    let err = refused(&mut reconstruct_via(&scene, &d, &t.join("y.ply")));
    assert!(err.contains("polish"), "{err}");
    // the default cloud differs, so the flags did change the maps
    let default = t.join("default.ply");
    ok(reconstruct(&scene).arg("--out").arg(&default));
    assert_ne!(bytes(&default), bytes(&one));
}

/// Polls `cond` every 2 ms for at most 300 s.
fn wait_for(mut cond: impl FnMut() -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(300) {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    false
}

#[test]
fn a_run_killed_during_the_views_or_the_fusion_resumes_to_the_same_bits() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let t = tmp.path();
    let (scene, one) = scene_and_one_process_cloud(t, 3);

    // killed once the first view is in the folder
    let d = t.join("depth");
    let out = t.join("killed.ply");
    let mut child = reconstruct_via(&scene, &d, &out)
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    assert!(wait_for(|| !sidecars(&d).is_empty()), "no view was written");
    child.kill().expect("SIGKILL");
    let _ = child.wait();
    let done = sidecars(&d).len();
    assert!(done < 6, "every view was done before the kill");
    assert!(!out.exists());
    ok(&mut reconstruct_via(&scene, &d, &out));
    assert_same(&one, &out);

    // killed during the fusion of a complete folder (nothing else is left to do), at shorter
    // and shorter delays until one kill lands before the PLY is in place; a kill after its
    // final rename (the process still exiting, as happens on a loaded machine) leaves the
    // complete cloud
    std::fs::remove_file(&out).expect("remove");
    let mut killed = false;
    for delay_ms in [200u64, 100, 50, 20, 5, 0] {
        let mut child = reconstruct_via(&scene, &d, &out)
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn");
        std::thread::sleep(Duration::from_millis(delay_ms));
        let running = child.try_wait().expect("wait").is_none();
        if running {
            child.kill().expect("SIGKILL");
        }
        let _ = child.wait();
        if running && !out.exists() {
            killed = true;
            break;
        }
        assert!(out.exists(), "a fusion that ended left no PLY");
        assert_same(&one, &out);
        std::fs::remove_file(&out).expect("remove");
    }
    assert!(
        killed,
        "fusion always ended (or had its PLY in place) before the kill"
    );
    ok(&mut reconstruct_via(&scene, &d, &out));
    assert_same(&one, &out);
}

#[test]
fn sharded_runs_fused_equal_the_one_process_run() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let t = tmp.path();
    let (scene, one) = scene_and_one_process_cloud(t, 5);
    for n in [1usize, 2, 3, 7] {
        let d = t.join(format!("depth{n}"));
        let mut per_shard = Vec::new();
        for i in 0..n {
            let before = sidecars(&d).len();
            ok(reconstruct(&scene).arg("--depth-dir").arg(&d).args([
                "--no-fuse",
                "--shard",
                &format!("{i}/{n}"),
            ]));
            per_shard.push(sidecars(&d).len() - before);
            if n == 3 && i == 0 {
                // damaged coarse-depth cache files are computed again, never used
                for f in coarse_files(&d) {
                    let mut b = bytes(&f);
                    let k = b.len() / 2;
                    b[k] ^= 0x40;
                    std::fs::write(&f, b).expect("damage");
                }
            }
            if sidecars(&d).len() < 6 {
                // fusing before every shard has run: the missing views are named
                let err = refused(&mut fuse(&scene, &d, &t.join("early.ply")));
                assert!(err.contains("missing"), "{err}");
            }
        }
        assert_eq!(per_shard.iter().sum::<usize>(), 6, "N = {n}: {per_shard:?}");
        // equal pixel counts: LPT deals the 6 views out as evenly as possible
        let most = per_shard.iter().max().copied().unwrap_or(0);
        assert_eq!(most, 6usize.div_ceil(n), "N = {n}: {per_shard:?}");
        // every shard cached its views' coarse depth for the other shards' source views
        if n > 1 {
            assert_eq!(coarse_files(&d).len(), 6, "N = {n}");
        }
        let fused = t.join(format!("fused{n}.ply"));
        ok(&mut fuse(&scene, &d, &fused));
        assert_same(&one, &fused);
    }
    // a Kubernetes Indexed Job's index with --shard-count
    let d = t.join("k8s");
    for i in 0..2 {
        ok(reconstruct(&scene)
            .arg("--depth-dir")
            .arg(&d)
            .args(["--no-fuse", "--shard", "auto", "--shard-count", "2"])
            .env("JOB_COMPLETION_INDEX", i.to_string()));
    }
    let fused = t.join("k8s.ply");
    ok(&mut fuse(&scene, &d, &fused));
    assert_same(&one, &fused);
}
