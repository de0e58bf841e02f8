//! PLY point clouds: ascii, binary_little_endian and binary_big_endian.
//!
//! Reading takes x/y/z of any numeric type (double is converted to f32 by rounding, unlike the
//! official ETH3D evaluator, which silently reads doubles as zeros), the optional colour
//! (`red green blue`, or `diffuse_*`), normals (`nx ny nz`, or `normal_*`) and confidence
//! (`confidence`, `quality` or `scalar_confidence`), and skips every other property and element
//! (faces with list properties included). The body's size is checked against the header before
//! anything is allocated. Binary float32 x/y/z files have a direct fast path.
//!
//! [`parse_ply`] and [`parse_ply_positions`] read a file already in memory through the same code
//! (same checks, same errors naming the given path); the fuzz targets use them.
//!
//! Writing produces binary little-endian `float x y z`, then `uchar red green blue`, `float
//! confidence`, `float nx ny nz` for the attributes present, atomically.

use crate::atomic::write_atomic;
use crate::ply_stream::{PlyLayout, PointBatch, write_records};
use crate::{IoError, Result};
use std::collections::HashSet;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom, Write};
use std::path::Path;

/// A point cloud with optional per-point attributes. Every present attribute has one entry per
/// position.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub positions: Vec<[f32; 3]>,
    pub colors: Option<Vec<[u8; 3]>>,
    pub normals: Option<Vec<[f32; 3]>>,
    pub confidence: Option<Vec<f32>>,
}

impl PointCloud {
    /// A cloud of positions only.
    pub fn from_positions(positions: Vec<[f32; 3]>) -> Self {
        Self {
            positions,
            ..Self::default()
        }
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Checks that every present attribute has one entry per position.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let n = self.positions.len();
        let check = |name: &str, len: Option<usize>| match len {
            Some(l) if l != n => Err(format!("{name} has {l} entries for {n} positions")),
            _ => Ok(()),
        };
        check("colors", self.colors.as_ref().map(Vec::len))?;
        check("normals", self.normals.as_ref().map(Vec::len))?;
        check("confidence", self.confidence.as_ref().map(Vec::len))
    }
}

