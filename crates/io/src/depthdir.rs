//! Depth folders: every view's final full-resolution depth, confidence and (optional) normal maps
//! on disk, each described by a JSON sidecar, so that a run can be resumed and fusion can run
//! apart from the per-view stage.
//!
//! # Layout
//!
//! For a view named `NAME` (the image name of the sparse model, e.g.
//! `dslr_images_undistorted/DSC_0286.JPG`; its folders are kept), the folder `DIR` holds
//!
//! - `DIR/NAME.depth.bin`: depth along the optical axis (metres), 1 channel;
//! - `DIR/NAME.conf.bin`: confidence, 1 channel;
//! - `DIR/NAME.normal.bin`: unit normals in camera coordinates, 3 channels (only when the view
//!   has normals);
//! - `DIR/NAME.json`: the sidecar.
//!
//! # Map files (COLMAP's `stereo/depth_maps/*.bin` layout)
//!
//! An ASCII header `W&H&C&` (width, height, channels in decimal, each followed by `&`), then
//! `W·H·C` little-endian IEEE float32, channel-planar: all of channel 0 row-major (row 0 first,
//! left to right), then channel 1, and so on. COLMAP's `read_array` reads these files as they
//! are. Invalid depths are stored as they are in memory (NaN, ±inf or values `<= 0`).
//!
//! # Sidecar (`NAME.json`)
//!
//! ```json
//! { "format": "retrofit-depth-dir", "version": 1,
//!   "view": "dslr_images_undistorted/0000.png", "width": 1024, "height": 683,
//!   "fingerprint": "<sha256 hex of the inputs>",
//!   "inputs": { "calibration": "<sha256 hex>", "image": "<sha256 hex>", "options": "<…>" },
//!   "options": { …the caller's options as JSON… },
//!   "maps": { "depth": { "file": "0000.png.depth.bin", "channels": 1, "bytes": 2796220,
//!                        "sha256": "<sha256 hex of the whole file>" },
//!             "confidence": { … }, "normal": { … } },
//!   "written_by": { "run_id": "…", "hostname": "…", "pid": 1234, "unix_time_s": 1797000000,
//!                   "time_utc": "2026-12-17T19:30:00Z", "retrofit_version": "0.1.0" } }
//! ```
//!
//! `fingerprint` is [`Fingerprint::digest`] of the inputs the caller declared (see
//! [`Fingerprint`]); `inputs` holds the digest of each labelled input, so that a mismatch can say
//! which input differs. `options` is stored as given and compared as JSON values.
//!
//! # Atomicity
//!
//! [`write_view`] removes an existing sidecar first, writes each map file atomically (temporary
//! file, fsync, rename: [`crate::atomic::write_atomic`]) and renames the sidecar **last**: a
//! complete sidecar whose checksums match means complete maps. A run killed at any point leaves
//! either a complete view or one that [`scan_dir`] reports as missing or invalid.
//!
//! # Validation
//!
//! [`read_view`] and [`verify_view`] check, in order: the sidecar exists and parses; its format
//! and version are this module's; the view name and size match; the fingerprint and options match
//! (a [`DepthDirError::Mismatch`] lists what differs); each map file has the size the sidecar and
//! its header announce (shorter: [`DepthDirError::Truncated`]; other sizes:
//! [`DepthDirError::SizeMismatch`]); and its SHA-256 matches ([`DepthDirError::Corrupted`]).
//! Every error names the file it is about.

use crate::atomic::{write_atomic, write_bytes_atomic};
use rayon::prelude::*;
use retrofit_core::Map2;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Write};
use std::path::{Component, Path, PathBuf};

/// The `format` field of every sidecar.
pub const FORMAT: &str = "retrofit-depth-dir";
/// The version of the layout described in this module. Folders of another version are refused.
pub const FORMAT_VERSION: u32 = 1;

/// Chunk size of streamed reads and writes.
const CHUNK: usize = 1 << 20;
/// Largest sidecar read (a sidecar is a few kB; the options are the caller's).
const MAX_SIDECAR: u64 = 16 << 20;

