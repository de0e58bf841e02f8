//! The streaming PLY writer writes exactly the bytes of the in-memory writer, whatever the
//! batching and the reserved count width, and never leaves a temporary file behind.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_io::ply::{PointCloud, parse_ply, read_ply, write_ply};
use retrofit_io::ply_stream::{PlyLayout, PlyStreamWriter, PointBatch};
use std::path::Path;

fn cloud(seed: u64, n: usize, layout: PlyLayout) -> PointCloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut f3 = || -> [f32; 3] { std::array::from_fn(|_| rng.random_range(-10.0f32..10.0)) };
    let positions: Vec<[f32; 3]> = (0..n).map(|_| f3()).collect();
    let normals = layout.normals.then(|| (0..n).map(|_| f3()).collect());
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 1);
    PointCloud {
        positions,
        colors: layout.colors.then(|| {
            (0..n)
                .map(|_| std::array::from_fn(|_| rng.random_range(0..=255u8)))
                .collect()
        }),
        normals,
        confidence: layout
            .confidence
            .then(|| (0..n).map(|_| rng.random_range(0.0f32..1.0)).collect()),
    }
}

fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .expect("ls")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Stream `c` in batches of the given sizes (cycled).
fn stream(path: &Path, c: &PointCloud, batches: &[usize], expected: Option<u64>) -> u64 {
    let layout = PlyLayout::of(c);
    let mut w = match expected {
        Some(e) => PlyStreamWriter::with_expected_points(path, layout, e),
        None => PlyStreamWriter::create(path, layout),
    }
    .expect("create");
    let mut at = 0;
    let mut k = 0;
    while at < c.len() {
        let end = (at + batches[k % batches.len()]).min(c.len());
        k += 1;
        w.push(PointBatch {
            positions: &c.positions[at..end],
            colors: c.colors.as_ref().map(|v| &v[at..end]),
            confidence: c.confidence.as_ref().map(|v| &v[at..end]),
            normals: c.normals.as_ref().map(|v| &v[at..end]),
        })
        .expect("push");
        at = end;
    }
    assert_eq!(w.count(), c.len() as u64);
    w.finish().expect("finish")
}

#[test]
fn byte_identical_to_write_ply() {
    let dir = tempfile::tempdir().expect("tempdir");
    let layouts = [
        PlyLayout::FUSED,
        PlyLayout::default(),
        PlyLayout {
            colors: true,
            confidence: true,
            normals: true,
        },
        PlyLayout {
            colors: false,
            confidence: true,
            normals: false,
        },
    ];
    for (li, layout) in layouts.into_iter().enumerate() {
        for n in [0usize, 1, 9, 10, 1234, 100_001] {
            let c = cloud(li as u64 * 100 + n as u64, n, layout);
            let reference = dir.path().join("ref.ply");
            write_ply(&reference, &c).expect("write_ply");
            let want = std::fs::read(&reference).expect("read");
            // expected None: 8 digits reserved (the copy path for these counts); Some: exact
            // width (the patch path), or a wrong estimate
            for (expected, batches) in [
                (None, vec![usize::MAX]),
                (Some(n as u64), vec![1, 7, 1000]),
                (Some(n as u64 * 1000 + 5), vec![65_537]),
                (Some(3), vec![10_000, 1]),
            ] {
                let out = dir.path().join("stream.ply");
                assert_eq!(stream(&out, &c, &batches, expected), n as u64);
                let got = std::fs::read(&out).expect("read");
                assert!(
                    got == want,
                    "layout {layout:?}, {n} points, expected {expected:?}: bytes differ ({} vs {})",
                    got.len(),
                    want.len()
                );
                assert_eq!(read_ply(&out).expect("read back"), c);
                assert_eq!(entries(dir.path()), ["ref.ply", "stream.ply"]);
            }
        }
    }
}

