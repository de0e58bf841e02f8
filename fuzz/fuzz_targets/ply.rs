//! The PLY reader (ascii, binary little- and big-endian) on arbitrary bytes: no panic, errors
//! name the file, an accepted cloud is consistent, agrees with the positions-only path, and
//! survives a write/read round trip bit for bit.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retrofit_fuzz::{check_error, same_bits};
use retrofit_io::ply;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz/input.ply");
    let full = ply::parse_ply(data, path);
    let positions = ply::parse_ply_positions(data, path);
    match (&full, &positions) {
        (Ok(cloud), Ok(pos)) => {
            cloud.validate().expect("attribute lengths agree");
            assert!(
                same_bits(&cloud.positions, pos),
                "positions-only path disagrees"
            );
            if cloud.len() <= 4096 {
                let mut bytes = Vec::new();
                ply::write_ply_to(&mut bytes, cloud).expect("a valid cloud writes");
                let back = ply::parse_ply(&bytes, path).expect("our own output reads back");
                assert!(same_bits(&back.positions, &cloud.positions));
                assert_eq!(back.colors, cloud.colors);
                let bits = |v: &Option<Vec<f32>>| {
                    v.as_ref()
                        .map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
                };
                assert_eq!(bits(&back.confidence), bits(&cloud.confidence));
                assert_eq!(back.normals.is_some(), cloud.normals.is_some());
                if let (Some(a), Some(b)) = (&back.normals, &cloud.normals) {
                    assert!(same_bits(a, b));
                }
            }
        }
        (Err(e), Err(e2)) => {
            check_error(e, path, data);
            check_error(e2, path, data);
        }
        // the positions-only path skips colour/normals/confidence but not their bytes, so the two
        // accept exactly the same files
        (a, b) => panic!(
            "parse_ply and parse_ply_positions disagree: {:?} vs {:?}",
            a.as_ref().map(|c| c.len()),
            b.as_ref().map(|p| p.len())
        ),
    }
});
