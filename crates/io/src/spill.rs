//! [`SpillDir`]: a [`SpillStore`] on disk, one file per bucket in a private temporary folder that
//! is removed with everything in it when the store is dropped.

use crate::IoError;
use retrofit_core::{SpillError, SpillStore};
use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Buckets as files `bucket-<id>.bin` in a folder `.retrofit-spill.<pid>.<n>` created inside a
/// parent folder (the system's temporary folder, or one next to the output so that the spill
/// lands on the same disk). Every error names the file.
#[derive(Debug)]
pub struct SpillDir {
    dir: PathBuf,
    lens: HashMap<u64, u64>,
}

impl SpillDir {
    /// A new, empty store in a fresh folder inside `parent` (which must exist).
    pub fn new_in(parent: &Path) -> Result<Self, IoError> {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir = parent.join(format!(".retrofit-spill.{}.{n}", std::process::id()));
        std::fs::create_dir(&dir).map_err(|e| IoError::io(&dir, e))?;
        Ok(Self {
            dir,
            lens: HashMap::new(),
        })
    }

    /// The folder holding the buckets.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    fn file(&self, id: u64) -> PathBuf {
        self.dir.join(format!("bucket-{id}.bin"))
    }
}

fn err(e: IoError) -> SpillError {
    SpillError(Box::new(e))
}

impl SpillStore for SpillDir {
    fn append(&mut self, id: u64, bytes: &[u8]) -> Result<(), SpillError> {
        let p = self.file(id);
        let mut f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&p)
            .map_err(|e| err(IoError::io(&p, e)))?;
        f.write_all(bytes).map_err(|e| err(IoError::io(&p, e)))?;
        *self.lens.entry(id).or_default() += bytes.len() as u64;
        Ok(())
    }

    fn read_at(&mut self, id: u64, offset: u64, buf: &mut [u8]) -> Result<usize, SpillError> {
        let len = self.bucket_len(id);
        if offset >= len || buf.is_empty() {
            return Ok(0);
        }
        let n = buf
            .len()
            .min(usize::try_from(len - offset).unwrap_or(usize::MAX));
        let p = self.file(id);
        let f = File::open(&p).map_err(|e| err(IoError::io(&p, e)))?;
        read_exact_at(&f, &mut buf[..n], offset).map_err(|e| err(IoError::io(&p, e)))?;
        Ok(n)
    }

    fn bucket_len(&self, id: u64) -> u64 {
        self.lens.get(&id).copied().unwrap_or(0)
    }

    fn remove(&mut self, id: u64) -> Result<(), SpillError> {
        if self.lens.remove(&id).is_some() {
            let p = self.file(id);
            std::fs::remove_file(&p).map_err(|e| err(IoError::io(&p, e)))?;
        }
        Ok(())
    }
}

#[cfg(unix)]
fn read_exact_at(f: &File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    use std::os::unix::fs::FileExt;
    f.read_exact_at(buf, offset)
}

#[cfg(not(unix))]
fn read_exact_at(mut f: &File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    use std::io::{Read, Seek, SeekFrom};
    f.seek(SeekFrom::Start(offset))?;
    f.read_exact(buf)
}

impl Drop for SpillDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_on_disk_and_cleanup() {
        let parent = tempfile::tempdir().expect("tempdir");
        let mut s = SpillDir::new_in(parent.path()).expect("new");
        let dir = s.path().to_path_buf();
        s.append(1, b"hello ").expect("append");
        s.append(1, b"world").expect("append");
        s.append(2, &[7u8; 100]).expect("append");
        assert_eq!(s.bucket_len(1), 11);
        let mut b = [0u8; 8];
        assert_eq!(s.read_at(1, 6, &mut b).expect("read"), 5);
        assert_eq!(&b[..5], b"world");
        assert_eq!(s.read_at(1, 11, &mut b).expect("read"), 0);
        s.remove(1).expect("remove");
        assert!(!dir.join("bucket-1.bin").exists());
        assert!(dir.join("bucket-2.bin").exists());
        drop(s);
        assert!(!dir.exists(), "the spill folder must be removed on drop");
        // a missing parent is an error naming the folder
        let e = SpillDir::new_in(&parent.path().join("nope")).expect_err("must fail");
        assert!(e.to_string().contains("nope"), "{e}");
    }
}
