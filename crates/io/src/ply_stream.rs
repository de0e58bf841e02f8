//! A streaming binary PLY writer: points are appended in batches and never held whole in memory.
//!
//! [`PlyStreamWriter`] writes into a temporary file next to the target (`.<name>.stream.<pid>.<n>`)
//! a header whose vertex count is a placeholder of a fixed number of digits, appends each batch's
//! records, and on [`PlyStreamWriter::finish`] writes the real count, fsyncs and renames the file
//! onto the target. The bytes are exactly those of [`crate::ply::write_ply`] for the same points
//! (same header, same record layout: `float x y z`, then `uchar red green blue`, `float
//! confidence`, `float nx ny nz` for the attributes of its [`PlyLayout`]).
//!
//! The count is written without padding, as `write_ply` writes it, so every PLY reader reads it
//! (our reader, and the ETH3D evaluator, which parses `element vertex N` as an integer). When
//! the final count has as many digits as reserved (8 by default, 10 000 000 to 99 999 999 points;
//! [`PlyStreamWriter::with_expected_points`] picks it from an estimate), it is patched in place;
//! otherwise the body is copied once into a second temporary file behind the exact header (on
//! Linux `std::io::copy` between files is a kernel-side `copy_file_range`).
//!
//! A writer dropped without `finish` (an error, a panic, a cancelled run) removes its temporary
//! files; the target is never left half-written. The target must be a regular file or not exist
//! (the count is patched by seeking, which devices and pipes cannot do).

use crate::ply::PointCloud;
use crate::{IoError, Result};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Buffer of the temporary file's writer.
const BUFFER: usize = 1 << 20;
/// Digits reserved for the vertex count when no estimate is given.
pub const DEFAULT_COUNT_DIGITS: usize = 8;

/// Which per-vertex attributes follow `float x y z` in a record (in this order: colour,
/// confidence, normal).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PlyLayout {
    /// `uchar red green blue`.
    pub colors: bool,
    /// `float confidence`.
    pub confidence: bool,
    /// `float nx ny nz`.
    pub normals: bool,
}

impl PlyLayout {
    /// The layout of a fused cloud: position, colour, confidence.
    pub const FUSED: Self = Self {
        colors: true,
        confidence: true,
        normals: false,
    };

    /// The attributes `cloud` has.
    pub fn of(cloud: &PointCloud) -> Self {
        Self {
            colors: cloud.colors.is_some(),
            confidence: cloud.confidence.is_some(),
            normals: cloud.normals.is_some(),
        }
    }

    /// Bytes per vertex.
    pub fn record_size(self) -> usize {
        12 + 3 * usize::from(self.colors)
            + 4 * usize::from(self.confidence)
            + 12 * usize::from(self.normals)
    }

    /// The header up to the vertex count, and the rest after it.
    fn header_parts(self, format: &str) -> (String, String) {
        let head = format!("ply\nformat {format} 1.0\nelement vertex ");
        let mut tail = String::from("\nproperty float x\nproperty float y\nproperty float z\n");
        if self.colors {
            tail.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
        }
        if self.confidence {
            tail.push_str("property float confidence\n");
        }
        if self.normals {
            tail.push_str("property float nx\nproperty float ny\nproperty float nz\n");
        }
        tail.push_str("end_header\n");
        (head, tail)
    }

    /// The whole header for `count` vertices in `format` (`ascii`, `binary_little_endian`).
    pub(crate) fn header(self, format: &str, count: &str) -> String {
        let (head, tail) = self.header_parts(format);
        format!("{head}{count}{tail}")
    }
}

/// A batch of points to append; the attributes present must be those of the writer's layout, each
/// with one entry per position.
#[derive(Debug, Clone, Copy, Default)]
pub struct PointBatch<'a> {
    pub positions: &'a [[f32; 3]],
    pub colors: Option<&'a [[u8; 3]]>,
    pub confidence: Option<&'a [f32]>,
    pub normals: Option<&'a [[f32; 3]]>,
}

impl<'a> PointBatch<'a> {
    /// The whole of `cloud` as one batch.
    pub fn of(cloud: &'a PointCloud) -> Self {
        Self {
            positions: &cloud.positions,
            colors: cloud.colors.as_deref(),
            confidence: cloud.confidence.as_deref(),
            normals: cloud.normals.as_deref(),
        }
    }

