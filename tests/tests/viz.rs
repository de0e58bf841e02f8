//! `--report` (and the `--rrd` flags' checks), checked by a real client: headless Chromium
//! renders the report. `scripts/test.sh` installs Debian's `chromium`; these tests fail (never
//! skip) without it. The recording's own tests are in `viz_rrd.rs`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

mod common;
use common::{ok, retrofit, scratch};

struct Demo {
    dir: PathBuf,
    report: PathBuf,
    json: serde_json::Value,
}

/// One small demo with `--report`, shared by the tests below.
fn demo() -> &'static Demo {
    static DEMO: OnceLock<Demo> = OnceLock::new();
    DEMO.get_or_init(|| {
        let dir = scratch().join("demo");
        let report = scratch().join("demo.html");
        let o = common::small_demo(&dir)
            .arg("--report")
            .arg(&report)
            .output()
            .expect("runs");
        ok(&o, "retrofit demo --report");
        let json = serde_json::from_slice(&o.stdout).expect("json");
        Demo { dir, report, json }
    })
}

fn chromium() -> PathBuf {
    let exe = PathBuf::from("/usr/bin/chromium");
    assert!(
        exe.is_file(),
        "{} is missing: run `bash scripts/test.sh` (it installs Debian's chromium package)",
        exe.display()
    );
    exe
}

/// Headless Chromium renders `page` into a PNG; returns the image and the console errors it
/// logged.
fn render(page: &Path, name: &str) -> (image::RgbImage, Vec<String>) {
    let profile = tempfile::tempdir().expect("profile dir");
    let shot = scratch().join(format!("{name}.png"));
    let _ = std::fs::remove_file(&shot);
    let page = std::fs::canonicalize(page).expect("page path");
    let o = Command::new(chromium())
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--enable-logging=stderr",
            "--v=0",
            "--window-size=1200,2400",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("file://{}", page.display()))
        .output()
        .expect("chromium runs");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        shot.is_file(),
        "chromium wrote no screenshot ({:?}):\n{stderr}",
        o.status.code()
    );
    let errors = stderr
        .lines()
        .filter(|l| {
            l.contains(":CONSOLE")
                || l.contains("Uncaught")
                || l.contains("Failed to load resource")
        })
        .map(String::from)
        .collect();
    let img = image::open(&shot).expect("decode screenshot").to_rgb8();
    (img, errors)
}

/// The bounding box of the plot's blue accuracy line, and the colour variance inside it.
fn plot_variance(img: &image::RgbImage) -> (usize, f64) {
    let blue: Vec<(u32, u32)> = img
        .enumerate_pixels()
        .filter(|(_, _, p)| p.0[2] > 200 && p.0[0] < 60 && p.0[1] < 60)
        .map(|(x, y, _)| (x, y))
        .collect();
    if blue.is_empty() {
        return (0, 0.0);
    }
    let (x0, x1) = (
        blue.iter().map(|p| p.0).min().unwrap_or(0),
        blue.iter().map(|p| p.0).max().unwrap_or(0),
    );
    let (y0, y1) = (
        blue.iter().map(|p| p.1).min().unwrap_or(0),
        blue.iter().map(|p| p.1).max().unwrap_or(0),
    );
    let mut n = 0f64;
    let (mut s, mut s2) = (0f64, 0f64);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let p = img.get_pixel(x, y).0;
            let v = f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2]);
            s += v;
            s2 += v * v;
            n += 1.0;
        }
    }
    let mean = s / n;
    (blue.len(), s2 / n - mean * mean)
}

#[test]
fn the_report_renders_in_headless_chromium_without_console_errors() {
    let d = demo();
    assert_eq!(
        d.json["written"]["report"]["path"],
        d.report.to_str().expect("utf-8")
    );
    let html = std::fs::read_to_string(&d.report).expect("report");
    assert!(!html.contains("<script"), "no script in the report");
    assert_eq!(
        html.matches("data:image/png;base64,").count(),
        3 * 6,
        "6 thumbnails per view"
    );
    for want in [
        "ETH3D: scores against tolerance",
        "0.010",
        "0.020",
        "0.050",
        "refine",
        "selected",
    ] {
        assert!(html.contains(want), "{want} missing from the report");
    }
    let (img, errors) = render(&d.report, "demo-report");
    assert!(errors.is_empty(), "console errors: {errors:?}");
    let (blue, var) = plot_variance(&img);
    assert!(
        blue > 200,
        "the plot's accuracy line is not in the screenshot ({blue} blue pixels)"
    );
    assert!(var > 100.0, "the plot area is blank (variance {var})");
}

