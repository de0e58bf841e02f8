//! Spill storage: numbered, append-only byte buckets in which a bounded-memory algorithm parks
//! data it will read back later (out-of-core voxel downsampling, for one).
//!
//! The trait lives here so that stage crates can spill without touching the filesystem
//! themselves: `retrofit-io` implements it on a temporary folder (`retrofit_io::spill::SpillDir`),
//! and [`MemorySpill`] keeps the buckets in memory (tests, small inputs).

use std::collections::HashMap;

/// An error of a [`SpillStore`]; its message names the file for stores on disk.
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct SpillError(#[from] pub Box<dyn std::error::Error + Send + Sync>);

/// Numbered, append-only byte buckets.
pub trait SpillStore {
    /// Append `bytes` to bucket `id` (created empty on first use).
    fn append(&mut self, id: u64, bytes: &[u8]) -> Result<(), SpillError>;
    /// Read up to `buf.len()` bytes of bucket `id` from byte `offset`; returns how many were read
    /// (0 at the end or for a bucket that does not exist).
    fn read_at(&mut self, id: u64, offset: u64, buf: &mut [u8]) -> Result<usize, SpillError>;
    /// The size of bucket `id` in bytes (0 if it does not exist).
    fn bucket_len(&self, id: u64) -> u64;
    /// Remove bucket `id` (nothing happens if it does not exist).
    fn remove(&mut self, id: u64) -> Result<(), SpillError>;
}

/// A [`SpillStore`] in memory. It records the largest total size its buckets reached.
#[derive(Debug, Default)]
pub struct MemorySpill {
    buckets: HashMap<u64, Vec<u8>>,
    total: u64,
    peak: u64,
}

impl MemorySpill {
    pub fn new() -> Self {
        Self::default()
    }

    /// The largest total size of the buckets so far, in bytes.
    pub fn peak_bytes(&self) -> u64 {
        self.peak
    }

    /// The buckets that exist now.
    pub fn bucket_count(&self) -> usize {
        self.buckets.len()
    }
}

impl SpillStore for MemorySpill {
    fn append(&mut self, id: u64, bytes: &[u8]) -> Result<(), SpillError> {
        self.buckets.entry(id).or_default().extend_from_slice(bytes);
        self.total += bytes.len() as u64;
        self.peak = self.peak.max(self.total);
        Ok(())
    }

    fn read_at(&mut self, id: u64, offset: u64, buf: &mut [u8]) -> Result<usize, SpillError> {
        let Some(b) = self.buckets.get(&id) else {
            return Ok(0);
        };
        let start = usize::try_from(offset).unwrap_or(usize::MAX).min(b.len());
        let n = buf.len().min(b.len() - start);
        buf[..n].copy_from_slice(&b[start..start + n]);
        Ok(n)
    }

    fn bucket_len(&self, id: u64) -> u64 {
        self.buckets.get(&id).map_or(0, |b| b.len() as u64)
    }

    fn remove(&mut self, id: u64) -> Result<(), SpillError> {
        if let Some(b) = self.buckets.remove(&id) {
            self.total -= b.len() as u64;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_spill_appends_reads_and_removes() {
        let mut s = MemorySpill::new();
        s.append(3, b"abc").expect("append");
        s.append(3, b"de").expect("append");
        s.append(9, b"xyz").expect("append");
        assert_eq!(s.bucket_len(3), 5);
        assert_eq!(s.bucket_len(4), 0);
        let mut b = [0u8; 4];
        assert_eq!(s.read_at(3, 2, &mut b).expect("read"), 3);
        assert_eq!(&b[..3], b"cde");
        assert_eq!(s.read_at(3, 5, &mut b).expect("read"), 0);
        assert_eq!(s.read_at(7, 0, &mut b).expect("read"), 0);
        s.remove(3).expect("remove");
        assert_eq!(s.bucket_len(3), 0);
        assert_eq!(s.peak_bytes(), 8);
        assert_eq!(s.bucket_count(), 1);
    }
}
