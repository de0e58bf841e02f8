//! ETH3D mode against the official evaluator's stdout on ../shared/eth3d-reference/small.

use retrofit_core::Rigid3;
use retrofit_core::nalgebra::Matrix4;
use retrofit_eval::{
    AccuracyClass, Eth3dOptions, Eth3dResult, GtScan, eth3d_gt_points_global,
    eth3d_official_stdout_tail, evaluate_eth3d,
};
use std::path::{Path, PathBuf};

fn reference_dir() -> PathBuf {
    retrofit_testkit::shared_dir().join("eth3d-reference/small")
}

/// Private minimal reader for binary little-endian PLYs whose vertex element starts with
/// float x, y, z (other scalar properties are skipped). Test-only, until retrofit-io lands.
fn read_ply_xyz(path: &Path) -> Vec<[f32; 3]> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .expect("end_header")
        + 11;
    let header = std::str::from_utf8(&bytes[..end]).expect("ascii header");
    assert!(
        header.contains("binary_little_endian"),
        "only binary LE in this test reader"
    );
    let mut n = 0usize;
    let mut props: Vec<(String, usize)> = Vec::new();
    let mut in_vertex = false;
    for line in header.lines() {
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.as_slice() {
            ["element", "vertex", c] => {
                n = c.parse().expect("count");
                in_vertex = true;
            }
            ["element", ..] => in_vertex = false,
            ["property", ty, name] if in_vertex => {
                let size = match *ty {
                    "float" | "float32" | "int" | "uint" | "int32" | "uint32" => 4,
                    "double" | "float64" => 8,
                    "uchar" | "uint8" | "char" | "int8" => 1,
                    "short" | "ushort" | "int16" | "uint16" => 2,
                    other => panic!("type {other}"),
                };
                props.push((name.to_string(), size));
            }
            _ => {}
        }
    }
    assert!(
        props.len() >= 3
            && props[0].0 == "x"
            && props[1].0 == "y"
            && props[2].0 == "z"
            && props[0].1 == 4
    );
    let stride: usize = props.iter().map(|p| p.1).sum();
    let body = &bytes[end..];
    assert!(body.len() >= n * stride, "truncated PLY");
    (0..n)
        .map(|i| {
            let o = i * stride;
            let f = |k: usize| {
                f32::from_le_bytes(body[o + 4 * k..o + 4 * k + 4].try_into().expect("4 bytes"))
            };
            [f(0), f(1), f(2)]
        })
        .collect()
}

/// Private minimal .mlp reader (filename + MLMatrix44 of each MLMesh).
fn read_scans(mlp: &Path) -> Vec<GtScan> {
    let text = std::fs::read_to_string(mlp).expect("mlp");
    let mut scans = Vec::new();
    for chunk in text.split("<MLMesh").skip(1) {
        let fname = chunk
            .split("filename=\"")
            .nth(1)
            .and_then(|s| s.split('"').next())
            .expect("filename");
        let mat = chunk
            .split("<MLMatrix44>")
            .nth(1)
            .and_then(|s| s.split("</MLMatrix44>").next())
            .expect("matrix");
        let v: Vec<f64> = mat
            .split_whitespace()
            .map(|x| x.parse().expect("number"))
            .collect();
        assert_eq!(v.len(), 16);
        let m = Matrix4::from_row_slice(&v);
        let global_from_scan = Rigid3::from_matrix4(&m, 1e-5).expect("rigid");
        let points_in_scan = read_ply_xyz(&mlp.parent().expect("dir").join(fname));
        scans.push(GtScan {
            global_from_scan,
            points_in_scan,
        });
    }
    scans
}

/// The last four lines of an official stdout, parsed.
fn official(path: &Path) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, String) {
    let text = std::fs::read_to_string(path).expect("official output");
    let get = |name: &str| -> Vec<f64> {
        let line = text
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("{name} line"));
        line[name.len()..]
            .split_whitespace()
            .map(|v| v.parse().expect("number"))
            .collect()
    };
    let tail: Vec<&str> = text.lines().rev().take(4).collect();
    let tail = tail
        .into_iter()
        .rev()
        .map(|l| format!("{l}\n"))
        .collect::<String>();
    (
        get("Tolerances:"),
        get("Completenesses:"),
        get("Accuracies:"),
        get("F1-scores:"),
        tail,
    )
}