/// The body encoding declared by a PLY header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyFormat {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Self::F32 | Self::F64)
    }

    /// Decode one value from the start of `b` (which holds at least `size()` bytes).
    #[inline(always)]
    fn decode(self, b: &[u8], big: bool) -> f64 {
        macro_rules! rd {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                if big {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }
            }};
        }
        match self {
            Self::I8 => f64::from(b[0] as i8),
            Self::U8 => f64::from(b[0]),
            Self::I16 => f64::from(rd!(i16, 2)),
            Self::U16 => f64::from(rd!(u16, 2)),
            Self::I32 => f64::from(rd!(i32, 4)),
            Self::U32 => f64::from(rd!(u32, 4)),
            Self::F32 => f64::from(rd!(f32, 4)),
            Self::F64 => rd!(f64, 8),
        }
    }

    /// Decode one value as f32 (float32 without a detour, doubles rounded to nearest).
    #[inline(always)]
    fn decode_f32(self, b: &[u8], big: bool) -> f32 {
        if self == Self::F32 {
            let a = [b[0], b[1], b[2], b[3]];
            if big {
                f32::from_be_bytes(a)
            } else {
                f32::from_le_bytes(a)
            }
        } else {
            self.decode(b, big) as f32
        }
    }

    /// Parse an ascii token of this type into f64 (exactly: f32 tokens are parsed as f32).
    fn parse_token(self, tok: &str) -> Option<f64> {
        match self {
            Self::F32 => tok.parse::<f32>().ok().map(f64::from),
            Self::F64 => tok.parse::<f64>().ok(),
            _ => {
                let v: i64 = tok.parse().ok()?;
                let (lo, hi): (i64, i64) = match self {
                    Self::I8 => (i64::from(i8::MIN), i64::from(i8::MAX)),
                    Self::U8 => (0, i64::from(u8::MAX)),
                    Self::I16 => (i64::from(i16::MIN), i64::from(i16::MAX)),
                    Self::U16 => (0, i64::from(u16::MAX)),
                    Self::I32 => (i64::from(i32::MIN), i64::from(i32::MAX)),
                    _ => (0, i64::from(u32::MAX)),
                };
                (lo..=hi).contains(&v).then_some(v as f64)
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PropKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: PropKind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: u64,
    props: Vec<Property>,
    line: usize,
}

impl Element {
    /// The record size when every property is a scalar.
    fn fixed_size(&self) -> Option<usize> {
        self.props
            .iter()
            .map(|p| match p.kind {
                PropKind::Scalar(s) => Some(s.size()),
                PropKind::List { .. } => None,
            })
            .sum()
    }

    /// The smallest possible binary record (lists empty).
    fn min_binary_size(&self) -> u64 {
        self.props
            .iter()
            .map(|p| match p.kind {
                PropKind::Scalar(s) | PropKind::List { count: s, .. } => s.size() as u64,
            })
            .sum()
    }
}

#[derive(Debug)]
struct Header {
    format: PlyFormat,
    elements: Vec<Element>,
    /// Bytes up to and including the `end_header` line.
    len: usize,
    /// Lines up to and including `end_header`.
    lines: usize,
}

const MAX_HEADER: u64 = 1 << 20;

/// The first bytes of the file that may hold the header (at most [`MAX_HEADER`]).
fn read_head(path: &Path, file: &mut File) -> Result<Vec<u8>> {
    let mut head = Vec::new();
    Read::by_ref(file)
        .take(MAX_HEADER)
        .read_to_end(&mut head)
        .map_err(|e| IoError::io(path, e))?;
    Ok(head)
}

/// Parse the header from `head`, the file's first bytes (at most [`MAX_HEADER`] of them).
fn parse_header(path: &Path, head: &[u8]) -> Result<Header> {
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    // the property names of the last element, for the duplicate check in O(1) (a 1 MiB header
    // holds some 50 000 properties: comparing each with all before it took minutes)
    let mut names: HashSet<String> = HashSet::new();
    loop {
        let Some(nl) = head[pos..].iter().position(|&b| b == b'\n') else {
            return Err(if head.len() as u64 >= MAX_HEADER {
                IoError::TooLarge {
                    path: path.to_path_buf(),
                    line: None,
                    message: format!("no end_header in the first {MAX_HEADER} bytes"),
                }
            } else {
                IoError::parse(
                    path,
                    Some(line_no + 1),
                    "the header ends without end_header",
                )
            });
        };
        let raw = &head[pos..pos + nl];
        pos += nl + 1;
        line_no += 1;
        let line = std::str::from_utf8(raw)
            .map_err(|_| {
                // binary data with no end_header line after it: the header was never closed
                let closed = head[pos..].windows(10).any(|w| w == b"end_header");
                let message = if closed {
                    "header line is not valid UTF-8"
                } else {
                    "the header has no end_header line before binary data (not valid UTF-8)"
                };
                IoError::parse(path, Some(line_no), message)
            })?
            .trim_end_matches('\r');
        if line_no == 1 {
            if line.trim() != "ply" {
                return Err(IoError::parse(
                    path,
                    Some(1),
                    "not a PLY file (no \"ply\" magic line)",
                ));
            }
            continue;
        }
        let mut tok = line.split_ascii_whitespace();
        let Some(keyword) = tok.next() else { continue };
        let err = |m: String| IoError::parse(path, Some(line_no), m);
        match keyword {
            "comment" | "obj_info" => {}
            "format" => {
                let f = match tok.next() {
                    Some("ascii") => PlyFormat::Ascii,
                    Some("binary_little_endian") => PlyFormat::BinaryLittleEndian,
                    Some("binary_big_endian") => PlyFormat::BinaryBigEndian,
                    other => {
                        return Err(err(format!("unknown PLY format {:?}", other.unwrap_or(""))));
                    }
                };
                if tok.next() != Some("1.0") {
                    return Err(err("unsupported PLY version (expected 1.0)".into()));
                }
                format = Some(f);
            }
            "element" => {
                let (Some(name), Some(count), None) = (tok.next(), tok.next(), tok.next()) else {
                    return Err(err("expected \"element <name> <count>\"".into()));
                };
                let count: u64 = count.parse().map_err(|_| {
                    err(format!(
                        "element {name}: count {count:?} is not a non-negative integer"
                    ))
                })?;
                names.clear();
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                    line: line_no,
                });
            }
            "property" => {
                let Some(el) = elements.last_mut() else {
                    return Err(err("property before any element".into()));
                };
                let parts: Vec<&str> = tok.collect();
                let ty = |name: &str| {
                    Scalar::parse(name)
                        .ok_or_else(|| err(format!("unknown property type {name:?}")))
                };
                let (kind, name) = match parts.as_slice() {
                    ["list", c, i, name] => {
                        let count = ty(c)?;
                        if count.is_float() {
                            return Err(err(format!("list count type {c:?} must be an integer type")));
                        }
                        (PropKind::List { count, item: ty(i)? }, *name)
                    }
                    [t, name] if *t != "list" => (PropKind::Scalar(ty(t)?), *name),
                    _ => return Err(err("expected \"property <type> <name>\" or \"property list <count type> <item type> <name>\"".into())),
                };
                if !names.insert(name.to_string()) {
                    return Err(err(format!(
                        "duplicate property {name:?} in element {}",
                        el.name
                    )));
                }
                el.props.push(Property {
                    name: name.to_string(),
                    kind,
                });
            }
            "end_header" => break,
            other => return Err(err(format!("unknown header keyword {other:?}"))),
        }
    }
    let format =
        format.ok_or_else(|| IoError::parse(path, Some(2), "the header has no format line"))?;
    Ok(Header {
        format,
        elements,
        len: pos,
        lines: line_no,
    })
}