/// Everything that can be wrong with a depth folder. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum DepthDirError {
    /// The operating system refused (open, read, write, rename…).
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The view has no sidecar (never written, or its write did not finish).
    #[error("{}: missing (the view's sidecar does not exist)", .path.display())]
    Missing { path: PathBuf },
    /// A sidecar or map header that cannot be parsed.
    #[error("{}: {message}", .path.display())]
    Parse { path: PathBuf, message: String },
    /// A map file shorter than its sidecar and header announce.
    #[error("{}: truncated: {message}", .path.display())]
    Truncated { path: PathBuf, message: String },
    /// A map file whose checksum differs from the sidecar's.
    #[error("{}: corrupted: {message}", .path.display())]
    Corrupted { path: PathBuf, message: String },
    /// A map of another size than the view's (or a file longer than announced).
    #[error("{}: wrong size: {message}", .path.display())]
    SizeMismatch { path: PathBuf, message: String },
    /// A sidecar of another format or format version.
    #[error(
        "{}: depth folder format {found} (this retrofit reads {FORMAT} version {FORMAT_VERSION})",
        .path.display()
    )]
    FormatVersion { path: PathBuf, found: String },
    /// A view written for another view, other inputs or other options.
    #[error("{}: made for other inputs or options: {}", .path.display(), .differences.join("; "))]
    Mismatch {
        path: PathBuf,
        differences: Vec<String>,
    },
    /// The caller's data cannot be written (maps of different sizes, a bad view name).
    #[error("{}: {message}", .path.display())]
    InvalidInput { path: PathBuf, message: String },
}

/// What went wrong, without the details.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DepthDirErrorKind {
    Io,
    Missing,
    Parse,
    Truncated,
    Corrupted,
    SizeMismatch,
    FormatVersion,
    Mismatch,
    InvalidInput,
}

impl DepthDirError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Self::Io { path, .. }
            | Self::Missing { path }
            | Self::Parse { path, .. }
            | Self::Truncated { path, .. }
            | Self::Corrupted { path, .. }
            | Self::SizeMismatch { path, .. }
            | Self::FormatVersion { path, .. }
            | Self::Mismatch { path, .. }
            | Self::InvalidInput { path, .. } => path,
        }
    }

    /// The kind, for matching.
    pub fn kind(&self) -> DepthDirErrorKind {
        match self {
            Self::Io { .. } => DepthDirErrorKind::Io,
            Self::Missing { .. } => DepthDirErrorKind::Missing,
            Self::Parse { .. } => DepthDirErrorKind::Parse,
            Self::Truncated { .. } => DepthDirErrorKind::Truncated,
            Self::Corrupted { .. } => DepthDirErrorKind::Corrupted,
            Self::SizeMismatch { .. } => DepthDirErrorKind::SizeMismatch,
            Self::FormatVersion { .. } => DepthDirErrorKind::FormatVersion,
            Self::Mismatch { .. } => DepthDirErrorKind::Mismatch,
            Self::InvalidInput { .. } => DepthDirErrorKind::InvalidInput,
        }
    }

    fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

impl From<crate::IoError> for DepthDirError {
    fn from(e: crate::IoError) -> Self {
        match e {
            crate::IoError::Io { path, source } => Self::Io { path, source },
            other => Self::Parse {
                path: other.path().to_path_buf(),
                message: other.to_string(),
            },
        }
    }
}

type Result<T> = std::result::Result<T, DepthDirError>;

/// A stable fingerprint of labelled inputs (SHA-256).
///
/// Each label's bytes are hashed on their own (`inputs[label] = SHA-256(bytes)`, where repeated
/// [`Fingerprint::add`] calls for one label hash the concatenation of 8-byte little-endian length
/// prefixes and bytes); the digest is SHA-256 of `"retrofit-fingerprint-v1\n"` followed, for each
/// label in byte order, by `label`, `\n`, the label's hex digest and `\n`. The result does not
/// depend on the order in which labels were added.
#[derive(Debug, Clone, Default)]
pub struct Fingerprint {
    parts: BTreeMap<String, Sha256>,
}

impl Fingerprint {
    pub fn new() -> Self {
        Self::default()
    }

    /// Hash `bytes` into the input named `label` (e.g. `"calibration"`, `"image"`, `"options"`).
    pub fn add(&mut self, label: &str, bytes: &[u8]) -> &mut Self {
        let h = self.parts.entry(label.to_string()).or_default();
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(bytes);
        self
    }