    fn check(&self, layout: PlyLayout) -> std::result::Result<(), String> {
        let n = self.positions.len();
        let check = |name: &str, want: bool, len: Option<usize>| match (want, len) {
            (true, None) => Err(format!("the layout has {name} but the batch has none")),
            (false, Some(_)) => Err(format!("the batch has {name} but the layout has none")),
            (true, Some(l)) if l != n => Err(format!("{name} has {l} entries for {n} positions")),
            _ => Ok(()),
        };
        check("colors", layout.colors, self.colors.map(<[_]>::len))?;
        check(
            "confidence",
            layout.confidence,
            self.confidence.map(<[_]>::len),
        )?;
        check("normals", layout.normals, self.normals.map(<[_]>::len))
    }

    /// Append records `range` in binary little-endian layout to `buf`.
    pub(crate) fn encode(&self, range: std::ops::Range<usize>, buf: &mut Vec<u8>) {
        for i in range {
            for v in self.positions[i] {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            if let Some(c) = self.colors {
                buf.extend_from_slice(&c[i]);
            }
            if let Some(c) = self.confidence {
                buf.extend_from_slice(&c[i].to_le_bytes());
            }
            if let Some(n) = self.normals {
                for v in n[i] {
                    buf.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
}

/// Records per encoded chunk.
pub(crate) const CHUNK_RECORDS: usize = 1 << 16;

/// Write `batch` as binary little-endian records into `w`, in chunks.
pub(crate) fn write_records<W: Write>(
    w: &mut W,
    batch: &PointBatch<'_>,
    layout: PlyLayout,
    buf: &mut Vec<u8>,
) -> std::io::Result<()> {
    let n = batch.positions.len();
    let plain = !layout.colors && !layout.confidence && !layout.normals;
    if plain && cfg!(target_endian = "little") {
        return w.write_all(bytemuck::cast_slice(batch.positions));
    }
    for start in (0..n).step_by(CHUNK_RECORDS) {
        let end = (start + CHUNK_RECORDS).min(n);
        buf.clear();
        batch.encode(start..end, buf);
        w.write_all(buf)?;
    }
    Ok(())
}

fn temp_path(path: &Path) -> Result<PathBuf> {
    let name = path.file_name().ok_or_else(|| {
        IoError::invalid(path, None, "cannot write to a path without a file name")
    })?;
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let mut tmp = std::ffi::OsString::from(".");
    tmp.push(name);
    tmp.push(format!(".stream.{}.{n}", std::process::id()));
    Ok(path.with_file_name(tmp))
}

fn create_new(path: &Path, tmp: &Path) -> Result<File> {
    OpenOptions::new()
        .read(true) // the body is read back if the count's width changes
        .write(true)
        .create_new(true)
        .open(tmp)
        .map_err(|e| IoError::io(path, e))
}

/// A binary little-endian PLY file being written batch by batch (see the module documentation).
#[derive(Debug)]
pub struct PlyStreamWriter {
    path: PathBuf,
    /// The temporary files to remove if the writer is dropped unfinished.
    temps: Vec<PathBuf>,
    w: Option<BufWriter<File>>,
    layout: PlyLayout,
    count: u64,
    digits: usize,
    /// Byte offset of the count's first digit.
    count_at: u64,
    header_len: u64,
    buf: Vec<u8>,
}

impl PlyStreamWriter {
    /// Start writing `path` with `layout`, reserving [`DEFAULT_COUNT_DIGITS`] digits.
    pub fn create(path: &Path, layout: PlyLayout) -> Result<Self> {
        Self::create_with_digits(path, layout, DEFAULT_COUNT_DIGITS)
    }

    /// Start writing `path`, reserving as many digits as `expected_points` has (the in-place
    /// patch is then free when the estimate has the right order of magnitude).
    pub fn with_expected_points(
        path: &Path,
        layout: PlyLayout,
        expected_points: u64,
    ) -> Result<Self> {
        Self::create_with_digits(path, layout, expected_points.to_string().len())
    }

    fn create_with_digits(path: &Path, layout: PlyLayout, digits: usize) -> Result<Self> {
        if let Ok(m) = std::fs::metadata(path)
            && !m.is_file()
        {
            return Err(IoError::invalid(
                path,
                None,
                "the streaming PLY writer needs a regular file (or a new path) as its target",
            ));
        }
        let tmp = temp_path(path)?;
        let file = create_new(path, &tmp)?;
        let mut s = Self {
            path: path.to_path_buf(),
            temps: vec![tmp],
            w: Some(BufWriter::with_capacity(BUFFER, file)),
            layout,
            count: 0,
            digits: digits.max(1),
            count_at: 0,
            header_len: 0,
            buf: Vec::new(),
        };
        let (head, tail) = layout.header_parts("binary_little_endian");
        let placeholder = "0".repeat(s.digits);
        s.count_at = head.len() as u64;
        s.header_len = (head.len() + placeholder.len() + tail.len()) as u64;
        let text = format!("{head}{placeholder}{tail}");
        s.writer()?
            .write_all(text.as_bytes())
            .map_err(|e| IoError::io(path, e))?;
        Ok(s)
    }

    fn writer(&mut self) -> Result<&mut BufWriter<File>> {
        let path = &self.path;
        self.w.as_mut().ok_or_else(|| {
            IoError::invalid(path, None, "the PLY writer failed earlier and is closed")
        })
    }

    /// The layout records are written in.
    pub fn layout(&self) -> PlyLayout {
        self.layout
    }

    /// Points written so far.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Append a batch. A batch that does not match the layout is refused (nothing is written); a
    /// write error closes the writer (its temporary file is removed when it is dropped).
    pub fn push(&mut self, batch: PointBatch<'_>) -> Result<()> {
        batch
            .check(self.layout)
            .map_err(|m| IoError::invalid(&self.path, None, m))?;
        let layout = self.layout;
        let mut buf = std::mem::take(&mut self.buf);
        let r = write_records(self.writer()?, &batch, layout, &mut buf);
        self.buf = buf;
        if let Err(e) = r {
            self.w = None;
            return Err(IoError::io(&self.path, e));
        }
        self.count += batch.positions.len() as u64;
        Ok(())
    }

    /// Append every point of `cloud` (its attributes must match the layout).
    pub fn push_cloud(&mut self, cloud: &PointCloud) -> Result<()> {
        self.push(PointBatch::of(cloud))
    }

    /// Write the count, fsync and rename onto the target. Returns the number of points.
    pub fn finish(mut self) -> Result<u64> {
        let path = self.path.clone();
        let io = |e| IoError::io(&path, e);
        let w = self.w.take().ok_or_else(|| {
            IoError::invalid(&path, None, "the PLY writer failed earlier and is closed")
        })?;
        let mut file = w.into_inner().map_err(|e| io(e.into_error()))?;
        let count = self.count.to_string();
        let tmp = if count.len() == self.digits {
            file.seek(SeekFrom::Start(self.count_at)).map_err(io)?;
            file.write_all(count.as_bytes()).map_err(io)?;
            file.sync_all().map_err(io)?;
            self.temps[0].clone()
        } else {
            // the count's width changed: copy the body behind the exact header
            let tmp2 = temp_path(&path)?;
            let out = create_new(&path, &tmp2)?;
            self.temps.push(tmp2.clone());
            let header = self.layout.header("binary_little_endian", &count);
            let mut out = BufWriter::with_capacity(BUFFER, out);
            out.write_all(header.as_bytes()).map_err(io)?;
            let mut out = out.into_inner().map_err(|e| io(e.into_error()))?;
            file.seek(SeekFrom::Start(self.header_len)).map_err(io)?;
            let copied = std::io::copy(&mut file, &mut out).map_err(io)?;
            let body = self.count * self.layout.record_size() as u64;
            if copied != body {
                return Err(IoError::invalid(
                    &path,
                    None,
                    format!("copied {copied} body bytes, expected {body}"),
                ));
            }
            out.sync_all().map_err(io)?;
            drop(file);
            let _ = std::fs::remove_file(&self.temps[0]);
            tmp2
        };
        std::fs::rename(&tmp, &path).map_err(io)?;
        self.temps.clear();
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
        Ok(self.count)
    }
}

impl Drop for PlyStreamWriter {
    fn drop(&mut self) {
        self.w = None;
        for t in &self.temps {
            let _ = std::fs::remove_file(t);
        }
    }
}