/// Where the vertex attributes sit among the vertex properties.
#[derive(Debug, Clone, Copy)]
struct Targets {
    xyz: [usize; 3],
    rgb: Option<[usize; 3]>,
    normal: Option<[usize; 3]>,
    conf: Option<usize>,
}

fn find_targets(path: &Path, el: &Element, want_attrs: bool) -> Result<Targets> {
    let find = |names: &[&str]| -> Option<usize> {
        el.props
            .iter()
            .position(|p| names.contains(&p.name.as_str()) && matches!(p.kind, PropKind::Scalar(_)))
    };
    let req = |n: &str| {
        find(&[n]).ok_or_else(|| {
            IoError::parse(
                path,
                Some(el.line),
                format!("vertex element has no scalar property {n:?}"),
            )
        })
    };
    let xyz = [req("x")?, req("y")?, req("z")?];
    let triple = |a: [&str; 3], b: [&str; 3]| -> Option<[usize; 3]> {
        Some([
            find(&[a[0], b[0]])?,
            find(&[a[1], b[1]])?,
            find(&[a[2], b[2]])?,
        ])
    };
    if !want_attrs {
        return Ok(Targets {
            xyz,
            rgb: None,
            normal: None,
            conf: None,
        });
    }
    Ok(Targets {
        xyz,
        rgb: triple(
            ["red", "green", "blue"],
            ["diffuse_red", "diffuse_green", "diffuse_blue"],
        ),
        normal: triple(["nx", "ny", "nz"], ["normal_x", "normal_y", "normal_z"]),
        conf: find(&["confidence", "quality", "scalar_confidence"]),
    })
}

/// Colour channel from a property value: integers are clamped to 0..=255, floats are in 0..=1.
#[inline]
fn color_channel(v: f64, ty: Scalar) -> u8 {
    let v = if ty.is_float() { v * 255.0 } else { v };
    v.round().clamp(0.0, 255.0) as u8
}

/// Output buffers being filled.
struct Sink {
    t: Targets,
    types: Vec<Scalar>,
    cloud: PointCloud,
}

impl Sink {
    fn new(el: &Element, t: Targets, capacity: usize) -> Self {
        let types = el
            .props
            .iter()
            .map(|p| match p.kind {
                PropKind::Scalar(s) | PropKind::List { count: s, .. } => s,
            })
            .collect();
        Self {
            t,
            types,
            cloud: PointCloud {
                positions: Vec::with_capacity(capacity),
                colors: t.rgb.map(|_| Vec::with_capacity(capacity)),
                normals: t.normal.map(|_| Vec::with_capacity(capacity)),
                confidence: t.conf.map(|_| Vec::with_capacity(capacity)),
            },
        }
    }

    /// Push one vertex given a getter of property `i` as f64.
    fn push_values(&mut self, get: impl Fn(usize) -> f64) {
        let t = self.t;
        self.cloud.positions.push([
            get(t.xyz[0]) as f32,
            get(t.xyz[1]) as f32,
            get(t.xyz[2]) as f32,
        ]);
        if let (Some(c), Some(v)) = (t.rgb, self.cloud.colors.as_mut()) {
            v.push([
                color_channel(get(c[0]), self.types[c[0]]),
                color_channel(get(c[1]), self.types[c[1]]),
                color_channel(get(c[2]), self.types[c[2]]),
            ]);
        }
        if let (Some(n), Some(v)) = (t.normal, self.cloud.normals.as_mut()) {
            v.push([get(n[0]) as f32, get(n[1]) as f32, get(n[2]) as f32]);
        }
        if let (Some(c), Some(v)) = (t.conf, self.cloud.confidence.as_mut()) {
            v.push(get(c) as f32);
        }
    }
}