    /// Hash a file's identity (its size and modification time, not its contents) into `label`:
    /// cheap for big images, and it changes whenever the file is rewritten.
    pub fn add_file_identity(
        &mut self,
        label: &str,
        path: &Path,
    ) -> std::result::Result<&mut Self, DepthDirError> {
        let m = std::fs::metadata(path).map_err(|e| DepthDirError::io(path, e))?;
        let mtime = m
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0u128, |d| d.as_nanos());
        let mut b = Vec::with_capacity(24);
        b.extend_from_slice(&m.len().to_le_bytes());
        b.extend_from_slice(&mtime.to_le_bytes());
        Ok(self.add(label, &b))
    }

    /// The hex digest of every input.
    pub fn inputs(&self) -> BTreeMap<String, String> {
        self.parts
            .iter()
            .map(|(k, h)| (k.clone(), hex(&h.clone().finalize())))
            .collect()
    }

    /// The fingerprint: one hex SHA-256 over every input's digest.
    pub fn digest(&self) -> String {
        digest_of_inputs(&self.inputs())
    }
}

fn digest_of_inputs(inputs: &BTreeMap<String, String>) -> String {
    let mut h = Sha256::new();
    h.update(b"retrofit-fingerprint-v1\n");
    for (k, v) in inputs {
        h.update(k.as_bytes());
        h.update(b"\n");
        h.update(v.as_bytes());
        h.update(b"\n");
    }
    hex(&h.finalize())
}

fn hex(b: &[u8]) -> String {
    use std::fmt::Write as _;
    let mut s = String::with_capacity(2 * b.len());
    for x in b {
        let _ = write!(s, "{x:02x}");
    }
    s
}

/// Which run wrote a view.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WrittenBy {
    pub run_id: String,
    pub hostname: String,
    pub pid: u32,
    pub unix_time_s: u64,
    /// `unix_time_s` as `YYYY-MM-DDTHH:MM:SSZ`.
    pub time_utc: String,
    pub retrofit_version: String,
}

impl WrittenBy {
    /// This process now, for the run `run_id`.
    pub fn now(run_id: impl Into<String>) -> Self {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        Self {
            run_id: run_id.into(),
            hostname: hostname(),
            pid: std::process::id(),
            unix_time_s: secs,
            time_utc: utc_string(secs),
            retrofit_version: env!("CARGO_PKG_VERSION").to_string(),
        }
    }

    /// A run id unique to this process: the start time in nanoseconds and the pid, in hex.
    pub fn new_run_id() -> String {
        let ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        format!("{ns:x}-{:x}", std::process::id())
    }
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .or_else(|| std::env::var("COMPUTERNAME").ok())
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "unknown".to_string())
}

/// `YYYY-MM-DDTHH:MM:SSZ` for seconds since 1970 (proleptic Gregorian calendar).
fn utc_string(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // days since 1970-01-01 to a civil date (era-based: 400-year cycles of 146 097 days)
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// One map file as the sidecar describes it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MapEntry {
    /// The file name, relative to the sidecar's folder.
    pub file: String,
    pub channels: usize,
    /// The file's size in bytes (header included).
    pub bytes: u64,
    /// SHA-256 of the whole file, hex.
    pub sha256: String,
}

/// A view's sidecar (`NAME.json`); see the module documentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sidecar {
    pub format: String,
    pub version: u32,
    pub view: String,
    pub width: usize,
    pub height: usize,
    pub fingerprint: String,
    pub inputs: BTreeMap<String, String>,
    pub options: serde_json::Value,
    /// `depth`, `confidence` and optionally `normal`.
    pub maps: BTreeMap<String, MapEntry>,
    pub written_by: WrittenBy,
}

/// A view's maps, all of one size.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewMaps {
    pub depth: Map2<f32>,
    pub confidence: Map2<f32>,
    pub normal: Option<Map2<[f32; 3]>>,
}

/// What a view in the folder must match.
#[derive(Debug, Clone, Copy)]
pub struct Expected<'a> {
    pub width: usize,
    pub height: usize,
    pub fingerprint: &'a Fingerprint,
    pub options: &'a serde_json::Value,
}

/// The files of one view.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ViewPaths {
    pub sidecar: PathBuf,
    pub depth: PathBuf,
    pub confidence: PathBuf,
    pub normal: PathBuf,
}

const DEPTH: &str = "depth";
const CONFIDENCE: &str = "confidence";
const NORMAL: &str = "normal";

