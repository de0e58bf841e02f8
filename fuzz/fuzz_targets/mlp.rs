//! The MeshLab `.mlp` reader: no panic, errors name the file and a line that exists, an accepted
//! project has at least one scan, each with a finite rigid pose and a path under the project's
//! folder (unless absolute).
#![no_main]

use libfuzzer_sys::fuzz_target;
use retrofit_fuzz::{check_error, check_rigid};
use retrofit_io::mlp;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz/scan_alignment.mlp");
    match mlp::parse_mlp(data, path) {
        Ok(scans) => {
            assert!(!scans.is_empty());
            for s in &scans {
                check_rigid(&s.global_from_scan);
                assert!(
                    s.path.is_absolute() || s.path.starts_with("fuzz"),
                    "{:?}",
                    s.path
                );
            }
        }
        Err(e) => check_error(&e, path, data),
    }
});
