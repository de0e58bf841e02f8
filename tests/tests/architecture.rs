//! The invariants of ARCHITECTURE.md that a machine can check:
//!
//! - no stage crate depends on another stage crate (`cargo metadata`, normal and build
//!   dependencies; dev-dependencies may cross);
//! - stage crates do not touch the filesystem, the environment or other processes outside the
//!   allow-list that ARCHITECTURE.md names (a grep of their `src/`, test modules excluded).
//!
//! The list of stage crates is [`STAGES`]; ARCHITECTURE.md must name the same ones. Adding a
//! stage is a one-line change here and one name there.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;

/// The stage crates (folder names under `crates/`).
const STAGES: &[&str] = &[
    "backbone", "onnx", "select", "refine", "fuse", "eval", "synth",
];

/// What counts as touching the filesystem, the environment or another process.
const FS_CALLS: &[&str] = &[
    "std::fs",
    "fs::",
    "File::",
    "OpenOptions",
    "read_dir",
    "create_dir",
    "remove_file",
    "canonicalize",
    "current_dir",
    ".exists()",
    ".is_file()",
    ".is_dir()",
    "std::env",
    "env::var",
    "Command::new",
    "std::process",
];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

fn architecture_md() -> String {
    std::fs::read_to_string(root().join("ARCHITECTURE.md")).expect("ARCHITECTURE.md")
}

/// The lines of ARCHITECTURE.md between `<!-- NAME -->` and `<!-- /NAME -->`.
fn section(md: &str, name: &str) -> Vec<String> {
    let (open, close) = (format!("<!-- {name} -->"), format!("<!-- /{name} -->"));
    let start = md
        .find(&open)
        .unwrap_or_else(|| panic!("ARCHITECTURE.md has no {open} section"));
    let end = md[start..]
        .find(&close)
        .unwrap_or_else(|| panic!("ARCHITECTURE.md's {open} section is not closed"));
    md[start + open.len()..start + end]
        .lines()
        .map(str::to_string)
        .collect()
}

/// The `crates/...` paths in backticks at the start of the allow-list's items.
fn allow_list(md: &str) -> BTreeSet<String> {
    section(md, "filesystem-allow-list")
        .iter()
        .filter_map(|l| l.trim().strip_prefix("- `"))
        .filter_map(|l| l.split('`').next())
        .map(str::to_string)
        .collect()
}

#[test]
fn architecture_md_names_the_same_stage_crates() {
    let md = architecture_md();
    let named: BTreeSet<String> = section(&md, "stage-crates")
        .join(" ")
        .split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_string)
        .collect();
    let ours: BTreeSet<String> = STAGES.iter().map(|s| (*s).to_string()).collect();
    assert_eq!(
        named, ours,
        "ARCHITECTURE.md's stage crates differ from this test's"
    );
}