/// The files of view `name` in `dir`. A name must be a relative path of plain components (no
/// `..`, no root), as image names are.
pub fn view_paths(dir: &Path, name: &str) -> Result<ViewPaths> {
    let rel = Path::new(name);
    let plain = !name.is_empty() && rel.components().all(|c| matches!(c, Component::Normal(_)));
    if !plain {
        return Err(DepthDirError::InvalidInput {
            path: dir.to_path_buf(),
            message: format!(
                "view name {name:?} is not a relative path of plain components (no \"..\", no root)"
            ),
        });
    }
    let with = |suffix: &str| dir.join(format!("{name}{suffix}"));
    Ok(ViewPaths {
        sidecar: with(".json"),
        depth: with(".depth.bin"),
        confidence: with(".conf.bin"),
        normal: with(".normal.bin"),
    })
}

fn file_name_of(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn map_header(width: usize, height: usize, channels: usize) -> String {
    format!("{width}&{height}&{channels}&")
}

/// A writer that hashes and counts what goes through it.
struct Hashing<'a, W: Write> {
    inner: &'a mut W,
    hasher: Sha256,
    bytes: u64,
}

impl<W: Write> Write for Hashing<'_, W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// Write one map file (`channels` planes, each produced by `plane(c, out)` appending the plane's
/// values) atomically; returns its sidecar entry.
fn write_map_file(
    path: &Path,
    width: usize,
    height: usize,
    channels: usize,
    plane: impl Fn(usize, &mut dyn FnMut(&[f32]) -> std::io::Result<()>) -> std::io::Result<()>,
) -> Result<MapEntry> {
    let mut entry = None;
    write_atomic(path, |w| {
        let mut h = Hashing {
            inner: w,
            hasher: Sha256::new(),
            bytes: 0,
        };
        h.write_all(map_header(width, height, channels).as_bytes())?;
        let mut buf: Vec<u8> = Vec::with_capacity(CHUNK);
        for c in 0..channels {
            plane(c, &mut |vals: &[f32]| {
                for chunk in vals.chunks(CHUNK / 4) {
                    buf.clear();
                    buf.extend(chunk.iter().flat_map(|v| v.to_le_bytes()));
                    h.write_all(&buf)?;
                }
                Ok(())
            })?;
        }
        entry = Some(MapEntry {
            file: file_name_of(path),
            channels,
            bytes: h.bytes,
            sha256: hex(&h.hasher.finalize()),
        });
        Ok(())
    })?;
    entry.ok_or_else(|| DepthDirError::InvalidInput {
        path: path.to_path_buf(),
        message: "the map was not written".into(),
    })
}

/// Receives a run of one channel's values.
type PlaneSink<'a> = dyn FnMut(&[f32]) -> std::io::Result<()> + 'a;

