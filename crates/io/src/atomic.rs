//! Atomic file writes: write a temporary file in the target's folder, fsync it, rename it over the
//! target. A reader never sees a half-written file, and a failed write leaves nothing behind.

use crate::{IoError, Result};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Buffer size of the writer handed to the closure.
const BUFFER: usize = 1 << 20;

/// The temporary name for `path`: `.<name>.tmp.<pid>.<n>` in the same folder.
fn temp_path(path: &Path) -> Result<PathBuf> {
    let name = path.file_name().ok_or_else(|| {
        IoError::invalid(path, None, "cannot write to a path without a file name")
    })?;
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp.{}.{n}", std::process::id()));
    Ok(path.with_file_name(tmp_name))
}

/// Write `path` atomically: `f` writes into a buffered temporary file in the same folder, which is
/// flushed, fsynced and renamed onto `path`. On any error (including one returned by `f`) the
/// temporary file is removed and `path` is left as it was. Errors name `path`.
pub fn write_atomic(
    path: &Path,
    f: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<()> {
    let tmp = temp_path(path)?;
    let file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .map_err(|e| IoError::io(path, e))?;
    let result = (|| {
        let mut w = BufWriter::with_capacity(BUFFER, file);
        f(&mut w)?;
        w.flush()?;
        let file = w
            .into_inner()
            .map_err(std::io::IntoInnerError::into_error)?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&tmp, path)
    })();
    match result {
        Ok(()) => {
            // Make the rename durable; not all platforms can open a folder, so this is best effort.
            if let Some(dir) = path.parent() {
                let dir = if dir.as_os_str().is_empty() {
                    Path::new(".")
                } else {
                    dir
                };
                if let Ok(d) = File::open(dir) {
                    let _ = d.sync_all();
                }
            }
            Ok(())
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(IoError::io(path, e))
        }
    }
}

/// Write a whole byte buffer atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .expect("read dir")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn writes_and_replaces() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("a.txt");
        write_bytes_atomic(&p, b"one").expect("write");
        write_bytes_atomic(&p, b"two!").expect("write");
        assert_eq!(std::fs::read(&p).expect("read"), b"two!");
        assert_eq!(entries(dir.path()), vec!["a.txt".to_string()]);
    }

    #[test]
    fn failed_write_leaves_no_file_and_no_temp_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("b.bin");
        let err = write_atomic(&p, |w| {
            w.write_all(&[7u8; 3 << 20])?; // more than the buffer, so the temp file has data
            Err(std::io::Error::other("simulated failure"))
        })
        .expect_err("must fail");
        assert_eq!(err.kind(), crate::IoErrorKind::Io);
        assert_eq!(err.path(), p);
        assert!(err.to_string().contains("b.bin"), "{err}");
        assert!(
            entries(dir.path()).is_empty(),
            "left behind: {:?}",
            entries(dir.path())
        );

        // an existing file survives a failed rewrite untouched
        write_bytes_atomic(&p, b"keep").expect("write");
        assert!(write_atomic(&p, |_| Err(std::io::Error::other("no"))).is_err());
        assert_eq!(std::fs::read(&p).expect("read"), b"keep");
        assert_eq!(entries(dir.path()), vec!["b.bin".to_string()]);

        // a missing folder is an Io error naming the target
        let q = dir.path().join("no/such/dir/c.bin");
        let err = write_bytes_atomic(&q, b"x").expect_err("must fail");
        assert_eq!(err.kind(), crate::IoErrorKind::Io);
        assert!(err.to_string().contains("no/such/dir/c.bin"), "{err}");
    }
}
