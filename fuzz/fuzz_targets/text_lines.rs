//! The bounded line reader every text reader uses. The first byte picks the line cap (1..=256),
//! the rest is the file. The streaming reader and the in-memory check agree with a plain split
//! on `\n`: a file is accepted exactly when no line is longer than the cap (and then read back
//! whole), else refused naming the first such line.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retrofit_fuzz::check_error;
use retrofit_io::{IoErrorKind, text};
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Some((&c, body)) = data.split_first() else {
        return;
    };
    let cap = usize::from(c) + 1;
    let path = Path::new("fuzz.txt");
    let first_long = body
        .split(|&b| b == b'\n')
        .position(|l| l.len() > cap)
        .map(|i| i + 1);
    let streamed = text::read_text_bounded(body, path, 1, cap);
    let checked = text::check_line_lengths(body, path, 1, cap);
    match first_long {
        None => {
            assert_eq!(streamed.expect("accepted"), body);
            checked.expect("accepted");
        }
        Some(line) => {
            for err in [streamed.expect_err("refused"), checked.expect_err("refused")] {
                assert_eq!(err.kind(), IoErrorKind::TooLarge);
                assert_eq!(err.line(), Some(line));
                check_error(&err, path, body);
            }
        }
    }
});