/// Read a PLY point cloud with its optional colour, normals and confidence.
/// The number of vertices `path`'s header declares, reading the header only: for budgeting
/// memory before reading the points.
pub fn read_ply_vertex_count(path: &Path) -> Result<u64> {
    let mut file = crate::paths::open_input(path)?;
    let header = parse_header(path, &read_head(path, &mut file)?)?;
    Ok(header
        .elements
        .iter()
        .find(|e| e.name == "vertex")
        .map_or(0, |e| e.count))
}

pub fn read_ply(path: &Path) -> Result<PointCloud> {
    read_impl(path, true)
}

/// Read only the positions of a PLY point cloud (the evaluator's path for big files).
pub fn read_ply_positions(path: &Path) -> Result<Vec<[f32; 3]>> {
    read_impl(path, false).map(|c| c.positions)
}

/// Parse a whole PLY file held in memory, exactly as [`read_ply`] reads it from disk (same
/// checks, same errors); `path` only names the file in errors. For fuzzing and for callers that
/// already hold the bytes.
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<PointCloud> {
    parse_impl(bytes, path, true)
}

/// [`read_ply_positions`] on a file held in memory (see [`parse_ply`]).
pub fn parse_ply_positions(bytes: &[u8], path: &Path) -> Result<Vec<[f32; 3]>> {
    parse_impl(bytes, path, false).map(|c| c.positions)
}

/// The vertex element's index and attribute targets, after checking the body size against the
/// header (before anything is allocated).
fn prepare(
    path: &Path,
    header: &Header,
    file_len: u64,
    want_attrs: bool,
) -> Result<(usize, Targets)> {
    let vertex_idx = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| {
            IoError::parse(path, Some(header.lines), "the header has no vertex element")
        })?;
    let targets = find_targets(path, &header.elements[vertex_idx], want_attrs)?;
    let body_len = file_len.saturating_sub(header.len as u64);
    check_body_size(path, header, body_len)?;
    Ok((vertex_idx, targets))
}

fn read_impl(path: &Path, want_attrs: bool) -> Result<PointCloud> {
    let mut file = crate::paths::open_input(path)?;
    let file_len = file.metadata().map_err(|e| IoError::io(path, e))?.len();
    let header = parse_header(path, &read_head(path, &mut file)?)?;
    let (vertex_idx, targets) = prepare(path, &header, file_len, want_attrs)?;
    file.seek(SeekFrom::Start(header.len as u64))
        .map_err(|e| IoError::io(path, e))?;
    let cloud = match header.format {
        PlyFormat::Ascii => {
            let body = crate::text::read_text_bounded(
                file,
                path,
                header.lines + 1,
                crate::text::MAX_LINE,
            )?;
            read_ascii_body(path, &body, &header, vertex_idx, targets)?
        }
        PlyFormat::BinaryLittleEndian | PlyFormat::BinaryBigEndian => {
            let big = header.format == PlyFormat::BinaryBigEndian;
            let r = BufReader::with_capacity(1 << 20, file);
            read_binary_body(path, r, &header, vertex_idx, targets, big)?
        }
    };
    tracing::debug!(path = %path.display(), vertices = cloud.positions.len(), "read PLY");
    Ok(cloud)
}

fn parse_impl(bytes: &[u8], path: &Path, want_attrs: bool) -> Result<PointCloud> {
    let head = &bytes[..bytes.len().min(MAX_HEADER as usize)];
    let header = parse_header(path, head)?;
    let (vertex_idx, targets) = prepare(path, &header, bytes.len() as u64, want_attrs)?;
    let body = &bytes[header.len..];
    let cloud = match header.format {
        PlyFormat::Ascii => {
            crate::text::check_line_lengths(body, path, header.lines + 1, crate::text::MAX_LINE)?;
            read_ascii_body(path, body, &header, vertex_idx, targets)?
        }
        PlyFormat::BinaryLittleEndian | PlyFormat::BinaryBigEndian => {
            let big = header.format == PlyFormat::BinaryBigEndian;
            read_binary_body(path, body, &header, vertex_idx, targets, big)?
        }
    };
    tracing::debug!(path = %path.display(), vertices = cloud.positions.len(), "parsed PLY");
    Ok(cloud)
}

