//! Depth folders: round trip, every kind of damage reported with the file's name, and the scan
//! that resume and `fuse` use.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::Map2;
use retrofit_io::depthdir::{
    DepthDirErrorKind, Expected, FORMAT_VERSION, Fingerprint, ViewMaps, ViewStatus, WrittenBy,
    read_view, scan_dir, verify_view, view_paths, write_view,
};
use serde_json::json;
use std::path::Path;

fn maps(seed: u64, w: usize, h: usize, normals: bool) -> ViewMaps {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let depth = Map2::from_fn(w, h, |c, r| {
        if (c + r) % 17 == 0 {
            f32::NAN
        } else if (c * r) % 23 == 1 {
            f32::INFINITY
        } else {
            rng.random_range(0.5f32..20.0)
        }
    });
    let confidence = Map2::from_fn(w, h, |_, _| rng.random_range(0.0f32..1.0));
    let normal = normals.then(|| {
        Map2::from_fn(w, h, |_, _| {
            let v: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0f32..1.0));
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-6);
            v.map(|x| x / n)
        })
    });
    ViewMaps {
        depth,
        confidence,
        normal,
    }
}

fn fingerprint(image: &str) -> Fingerprint {
    let mut f = Fingerprint::new();
    f.add("calibration", b"PINHOLE 1 64 48 50 50 32 24")
        .add("image", image.as_bytes())
        .add("options", b"{\"mode\":\"full\"}");
    f
}

fn options() -> serde_json::Value {
    json!({"mode": "full", "fuse": {"min_consistent_views": 3, "max_reproj_error_px": 2.0}})
}

/// Bitwise equality of maps holding NaN.
fn same_bits(a: &Map2<f32>, b: &Map2<f32>) -> bool {
    a.width() == b.width()
        && a.height() == b.height()
        && a.as_slice()
            .iter()
            .zip(b.as_slice())
            .all(|(x, y)| x.to_bits() == y.to_bits())
}

/// What a reader expects of a `width × height` view.
fn expected<'a>(
    (width, height): (usize, usize),
    fingerprint: &'a Fingerprint,
    options: &'a serde_json::Value,
) -> Expected<'a> {
    Expected {
        width,
        height,
        fingerprint,
        options,
    }
}

const NAME: &str = "dslr_images_undistorted/0003.png";

fn write(dir: &Path, m: &ViewMaps) {
    write_view(
        dir,
        NAME,
        m,
        &fingerprint("img3"),
        &options(),
        &WrittenBy::now("run-a"),
    )
    .expect("write");
}

#[test]
fn round_trip_bit_exact_with_and_without_normals() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fp = fingerprint("img3");
    let opts = options();
    let expect = expected((37, 21), &fp, &opts);
    for normals in [true, false] {
        let m = maps(7, 37, 21, normals);
        write(dir.path(), &m);
        let back = read_view(dir.path(), NAME, &expect).expect("read");
        assert!(same_bits(&back.depth, &m.depth));
        assert!(same_bits(&back.confidence, &m.confidence));
        assert_eq!(back.normal, m.normal);
        let sc = verify_view(dir.path(), NAME, &expect).expect("verify");
        assert_eq!(sc.version, FORMAT_VERSION);
        assert_eq!(sc.view, NAME);
        assert_eq!(sc.written_by.run_id, "run-a");
        assert_eq!(sc.written_by.pid, std::process::id());
        assert_eq!(sc.maps.contains_key("normal"), normals);
        let p = view_paths(dir.path(), NAME).expect("paths");
        assert_eq!(
            p.normal.exists(),
            normals,
            "a stale normal map must be removed"
        );
    }
    // nothing but the view's files (no temporary files) in its folder
    let mut names: Vec<String> = std::fs::read_dir(dir.path().join("dslr_images_undistorted"))
        .expect("ls")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["0003.png.conf.bin", "0003.png.depth.bin", "0003.png.json"]
    );
}

