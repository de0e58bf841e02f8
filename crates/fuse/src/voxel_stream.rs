//! Out-of-core voxel downsampling: the same result as [`voxel_downsample`] in memory bounded by
//! the largest bucket, not the cloud.
//!
//! Points arrive in batches ([`VoxelStream::push`]) and are bucketed by *slab*: a range of
//! `slab_voxels` voxel indices along x (`slab = floor(x / voxel).div_euclid(slab_voxels)`, the
//! voxel index computed exactly as `voxel_downsample` does). Each bucket is a byte stream in a
//! [`SpillStore`] (temporary files with `retrofit_io::spill::SpillDir`), filled in input order
//! through in-memory buffers of at most `buffer_bytes` in all.
//!
//! [`VoxelStream::finish`] takes the slabs in increasing x. A slab bigger than
//! `max_bucket_bytes` is split, by one streamed pass, into 16 narrower slabs (down to one voxel
//! wide); a slab small enough is read whole and downsampled with [`voxel_downsample`] itself.
//!
//! Why the result is exactly `voxel_downsample`'s, bits and order: every voxel lies in one slab;
//! a slab keeps its points in input order, so each voxel's members are accumulated in the same
//! order; `voxel_downsample` orders its output by voxel index (x, y, z lexicographically), and
//! slabs are disjoint, increasing ranges of x, so the slabs' outputs concatenated in slab order
//! are that order. Points with a non-finite coordinate are dropped, as there.
//!
//! Memory: `buffer_bytes` + about 4 × the largest bucket read whole (21 bytes a point on disk,
//! the cloud and `voxel_downsample`'s sort keys in memory), which is at most `max_bucket_bytes`
//! unless a single one-voxel-wide slab is larger.

use crate::{FusedCloud, voxel_downsample};
use retrofit_core::{SpillError, SpillStore};
use std::collections::{BTreeMap, HashMap};

/// Bytes per point in a bucket: position f32×3, colour u8×3, confidence f32, support u16.
const RECORD: usize = 21;
/// Records read per chunk when a slab is split.
const CHUNK_RECORDS: usize = 1 << 15;
/// Slabs a too-big slab is split into.
const SPLIT: i64 = 16;

/// Options of [`VoxelStream`].
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelStreamOptions {
    /// Voxel size (metres), as `voxel_downsample`'s `voxel`.
    pub voxel: f64,
    /// Width of the first slabs, in voxels along x. Default 1024 (10.24 m at 1 cm).
    pub slab_voxels: u32,
    /// A slab bigger than this (bytes on disk, 21 a point) is split. Default 256 MiB.
    pub max_bucket_bytes: u64,
    /// In-memory buffers before they are appended to the store, in all. Default 64 MiB.
    pub buffer_bytes: usize,
}

impl VoxelStreamOptions {
    /// Defaults for voxels of `voxel` metres.
    pub fn new(voxel: f64) -> Self {
        Self {
            voxel,
            slab_voxels: 1024,
            max_bucket_bytes: 256 << 20,
            buffer_bytes: 64 << 20,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), VoxelStreamError> {
        let bad = |m: String| Err(VoxelStreamError::InvalidOptions(m));
        if !(self.voxel.is_finite() && self.voxel > 0.0) {
            return bad(format!("voxel must be finite and > 0, got {}", self.voxel));
        }
        if self.slab_voxels == 0 {
            return bad("slab_voxels must be >= 1".into());
        }
        if self.max_bucket_bytes < RECORD as u64 {
            return bad(format!(
                "max_bucket_bytes must be >= {RECORD} (one point), got {}",
                self.max_bucket_bytes
            ));
        }
        if self.buffer_bytes < RECORD {
            return bad(format!(
                "buffer_bytes must be >= {RECORD} (one point), got {}",
                self.buffer_bytes
            ));
        }
        Ok(())
    }
}

/// Errors of [`VoxelStream`].
#[derive(Debug, thiserror::Error)]
pub enum VoxelStreamError {
    #[error("invalid voxel stream options: {0}")]
    InvalidOptions(String),
    #[error("voxel stream batch: {0}")]
    Batch(String),
    #[error("voxel stream spill: {0}")]
    Spill(#[from] SpillError),
    #[error("voxel stream output: {0}")]
    Sink(Box<dyn std::error::Error + Send + Sync>),
}

/// What a [`VoxelStream`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct VoxelStreamStats {
    /// Points pushed.
    pub points_in: u64,
    /// Points dropped for a non-finite coordinate.
    pub dropped: u64,
    /// Points emitted (occupied voxels).
    pub points_out: u64,
    /// Buckets downsampled (after splitting).
    pub buckets: u64,
    /// Slabs split because they were bigger than `max_bucket_bytes`.
    pub splits: u64,
    /// The largest bucket read whole, in points.
    pub max_bucket_points: u64,
}

/// A slab: the voxel columns `start..start + width` along x, in bucket `id`.
#[derive(Debug, Clone, Copy)]
struct Slab {
    id: u64,
    start: i64,
    width: i64,
}

/// Out-of-core [`voxel_downsample`] (see the module documentation).
#[derive(Debug)]
pub struct VoxelStream<S: SpillStore> {
    opts: VoxelStreamOptions,
    inv: f64,
    has_colors: bool,
    store: S,
    /// First-level slabs by slab index.
    slabs: BTreeMap<i64, Slab>,
    buffers: HashMap<u64, Vec<u8>>,
    buffered: usize,
    next_id: u64,
    stats: VoxelStreamStats,
}

/// The voxel index along x of a finite coordinate, exactly as `voxel_downsample` computes it
/// (`floor(x · (1 / voxel))`, saturated to i32).
#[inline]
fn voxel_x(x: f32, inv: f64) -> i64 {
    i64::from((f64::from(x) * inv).floor() as i32)
}

impl<S: SpillStore> VoxelStream<S> {
    /// A stream for clouds with colours (`has_colors`, as a `FusedCloud` with non-empty
    /// `colors`) or without.
    pub fn new(
        opts: VoxelStreamOptions,
        has_colors: bool,
        store: S,
    ) -> Result<Self, VoxelStreamError> {
        opts.validate()?;
        Ok(Self {
            inv: 1.0 / opts.voxel,
            opts,
            has_colors,
            store,
            slabs: BTreeMap::new(),
            buffers: HashMap::new(),
            buffered: 0,
            next_id: 0,
            stats: VoxelStreamStats::default(),
        })
    }