/// Refuse a header whose elements cannot fit in the bytes after it, before allocating anything.
fn check_body_size(path: &Path, header: &Header, body_len: u64) -> Result<()> {
    let mut need: u128 = 0;
    for el in &header.elements {
        let per = match header.format {
            // every ascii value takes at least one character and one separator
            PlyFormat::Ascii => 2 * el.props.len() as u128,
            _ => u128::from(el.min_binary_size()),
        };
        let bytes = per * u128::from(el.count);
        if bytes > u128::from(u64::MAX) || (el.count > 0 && el.props.is_empty()) {
            return Err(IoError::TooLarge {
                path: path.to_path_buf(),
                line: Some(el.line),
                message: format!(
                    "element {} declares an impossible {} records",
                    el.name, el.count
                ),
            });
        }
        need += bytes;
    }
    // An ascii body is checked line by line, with line numbers; its reader bounds allocations
    // by the file size.
    if header.format != PlyFormat::Ascii && need > u128::from(body_len) {
        let counts: Vec<String> = header
            .elements
            .iter()
            .map(|e| format!("{} {}", e.count, e.name))
            .collect();
        return Err(IoError::truncated(
            path,
            None,
            format!(
                "the header declares {} (at least {need} bytes) but only {body_len} bytes follow it: \
                 truncated file or wrong element count (refused before reading)",
                counts.join(", ")
            ),
        ));
    }
    Ok(())
}

/// Records per chunk when decoding binary vertices.
const CHUNK_RECORDS: usize = 1 << 16;

/// Where a binary body is read from: a buffered file, or the bytes in memory.
trait BinarySource: Read {
    /// Fill `buf` from absolute offset `*offset` (the source's current position) and advance
    /// past it.
    fn read_block(&mut self, path: &Path, buf: &mut [u8], offset: &mut u64) -> Result<()>;
}

impl BinarySource for BufReader<File> {
    fn read_block(&mut self, path: &Path, buf: &mut [u8], offset: &mut u64) -> Result<()> {
        read_into_parallel(path, self, buf, offset)
    }
}

impl BinarySource for &[u8] {
    fn read_block(&mut self, path: &Path, buf: &mut [u8], offset: &mut u64) -> Result<()> {
        read_exact_at(path, self, buf, offset, "the vertex data")
    }
}

fn read_binary_body<R: BinarySource>(
    path: &Path,
    mut r: R,
    header: &Header,
    vertex_idx: usize,
    t: Targets,
    big: bool,
) -> Result<PointCloud> {
    let mut offset = header.len as u64;
    let mut cloud = None;
    for (i, el) in header.elements.iter().enumerate() {
        if i == vertex_idx {
            cloud = Some(read_binary_vertices(path, &mut r, &mut offset, el, t, big)?);
        } else {
            skip_binary_element(path, &mut r, &mut offset, el, big)?;
        }
    }
    // Data after the last element is ignored, as the ETH3D evaluator does (ETH3D's own
    // reference `half.ply` holds one vertex more than its header declares).
    let extra = std::io::copy(&mut r, &mut std::io::sink()).map_err(|e| IoError::io(path, e))?;
    if extra != 0 {
        tracing::warn!(
            path = %path.display(),
            bytes = extra,
            "ignoring data after the last PLY element (the header's element counts are too small?)"
        );
    }
    Ok(cloud.unwrap_or_default())
}

/// A failed read: the file ending early is a truncation inside `what`, anything else an I/O error.
fn read_error(path: &Path, e: std::io::Error, what: &str, offset: u64) -> IoError {
    if e.kind() == std::io::ErrorKind::UnexpectedEof {
        IoError::truncated(
            path,
            None,
            format!("the file ends inside {what} (after byte {offset})"),
        )
    } else {
        IoError::io(path, e)
    }
}
fn read_exact_at(
    path: &Path,
    r: &mut impl Read,
    buf: &mut [u8],
    offset: &mut u64,
    what: &str,
) -> Result<()> {
    r.read_exact(buf)
        .map_err(|e| read_error(path, e, what, *offset))?;
    *offset += buf.len() as u64;
    Ok(())
}