fn assert_matches_official(r: &Eth3dResult, path: &Path) {
    let (tol, comp, acc, f1, tail) = official(path);
    let close = |a: &[f64], b: &[f64], what: &str| {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-5,
                "{what}[{i}]: ours {x} vs official {y} ({})",
                path.display()
            );
        }
    };
    close(&r.tolerances, &tol, "tolerance");
    close(&r.completeness, &comp, "completeness");
    close(&r.accuracy, &acc, "accuracy");
    close(&r.f1, &f1, "f1");
    let ours = eth3d_official_stdout_tail(r);
    // Tolerance line is always textually identical; the score lines agree to 1e-5 (see above).
    assert_eq!(ours.lines().next(), tail.lines().next());
    eprintln!("ours:\n{ours}official:\n{tail}");
}

#[test]
fn small_reference_and_variants_match_the_official_binary() {
    let dir = reference_dir();
    let scans = read_scans(&dir.join("gt/scan_alignment.mlp"));
    assert_eq!(scans.len(), 2);
    let opts = Eth3dOptions::default();

    let recon = read_ply_xyz(&dir.join("recon.ply"));
    assert_eq!(recon.len(), 199_215);
    let r = evaluate_eth3d(&recon, &scans, &opts, true).expect("eval");
    assert_matches_official(&r, &dir.join("official_output.txt"));
    assert_eq!(r.num_gt_points, 196_000);
    assert_eq!(r.num_recon_points, 199_215);
    // README: 47,112 of the recon points fall inside a laser beam and are scored. That count
    // comes from another re-implementation (the binary does not print it); we get 47,113, one
    // point on a float boundary, which the official scores above do not resolve.
    assert!(
        r.num_observed_recon_points.abs_diff(47_112) <= 1,
        "{}",
        r.num_observed_recon_points
    );
    // colmap_like = recon.ply with extra properties: same scores
    assert_matches_official(&r, &dir.join("variants/colmap_like.official_output.txt"));
    // per-point classes are consistent with the counts
    let classes = r.recon_classes.as_ref().expect("classes");
    let observed_last = classes[5]
        .iter()
        .filter(|c| **c != AccuracyClass::Unobserved)
        .count();
    // a point observed for any tolerance is classified at the largest one
    assert_eq!(observed_last, r.num_observed_recon_points);
    let accurate_first = classes[0]
        .iter()
        .filter(|c| **c == AccuracyClass::Accurate)
        .count();
    assert!(accurate_first < observed_last && accurate_first > observed_last / 2);
    let complete = r.gt_complete.as_ref().expect("complete");
    assert_eq!(complete[0].len(), 196_000);
    assert!(
        complete
            .windows(2)
            .all(|w| w[0].iter().zip(&w[1]).all(|(a, b)| !a | b)),
        "monotone in t"
    );

    let half = read_ply_xyz(&dir.join("variants/half.ply"));
    let r = evaluate_eth3d(&half, &scans, &opts, false).expect("eval");
    assert_matches_official(&r, &dir.join("variants/half.official_output.txt"));

    let empty = read_ply_xyz(&dir.join("variants/empty.ply"));
    assert!(empty.is_empty());
    let r = evaluate_eth3d(&empty, &scans, &opts, false).expect("eval");
    assert_matches_official(&r, &dir.join("variants/empty.official_output.txt"));

    let exact = eth3d_gt_points_global(&scans);
    let r = evaluate_eth3d(&exact, &scans, &opts, false).expect("eval");
    assert_matches_official(&r, &dir.join("variants/exact_gt.official_output.txt"));
}

#[test]
fn non_finite_points_are_skipped_and_counted() {
    let dir = reference_dir();
    let scans = read_scans(&dir.join("gt/scan_alignment.mlp"));
    let half = read_ply_xyz(&dir.join("variants/half.ply"));
    let mut with_nan = half.clone();
    with_nan.insert(10, [f32::NAN, 0.0, 0.0]);
    with_nan.push([0.0, f32::INFINITY, 0.0]);
    let opts = Eth3dOptions::default();
    let a = evaluate_eth3d(&half, &scans, &opts, false).expect("eval");
    let b = evaluate_eth3d(&with_nan, &scans, &opts, true).expect("eval");
    assert_eq!(b.num_skipped_nonfinite, 2);
    assert_eq!(a.completeness, b.completeness);
    assert_eq!(a.accuracy, b.accuracy);
    let cls = b.recon_classes.expect("classes");
    assert_eq!(cls[0].len(), with_nan.len());
    assert_eq!(cls[5][10], AccuracyClass::Unobserved);
}