#[test]
fn map_files_are_colmap_layout() {
    let dir = tempfile::tempdir().expect("tempdir");
    let m = maps(3, 5, 4, true);
    write(dir.path(), &m);
    let p = view_paths(dir.path(), NAME).expect("paths");
    let bytes = std::fs::read(&p.normal).expect("read");
    let header = b"5&4&3&";
    assert_eq!(&bytes[..header.len()], header);
    let vals: Vec<f32> = bytes[header.len()..]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(vals.len(), 5 * 4 * 3);
    let n = m.normal.as_ref().expect("normals");
    // channel-planar: channel c of pixel (col, row) at c·W·H + row·W + col
    for c in 0..3 {
        for r in 0..4 {
            for col in 0..5 {
                assert_eq!(vals[c * 20 + r * 5 + col], n.get(col, r)[c]);
            }
        }
    }
    let d = std::fs::read(&p.depth).expect("read");
    assert_eq!(&d[..6], b"5&4&1&");
    assert_eq!(d.len(), 6 + 5 * 4 * 4);
}

fn expect_kind(
    dir: &Path,
    fp: &Fingerprint,
    opts: &serde_json::Value,
    size: (usize, usize),
) -> (DepthDirErrorKind, String, std::path::PathBuf) {
    let e = expected(size, fp, opts);
    let err = read_view(dir, NAME, &e).expect_err("must fail");
    // the scan agrees with the reader
    match &scan_dir(dir, &[(NAME, e)])[0].1 {
        ViewStatus::Invalid(s) => assert_eq!(s.kind(), err.kind()),
        ViewStatus::Missing => assert_eq!(err.kind(), DepthDirErrorKind::Missing),
        ViewStatus::Complete(_) => panic!("scan says complete for {err}"),
    }
    (err.kind(), err.to_string(), err.path().to_path_buf())
}