#[test]
fn no_stage_crate_depends_on_another_stage() {
    let out = Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(root())
        .output()
        .expect("cargo metadata");
    common::ok(&out, "cargo metadata");
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("metadata JSON");
    let stage_names: BTreeSet<String> = STAGES.iter().map(|s| format!("retrofit-{s}")).collect();
    let packages = meta["packages"].as_array().expect("packages");
    let mut seen = BTreeSet::new();
    let mut bad = Vec::new();
    for p in packages {
        let name = p["name"].as_str().expect("name");
        if !stage_names.contains(name) {
            continue;
        }
        seen.insert(name.to_string());
        for d in p["dependencies"].as_array().expect("dependencies") {
            let dep = d["name"].as_str().expect("dependency name");
            let dev = d["kind"].as_str() == Some("dev");
            if !dev && stage_names.contains(dep) {
                bad.push(format!("{name} -> {dep}"));
            }
        }
    }
    assert_eq!(
        seen, stage_names,
        "a stage crate is missing from the workspace"
    );
    assert!(bad.is_empty(), "stage crates depend on stages: {bad:?}");
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("read_dir").flatten() {
        let p = e.path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// `(line number, line)` of the filesystem calls in a source file: comments and everything
/// from the first `#[cfg(test)]` on are left out.
fn fs_calls(text: &str) -> Vec<(usize, String)> {
    let mut hits = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let code = line.trim_start();
        if code.starts_with("#[cfg(test)]") {
            break;
        }
        if code.starts_with("//") {
            continue;
        }
        let code = code.split(" //").next().unwrap_or(code);
        if FS_CALLS.iter().any(|c| code.contains(c)) {
            hits.push((i + 1, line.trim().to_string()));
        }
    }
    hits
}

#[test]
fn the_grep_finds_filesystem_calls() {
    let src = "use std::fs;\n// std::fs in a comment\nlet x = p.is_file(); // ok\n#[cfg(test)]\nstd::fs::read(p);\n";
    let hits = fs_calls(src);
    assert_eq!(
        hits.iter().map(|h| h.0).collect::<Vec<_>>(),
        vec![1, 3],
        "{hits:?}"
    );
}

#[test]
fn stage_crates_touch_the_filesystem_only_where_architecture_md_allows() {
    let allowed = allow_list(&architecture_md());
    assert!(!allowed.is_empty(), "ARCHITECTURE.md's allow-list is empty");
    let root = root();
    let mut bad = Vec::new();
    let mut used = BTreeSet::new();
    for stage in STAGES {
        let mut files = Vec::new();
        rust_files(&root.join("crates").join(stage).join("src"), &mut files);
        files.sort();
        for f in files {
            let rel = f
                .strip_prefix(&root)
                .expect("under the root")
                .to_string_lossy()
                .replace('\\', "/");
            let hits = fs_calls(&std::fs::read_to_string(&f).expect("read source"));
            if hits.is_empty() {
                continue;
            }
            if allowed.contains(&rel) {
                used.insert(rel);
                continue;
            }
            for (n, l) in hits {
                bad.push(format!("{rel}:{n}: {l}"));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "filesystem calls outside ARCHITECTURE.md's allow-list:\n{}",
        bad.join("\n")
    );
    // an entry that no longer touches anything is stale
    let stale: Vec<_> = allowed
        .iter()
        .filter(|a| {
            STAGES
                .iter()
                .any(|s| a.starts_with(&format!("crates/{s}/")))
        })
        .filter(|a| !used.contains(*a))
        .collect();
    assert!(stale.is_empty(), "stale allow-list entries: {stale:?}");
}

/// The ONNX backbone is a plug-in behind the `onnx` feature: without the CLI's default
/// features, nothing in its dependency tree links ONNX Runtime (`ort`), and neither the
/// pipeline nor the CLI names `retrofit-onnx`.
#[test]
fn without_default_features_the_cli_has_no_onnx_runtime() {
    let tree = cli_tree(&["--no-default-features"]);
    let names = package_names(&tree);
    assert!(names.contains(&"retrofit-pipeline"), "{tree}");
    for banned in ["ort", "ort-sys", "retrofit-onnx", "re_sdk"] {
        assert!(
            !names.contains(&banned),
            "{banned} in the tree without default features:\n{tree}"
        );
    }
    // and with them, both are there: the test looks at the right tree
    let tree = cli_tree(&[]);
    let names = package_names(&tree);
    assert!(
        names.contains(&"ort") && names.contains(&"retrofit-onnx"),
        "{tree}"
    );
}

/// `cargo tree` of the CLI's normal dependencies with `features_args`, one package a line.
fn cli_tree(features_args: &[&str]) -> String {
    let out = Command::new(env!("CARGO"))
        .current_dir(root())
        .args(["tree", "-p", "retrofit-cli"])
        .args(features_args)
        .args([
            "-e",
            "normal",
            "--prefix",
            "none",
            "--format",
            "{p}",
            "--offline",
        ])
        .output()
        .expect("cargo tree");
    common::ok(&out, "cargo tree");
    String::from_utf8(out.stdout).expect("utf-8")
}

/// The package names of [`cli_tree`]'s lines.
fn package_names(tree: &str) -> Vec<&str> {
    tree.lines()
        .filter_map(|l| l.split_whitespace().next())
        .collect()
}