fn read_binary_vertices<R: BinarySource>(
    path: &Path,
    r: &mut R,
    offset: &mut u64,
    el: &Element,
    t: Targets,
    big: bool,
) -> Result<PointCloud> {
    // the size check has bounded count by the file size
    let n = usize::try_from(el.count).map_err(|_| {
        IoError::invalid(path, Some(el.line), "vertex count does not fit in memory")
    })?;
    let Some(rec) = el.fixed_size() else {
        return read_binary_vertices_with_lists(path, r, offset, el, t, big, n);
    };
    let offsets: Vec<usize> = el
        .props
        .iter()
        .scan(0usize, |o, p| {
            let here = *o;
            if let PropKind::Scalar(s) = p.kind {
                *o += s.size();
            }
            Some(here)
        })
        .collect();
    let types: Vec<Scalar> = el
        .props
        .iter()
        .map(|p| match p.kind {
            PropKind::Scalar(s) | PropKind::List { count: s, .. } => s,
        })
        .collect();
    let only_positions = t.rgb.is_none() && t.normal.is_none() && t.conf.is_none();
    let plain_xyz = rec == 12
        && t.xyz
            .iter()
            .enumerate()
            .all(|(k, &i)| offsets[i] == 4 * k && types[i] == Scalar::F32)
        && !big
        && cfg!(target_endian = "little");
    if only_positions && plain_xyz {
        // fast path: the body is exactly the in-memory layout of Vec<[f32; 3]>
        let mut positions = vec![[0f32; 3]; n];
        r.read_block(path, bytemuck::cast_slice_mut(&mut positions), offset)?;
        return Ok(PointCloud::from_positions(positions));
    }
    let at = |i: usize| (offsets[i], types[i]);
    let xyz = t.xyz.map(at);
    let rgb = t.rgb.map(|c| c.map(at));
    let normal = t.normal.map(|c| c.map(at));
    let conf = t.conf.map(at);
    let mut cloud = PointCloud {
        positions: Vec::with_capacity(n),
        colors: rgb.map(|_| Vec::with_capacity(n)),
        normals: normal.map(|_| Vec::with_capacity(n)),
        confidence: conf.map(|_| Vec::with_capacity(n)),
    };
    let f3 = |b: &[u8], f: [(usize, Scalar); 3]| f.map(|(o, ty)| ty.decode_f32(&b[o..], big));
    let mut buf = vec![0u8; rec * CHUNK_RECORDS.min(n.max(1))];
    let mut left = n;
    while left > 0 {
        let k = left.min(CHUNK_RECORDS);
        let chunk = &mut buf[..k * rec];
        read_exact_at(path, r, chunk, offset, "the vertex data")?;
        // one pass per attribute over a cache-sized chunk
        cloud
            .positions
            .extend(chunk.chunks_exact(rec).map(|b| f3(b, xyz)));
        if let (Some(f), Some(v)) = (rgb, cloud.colors.as_mut()) {
            v.extend(chunk.chunks_exact(rec).map(|b| {
                f.map(|(o, ty)| {
                    if ty == Scalar::U8 {
                        b[o]
                    } else {
                        color_channel(ty.decode(&b[o..], big), ty)
                    }
                })
            }));
        }
        if let (Some(f), Some(v)) = (normal, cloud.normals.as_mut()) {
            v.extend(chunk.chunks_exact(rec).map(|b| f3(b, f)));
        }
        if let (Some((o, ty)), Some(v)) = (conf, cloud.confidence.as_mut()) {
            v.extend(chunk.chunks_exact(rec).map(|b| ty.decode_f32(&b[o..], big)));
        }
        left -= k;
    }
    Ok(cloud)
}

/// Fill `buf` from absolute offset `*offset` of the reader's file, in parallel blocks (positioned
/// reads), then leave the reader just after it.
fn read_into_parallel(
    path: &Path,
    r: &mut BufReader<File>,
    buf: &mut [u8],
    offset: &mut u64,
) -> Result<()> {
    #[cfg(unix)]
    {
        use rayon::prelude::*;
        use std::os::unix::fs::FileExt;
        const BLOCK: usize = 8 << 20;
        let base = *offset;
        let file = r.get_ref();
        buf.par_chunks_mut(BLOCK)
            .enumerate()
            .try_for_each(|(i, c)| file.read_exact_at(c, base + (i * BLOCK) as u64))
            .map_err(|e| read_error(path, e, "the vertex data", base))?;
        *offset += buf.len() as u64;
        r.seek(SeekFrom::Start(*offset))
            .map_err(|e| IoError::io(path, e))?;
        Ok(())
    }
    #[cfg(not(unix))]
    {
        read_exact_at(path, r, buf, offset, "the vertex data")
    }
}

/// Read the count (of type `count_ty`) of list property `prop` of `el`'s `record`, refusing negative ones.
fn read_list_count(
    path: &Path,
    r: &mut impl Read,
    offset: &mut u64,
    count_ty: Scalar,
    (el, prop, record): (&Element, &Property, u64),
    big: bool,
) -> Result<u64> {
    let mut b = [0u8; 8];
    let sz = count_ty.size();
    read_exact_at(
        path,
        r,
        &mut b[..sz],
        offset,
        &format!("element {} record {record}", el.name),
    )?;
    let c = count_ty.decode(&b[..sz], big);
    if c < 0.0 {
        return Err(IoError::parse(
            path,
            None,
            format!(
                "list property {:?} of element {} record {record} has negative count {c} (at byte {})",
                prop.name,
                el.name,
                *offset - sz as u64
            ),
        ));
    }
    Ok(c as u64)
}