#[test]
fn damage_is_reported_with_the_file() {
    let fp = fingerprint("img3");
    let opts = options();
    let fresh = || {
        let dir = tempfile::tempdir().expect("tempdir");
        write(dir.path(), &maps(11, 16, 9, true));
        let p = view_paths(dir.path(), NAME).expect("paths");
        (dir, p)
    };

    // truncated depth map
    let (dir, p) = fresh();
    let b = std::fs::read(&p.depth).expect("read");
    std::fs::write(&p.depth, &b[..b.len() - 7]).expect("write");
    let (k, msg, path) = expect_kind(dir.path(), &fp, &opts, (16, 9));
    assert_eq!(k, DepthDirErrorKind::Truncated, "{msg}");
    assert_eq!(path, p.depth);
    assert!(
        msg.contains("0003.png.depth.bin") && msg.contains("truncated"),
        "{msg}"
    );

    // a missing map file counts as truncated (the sidecar promises it)
    let (dir, p) = fresh();
    std::fs::remove_file(&p.confidence).expect("rm");
    let (k, msg, path) = expect_kind(dir.path(), &fp, &opts, (16, 9));
    assert_eq!(k, DepthDirErrorKind::Truncated, "{msg}");
    assert_eq!(path, p.confidence);

    // one flipped bit in the normals
    let (dir, p) = fresh();
    let mut b = std::fs::read(&p.normal).expect("read");
    let i = b.len() - 100;
    b[i] ^= 0x10;
    std::fs::write(&p.normal, &b).expect("write");
    let (k, msg, path) = expect_kind(dir.path(), &fp, &opts, (16, 9));
    assert_eq!(k, DepthDirErrorKind::Corrupted, "{msg}");
    assert_eq!(path, p.normal);
    assert!(msg.contains("SHA-256"), "{msg}");

    // a longer file
    let (dir, p) = fresh();
    let mut b = std::fs::read(&p.depth).expect("read");
    b.extend_from_slice(&[0; 4]);
    std::fs::write(&p.depth, &b).expect("write");
    let (k, msg, _) = expect_kind(dir.path(), &fp, &opts, (16, 9));
    assert_eq!(k, DepthDirErrorKind::SizeMismatch, "{msg}");

    // the view has another size now
    let (dir, p) = fresh();
    let (k, msg, path) = expect_kind(dir.path(), &fp, &opts, (32, 18));
    assert_eq!(k, DepthDirErrorKind::SizeMismatch, "{msg}");
    assert_eq!(path, p.sidecar);
    assert!(msg.contains("16x9") && msg.contains("32x18"), "{msg}");

    // another format version
    let (dir, p) = fresh();
    let s = std::fs::read_to_string(&p.sidecar).expect("read");
    std::fs::write(&p.sidecar, s.replace("\"version\": 1", "\"version\": 2")).expect("write");
    let (k, msg, path) = expect_kind(dir.path(), &fp, &opts, (16, 9));
    assert_eq!(k, DepthDirErrorKind::FormatVersion, "{msg}");
    assert_eq!(path, p.sidecar);
    assert!(msg.contains("version 2"), "{msg}");

    // another image (fingerprint) and other options: the message names what differs
    let (dir, _) = fresh();
    let other = fingerprint("img3 rewritten");
    let mut other_opts = options();
    other_opts["fuse"]["min_consistent_views"] = json!(2);
    let (k, msg, _) = expect_kind(dir.path(), &other, &other_opts, (16, 9));
    assert_eq!(k, DepthDirErrorKind::Mismatch, "{msg}");
    assert!(msg.contains("input \"image\" differs"), "{msg}");
    assert!(!msg.contains("calibration"), "{msg}");
    assert!(
        msg.contains("options.fuse.min_consistent_views: 3 in the folder, 2 now"),
        "{msg}"
    );

    // an extra input in this run
    let (dir, _) = fresh();
    let mut more = fingerprint("img3");
    more.add("backbone", b"onnx");
    let (k, msg, _) = expect_kind(dir.path(), &more, &opts, (16, 9));
    assert_eq!(k, DepthDirErrorKind::Mismatch, "{msg}");
    assert!(msg.contains("\"backbone\""), "{msg}");

    // a sidecar copied from another view
    let (dir, p) = fresh();
    let other_name = "dslr_images_undistorted/0004.png";
    let q = view_paths(dir.path(), other_name).expect("paths");
    std::fs::copy(&p.sidecar, &q.sidecar).expect("copy");
    let e = expected((16, 9), &fp, &opts);
    let err = read_view(dir.path(), other_name, &e).expect_err("other view");
    assert_eq!(err.kind(), DepthDirErrorKind::Mismatch, "{err}");
    assert!(
        err.to_string().contains("0004.png.json") && err.to_string().contains("0003.png"),
        "{err}"
    );

    // garbage sidecar
    let (dir, p) = fresh();
    std::fs::write(&p.sidecar, b"{ not json").expect("write");
    let (k, msg, _) = expect_kind(dir.path(), &fp, &opts, (16, 9));
    assert_eq!(k, DepthDirErrorKind::Parse, "{msg}");
    assert!(msg.contains("0003.png.json"), "{msg}");

    // a bad map header of the right length
    let (dir, p) = fresh();
    let mut b = std::fs::read(&p.depth).expect("read");
    b[..6].copy_from_slice(b"9&9&1&");
    std::fs::write(&p.depth, &b).expect("write");
    let (k, msg, _) = expect_kind(dir.path(), &fp, &opts, (16, 9));
    assert_eq!(k, DepthDirErrorKind::SizeMismatch, "{msg}");

    // no sidecar: missing
    let (dir, p) = fresh();
    std::fs::remove_file(&p.sidecar).expect("rm");
    let (k, _, path) = expect_kind(dir.path(), &fp, &opts, (16, 9));
    assert_eq!(k, DepthDirErrorKind::Missing);
    assert_eq!(path, p.sidecar);
}

