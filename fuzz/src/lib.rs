//! Checks shared by the fuzz targets: every error names the file it was given (and a line that
//! exists, for text formats); every accepted value satisfies the invariants its type promises.

use retrofit_core::Rigid3;
use retrofit_io::IoError;
use std::path::Path;

/// Number of lines of `data` as a text file (a final line without `\n` counts).
pub fn line_count(data: &[u8]) -> usize {
    let nl = data.iter().filter(|&&b| b == b'\n').count();
    nl + usize::from(data.last().is_some_and(|&b| b != b'\n'))
}

/// The error names `path` first in its message, and its line (if any) lies in the input, or is
/// the one just past its end (where a missing line was expected, e.g. `end_header`).
pub fn check_error(err: &IoError, path: &Path, data: &[u8]) {
    let msg = err.to_string();
    assert_eq!(err.path(), path, "{msg}");
    assert!(
        msg.starts_with(&format!("{}", path.display())),
        "the message does not start with the file: {msg:?}"
    );
    if let Some(line) = err.line() {
        let lines = line_count(data);
        assert!(
            line >= 1 && line <= lines + 1,
            "line {line} outside 1..={}: {msg:?}",
            lines + 1
        );
        assert!(
            msg.starts_with(&format!("{}:{line}: ", path.display())),
            "{msg:?}"
        );
    }
}

/// A rigid pose from a reader: finite, with a unit rotation.
pub fn check_rigid(r: &Rigid3) {
    let q = r.rotation.quaternion();
    let t = r.translation;
    assert!(
        [q.w, q.i, q.j, q.k, t.x, t.y, t.z]
            .iter()
            .all(|v| v.is_finite()),
        "non-finite pose {r:?}"
    );
    assert!((q.norm() - 1.0).abs() < 1e-9, "non-unit rotation {r:?}");
}

/// f32 equality bit for bit (NaN payloads included).
pub fn same_bits(a: &[[f32; 3]], b: &[[f32; 3]]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()))
}