/// The plane producer of a one-channel map.
fn single(m: &Map2<f32>) -> impl Fn(usize, &mut PlaneSink<'_>) -> std::io::Result<()> + '_ {
    move |_, out| out(m.as_slice())
}

/// Write view `name`'s maps and sidecar into `dir` (created if needed), atomically, sidecar last
/// (see the module documentation). `options` is stored as given; `fingerprint` should cover
/// everything the maps depend on.
pub fn write_view(
    dir: &Path,
    name: &str,
    maps: &ViewMaps,
    fingerprint: &Fingerprint,
    options: &serde_json::Value,
    written_by: &WrittenBy,
) -> Result<Sidecar> {
    let paths = view_paths(dir, name)?;
    let (w, h) = (maps.depth.width(), maps.depth.height());
    let same = |m: (usize, usize), what: &str| {
        if m == (w, h) {
            Ok(())
        } else {
            Err(DepthDirError::InvalidInput {
                path: paths.sidecar.clone(),
                message: format!("the {what} map is {}x{}, the depth map {w}x{h}", m.0, m.1),
            })
        }
    };
    same(
        (maps.confidence.width(), maps.confidence.height()),
        "confidence",
    )?;
    if let Some(n) = &maps.normal {
        same((n.width(), n.height()), "normal")?;
    }
    if let Some(parent) = paths.sidecar.parent() {
        std::fs::create_dir_all(parent).map_err(|e| DepthDirError::io(parent, e))?;
    }
    // No complete sidecar may describe a half-rewritten view.
    remove_if_there(&paths.sidecar)?;
    remove_if_there(&failed_path(dir, name)?)?;
    let mut entries = BTreeMap::new();
    entries.insert(
        DEPTH.to_string(),
        write_map_file(&paths.depth, w, h, 1, single(&maps.depth))?,
    );
    entries.insert(
        CONFIDENCE.to_string(),
        write_map_file(&paths.confidence, w, h, 1, single(&maps.confidence))?,
    );
    if let Some(n) = &maps.normal {
        let e = write_map_file(&paths.normal, w, h, 3, |c, out| {
            let mut plane = Vec::with_capacity(CHUNK / 4);
            for chunk in n.as_slice().chunks(CHUNK / 4) {
                plane.clear();
                plane.extend(chunk.iter().map(|v| v[c]));
                out(&plane)?;
            }
            Ok(())
        })?;
        entries.insert(NORMAL.to_string(), e);
    } else {
        match std::fs::remove_file(&paths.normal) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(DepthDirError::io(&paths.normal, e)),
        }
    }
    let inputs = fingerprint.inputs();
    let sidecar = Sidecar {
        format: FORMAT.to_string(),
        version: FORMAT_VERSION,
        view: name.to_string(),
        width: w,
        height: h,
        fingerprint: digest_of_inputs(&inputs),
        inputs,
        options: options.clone(),
        maps: entries,
        written_by: written_by.clone(),
    };
    let mut json = serde_json::to_vec_pretty(&sidecar).map_err(|e| DepthDirError::Parse {
        path: paths.sidecar.clone(),
        message: format!("cannot encode the sidecar: {e}"),
    })?;
    json.push(b'\n');
    write_bytes_atomic(&paths.sidecar, &json)?;
    Ok(sidecar)
}

/// Read and check view `name`'s sidecar against `expect` (format, version, name, size,
/// fingerprint, options), without opening the map files.
pub fn read_sidecar(dir: &Path, name: &str, expect: &Expected<'_>) -> Result<Sidecar> {
    let paths = view_paths(dir, name)?;
    let path = &paths.sidecar;
    let file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(DepthDirError::Missing { path: path.clone() });
        }
        Err(e) => return Err(DepthDirError::io(path, e)),
    };
    let mut bytes = Vec::new();
    file.take(MAX_SIDECAR + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| DepthDirError::io(path, e))?;
    if bytes.len() as u64 > MAX_SIDECAR {
        return Err(DepthDirError::Parse {
            path: path.clone(),
            message: format!("sidecar larger than {MAX_SIDECAR} bytes"),
        });
    }
    let value: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| DepthDirError::Parse {
            path: path.clone(),
            message: format!("sidecar is not valid JSON: {e}"),
        })?;
    let format = value.get("format").and_then(|v| v.as_str());
    let version = value.get("version").and_then(serde_json::Value::as_u64);
    if format != Some(FORMAT) || version != Some(u64::from(FORMAT_VERSION)) {
        return Err(DepthDirError::FormatVersion {
            path: path.clone(),
            found: format!(
                "{} version {}",
                format.unwrap_or("(none)"),
                version.map_or_else(|| "(none)".to_string(), |v| v.to_string())
            ),
        });
    }
    let sc: Sidecar = serde_json::from_value(value).map_err(|e| DepthDirError::Parse {
        path: path.clone(),
        message: format!("malformed sidecar: {e}"),
    })?;
    let mut diffs = Vec::new();
    if sc.view != name {
        diffs.push(format!("it describes view {:?}, not {name:?}", sc.view));
    }
    if (sc.width, sc.height) != (expect.width, expect.height) {
        return Err(DepthDirError::SizeMismatch {
            path: path.clone(),
            message: format!(
                "the maps are {}x{}, the view is {}x{}",
                sc.width, sc.height, expect.width, expect.height
            ),
        });
    }
    compare_inputs(&sc.inputs, &sc.fingerprint, &sc.options, expect, &mut diffs);
    for m in [DEPTH, CONFIDENCE] {
        if !sc.maps.contains_key(m) {
            return Err(DepthDirError::Parse {
                path: path.clone(),
                message: format!("the sidecar lists no {m} map"),
            });
        }
    }
    if !diffs.is_empty() {
        return Err(DepthDirError::Mismatch {
            path: path.clone(),
            differences: diffs,
        });
    }
    Ok(sc)
}

