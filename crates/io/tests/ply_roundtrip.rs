//! PLY round trips, and agreement with the `ply-rs-bw` crate (byte-identical output, identical
//! values read).

use ply_rs_bw::ply::{
    Addable, DefaultElement, ElementDef, Encoding, Ply, Property, PropertyDef, PropertyType,
    ScalarType,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_io::ply::{self, PointCloud};

fn random_cloud(n: usize, seed: u64, colors: bool, normals: bool, conf: bool) -> PointCloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut f = || rng.random_range(-100.0f32..100.0);
    let positions: Vec<[f32; 3]> = (0..n).map(|_| [f(), f(), f()]).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 1);
    PointCloud {
        positions,
        colors: colors.then(|| {
            (0..n)
                .map(|_| [rng.random(), rng.random(), rng.random()])
                .collect()
        }),
        normals: normals.then(|| {
            (0..n)
                .map(|_| {
                    [
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    ]
                })
                .collect()
        }),
        confidence: conf.then(|| (0..n).map(|_| rng.random_range(0.0..1.0)).collect()),
    }
}

fn scalar(name: &str, t: ScalarType) -> PropertyDef {
    PropertyDef::new(name.to_string(), PropertyType::Scalar(t))
}

/// The same cloud as a ply-rs-bw `Ply`, in `write_ply`'s property order.
fn to_ply_rs(cloud: &PointCloud, encoding: Encoding) -> Ply<DefaultElement> {
    let mut ply = Ply::<DefaultElement>::new();
    ply.header.encoding = encoding;
    let mut el = ElementDef::new("vertex".to_string());
    for n in ["x", "y", "z"] {
        el.properties.add(scalar(n, ScalarType::Float));
    }
    if cloud.colors.is_some() {
        for n in ["red", "green", "blue"] {
            el.properties.add(scalar(n, ScalarType::UChar));
        }
    }
    if cloud.confidence.is_some() {
        el.properties.add(scalar("confidence", ScalarType::Float));
    }
    if cloud.normals.is_some() {
        for n in ["nx", "ny", "nz"] {
            el.properties.add(scalar(n, ScalarType::Float));
        }
    }
    ply.header.elements.add(el);
    let mut verts = Vec::new();
    for i in 0..cloud.len() {
        let mut v = DefaultElement::new();
        for (k, n) in ["x", "y", "z"].iter().enumerate() {
            v.insert(n.to_string(), Property::Float(cloud.positions[i][k]));
        }
        if let Some(c) = &cloud.colors {
            for (k, n) in ["red", "green", "blue"].iter().enumerate() {
                v.insert(n.to_string(), Property::UChar(c[i][k]));
            }
        }
        if let Some(c) = &cloud.confidence {
            v.insert("confidence".to_string(), Property::Float(c[i]));
        }
        if let Some(nr) = &cloud.normals {
            for (k, n) in ["nx", "ny", "nz"].iter().enumerate() {
                v.insert(n.to_string(), Property::Float(nr[i][k]));
            }
        }
        verts.push(v);
    }
    ply.payload.insert("vertex".to_string(), verts);
    ply
}

fn ply_rs_bytes(mut ply: Ply<DefaultElement>) -> Vec<u8> {
    let mut buf = Vec::new();
    ply_rs_bw::writer::Writer::new()
        .write_ply(&mut buf, &mut ply)
        .expect("ply-rs write");
    buf
}

fn float_of(p: &Property) -> f32 {
    match p {
        Property::Float(v) => *v,
        other => panic!("not a float: {other:?}"),
    }
}

const LAYOUTS: [(bool, bool, bool); 5] = [
    (false, false, false),
    (true, false, false),
    (true, false, true),
    (false, true, false),
    (true, true, true),
];

#[test]
fn binary_output_is_byte_identical_to_ply_rs_bw() {
    for (i, &(c, n, q)) in LAYOUTS.iter().enumerate() {
        let cloud = random_cloud(777, 10 + i as u64, c, n, q);
        let mut mine = Vec::new();
        ply::write_ply_to(&mut mine, &cloud).expect("write");
        let theirs = ply_rs_bytes(to_ply_rs(&cloud, Encoding::BinaryLittleEndian));
        assert_eq!(mine, theirs, "layout colors={c} normals={n} confidence={q}");
    }
}

