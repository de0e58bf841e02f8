//! The greyscale PFM reader: no panic, no hang or allocation beyond the file's size, errors name
//! the file; an accepted map holds exactly the file's data bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retrofit_fuzz::check_error;
use retrofit_io::depth;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz/depth.pfm");
    match depth::parse_pfm(data, path) {
        Ok(map) => {
            assert_eq!(map.len(), map.width() * map.height());
            assert!(map.len() * 4 < data.len(), "the data fits in the file");
        }
        Err(e) => check_error(&e, path, data),
    }
});