    fn new_id(&mut self) -> u64 {
        self.next_id += 1;
        self.next_id
    }

    /// Append a batch of points (a fusion pass's output for one view, say). Confidence and
    /// support default to 1.0 and 1 where a batch has fewer entries than positions, as in
    /// `voxel_downsample`; colours must be present for every point if and only if the stream
    /// has colours.
    pub fn push(&mut self, batch: &FusedCloud) -> Result<(), VoxelStreamError> {
        let n = batch.positions.len();
        if self.has_colors && batch.colors.len() != n {
            return Err(VoxelStreamError::Batch(format!(
                "{} colours for {n} points in a stream with colours",
                batch.colors.len()
            )));
        }
        if !self.has_colors && !batch.colors.is_empty() {
            return Err(VoxelStreamError::Batch(
                "a batch with colours in a stream without colours".into(),
            ));
        }
        self.stats.points_in += n as u64;
        let width = i64::from(self.opts.slab_voxels);
        for k in 0..n {
            let p = batch.positions[k];
            if !p.iter().all(|x| x.is_finite()) {
                self.stats.dropped += 1;
                continue;
            }
            let s = voxel_x(p[0], self.inv).div_euclid(width);
            let id = match self.slabs.get(&s) {
                Some(slab) => slab.id,
                None => {
                    let id = self.new_id();
                    self.slabs.insert(
                        s,
                        Slab {
                            id,
                            start: s * width,
                            width,
                        },
                    );
                    id
                }
            };
            let rgb = if self.has_colors {
                batch.colors[k]
            } else {
                [0; 3]
            };
            let conf = batch.confidence.get(k).copied().unwrap_or(1.0);
            let support = batch.support.get(k).copied().unwrap_or(1);
            let buf = self.buffers.entry(id).or_default();
            encode(buf, p, rgb, conf, support);
            self.buffered += RECORD;
            if self.buffered >= self.opts.buffer_bytes {
                self.flush()?;
            }
        }
        Ok(())
    }

    /// Append every buffer to the store.
    fn flush(&mut self) -> Result<(), VoxelStreamError> {
        let mut ids: Vec<u64> = self.buffers.keys().copied().collect();
        ids.sort_unstable();
        for id in ids {
            if let Some(b) = self.buffers.get_mut(&id)
                && !b.is_empty()
            {
                self.store.append(id, b)?;
                b.clear();
            }
        }
        self.buffers.clear();
        self.buffered = 0;
        Ok(())
    }

    /// Downsample everything pushed and hand the result to `sink` slab by slab, in
    /// `voxel_downsample`'s order (each call's cloud has empty `stats`). Returns the statistics
    /// and the store (empty again).
    pub fn finish<E>(
        mut self,
        mut sink: impl FnMut(FusedCloud) -> Result<(), E>,
    ) -> Result<(VoxelStreamStats, S), VoxelStreamError>
    where
        E: Into<Box<dyn std::error::Error + Send + Sync>>,
    {
        self.flush()?;
        let slabs: Vec<Slab> = std::mem::take(&mut self.slabs).into_values().collect();
        for slab in slabs {
            self.process(slab, &mut |c| {
                sink(c).map_err(|e| VoxelStreamError::Sink(e.into()))
            })?;
        }
        Ok((self.stats, self.store))
    }

    /// [`VoxelStream::finish`] into one cloud (for tests and small clouds).
    pub fn finish_to_cloud(self) -> Result<(FusedCloud, VoxelStreamStats), VoxelStreamError> {
        let mut out = FusedCloud::default();
        let (stats, _) = self.finish(|c: FusedCloud| {
            out.positions.extend(c.positions);
            out.colors.extend(c.colors);
            out.confidence.extend(c.confidence);
            out.support.extend(c.support);
            Ok::<(), VoxelStreamError>(())
        })?;
        out.stats.output_points = out.positions.len();
        Ok((out, stats))
    }