#[test]
fn ply_rs_bw_reads_our_files_with_identical_values() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cloud = random_cloud(500, 3, true, true, true);
    for ascii in [false, true] {
        let p = dir.path().join(if ascii { "a.ply" } else { "b.ply" });
        if ascii {
            ply::write_ply_ascii(&p, &cloud).expect("write");
        } else {
            ply::write_ply(&p, &cloud).expect("write");
        }
        let mut f = std::fs::File::open(&p).expect("open");
        let parsed = ply_rs_bw::parser::Parser::<DefaultElement>::new()
            .read_ply(&mut f)
            .expect("ply-rs read");
        let verts = &parsed.payload["vertex"];
        assert_eq!(verts.len(), cloud.len());
        for (i, v) in verts.iter().enumerate() {
            let xyz = [float_of(&v["x"]), float_of(&v["y"]), float_of(&v["z"])];
            assert_eq!(xyz, cloud.positions[i]);
            assert_eq!(
                float_of(&v["confidence"]),
                cloud.confidence.as_ref().expect("conf")[i]
            );
            assert_eq!(
                v["red"],
                Property::UChar(cloud.colors.as_ref().expect("rgb")[i][0])
            );
            assert_eq!(float_of(&v["nz"]), cloud.normals.as_ref().expect("n")[i][2]);
        }
    }
}

#[test]
fn we_read_ply_rs_bw_files_in_every_encoding() {
    for (i, &(c, n, q)) in LAYOUTS.iter().enumerate() {
        let cloud = random_cloud(300, 40 + i as u64, c, n, q);
        for enc in [
            Encoding::Ascii,
            Encoding::BinaryLittleEndian,
            Encoding::BinaryBigEndian,
        ] {
            let dir = tempfile::tempdir().expect("tempdir");
            let p = dir.path().join("x.ply");
            std::fs::write(&p, ply_rs_bytes(to_ply_rs(&cloud, enc))).expect("write");
            assert_eq!(
                ply::read_ply(&p).expect("read"),
                cloud,
                "{enc:?} {c} {n} {q}"
            );
            assert_eq!(ply::read_ply_positions(&p).expect("read"), cloud.positions);
        }
    }
}

#[test]
fn exact_round_trips_binary_and_ascii() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (i, &(c, n, q)) in LAYOUTS.iter().enumerate() {
        let mut cloud = random_cloud(1000, 70 + i as u64, c, n, q);
        // awkward values: tiny, huge, negative zero, subnormal
        cloud.positions[0] = [1e-38, -0.0, 3.4e38];
        cloud.positions[1] = [f32::from_bits(1), 0.1, -1.0 / 3.0];
        for ascii in [false, true] {
            let p = dir.path().join(format!("{i}{ascii}.ply"));
            if ascii {
                ply::write_ply_ascii(&p, &cloud).expect("write");
            } else {
                ply::write_ply(&p, &cloud).expect("write");
            }
            let back = ply::read_ply(&p).expect("read");
            assert_eq!(back, cloud);
            let bits = |v: &[[f32; 3]]| {
                v.iter()
                    .flat_map(|a| a.map(f32::to_bits))
                    .collect::<Vec<u32>>()
            };
            assert_eq!(
                bits(&back.positions),
                bits(&cloud.positions),
                "bit-exact (−0.0 included)"
            );
        }
    }
    // empty cloud
    let p = dir.path().join("empty.ply");
    ply::write_ply(&p, &PointCloud::default()).expect("write");
    assert_eq!(ply::read_ply(&p).expect("read"), PointCloud::default());
}

