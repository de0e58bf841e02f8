//! Helpers shared by the binary-level tests: each test file says `mod common;` and uses the
//! subset it needs (hence `dead_code` is allowed here).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The CLI binary of this package, with no scheduler's environment (`--shard auto` would read
/// it), whatever runs the tests.
pub fn retrofit() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_retrofit-e2e"));
    for v in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_COUNT",
        "SLURM_ARRAY_TASK_MIN",
        "SLURM_ARRAY_TASK_MAX",
        "SLURM_ARRAY_TASK_STEP",
        "JOB_COMPLETION_INDEX",
    ] {
        c.env_remove(v);
    }
    c
}

/// Runs `c` to its end.
pub fn run(c: &mut Command) -> Output {
    c.output().expect("the command runs")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts that `o` succeeded, showing both streams if not.
pub fn ok(o: &Output, what: &str) {
    assert!(
        o.status.success(),
        "{what} failed ({:?}):\nstdout: {}\nstderr: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        stderr(o)
    );
}

/// The repository's root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A folder that lives as long as the test binary (for fixtures shared by several tests).
pub fn scratch() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| tempfile::tempdir().expect("tempdir"))
        .path()
}

/// `retrofit synth --preset PRESET --width W --height H --views VIEWS --seed SEED --out OUT`.
pub fn synth(out: &Path, preset: &str, (w, h): (u32, u32), views: usize, seed: u64) -> PathBuf {
    let o = run(retrofit()
        .args(["-q", "synth", "--preset", preset])
        .args(["--width", &w.to_string(), "--height", &h.to_string()])
        .args(["--views", &views.to_string(), "--seed", &seed.to_string()])
        .arg("--out")
        .arg(out));
    ok(&o, "synth");
    out.to_path_buf()
}

/// `retrofit -q --json demo` on a small scene (3 views of 320×214, 128-px backbone, 48 depths)
/// into `out`; the caller adds its own flags.
pub fn small_demo(out: &Path) -> Command {
    let mut c = retrofit();
    c.args(["-q", "--json", "demo", "--width", "320", "--height", "214"])
        .args(["--views", "3", "--backbone-resolution", "128"])
        .args(["--num-depths", "48", "--out"])
        .arg(out);
    c
}

/// `retrofit eval` of the cloud of a [`small_demo`] in `demo_dir` against its scene's GT, at
/// 1 and 5 cm; the caller adds its own flags.
pub fn eval_demo(demo_dir: &Path) -> Command {
    let mut c = retrofit();
    c.args([
        "eval",
        "--tolerances",
        "0.01,0.05",
        "--reconstruction_ply_path",
    ])
    .arg(demo_dir.join("cloud.ply"))
    .arg("--ground_truth_mlp_path")
    .arg(demo_dir.join("scene/dslr_scan_eval/scan_alignment.mlp"));
    c
}

/// A 3-view thin scene (320×214, seed 3) in `dir/scene` without its GT depth maps, and
/// `retrofit -q reconstruct` of it into `dir/c.ply` (128-px backbone, 48 depths); the caller
/// adds its own flags.
pub fn reconstruct_without_gt_depth(dir: &Path) -> Command {
    let scene = synth(&dir.join("scene"), "thin", (320, 214), 3, 3);
    std::fs::remove_dir_all(scene.join("ground_truth_depth")).expect("remove GT depth");
    let mut c = retrofit();
    c.args(["-q", "reconstruct"])
        .arg(&scene)
        .arg("--out")
        .arg(dir.join("c.ply"))
        .args(["--backbone-resolution", "128", "--num-depths", "48"]);
    c
}