/// Append the differences between `old` (the folder's) and `new` (this run's) as
/// `path: old in the folder, new now`, at most 8 of them.
/// The differences between a stored fingerprint and options and what `expect` asks for.
fn compare_inputs(
    inputs: &BTreeMap<String, String>,
    fingerprint: &str,
    options: &serde_json::Value,
    expect: &Expected<'_>,
    diffs: &mut Vec<String>,
) {
    let now = expect.fingerprint.inputs();
    for (k, v) in &now {
        match inputs.get(k) {
            Some(old) if old == v => {}
            Some(_) => diffs.push(format!("input {k:?} differs")),
            None => diffs.push(format!("input {k:?} is not in the folder's fingerprint")),
        }
    }
    for k in inputs.keys().filter(|k| !now.contains_key(*k)) {
        diffs.push(format!(
            "the folder's fingerprint has input {k:?}, this run not"
        ));
    }
    if diffs.is_empty() && fingerprint != digest_of_inputs(inputs) {
        diffs.push("the fingerprint does not match its inputs".into());
    }
    json_diff("options", options, expect.options, diffs);
}

/// A view whose per-view stage produced no depth map (`NAME.failed.json`): so that a resumed
/// run and `fuse` know it was tried. Written atomically; it replaces the view's sidecar, and
/// [`write_view`] removes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailedView {
    pub format: String,
    pub version: u32,
    pub view: String,
    pub fingerprint: String,
    pub inputs: BTreeMap<String, String>,
    pub options: serde_json::Value,
    /// Why the view has no depth map.
    pub reason: String,
    pub written_by: WrittenBy,
}

/// The failure marker of view `name` in `dir`.
pub fn failed_path(dir: &Path, name: &str) -> Result<PathBuf> {
    view_paths(dir, name)?;
    Ok(dir.join(format!("{name}.failed.json")))
}

fn remove_if_there(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(DepthDirError::io(path, e)),
    }
}

/// Record that view `name` produced no depth map, for `reason` (see [`FailedView`]).
pub fn write_failed(
    dir: &Path,
    name: &str,
    fingerprint: &Fingerprint,
    options: &serde_json::Value,
    reason: &str,
    written_by: &WrittenBy,
) -> Result<()> {
    let path = failed_path(dir, name)?;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| DepthDirError::io(parent, e))?;
    }
    remove_if_there(&view_paths(dir, name)?.sidecar)?;
    let inputs = fingerprint.inputs();
    let marker = FailedView {
        format: FORMAT.to_string(),
        version: FORMAT_VERSION,
        view: name.to_string(),
        fingerprint: digest_of_inputs(&inputs),
        inputs,
        options: options.clone(),
        reason: reason.to_string(),
        written_by: written_by.clone(),
    };
    let mut json = serde_json::to_vec_pretty(&marker).map_err(|e| DepthDirError::Parse {
        path: path.clone(),
        message: format!("cannot encode the failure marker: {e}"),
    })?;
    json.push(b'\n');
    write_bytes_atomic(&path, &json)?;
    Ok(())
}

/// The reason of view `name`'s failure marker, checked against `expect` (format, name,
/// fingerprint, options; not the size); `Ok(None)` when there is none.
pub fn read_failed(dir: &Path, name: &str, expect: &Expected<'_>) -> Result<Option<String>> {
    let path = failed_path(dir, name)?;
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(DepthDirError::io(&path, e)),
    };
    let m: FailedView = serde_json::from_slice(&bytes).map_err(|e| DepthDirError::Parse {
        path: path.clone(),
        message: format!("malformed failure marker: {e}"),
    })?;
    if m.format != FORMAT || m.version != FORMAT_VERSION {
        return Err(DepthDirError::FormatVersion {
            path,
            found: format!("{} version {}", m.format, m.version),
        });
    }
    let mut diffs = Vec::new();
    if m.view != name {
        diffs.push(format!("it describes view {:?}, not {name:?}", m.view));
    }
    compare_inputs(&m.inputs, &m.fingerprint, &m.options, expect, &mut diffs);
    if !diffs.is_empty() {
        return Err(DepthDirError::Mismatch {
            path,
            differences: diffs,
        });
    }
    Ok(Some(m.reason))
}