/// Walk record `record` of binary element `el` (big-endian if `big`) property by property:
/// `scalar(r, offset, i, s)` reads or skips scalar property `i`; a list property's items are
/// skipped after its count. `what` names the record in errors.
fn walk_record<R: Read>(
    path: &Path,
    r: &mut R,
    offset: &mut u64,
    (el, record, big): (&Element, u64, bool),
    what: &str,
    mut scalar: impl FnMut(&mut R, &mut u64, usize, Scalar) -> Result<()>,
) -> Result<()> {
    for (i, p) in el.props.iter().enumerate() {
        match p.kind {
            PropKind::Scalar(s) => scalar(r, offset, i, s)?,
            PropKind::List { count, item } => {
                let c = read_list_count(path, r, offset, count, (el, p, record), big)?;
                skip_bytes(path, r, c * item.size() as u64, offset, what)?;
            }
        }
    }
    Ok(())
}

fn skip_bytes(path: &Path, r: &mut impl Read, n: u64, offset: &mut u64, what: &str) -> Result<()> {
    let copied = std::io::copy(&mut r.by_ref().take(n), &mut std::io::sink())
        .map_err(|e| IoError::io(path, e))?;
    *offset += copied;
    if copied < n {
        return Err(IoError::truncated(
            path,
            None,
            format!("the file ends inside {what} (after byte {offset})"),
        ));
    }
    Ok(())
}

