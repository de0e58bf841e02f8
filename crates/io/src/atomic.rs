//! Atomic file writes: write a temporary file in the target's folder, fsync it, rename it over the
//! target. A reader never sees a half-written file, and a failed write leaves nothing behind.
//!
//! - The temporary file is anonymous while it is written (Linux `O_TMPFILE`): it gets a name
//!   (`.<name>.tmp.<pid>.<n>`) only for the instant between the last write and the rename, so a
//!   process killed while writing (SIGTERM, SIGINT, SIGKILL, out of memory) leaves no `.tmp`
//!   file. Where the filesystem cannot make anonymous files the named temporary file is used
//!   from the start (and removed on every error).
//! - A target that exists and is not a regular file is never renamed over: a character device
//!   (`/dev/null`, `/dev/full`, a terminal) is written in place, so a full device is reported
//!   as an error; a directory, FIFO, socket or block device is refused with an error naming it.

use crate::{IoError, Result};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::FileTypeExt;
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

/// What an existing target that is not a regular file means for a write: `Ok(true)` write in
/// place (a character device), `Ok(false)` no such target (or a regular file), `Err` refused.
fn special_target(path: &Path) -> Result<bool> {
    let Ok(meta) = std::fs::metadata(path) else {
        return Ok(false);
    };
    let t = meta.file_type();
    if t.is_file() {
        return Ok(false);
    }
    if t.is_char_device() {
        return Ok(true);
    }
    let what = if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO (named pipe)"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_block_device() {
        "a block device"
    } else {
        "not a regular file"
    };
    Err(IoError::invalid(
        path,
        None,
        format!("the output exists and is {what}; refusing to write over it"),
    ))
}