#[test]
fn scan_classifies_each_view() {
    let dir = tempfile::tempdir().expect("tempdir");
    let opts = options();
    let names = ["a/v0.jpg", "a/v1.jpg", "a/v2.jpg", "b/v3.jpg"];
    let fps: Vec<Fingerprint> = names.iter().map(|n| fingerprint(n)).collect();
    for (i, n) in names.iter().enumerate().take(3) {
        write_view(
            dir.path(),
            n,
            &maps(i as u64, 12, 8, i == 0),
            &fps[i],
            &opts,
            &WrittenBy::now(WrittenBy::new_run_id()),
        )
        .expect("write");
    }
    // damage v1
    let p = view_paths(dir.path(), names[1]).expect("paths");
    let mut b = std::fs::read(&p.depth).expect("read");
    b[20] ^= 1;
    std::fs::write(&p.depth, &b).expect("write");
    let expected: Vec<(&str, Expected<'_>)> = names
        .iter()
        .zip(&fps)
        .map(|(n, fp)| (*n, expected((12, 8), fp, &opts)))
        .collect();
    let st = scan_dir(dir.path(), &expected);
    let got: Vec<(&str, &str)> = st
        .iter()
        .map(|(n, s)| {
            (
                n.as_str(),
                match s {
                    ViewStatus::Complete(_) => "complete",
                    ViewStatus::Missing => "missing",
                    ViewStatus::Invalid(_) => "invalid",
                },
            )
        })
        .collect();
    assert_eq!(
        got,
        [
            ("a/v0.jpg", "complete"),
            ("a/v1.jpg", "invalid"),
            ("a/v2.jpg", "complete"),
            ("b/v3.jpg", "missing")
        ]
    );
    if let ViewStatus::Invalid(e) = &st[1].1 {
        assert_eq!(e.kind(), DepthDirErrorKind::Corrupted);
        assert!(e.to_string().contains("v1.jpg.depth.bin"), "{e}");
    }
    // a folder that does not exist: every view missing
    let none = scan_dir(&dir.path().join("nope"), &expected);
    assert!(none.iter().all(|(_, s)| matches!(s, ViewStatus::Missing)));
}

#[test]
fn rewriting_a_view_replaces_it_and_bad_input_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fp = fingerprint("img3");
    let opts = options();
    write(dir.path(), &maps(1, 10, 10, true));
    let m2 = maps(2, 10, 10, false);
    write(dir.path(), &m2);
    let e = expected((10, 10), &fp, &opts);
    let back = read_view(dir.path(), NAME, &e).expect("read");
    assert!(same_bits(&back.depth, &m2.depth));
    assert!(back.normal.is_none());

    // maps of different sizes
    let mut bad = maps(3, 10, 10, false);
    bad.confidence = Map2::filled(9, 10, 0.5);
    let err = write_view(dir.path(), NAME, &bad, &fp, &opts, &WrittenBy::now("r"))
        .expect_err("sizes differ");
    assert_eq!(err.kind(), DepthDirErrorKind::InvalidInput);
    assert!(err.to_string().contains("9x10"), "{err}");
    // names that would escape the folder
    for name in ["../x.png", "/abs.png", "", "a/../../b"] {
        let err = write_view(dir.path(), name, &m2, &fp, &opts, &WrittenBy::now("r"))
            .expect_err("bad name");
        assert_eq!(err.kind(), DepthDirErrorKind::InvalidInput, "{name}");
    }
    // a folder that cannot be created names it
    let file = dir.path().join("plain-file");
    std::fs::write(&file, b"x").expect("write");
    let err = write_view(&file, "v.png", &m2, &fp, &opts, &WrittenBy::now("r"))
        .expect_err("not a folder");
    assert!(err.to_string().contains("plain-file"), "{err}");
}