fn json_diff(at: &str, old: &serde_json::Value, new: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    const MAX: usize = 8;
    if out.len() >= MAX || old == new {
        return;
    }
    match (old, new) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let p = format!("{at}.{k}");
                match (a.get(k), b.get(k)) {
                    (Some(x), Some(y)) => json_diff(&p, x, y, out),
                    (Some(x), None) => out.push(format!("{p}: {x} in the folder, absent now")),
                    (None, Some(y)) => out.push(format!("{p}: absent in the folder, {y} now")),
                    (None, None) => {}
                }
                if out.len() >= MAX {
                    return;
                }
            }
        }
        _ => out.push(format!("{at}: {old} in the folder, {new} now")),
    }
}

/// Stream one map file: check its size and header, hash it, and hand each chunk of each
/// channel's values to `sink(channel, first_index, values)`.
fn stream_map(
    path: &Path,
    entry: &MapEntry,
    width: usize,
    height: usize,
    channels: usize,
    mut sink: impl FnMut(usize, usize, &[f32]),
) -> Result<()> {
    let header = map_header(width, height, channels);
    let n = width * height;
    let want = header.len() as u64 + (n * channels * 4) as u64;
    if entry.channels != channels || entry.bytes != want {
        return Err(DepthDirError::Parse {
            path: path.to_path_buf(),
            message: format!(
                "the sidecar describes {} channels in {} bytes, expected {channels} channels of {width}x{height} in {want} bytes",
                entry.channels, entry.bytes
            ),
        });
    }
    let mut file = File::open(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => DepthDirError::Truncated {
            path: path.to_path_buf(),
            message: "the map file does not exist".into(),
        },
        _ => DepthDirError::io(path, e),
    })?;
    let len = file
        .metadata()
        .map_err(|e| DepthDirError::io(path, e))?
        .len();
    if len < want {
        return Err(DepthDirError::Truncated {
            path: path.to_path_buf(),
            message: format!("{len} bytes, expected {want}"),
        });
    }
    if len > want {
        return Err(DepthDirError::SizeMismatch {
            path: path.to_path_buf(),
            message: format!("{len} bytes, expected {want}"),
        });
    }
    let mut hasher = Sha256::new();
    let mut head = vec![0u8; header.len()];
    file.read_exact(&mut head)
        .map_err(|e| DepthDirError::io(path, e))?;
    hasher.update(&head);
    if head != header.as_bytes() {
        let got = String::from_utf8_lossy(&head);
        // a header of other dimensions is a size error; garbage is a parse error
        let dims = got
            .split('&')
            .take(3)
            .map(str::parse::<usize>)
            .collect::<Vec<_>>();
        return Err(
            if dims.len() == 3 && dims.iter().all(std::result::Result::is_ok) {
                DepthDirError::SizeMismatch {
                    path: path.to_path_buf(),
                    message: format!("header {got:?}, expected {header:?}"),
                }
            } else {
                DepthDirError::Parse {
                    path: path.to_path_buf(),
                    message: format!("header {got:?} is not {header:?} (width&height&channels&)"),
                }
            },
        );
    }
    let mut buf = vec![0u8; CHUNK];
    let mut vals: Vec<f32> = Vec::with_capacity(CHUNK / 4);
    for c in 0..channels {
        let mut done = 0usize;
        while done < n {
            let k = (n - done).min(CHUNK / 4);
            let b = &mut buf[..4 * k];
            file.read_exact(b).map_err(|e| match e.kind() {
                std::io::ErrorKind::UnexpectedEof => DepthDirError::Truncated {
                    path: path.to_path_buf(),
                    message: "the file ended while reading (changed on disk?)".into(),
                },
                _ => DepthDirError::io(path, e),
            })?;
            hasher.update(&*b);
            vals.clear();
            vals.extend(
                b.chunks_exact(4)
                    .map(|x| f32::from_le_bytes([x[0], x[1], x[2], x[3]])),
            );
            sink(c, done, &vals);
            done += k;
        }
    }
    let got = hex(&hasher.finalize());
    if got != entry.sha256 {
        return Err(DepthDirError::Corrupted {
            path: path.to_path_buf(),
            message: format!("SHA-256 {got}, the sidecar says {}", entry.sha256),
        });
    }
    Ok(())
}