/// A cloud with double x/y/z, extra properties between and after, alias names, and a face element
/// with a list before and after the vertices: everything but x/y/z/colour/normal/quality skipped.
fn exotic(enc: Encoding, faces_first: bool) -> (Ply<DefaultElement>, Vec<[f64; 3]>) {
    let mut ply = Ply::<DefaultElement>::new();
    ply.header.encoding = enc;
    ply.header.comments.push("exotic".to_string());
    let mut face = ElementDef::new("face".to_string());
    face.properties.add(PropertyDef::new(
        "vertex_indices".to_string(),
        PropertyType::List(ScalarType::UChar, ScalarType::Int),
    ));
    face.properties.add(scalar("flags", ScalarType::Short));
    let mut el = ElementDef::new("vertex".to_string());
    el.properties.add(scalar("id", ScalarType::UInt));
    el.properties.add(scalar("x", ScalarType::Double));
    el.properties.add(scalar("y", ScalarType::Double));
    el.properties.add(scalar("alpha", ScalarType::UChar));
    el.properties.add(scalar("z", ScalarType::Double));
    el.properties.add(scalar("diffuse_red", ScalarType::UChar));
    el.properties
        .add(scalar("diffuse_green", ScalarType::UChar));
    el.properties.add(scalar("diffuse_blue", ScalarType::UChar));
    el.properties.add(scalar("quality", ScalarType::Double));
    el.properties.add(PropertyDef::new(
        "tags".to_string(),
        PropertyType::List(ScalarType::UChar, ScalarType::Float),
    ));
    if faces_first {
        ply.header.elements.add(face);
        ply.header.elements.add(el);
    } else {
        ply.header.elements.add(el);
        ply.header.elements.add(face);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut xyz = Vec::new();
    let mut verts = Vec::new();
    for i in 0..50u32 {
        let p = [
            rng.random_range(-1e3..1e3),
            rng.random_range(-1e3..1e3),
            1.0 + f64::from(i) * 1e-9,
        ];
        xyz.push(p);
        let mut v = DefaultElement::new();
        v.insert("id".into(), Property::UInt(i));
        v.insert("x".into(), Property::Double(p[0]));
        v.insert("y".into(), Property::Double(p[1]));
        v.insert("alpha".into(), Property::UChar(9));
        v.insert("z".into(), Property::Double(p[2]));
        v.insert("diffuse_red".into(), Property::UChar(i as u8));
        v.insert("diffuse_green".into(), Property::UChar(2 * i as u8));
        v.insert("diffuse_blue".into(), Property::UChar(255));
        v.insert("quality".into(), Property::Double(f64::from(i) / 7.0));
        v.insert(
            "tags".into(),
            Property::ListFloat((0..(i % 4)).map(|k| k as f32).collect()),
        );
        verts.push(v);
    }
    let mut faces = Vec::new();
    for i in 0..20i32 {
        let mut f = DefaultElement::new();
        f.insert(
            "vertex_indices".into(),
            Property::ListInt((0..(i % 5)).collect()),
        );
        f.insert("flags".into(), Property::Short(-3));
        faces.push(f);
    }
    ply.payload.insert("vertex".into(), verts);
    ply.payload.insert("face".into(), faces);
    (ply, xyz)
}

#[test]
fn doubles_extra_properties_lists_and_faces_are_read_correctly() {
    let dir = tempfile::tempdir().expect("tempdir");
    for enc in [
        Encoding::Ascii,
        Encoding::BinaryLittleEndian,
        Encoding::BinaryBigEndian,
    ] {
        for faces_first in [false, true] {
            let (ply, xyz) = exotic(enc, faces_first);
            let p = dir.path().join("e.ply");
            std::fs::write(&p, ply_rs_bytes(ply)).expect("write");
            let c = ply::read_ply(&p).unwrap_or_else(|e| panic!("{enc:?} {faces_first}: {e}"));
            assert_eq!(c.len(), 50);
            for (i, (got, want)) in c.positions.iter().zip(&xyz).enumerate() {
                // double → f32 by rounding to nearest (the official evaluator reads zeros here)
                assert_eq!(*got, want.map(|v| v as f32), "vertex {i}");
                assert_ne!(*got, [0.0; 3]);
            }
            let colors = c.colors.as_ref().expect("diffuse_* colours");
            assert_eq!(colors[7], [7, 14, 255]);
            let conf = c.confidence.as_ref().expect("quality as confidence");
            assert_eq!(conf[7], (7.0f64 / 7.0) as f32);
            assert_eq!(conf[3], (3.0f64 / 7.0) as f32);
            assert!(c.normals.is_none());
            assert_eq!(ply::read_ply_positions(&p).expect("positions"), c.positions);
        }
    }
}

#[test]
fn mismatched_attribute_lengths_are_refused_before_writing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut cloud = random_cloud(10, 1, true, false, false);
    cloud.colors.as_mut().expect("colors").pop();
    let p = dir.path().join("bad.ply");
    let err = ply::write_ply(&p, &cloud).expect_err("must refuse");
    assert_eq!(err.kind(), retrofit_io::IoErrorKind::InvalidValue);
    assert!(
        err.to_string().contains("bad.ply") && err.to_string().contains("colors"),
        "{err}"
    );
    assert!(
        std::fs::read_dir(dir.path()).expect("dir").next().is_none(),
        "nothing written"
    );
}