fn skip_binary_element(
    path: &Path,
    r: &mut impl Read,
    offset: &mut u64,
    el: &Element,
    big: bool,
) -> Result<()> {
    if let Some(rec) = el.fixed_size() {
        return skip_bytes(
            path,
            r,
            rec as u64 * el.count,
            offset,
            &format!("element {}", el.name),
        );
    }
    for record in 0..el.count {
        let what = format!("element {} record {record}", el.name);
        walk_record(path, r, offset, (el, record, big), &what, |r, at, _, s| {
            skip_bytes(path, r, s.size() as u64, at, &what)
        })?;
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn read_binary_vertices_with_lists(
    path: &Path,
    r: &mut impl Read,
    offset: &mut u64,
    el: &Element,
    t: Targets,
    big: bool,
    n: usize,
) -> Result<PointCloud> {
    let mut sink = Sink::new(el, t, n);
    let mut values = vec![0f64; el.props.len()];
    let mut b = [0u8; 8];
    for record in 0..el.count {
        let what = format!("vertex {record}");
        walk_record(path, r, offset, (el, record, big), &what, |r, at, i, s| {
            read_exact_at(path, r, &mut b[..s.size()], at, &what)?;
            values[i] = s.decode(&b, big);
            Ok(())
        })?;
        sink.push_values(|i| values[i]);
    }
    Ok(sink.cloud)
}

fn read_ascii_body(
    path: &Path,
    body: &[u8],
    header: &Header,
    vertex_idx: usize,
    t: Targets,
) -> Result<PointCloud> {
    let mut lines = body
        .split(|&b| b == b'\n')
        .enumerate()
        .map(|(i, l)| (header.lines + 1 + i, l))
        .filter(|(_, l)| l.iter().any(|b| !b.is_ascii_whitespace()));
    let mut last_line = header.lines;
    let mut cloud = None;
    for (ei, el) in header.elements.iter().enumerate() {
        let mut sink = (ei == vertex_idx).then(|| {
            let cap = usize::try_from(el.count).unwrap_or(0).min(body.len() / 2);
            Sink::new(el, t, cap)
        });
        let mut values = vec![0f64; el.props.len()];
        for record in 0..el.count {
            let Some((no, raw)) = lines.next() else {
                return Err(IoError::truncated(
                    path,
                    Some(last_line),
                    format!(
                        "the file ends after {record} of {} {} records",
                        el.count, el.name
                    ),
                ));
            };
            last_line = no;
            let err = |m: String| IoError::parse(path, Some(no), m);
            let line =
                std::str::from_utf8(raw).map_err(|_| err("line is not valid UTF-8".into()))?;
            let mut tok = line.split_ascii_whitespace();
            for (i, p) in el.props.iter().enumerate() {
                let mut next = |what: &str, ty: Scalar| -> Result<f64> {
                    let s = tok.next().ok_or_else(|| {
                        err(format!(
                            "{} record {record}: missing value for {what} (expected {} properties)",
                            el.name,
                            el.props.len()
                        ))
                    })?;
                    ty.parse_token(s).ok_or_else(|| {
                        err(format!(
                            "{} record {record}: {s:?} is not a valid {ty:?} for {what}",
                            el.name
                        ))
                    })
                };
                match p.kind {
                    PropKind::Scalar(s) => values[i] = next(&p.name, s)?,
                    PropKind::List { count, item } => {
                        let c = next(&format!("the count of list {}", p.name), count)?;
                        if c < 0.0 {
                            return Err(err(format!(
                                "list property {:?} has negative count {c}",
                                p.name
                            )));
                        }
                        for _ in 0..(c as u64) {
                            next(&format!("an item of list {}", p.name), item)?;
                        }
                    }
                }
            }
            if let Some(extra) = tok.next() {
                return Err(err(format!(
                    "{} record {record}: unexpected extra value {extra:?} (the header declares {} properties)",
                    el.name,
                    el.props.len()
                )));
            }
            if let Some(s) = sink.as_mut() {
                s.push_values(|i| values[i]);
            }
        }
        if let Some(s) = sink {
            cloud = Some(s.cloud);
        }
    }
    if let Some((no, _)) = lines.next() {
        tracing::warn!(
            path = %path.display(),
            line = no,
            "ignoring data after the last PLY element (the header's element counts are too small?)"
        );
    }
    Ok(cloud.unwrap_or_default())
}

/// The PLY header for `cloud` in `format`.
fn header_text(cloud: &PointCloud, format: &str) -> String {
    PlyLayout::of(cloud).header(format, &cloud.positions.len().to_string())
}

/// Encode `cloud` as binary little-endian PLY into `w` (the layout of [`write_ply`], the same
/// bytes as [`crate::ply_stream::PlyStreamWriter`] writes). The cloud must be valid
/// ([`PointCloud::validate`]); an invalid one gives an `InvalidInput` error.
pub fn write_ply_to<W: Write>(w: &mut W, cloud: &PointCloud) -> std::io::Result<()> {
    cloud
        .validate()
        .map_err(|m| std::io::Error::new(std::io::ErrorKind::InvalidInput, m))?;
    w.write_all(header_text(cloud, "binary_little_endian").as_bytes())?;
    let layout = PlyLayout::of(cloud);
    let mut buf = Vec::with_capacity(layout.record_size() * CHUNK_RECORDS);
    write_records(w, &PointBatch::of(cloud), layout, &mut buf)
}

/// Encode `cloud` as ascii PLY into `w`; floats are written in their shortest exact form, so they
/// read back bit for bit.
pub fn write_ply_ascii_to<W: Write>(w: &mut W, cloud: &PointCloud) -> std::io::Result<()> {
    use std::fmt::Write as _;
    cloud
        .validate()
        .map_err(|m| std::io::Error::new(std::io::ErrorKind::InvalidInput, m))?;
    w.write_all(header_text(cloud, "ascii").as_bytes())?;
    let mut line = String::new();
    for (i, p) in cloud.positions.iter().enumerate() {
        line.clear();
        let _ = write!(line, "{} {} {}", p[0], p[1], p[2]);
        if let Some(c) = &cloud.colors {
            let _ = write!(line, " {} {} {}", c[i][0], c[i][1], c[i][2]);
        }
        if let Some(c) = &cloud.confidence {
            let _ = write!(line, " {}", c[i]);
        }
        if let Some(n) = &cloud.normals {
            let _ = write!(line, " {} {} {}", n[i][0], n[i][1], n[i][2]);
        }
        line.push('\n');
        w.write_all(line.as_bytes())?;
    }
    Ok(())
}

fn check_writable(path: &Path, cloud: &PointCloud) -> Result<()> {
    cloud
        .validate()
        .map_err(|m| IoError::invalid(path, None, m))
}

/// Write `cloud` as binary little-endian PLY (`float x y z`, then `uchar red green blue`, `float
/// confidence`, `float nx ny nz` when present), atomically. Readable by the ETH3D evaluator,
/// Open3D and MeshLab.
pub fn write_ply(path: &Path, cloud: &PointCloud) -> Result<()> {
    check_writable(path, cloud)?;
    write_atomic(path, |w| write_ply_to(w, cloud))
}

/// Write `cloud` as ascii PLY (same properties as [`write_ply`]), atomically.
pub fn write_ply_ascii(path: &Path, cloud: &PointCloud) -> Result<()> {
    check_writable(path, cloud)?;
    write_atomic(path, |w| write_ply_ascii_to(w, cloud))
}
