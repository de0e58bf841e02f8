//! Bounded reading of text files: every text reader of this crate (COLMAP `cameras.txt`,
//! `images.txt`, `points3D.txt`, MeshLab `.mlp`, PLY ascii bodies) reads through
//! [`read_text_file`] or checks its bytes with [`check_line_lengths`], so a file without line
//! ends (a link to `/dev/zero`, a corrupt download) is refused after [`MAX_LINE`] bytes with an
//! error naming the file and the line, instead of growing until memory runs out.

use crate::{IoError, Result};
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

/// The longest text line any reader accepts, in bytes, without its line end: 1 MiB, as the PLY
/// header cap. A COLMAP `images.txt` point line with 100 000 observations is about 3 MB... but
/// COLMAP writes one observation as about 20 characters, so 1 MiB holds some 50 000 of them,
/// more than any image of a real model keeps.
pub const MAX_LINE: usize = 1 << 20;

/// The error for line `line` (1-based) longer than `cap` bytes.
fn too_long(path: &Path, line: usize, cap: usize) -> IoError {
    IoError::TooLarge {
        path: path.to_path_buf(),
        line: Some(line),
        message: format!(
            "line {line} is longer than {cap} bytes (a text file without line ends?); \
             refusing to read on"
        ),
    }
}

/// Reads everything `r` holds after `first_line - 1` lines, refusing a line longer than `cap`
/// (error naming `path` and the line).
pub fn read_text_bounded(
    r: impl Read,
    path: &Path,
    first_line: usize,
    cap: usize,
) -> Result<Vec<u8>> {
    let mut r = BufReader::with_capacity(1 << 16, r);
    let mut out = Vec::new();
    let mut line = first_line;
    let mut current = 0usize; // bytes of the current line so far
    loop {
        let buf = match r.fill_buf() {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(IoError::io(path, e)),
        };
        if buf.is_empty() {
            return Ok(out);
        }
        let mut rest = buf;
        while let Some(i) = rest.iter().position(|&b| b == b'\n') {
            if current + i > cap {
                return Err(too_long(path, line, cap));
            }
            current = 0;
            line += 1;
            rest = &rest[i + 1..];
        }
        current += rest.len();
        if current > cap {
            return Err(too_long(path, line, cap));
        }
        let n = buf.len();
        out.extend_from_slice(buf);
        r.consume(n);
    }
}

/// Reads the text file `path` whole, refusing a line longer than [`MAX_LINE`]. Opening a
/// directory, a FIFO without a writer or a symlink loop is an error naming the path and what it
/// is ([`crate::paths::describe_open_error`]).
pub fn read_text_file(path: &Path) -> Result<Vec<u8>> {
    let file = crate::paths::open_input(path)?;
    read_text_bounded(file, path, 1, MAX_LINE)
}

/// Checks text already in memory: the first line longer than `cap` is an error naming `path`
/// and the line (counted from `first_line`).
pub fn check_line_lengths(bytes: &[u8], path: &Path, first_line: usize, cap: usize) -> Result<()> {
    let mut line = first_line;
    let mut start = 0usize;
    for (i, &b) in bytes.iter().enumerate() {
        if b == b'\n' {
            if i - start > cap {
                return Err(too_long(path, line, cap));
            }
            start = i + 1;
            line += 1;
        }
    }
    if bytes.len() - start > cap {
        return Err(too_long(path, line, cap));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endless_line_is_refused_naming_file_and_line() {
        let path = Path::new("images.txt");
        // two short lines, then 3 MiB without a line end
        let mut bytes = b"# a\n1 2 3\n".to_vec();
        bytes.extend(std::iter::repeat_n(b'0', 3 << 20));
        let err = read_text_bounded(&bytes[..], path, 1, MAX_LINE).expect_err("refused");
        assert_eq!(err.kind(), crate::IoErrorKind::TooLarge);
        assert!(err.to_string().starts_with("images.txt:3: "), "{err}");
        let err = check_line_lengths(&bytes, path, 1, MAX_LINE).expect_err("refused");
        assert!(err.to_string().starts_with("images.txt:3: "), "{err}");
        // an endless reader (as /dev/zero) stops at the cap, not at the end of memory
        let err = read_text_bounded(std::io::repeat(0), path, 7, 1000).expect_err("refused");
        assert!(err.to_string().starts_with("images.txt:7: "), "{err}");
    }

    #[test]
    fn lines_up_to_the_cap_are_read_whole() {
        let path = Path::new("t.txt");
        let mut bytes = vec![b'x'; 100];
        bytes.push(b'\n');
        bytes.extend([b'y'; 100]);
        assert_eq!(
            read_text_bounded(&bytes[..], path, 1, 100).expect("ok"),
            bytes
        );
        check_line_lengths(&bytes, path, 1, 100).expect("ok");
        let err = read_text_bounded(&bytes[..], path, 1, 99).expect_err("refused");
        assert!(err.to_string().starts_with("t.txt:1: "), "{err}");
        bytes.push(b'y');
        let err = check_line_lengths(&bytes, path, 1, 100).expect_err("refused");
        assert!(err.to_string().starts_with("t.txt:2: "), "{err}");
        // a small buffer boundary inside a line changes nothing
        let long: Vec<u8> = (0..200_000)
            .map(|i| if i % 999 == 0 { b'\n' } else { b'a' })
            .collect();
        assert_eq!(
            read_text_bounded(&long[..], path, 1, 1000).expect("ok"),
            long
        );
    }
}