    fn process(
        &mut self,
        slab: Slab,
        sink: &mut dyn FnMut(FusedCloud) -> Result<(), VoxelStreamError>,
    ) -> Result<(), VoxelStreamError> {
        let len = self.store.bucket_len(slab.id);
        if len > self.opts.max_bucket_bytes && slab.width > 1 {
            return self.split(slab, sink);
        }
        let mut bytes = vec![0u8; usize::try_from(len).unwrap_or(usize::MAX)];
        read_full(&mut self.store, slab.id, 0, &mut bytes)?;
        self.store.remove(slab.id)?;
        let n = bytes.len() / RECORD;
        let mut cloud = FusedCloud {
            positions: Vec::with_capacity(n),
            colors: Vec::with_capacity(if self.has_colors { n } else { 0 }),
            confidence: Vec::with_capacity(n),
            support: Vec::with_capacity(n),
            stats: Default::default(),
        };
        for r in bytes.chunks_exact(RECORD) {
            let (p, rgb, conf, support) = decode(r);
            cloud.positions.push(p);
            if self.has_colors {
                cloud.colors.push(rgb);
            }
            cloud.confidence.push(conf);
            cloud.support.push(support);
        }
        drop(bytes);
        self.stats.buckets += 1;
        self.stats.max_bucket_points = self.stats.max_bucket_points.max(n as u64);
        let mut out = voxel_downsample(&cloud, self.opts.voxel);
        drop(cloud);
        out.stats = Default::default();
        self.stats.points_out += out.positions.len() as u64;
        sink(out)
    }

    /// Split a slab into `SPLIT` narrower ones (the last takes the remainder) by one streamed
    /// pass that keeps the input order, then process them in increasing x.
    fn split(
        &mut self,
        slab: Slab,
        sink: &mut dyn FnMut(FusedCloud) -> Result<(), VoxelStreamError>,
    ) -> Result<(), VoxelStreamError> {
        self.stats.splits += 1;
        let width = (slab.width / SPLIT).max(1);
        let parts = slab.width / width;
        let mut subs: BTreeMap<i64, Slab> = BTreeMap::new();
        let mut chunk = vec![0u8; RECORD * CHUNK_RECORDS];
        let len = self.store.bucket_len(slab.id);
        let mut offset = 0u64;
        while offset < len {
            let k = usize::try_from(len - offset)
                .unwrap_or(usize::MAX)
                .min(chunk.len());
            read_full(&mut self.store, slab.id, offset, &mut chunk[..k])?;
            offset += k as u64;
            for r in chunk[..k].chunks_exact(RECORD) {
                let x = f32::from_le_bytes([r[0], r[1], r[2], r[3]]);
                let j = ((voxel_x(x, self.inv) - slab.start) / width).clamp(0, parts - 1);
                let id = match subs.get(&j) {
                    Some(s) => s.id,
                    None => {
                        let id = self.new_id();
                        let w = if j == parts - 1 {
                            slab.width - j * width
                        } else {
                            width
                        };
                        subs.insert(
                            j,
                            Slab {
                                id,
                                start: slab.start + j * width,
                                width: w,
                            },
                        );
                        id
                    }
                };
                self.buffers.entry(id).or_default().extend_from_slice(r);
                self.buffered += RECORD;
                if self.buffered >= self.opts.buffer_bytes {
                    self.flush()?;
                }
            }
        }
        drop(chunk);
        self.flush()?;
        self.store.remove(slab.id)?;
        for sub in subs.into_values() {
            self.process(sub, sink)?;
        }
        Ok(())
    }
}

fn encode(buf: &mut Vec<u8>, p: [f32; 3], rgb: [u8; 3], conf: f32, support: u16) {
    for v in p {
        buf.extend_from_slice(&v.to_le_bytes());
    }
    buf.extend_from_slice(&rgb);
    buf.extend_from_slice(&conf.to_le_bytes());
    buf.extend_from_slice(&support.to_le_bytes());
}

fn decode(r: &[u8]) -> ([f32; 3], [u8; 3], f32, u16) {
    let f = |o: usize| f32::from_le_bytes([r[o], r[o + 1], r[o + 2], r[o + 3]]);
    (
        [f(0), f(4), f(8)],
        [r[12], r[13], r[14]],
        f(15),
        u16::from_le_bytes([r[19], r[20]]),
    )
}

/// Fill `buf` from bucket `id` at `offset`.
fn read_full<S: SpillStore>(
    store: &mut S,
    id: u64,
    mut offset: u64,
    buf: &mut [u8],
) -> Result<(), VoxelStreamError> {
    let mut done = 0;
    while done < buf.len() {
        let n = store.read_at(id, offset, &mut buf[done..])?;
        if n == 0 {
            return Err(VoxelStreamError::Spill(SpillError(
                format!("bucket {id} ended early ({done} of {} bytes)", buf.len()).into(),
            )));
        }
        done += n;
        offset += n as u64;
    }
    Ok(())
}