/// Writes a character device in place (no temporary file, no rename); a failed or short
/// write (`/dev/full`) is an error naming it.
fn write_in_place(
    path: &Path,
    f: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<()> {
    let file = OpenOptions::new()
        .write(true)
        .open(path)
        .map_err(|e| IoError::io(path, e))?;
    let mut w = BufWriter::with_capacity(BUFFER, file);
    f(&mut w)
        .and_then(|()| w.flush())
        .map_err(|e| IoError::io(path, e))
}

/// An anonymous file in `dir` (`O_TMPFILE`), or `None` where the filesystem has none.
fn anonymous_file(dir: &Path) -> Option<File> {
    use rustix::fs::{Mode, OFlags};
    let fd = rustix::fs::openat(
        rustix::fs::CWD,
        dir,
        OFlags::WRONLY | OFlags::TMPFILE | OFlags::CLOEXEC,
        Mode::from_raw_mode(0o666),
    )
    .ok()?;
    Some(File::from(fd))
}

/// Gives the anonymous `file` the name `tmp` (through `/proc/self/fd`).
fn link_anonymous(file: &File, tmp: &Path) -> std::io::Result<()> {
    let fd_path = format!("/proc/self/fd/{}", file.as_raw_fd());
    rustix::fs::linkat(
        rustix::fs::CWD,
        fd_path.as_str(),
        rustix::fs::CWD,
        tmp,
        rustix::fs::AtFlags::SYMLINK_FOLLOW,
    )
    .map_err(std::io::Error::from)
}

/// Write `path` atomically: `f` writes into a buffered temporary file in the same folder, which is
/// flushed, fsynced and renamed onto `path`. On any error (including one returned by `f`) the
/// temporary file is removed and `path` is left as it was. Errors name `path`. An existing
/// `path` that is not a regular file is written in place (character devices) or refused (see
/// the module docs).
pub fn write_atomic(
    path: &Path,
    f: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<()> {
    stage(path, f)?.commit()
}

/// A file written and fsynced but not yet in place: [`Staged::commit`] renames it onto its
/// target; dropping it instead removes it, leaving the target as it was. Staging every file of
/// a group first and committing them only when all are written means that a failure (a full
/// disk) leaves none of the group half-made.
#[derive(Debug)]
pub struct Staged {
    path: PathBuf,
    /// The temporary name, and the anonymous file to link to it at commit (`None` where the
    /// filesystem had no anonymous files and the name exists already).
    temp: Option<(PathBuf, Option<File>)>,
}

impl Staged {
    /// Puts the file in place (a character device was written already).
    pub fn commit(mut self) -> Result<()> {
        let Some((tmp, anon)) = self.temp.take() else {
            return Ok(());
        };
        let path = self.path.clone();
        let named = anon.is_none();
        let result = (|| {
            if let Some(file) = &anon {
                link_anonymous(file, &tmp)?;
            }
            drop(anon);
            // the target may have become special since the check: never rename over one
            if std::fs::metadata(&path).is_ok_and(|m| !m.is_file()) {
                return Err(std::io::Error::other(
                    "the output became a special file while it was written",
                ));
            }
            std::fs::rename(&tmp, &path)
        })();
        match result {
            Ok(()) => {
                // Make the rename durable; not all platforms can open a folder: best effort.
                if let Ok(d) = File::open(folder(&path)) {
                    let _ = d.sync_all();
                }
                Ok(())
            }
            Err(e) => {
                if named || std::fs::symlink_metadata(&tmp).is_ok() {
                    let _ = std::fs::remove_file(&tmp);
                }
                Err(IoError::io(&path, e))
            }
        }
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if let Some((tmp, None)) = &self.temp {
            let _ = std::fs::remove_file(tmp);
        }
    }
}

fn folder(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Writes what `f` writes to a temporary file beside `path` (flushed and fsynced) without
/// putting it in place: see [`Staged`]. A character device is written in place at once.
pub fn stage(
    path: &Path,
    f: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<Staged> {
    if special_target(path)? {
        write_in_place(path, f)?;
        return Ok(Staged {
            path: path.to_path_buf(),
            temp: None,
        });
    }
    let tmp = temp_path(path)?;
    let (file, named) = match anonymous_file(folder(path)) {
        Some(file) => (file, false),
        None => (
            OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&tmp)
                .map_err(|e| IoError::io(path, e))?,
            true,
        ),
    };
    let result = (|| {
        let mut w = BufWriter::with_capacity(BUFFER, file);
        f(&mut w)?;
        w.flush()?;
        let file = w
            .into_inner()
            .map_err(std::io::IntoInnerError::into_error)?;
        file.sync_all()?;
        Ok(file)
    })();
    match result {
        Ok(file) => Ok(Staged {
            path: path.to_path_buf(),
            temp: Some((tmp, (!named).then_some(file))),
        }),
        Err(e) => {
            if named {
                let _ = std::fs::remove_file(&tmp);
            }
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

    /// While the writer runs, the folder holds no temporary name: a process killed then
    /// (SIGTERM) leaves nothing behind.
    #[test]
    fn no_temporary_name_exists_while_writing() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("c.ply");
        write_atomic(&p, |w| {
            w.write_all(&[1u8; 3 << 20])?;
            w.flush()?;
            assert!(entries(dir.path()).is_empty(), "{:?}", entries(dir.path()));
            Ok(())
        })
        .expect("write");
        assert_eq!(entries(dir.path()), vec!["c.ply".to_string()]);
        assert_eq!(std::fs::read(&p).expect("read").len(), 3 << 20);
    }

    #[test]
    fn special_targets_are_written_in_place_or_refused() {
        use std::os::unix::fs::FileTypeExt;
        // /dev/null: written, and still a character device
        write_bytes_atomic(Path::new("/dev/null"), &[0u8; 3 << 20]).expect("/dev/null");
        let t = std::fs::metadata("/dev/null").expect("meta").file_type();
        assert!(t.is_char_device());
        // a symlink to /dev/null: the device is written, the link stays
        let dir = tempfile::tempdir().expect("tempdir");
        let link = dir.path().join("null.ply");
        std::os::unix::fs::symlink("/dev/null", &link).expect("link");
        write_bytes_atomic(&link, b"x").expect("write");
        assert!(
            std::fs::symlink_metadata(&link)
                .expect("meta")
                .file_type()
                .is_symlink()
        );
        // /dev/full: the full device is an error naming it
        if Path::new("/dev/full").exists() {
            let err = write_bytes_atomic(Path::new("/dev/full"), &[0u8; 10]).expect_err("full");
            assert!(err.to_string().contains("/dev/full"), "{err}");
            assert!(
                std::fs::metadata("/dev/full")
                    .expect("meta")
                    .file_type()
                    .is_char_device()
            );
        }
        // a directory and a FIFO are refused and left as they are
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).expect("mkdir");
        let err = write_bytes_atomic(&sub, b"x").expect_err("dir");
        assert!(err.to_string().contains("directory"), "{err}");
        assert!(sub.is_dir());
        let fifo = dir.path().join("fifo");
        if std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .is_ok_and(|s| s.success())
        {
            let err = write_bytes_atomic(&fifo, b"x").expect_err("fifo");
            assert!(err.to_string().contains("FIFO"), "{err}");
            let t = std::fs::metadata(&fifo).expect("meta").file_type();
            assert!(t.is_fifo());
        }
        let mut left = entries(dir.path());
        left.sort();
        assert_eq!(left, ["fifo", "null.ply", "sub"].map(String::from).to_vec());
    }

    #[test]
    fn staged_files_appear_only_on_commit() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (a, b) = (dir.path().join("a.ply"), dir.path().join("b.ply"));
        let sa = stage(&a, |w| w.write_all(b"a")).expect("stage");
        let sb = stage(&b, |w| w.write_all(b"b")).expect("stage");
        assert!(entries(dir.path()).is_empty());
        sa.commit().expect("commit");
        sb.commit().expect("commit");
        assert_eq!(
            entries(dir.path()),
            vec!["a.ply".to_string(), "b.ply".to_string()]
        );
        // a group that is dropped leaves nothing, and the old files stay
        let s = stage(&a, |w| w.write_all(b"new")).expect("stage");
        drop(s);
        assert_eq!(std::fs::read(&a).expect("read"), b"a");
        assert_eq!(entries(dir.path()).len(), 2);
    }
}