#[test]
fn the_chromium_check_detects_a_broken_page() {
    // A script error and a missing image: both must show up as console errors, and a blank page
    // has no plot.
    let page = scratch().join("broken.html");
    std::fs::write(
        &page,
        "<!DOCTYPE html><html><body><p>broken</p><img src=\"missing.png\">\
         <script>throw new Error(\"deliberately broken\");</script></body></html>",
    )
    .expect("write");
    let (img, errors) = render(&page, "broken");
    assert!(
        errors.iter().any(|e| e.contains("deliberately broken")),
        "the script error was not detected: {errors:?}"
    );
    assert_eq!(plot_variance(&img).0, 0);
}

#[test]
fn an_unwritable_rrd_or_report_path_fails_before_any_work_with_exit_1() {
    let dir = tempfile::tempdir().expect("tempdir");
    for flag in ["--rrd", "--report"] {
        let out = dir.path().join(format!("demo{flag}"));
        let o = retrofit()
            .args([
                "-q", "demo", "--width", "320", "--height", "214", "--views", "3", "--out",
            ])
            .arg(&out)
            .arg(flag)
            .arg(dir.path().join("no/such/folder/file"))
            .output()
            .expect("runs");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{flag}: {stderr}");
        assert!(
            stderr.contains("no/such/folder/file") && stderr.contains("does not exist"),
            "{stderr}"
        );
        // Nothing was synthesised or reconstructed.
        assert!(!out.exists(), "{flag}: {} was created", out.display());
    }
    // reconstruct: a folder as the report path; the scene is never opened (it does not exist).
    let o = retrofit()
        .args(["-q", "reconstruct", "/nonexistent/scene", "--out"])
        .arg(dir.path().join("c.ply"))
        .arg("--report")
        .arg(dir.path())
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("is a folder") && !stderr.contains("nonexistent"),
        "{stderr}"
    );
}

#[test]
fn bad_recording_options_are_bad_input() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (flag, v) in [("--rrd-max-points", "0"), ("--rrd-max-image-side", "4")] {
        let o = retrofit()
            .args(["-q", "reconstruct", "/nonexistent/scene", "--out"])
            .arg(dir.path().join("c.ply"))
            .arg("--rrd")
            .arg(dir.path().join("r.rrd"))
            .args([flag, v])
            .output()
            .expect("runs");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{flag} {v}: {stderr}");
        assert!(stderr.contains(flag), "{stderr}");
    }
}

#[test]
fn a_scene_without_gt_depth_leaves_the_error_layers_out_and_says_so() {
    let dir = tempfile::tempdir().expect("tempdir");
    let report = dir.path().join("r.html");
    let o = common::reconstruct_without_gt_depth(dir.path())
        .arg("--report")
        .arg(&report)
        .output()
        .expect("runs");
    ok(&o, "reconstruct without GT depth");
    let html = std::fs::read_to_string(&report).expect("report");
    assert!(
        html.contains("The scene has no GT depth: the error layers are left out."),
        "no note"
    );
    assert_eq!(
        html.matches("data:image/png;base64,").count(),
        3 * 5,
        "5 thumbnails per view"
    );
}

#[test]
fn eval_writes_a_report_that_renders_without_console_errors() {
    let d = demo();
    let dir = tempfile::tempdir().expect("tempdir");
    let report = dir.path().join("e.html");
    let o = common::eval_demo(&d.dir)
        .args(["-q", "--json", "--report"])
        .arg(&report)
        .output()
        .expect("runs");
    ok(&o, "eval --report");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(
        v["written"]["report"]["path"],
        report.to_str().expect("utf-8")
    );
    let html = std::fs::read_to_string(&report).expect("report");
    assert!(html.contains("<svg") && html.contains("0.050"), "no plot");
    let (_, errors) = render(&report, "eval-report");
    assert!(errors.is_empty(), "console errors: {errors:?}");
}