#[test]
fn fingerprint_is_stable_and_order_independent() {
    let mut a = Fingerprint::new();
    a.add("x", b"1").add("y", b"2");
    let mut b = Fingerprint::new();
    b.add("y", b"2").add("x", b"1");
    assert_eq!(a.digest(), b.digest());
    assert_eq!(a.digest().len(), 64);
    // the label matters, and the split of bytes between calls matters (length prefixes)
    let mut c = Fingerprint::new();
    c.add("x", b"2").add("y", b"1");
    assert_ne!(a.digest(), c.digest());
    let mut d = Fingerprint::new();
    d.add("x", b"12");
    let mut e = Fingerprint::new();
    e.add("x", b"1").add("x", b"2");
    assert_ne!(d.digest(), e.digest());
    // known answers (computed independently with Python's hashlib from the documented rule)
    assert_eq!(
        Fingerprint::new().digest(),
        "1febe459b3bad968d393f98bef5fe3c5669506b1dc454a01d3ef7706543bc656"
    );
    assert_eq!(
        a.digest(),
        "918cb8674c8955e4bc67d5afc6baa2dc133267ac453d0e354e5dd2a590dd64e6"
    );
    // file identity: changes with the contents' size
    let dir = tempfile::tempdir().expect("tempdir");
    let f = dir.path().join("img.png");
    std::fs::write(&f, b"abc").expect("write");
    let mut g1 = Fingerprint::new();
    g1.add_file_identity("image", &f).expect("stat");
    std::fs::write(&f, b"abcd").expect("write");
    let mut g2 = Fingerprint::new();
    g2.add_file_identity("image", &f).expect("stat");
    assert_ne!(g1.digest(), g2.digest());
    let err = Fingerprint::new()
        .add_file_identity("image", &dir.path().join("missing.png"))
        .map(|_| ())
        .expect_err("missing");
    assert!(err.to_string().contains("missing.png"), "{err}");
}

/// A failure marker: read back with its reason, refused for other inputs or options, replaced
/// by the view's maps (and replacing them).
#[test]
fn failure_markers_round_trip_and_are_checked() {
    use retrofit_io::depthdir::{failed_path, read_failed, read_sidecar, write_failed};
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let fp = fingerprint("a.png");
    let opts = options();
    let expect = expected((64, 48), &fp, &opts);
    let by = WrittenBy::now("run-1");
    assert_eq!(read_failed(d, "sub/a.png", &expect).expect("none"), None);
    write_view(d, "sub/a.png", &maps(1, 64, 48, false), &fp, &opts, &by).expect("write");
    write_failed(d, "sub/a.png", &fp, &opts, "no usable source view", &by).expect("marker");
    assert_eq!(
        read_failed(d, "sub/a.png", &expect)
            .expect("read")
            .as_deref(),
        Some("no usable source view")
    );
    // the marker replaced the sidecar
    assert_eq!(
        read_sidecar(d, "sub/a.png", &expect)
            .expect_err("gone")
            .kind(),
        DepthDirErrorKind::Missing
    );
    // other inputs, other options: a mismatch naming the marker
    let other = fingerprint("b.png");
    let e = read_failed(
        d,
        "sub/a.png",
        &Expected {
            fingerprint: &other,
            ..expect
        },
    )
    .expect_err("other inputs");
    assert_eq!(e.kind(), DepthDirErrorKind::Mismatch);
    assert!(e.to_string().contains("a.png.failed.json"), "{e}");
    assert!(e.to_string().contains("\"image\""), "{e}");
    let opts2 = json!({"mode": "coarse"});
    let e = read_failed(
        d,
        "sub/a.png",
        &Expected {
            options: &opts2,
            ..expect
        },
    )
    .expect_err("other options");
    assert!(e.to_string().contains("options.mode"), "{e}");
    // garbage: a parse error naming the file
    let p = failed_path(d, "sub/a.png").expect("path");
    std::fs::write(&p, b"{not json").expect("write");
    let e = read_failed(d, "sub/a.png", &expect).expect_err("garbage");
    assert_eq!(e.kind(), DepthDirErrorKind::Parse);
    // the view's maps remove the marker
    write_view(d, "sub/a.png", &maps(1, 64, 48, false), &fp, &opts, &by).expect("write");
    assert!(!p.exists());
    assert_eq!(read_failed(d, "sub/a.png", &expect).expect("none"), None);
    verify_view(d, "sub/a.png", &expect).expect("complete");
}
