//! The raw ETH3D depth-map reader. The first four bytes are the size from the calibration (width
//! and height, u16 little-endian), the rest is the file. No panic; a size mismatch is refused
//! naming the file; an accepted map holds the file's floats in order.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retrofit_fuzz::check_error;
use retrofit_io::{IoErrorKind, depth};
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    let w = usize::from(u16::from_le_bytes([data[0], data[1]]));
    let h = usize::from(u16::from_le_bytes([data[2], data[3]]));
    let body = &data[4..];
    let path = Path::new("fuzz/depth.raw");
    match depth::parse_depth_raw(body, w, h, path) {
        Ok(map) => {
            assert_eq!((map.width(), map.height()), (w, h));
            assert_eq!(map.len() * 4, body.len());
            for (v, b) in map.as_slice().iter().zip(body.chunks_exact(4)) {
                assert_eq!(v.to_bits(), u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
            }
        }
        Err(e) => {
            check_error(&e, path, body);
            assert_eq!(e.kind(), IoErrorKind::SizeMismatch, "{e}");
            assert_ne!(body.len(), w * h * 4);
        }
    }
});