fn map_path(dir: &Path, name: &str, entry: &MapEntry, sidecar: &Path) -> Result<PathBuf> {
    let rel = Path::new(&entry.file);
    if entry.file.is_empty() || rel.components().count() != 1 || rel.file_name().is_none() {
        return Err(DepthDirError::Parse {
            path: sidecar.to_path_buf(),
            message: format!("map file name {:?} is not a plain file name", entry.file),
        });
    }
    let parent = view_paths(dir, name)?
        .sidecar
        .parent()
        .map_or_else(|| dir.to_path_buf(), Path::to_path_buf);
    Ok(parent.join(rel))
}

/// Read view `name` from `dir`, checking everything (see the module documentation).
pub fn read_view(dir: &Path, name: &str, expect: &Expected<'_>) -> Result<ViewMaps> {
    let sc = read_sidecar(dir, name, expect)?;
    let side = view_paths(dir, name)?.sidecar;
    let (w, h) = (sc.width, sc.height);
    let n = w * h;
    let read1 = |key: &str| -> Result<Map2<f32>> {
        let e = &sc.maps[key];
        let mut data = vec![0f32; n];
        stream_map(&map_path(dir, name, e, &side)?, e, w, h, 1, |_, at, v| {
            data[at..at + v.len()].copy_from_slice(v);
        })?;
        Map2::from_vec(w, h, data).map_err(|e| DepthDirError::InvalidInput {
            path: side.clone(),
            message: e.to_string(),
        })
    };
    let depth = read1(DEPTH)?;
    let confidence = read1(CONFIDENCE)?;
    let normal = match sc.maps.get(NORMAL) {
        None => None,
        Some(e) => {
            let mut data = vec![[0f32; 3]; n];
            stream_map(&map_path(dir, name, e, &side)?, e, w, h, 3, |c, at, v| {
                for (d, x) in data[at..at + v.len()].iter_mut().zip(v) {
                    d[c] = *x;
                }
            })?;
            Some(
                Map2::from_vec(w, h, data).map_err(|e| DepthDirError::InvalidInput {
                    path: side.clone(),
                    message: e.to_string(),
                })?,
            )
        }
    };
    Ok(ViewMaps {
        depth,
        confidence,
        normal,
    })
}

/// Check view `name` in `dir` completely (sidecar and every map's size, header and checksum)
/// without keeping the maps: memory is one read buffer. Returns the sidecar.
pub fn verify_view(dir: &Path, name: &str, expect: &Expected<'_>) -> Result<Sidecar> {
    let sc = read_sidecar(dir, name, expect)?;
    let side = view_paths(dir, name)?.sidecar;
    for (key, e) in &sc.maps {
        let channels = if key == NORMAL { 3 } else { 1 };
        stream_map(
            &map_path(dir, name, e, &side)?,
            e,
            sc.width,
            sc.height,
            channels,
            |_, _, _| {},
        )?;
    }
    Ok(sc)
}

/// The state of one expected view in a depth folder.
#[derive(Debug)]
pub enum ViewStatus {
    /// Sidecar and maps present and valid for these inputs and options.
    Complete(Box<Sidecar>),
    /// No sidecar: never written, or its write did not finish.
    Missing,
    /// Present but unusable; the error says why and names the file.
    Invalid(DepthDirError),
}

impl ViewStatus {
    pub fn is_complete(&self) -> bool {
        matches!(self, Self::Complete(_))
    }
}

/// Classify every expected view `(name, expectation)` of `dir` (a missing folder has every view
/// missing). Views are checked in parallel; the result is in the order given.
pub fn scan_dir(dir: &Path, views: &[(&str, Expected<'_>)]) -> Vec<(String, ViewStatus)> {
    views
        .par_iter()
        .map(|(name, expect)| {
            let status = match verify_view(dir, name, expect) {
                Ok(sc) => ViewStatus::Complete(Box::new(sc)),
                Err(DepthDirError::Missing { .. }) => ViewStatus::Missing,
                Err(e) => ViewStatus::Invalid(e),
            };
            ((*name).to_string(), status)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::utc_string;

    #[test]
    fn utc_strings() {
        assert_eq!(utc_string(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_string(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_string(1_700_000_000), "2023-11-14T22:13:20Z");
        assert_eq!(utc_string(4_107_542_399), "2100-02-28T23:59:59Z");
    }
}
