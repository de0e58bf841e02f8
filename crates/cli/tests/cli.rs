//! The command line as a user meets it: every command's `--help` against a committed snapshot,
//! exit codes of usage errors, and a closed or full stdout.
//!
//! Update the snapshots after a deliberate change with
//! `RETROFIT_UPDATE_SNAPSHOTS=1 cargo test -p retrofit-cli --test cli`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

const BIN: &str = env!("CARGO_BIN_EXE_retrofit");

/// The binary with a fixed environment: no colours, a fixed terminal width, no log filter.
fn retrofit() -> Command {
    let mut c = Command::new(BIN);
    c.env("COLUMNS", "100")
        .env("NO_COLOR", "1")
        .env_remove("CLICOLOR_FORCE")
        .env_remove("RUST_LOG");
    c
}

fn run(args: &[&str]) -> Output {
    retrofit().args(args).output().expect("spawn retrofit")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

const COMMANDS: [&str; 8] = [
    "info",
    "synth",
    "eval",
    "reconstruct",
    "fuse",
    "demo",
    "train-gate",
    "bench",
];

#[test]
fn help_of_every_command_matches_its_snapshot() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/help");
    let update = std::env::var_os("RETROFIT_UPDATE_SNAPSHOTS").is_some();
    let mut stale = Vec::new();
    for cmd in std::iter::once("retrofit").chain(COMMANDS) {
        let args: Vec<&str> = if cmd == "retrofit" {
            vec!["--help"]
        } else {
            vec![cmd, "--help"]
        };
        let o = run(&args);
        assert!(o.status.success(), "{cmd} --help: {}", stderr(&o));
        let got = String::from_utf8(o.stdout).expect("utf-8 help");
        let path = dir.join(format!("{cmd}.txt"));
        if update {
            std::fs::write(&path, &got).expect("write snapshot");
            continue;
        }
        let want = std::fs::read_to_string(&path).unwrap_or_default();
        if got != want {
            stale.push(format!("--- {}\n{got}", path.display()));
        }
    }
    assert!(
        stale.is_empty(),
        "help differs from the snapshot (RETROFIT_UPDATE_SNAPSHOTS=1 to accept):\n{}",
        stale.join("\n")
    );
}

#[test]
fn help_lists_the_values_of_every_enumeration() {
    let h = String::from_utf8(run(&["reconstruct", "--help"]).stdout).expect("utf-8");
    for v in [
        "sparse",
        "coarse",
        "dense",
        "plane-sweep",
        "onnx",
        "entropy",
        "mixture-entropy",
        "edge",
        "learned",
        "random",
        "gated",
        "direct",
    ] {
        assert!(h.contains(&format!("- {v}:")), "{v} missing from:\n{h}");
    }
    let h = String::from_utf8(run(&["eval", "--help"]).stdout).expect("utf-8");
    for v in ["eth3d", "nn", "depth", "none", "sim3"] {
        assert!(h.contains(&format!("- {v}:")), "{v} missing from:\n{h}");
    }
}

#[test]
fn usage_errors_exit_1() {
    for args in [
        &["reconstruct", "scene", "--out", "x.ply", "--mode", "fast"][..],
        &[
            "reconstruct",
            "scene",
            "--out",
            "x.ply",
            "--selector",
            "best",
        ],
        &[
            "reconstruct",
            "scene",
            "--out",
            "x.ply",
            "--backbone",
            "onnx",
        ], // no --model
        &[
            "reconstruct",
            "scene",
            "--out",
            "x.ply",
            "--fraction",
            "0.1",
            "--alpha",
            "0.5",
        ],
        &["eval", "--metric", "chamfer"],
        &["eval", "--tolerances", "0.01,abc"],
        &["eval", "--tolerances", "0.01,-0.02"],
        &["synth", "--preset", "castle", "--out", "x"],
        &["no-such-command"],
        &["info"], // missing SCENE
    ] {
        let o = run(args);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains("error"), "{args:?}: {}", stderr(&o));
        assert!(o.stdout.is_empty(), "{args:?}");
    }
    // no command: the help on stderr, as a usage error
    let o = run(&[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("Usage: retrofit"), "{}", stderr(&o));
}

#[test]
fn enumerations_accept_their_documented_aliases() {
    // `--preset` is case-insensitive and accepts the long names; `planesweep` is an alias.
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("s");
    let o = synth_2_views_64x48(&out, &["--preset", "Thin-Structures", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["preset"], "thin");
}

/// `synth --width 64 --height 48 --views 2 --out OUT EXTRA…`, which must succeed.
fn synth_2_views_64x48(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "synth",
        "--width",
        "64",
        "--height",
        "48",
        "--views",
        "2",
        "--out",
        out.to_str().expect("utf-8 path"),
    ];
    args.extend_from_slice(extra);
    let o = run(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    o
}

fn small_scene(dir: &Path) -> PathBuf {
    let out = dir.join("scene");
    synth_2_views_64x48(&out, &[]);
    out
}

/// `retrofit ARGS` with stdout a pipe whose reader is already closed.
fn with_closed_stdout(args: &[&str]) -> Output {
    let (reader, writer) = std::io::pipe().expect("pipe");
    drop(reader);
    retrofit()
        .args(args)
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .expect("spawn")
}

/// `retrofit ARGS >/dev/full`.
fn with_full_stdout(args: &[&str]) -> Output {
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .expect("/dev/full");
    retrofit()
        .args(args)
        .stdout(full)
        .stderr(Stdio::piped())
        .output()
        .expect("spawn")
}

/// `info SCENE`, `info SCENE --json`, `--help` and the `extra` commands on a small scene, each
/// through `run`: the arguments (as `{:?}` prints them) and the output.
fn on_a_small_scene(run: fn(&[&str]) -> Output, extra: &[&[&str]]) -> Vec<(String, Output)> {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = small_scene(dir.path());
    let scene = scene.to_str().expect("utf-8 path");
    [
        &["info", scene][..],
        &["info", scene, "--json"],
        &["--help"],
    ]
    .iter()
    .chain(extra)
    .map(|args| (format!("{args:?}"), run(args)))
    .collect()
}

#[test]
fn a_closed_stdout_ends_quietly_with_0() {
    for (args, o) in on_a_small_scene(with_closed_stdout, &[&["eval", "--help"]]) {
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(0), "{args}: {e}");
        assert!(
            !e.contains("panicked") && !e.contains("error"),
            "{args}: {e}"
        );
    }
}

#[test]
fn a_full_stdout_is_an_error_exit_1() {
    for (args, o) in on_a_small_scene(with_full_stdout, &[]) {
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{args}: {e}");
        assert!(!e.contains("panicked"), "{args}: {e}");
        assert!(
            e.contains("stdout") && e.contains("No space left on device"),
            "{args}: {e}"
        );
    }
}