#[test]
fn known_bytes_of_a_fused_cloud() {
    // written out by hand from the format, independent of the writer's code
    let c = PointCloud {
        positions: vec![[1.0, -2.0, 0.5], [0.0, 3.25, -1.0]],
        colors: Some(vec![[255, 0, 7], [1, 2, 3]]),
        normals: None,
        confidence: Some(vec![0.75, 1.0]),
    };
    let mut want = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\n\
property float x\nproperty float y\nproperty float z\n\
property uchar red\nproperty uchar green\nproperty uchar blue\n\
property float confidence\nend_header\n"
        .to_vec();
    for (p, (rgb, conf)) in [
        ([1.0f32, -2.0, 0.5], ([255u8, 0, 7], 0.75f32)),
        ([0.0, 3.25, -1.0], ([1, 2, 3], 1.0)),
    ] {
        for v in p {
            want.extend_from_slice(&v.to_le_bytes());
        }
        want.extend_from_slice(&rgb);
        want.extend_from_slice(&conf.to_le_bytes());
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("c.ply");
    stream(&out, &c, &[1], None);
    assert_eq!(std::fs::read(&out).expect("read"), want);
    write_ply(&out, &c).expect("write");
    assert_eq!(std::fs::read(&out).expect("read"), want);
}

#[test]
fn dropped_unfinished_leaves_nothing_and_keeps_the_old_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("cloud.ply");
    let c = cloud(1, 5000, PlyLayout::FUSED);
    {
        let mut w = PlyStreamWriter::create(&out, PlyLayout::FUSED).expect("create");
        w.push_cloud(&c).expect("push");
        assert_eq!(entries(dir.path()).len(), 1, "the temporary file");
    }
    assert!(entries(dir.path()).is_empty(), "{:?}", entries(dir.path()));

    std::fs::write(&out, b"old").expect("write");
    {
        let mut w = PlyStreamWriter::create(&out, PlyLayout::FUSED).expect("create");
        w.push_cloud(&c).expect("push");
    }
    assert_eq!(std::fs::read(&out).expect("read"), b"old");
    assert_eq!(entries(dir.path()), ["cloud.ply"]);
}

#[test]
fn bad_batches_and_targets_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("cloud.ply");
    let mut w = PlyStreamWriter::create(&out, PlyLayout::FUSED).expect("create");
    let p = [[0f32; 3]; 3];
    // no colours for a layout with colours
    let e = w
        .push(PointBatch {
            positions: &p,
            confidence: Some(&[1.0; 3]),
            ..PointBatch::default()
        })
        .expect_err("colours missing");
    assert!(
        e.to_string().contains("cloud.ply") && e.to_string().contains("colors"),
        "{e}"
    );
    // wrong length
    let e = w
        .push(PointBatch {
            positions: &p,
            colors: Some(&[[0; 3]; 2]),
            confidence: Some(&[1.0; 3]),
            normals: None,
        })
        .expect_err("length");
    assert!(e.to_string().contains("2 entries for 3 positions"), "{e}");
    // an attribute the layout does not have
    assert!(
        w.push(PointBatch {
            positions: &p,
            colors: Some(&[[0; 3]; 3]),
            confidence: Some(&[1.0; 3]),
            normals: Some(&p),
        })
        .is_err()
    );
    // nothing was written by the refused batches
    assert_eq!(w.finish().expect("finish"), 0);
    assert_eq!(read_ply(&out).expect("read").len(), 0);

    // a folder as the target, a missing folder
    let e = PlyStreamWriter::create(dir.path(), PlyLayout::FUSED).expect_err("folder");
    assert!(e.to_string().contains("regular file"), "{e}");
    let e = PlyStreamWriter::create(&dir.path().join("no/such/c.ply"), PlyLayout::FUSED)
        .expect_err("missing folder");
    assert!(e.to_string().contains("no/such/c.ply"), "{e}");
}

/// What our reader accepts in the count field (the streaming writer does not rely on it: it
/// writes the plain count, but this documents the convention for padded headers).
#[test]
fn reader_accepts_padded_counts() {
    let body: Vec<u8> = [1.0f32, 2.0, 3.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    for count in ["1", "0001", "   1", "1   ", "\t1", "+1"] {
        let mut b = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex {count}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
        )
        .into_bytes();
        b.extend_from_slice(&body);
        let c = parse_ply(&b, Path::new("padded.ply")).expect(count);
        assert_eq!(c.positions, vec![[1.0, 2.0, 3.0]], "{count:?}");
    }
    // a negative count or a non-integer is refused
    for count in ["-1", "1e0", "0x1", "1.0"] {
        let mut b = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex {count}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
        )
        .into_bytes();
        b.extend_from_slice(&body);
        assert!(parse_ply(&b, Path::new("padded.ply")).is_err(), "{count:?}");
    }
}
