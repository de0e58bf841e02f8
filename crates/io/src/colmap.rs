//! COLMAP sparse models: text (read and write) and binary (read; a writer is provided for tests
//! and tools). Only SIMPLE_PINHOLE and PINHOLE cameras are accepted.
//!
//! The `parse_*` functions parse one file held in memory (`cameras`, `images`, `points3D`, text or
//! binary); the `read_model*` functions read the files and call them, so both give the same
//! errors, naming the path they are given. The fuzz targets use them.

use crate::atomic::write_atomic;
use crate::{IoError, Result};
use retrofit_core::nalgebra::{Quaternion, UnitQuaternion};
use retrofit_core::{
    Camera, CameraModel, Image, Point2D, Point3D, Rigid3, SparseModel, Vec2, Vec3,
};
use std::collections::BTreeMap;
use std::collections::btree_map::Entry;
use std::io::Write;
use std::path::Path;

/// Read a model from `dir`: text if `cameras.txt` exists, else binary (`cameras.bin`...).
pub fn read_model(dir: &Path) -> Result<SparseModel> {
    if dir.join("cameras.txt").is_file() {
        read_model_text(dir)
    } else if dir.join("cameras.bin").is_file() {
        read_model_binary(dir)
    } else {
        Err(IoError::MissingFile {
            path: dir.to_path_buf(),
            line: None,
            what: "COLMAP model (cameras.txt or cameras.bin)",
            missing: dir.join("cameras.txt"),
        })
    }
}

/// Read `cameras.txt`, `images.txt` and `points3D.txt` from `dir`.
pub fn read_model_text(dir: &Path) -> Result<SparseModel> {
    Ok(read_model_text_with_lines(dir)?.0)
}

/// The text model and, for each image id, the 1-based line of its header in `images.txt`.
pub(crate) fn read_model_text_with_lines(
    dir: &Path,
) -> Result<(SparseModel, BTreeMap<u32, usize>)> {
    let cameras_path = dir.join("cameras.txt");
    let cameras = parse_cameras_text(&read_file(&cameras_path)?, &cameras_path)?;
    let images_path = dir.join("images.txt");
    let (images, lines) = parse_images_text_with_lines(&read_file(&images_path)?, &images_path)?;
    for img in images.values() {
        if !cameras.contains_key(&img.camera_id) {
            return Err(IoError::invalid(
                &images_path,
                lines.get(&img.id).copied(),
                format!(
                    "image {} refers to camera {}, which cameras.txt does not define",
                    img.id, img.camera_id
                ),
            ));
        }
    }
    let points_path = dir.join("points3D.txt");
    let points3d = parse_points3d_text(&read_file(&points_path)?, &points_path)?;
    Ok((
        SparseModel {
            cameras,
            images,
            points3d,
        },
        lines,
    ))
}

/// The file's lines as (1-based number, text without the line ending). Non-UTF-8 lines are an
/// error naming the line.
fn text_lines(bytes: &[u8], path: &Path) -> Result<Vec<(usize, String)>> {
    crate::text::check_line_lengths(bytes, path, 1, crate::text::MAX_LINE)?;
    let mut out = Vec::new();
    let mut body: &[u8] = bytes;
    if body.last() == Some(&b'\n') {
        body = &body[..body.len() - 1];
    }
    if body.is_empty() {
        return Ok(out);
    }
    for (i, raw) in body.split(|&b| b == b'\n').enumerate() {
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let s = std::str::from_utf8(raw)
            .map_err(|_| IoError::parse(path, Some(i + 1), "line is not valid UTF-8"))?;
        out.push((i + 1, s.to_string()));
    }
    Ok(out)
}

fn is_skippable(line: &str) -> bool {
    let t = line.trim();
    t.is_empty() || t.starts_with('#')
}

fn num<T: std::str::FromStr>(path: &Path, line: usize, tok: Option<&str>, what: &str) -> Result<T> {
    let tok = tok.ok_or_else(|| IoError::parse(path, Some(line), format!("missing {what}")))?;
    tok.parse().map_err(|_| {
        IoError::parse(
            path,
            Some(line),
            format!("{what}: {tok:?} is not a valid number"),
        )
    })
}

/// Parse the contents of a `cameras.txt`; `path` names the file in errors.
pub fn parse_cameras_text(bytes: &[u8], path: &Path) -> Result<BTreeMap<u32, Camera>> {
    let mut cameras = BTreeMap::new();
    for (no, line) in text_lines(bytes, path)? {
        if is_skippable(&line) {
            continue;
        }
        let mut tok = line.split_ascii_whitespace();
        let id: u32 = num(path, no, tok.next(), "CAMERA_ID")?;
        let model_name = tok
            .next()
            .ok_or_else(|| IoError::parse(path, Some(no), "missing MODEL"))?;
        let model =
            CameraModel::from_name(model_name).map_err(|e| IoError::core(path, Some(no), e))?;
        let width: u32 = num(path, no, tok.next(), "WIDTH")?;
        let height: u32 = num(path, no, tok.next(), "HEIGHT")?;
        let params = tok
            .map(|t| num::<f64>(path, no, Some(t), "PARAMS"))
            .collect::<Result<Vec<f64>>>()?;
        let cam = Camera::from_params(id, model, width, height, &params)
            .map_err(|e| IoError::core(path, Some(no), e))?;
        if cameras.insert(id, cam).is_some() {
            return Err(IoError::invalid(
                path,
                Some(no),
                format!("duplicate CAMERA_ID {id}"),
            ));
        }
    }
    Ok(cameras)
}

/// A rigid pose from COLMAP's quaternion and translation: validated by [`Rigid3::from_colmap`];
/// a quaternion that is already unit to rounding is kept bit for bit, so text round trips are
/// exact. A quaternion whose norm overflows (components near `f64::MAX`) is refused: normalising
/// it would give zero, not a rotation.
fn pose(q: [f64; 4], t: [f64; 3]) -> std::result::Result<Rigid3, retrofit_core::CoreError> {
    let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
    if q.iter().all(|v| v.is_finite()) && !quat.norm().is_finite() {
        return Err(retrofit_core::CoreError::NonFinite("the quaternion's norm"));
    }
    let r = Rigid3::from_colmap(q, t)?;
    if (quat.norm() - 1.0).abs() <= 8.0 * f64::EPSILON {
        return Ok(Rigid3::new(
            UnitQuaternion::new_unchecked(quat),
            r.translation,
        ));
    }
    Ok(r)
}

type ImagesWithLines = (BTreeMap<u32, Image>, BTreeMap<u32, usize>);

/// Parse the contents of an `images.txt` (without checking the camera ids, which
/// [`read_model_text`] checks against `cameras.txt`); `path` names the file in errors.
pub fn parse_images_text(bytes: &[u8], path: &Path) -> Result<BTreeMap<u32, Image>> {
    Ok(parse_images_text_with_lines(bytes, path)?.0)
}

fn parse_images_text_with_lines(bytes: &[u8], path: &Path) -> Result<ImagesWithLines> {
    let mut images = BTreeMap::new();
    let mut lines_of = BTreeMap::new();
    let mut lines = text_lines(bytes, path)?.into_iter();
    while let Some((no, line)) = lines.next() {
        if is_skippable(&line) {
            continue;
        }
        let mut img = parse_image_line(path, no, &line)?;
        // the POINTS2D line follows directly; it may be empty
        let Some((pno, pline)) = lines.next() else {
            return Err(IoError::parse(
                path,
                Some(no),
                format!(
                    "image {} has no POINTS2D line (images.txt has two lines per image; an odd number of data lines)",
                    img.id
                ),
            ));
        };
        img.points2d = parse_points2d(path, pno, &pline)?;
        match images.entry(img.id) {
            Entry::Occupied(_) => {
                return Err(IoError::invalid(
                    path,
                    Some(no),
                    format!("duplicate IMAGE_ID {}", img.id),
                ));
            }
            Entry::Vacant(v) => {
                lines_of.insert(img.id, no);
                v.insert(img);
            }
        }
    }
    Ok((images, lines_of))
}

fn parse_image_line(path: &Path, no: usize, line: &str) -> Result<Image> {
    let mut rest = line.trim_start();
    let mut fields = [""; 9];
    for f in &mut fields {
        let end = rest
            .find(|c: char| c.is_ascii_whitespace())
            .unwrap_or(rest.len());
        *f = &rest[..end];
        rest = rest[end..].trim_start();
    }
    let name = rest.trim_end();
    let names = [
        "IMAGE_ID",
        "QW",
        "QX",
        "QY",
        "QZ",
        "TX",
        "TY",
        "TZ",
        "CAMERA_ID",
    ];
    let f = |i: usize| (!fields[i].is_empty()).then_some(fields[i]);
    let id: u32 = num(path, no, f(0), names[0])?;
    let mut v = [0f64; 7];
    for (k, x) in v.iter_mut().enumerate() {
        *x = num(path, no, f(k + 1), names[k + 1])?;
    }
    let camera_id: u32 = num(path, no, f(8), names[8])?;
    if name.is_empty() {
        return Err(IoError::parse(
            path,
            Some(no),
            format!("image {id} has no NAME"),
        ));
    }
    let cam_from_world = pose([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]])
        .map_err(|e| IoError::core(path, Some(no), e))?;
    Ok(Image {
        id,
        camera_id,
        name: name.to_string(),
        cam_from_world,
        points2d: Vec::new(),
    })
}

fn parse_points2d(path: &Path, no: usize, line: &str) -> Result<Vec<Point2D>> {
    let toks: Vec<&str> = line.split_ascii_whitespace().collect();
    if !toks.len().is_multiple_of(3) {
        return Err(IoError::parse(
            path,
            Some(no),
            format!(
                "POINTS2D has {} values, not a multiple of 3 (X Y POINT3D_ID)",
                toks.len()
            ),
        ));
    }
    toks.chunks_exact(3)
        .map(|c| {
            let x: f64 = num(path, no, Some(c[0]), "POINTS2D X")?;
            let y: f64 = num(path, no, Some(c[1]), "POINTS2D Y")?;
            let id: i64 = num(path, no, Some(c[2]), "POINT3D_ID")?;
            if !x.is_finite() || !y.is_finite() {
                return Err(IoError::invalid(
                    path,
                    Some(no),
                    "non-finite POINTS2D coordinate",
                ));
            }
            let point3d_id = match id {
                -1 => None,
                i if i >= 0 => Some(i as u64),
                i => {
                    return Err(IoError::invalid(
                        path,
                        Some(no),
                        format!("POINT3D_ID {i} is negative"),
                    ));
                }
            };
            Ok(Point2D {
                xy: Vec2::new(x, y),
                point3d_id,
            })
        })
        .collect()
}

/// Parse the contents of a `points3D.txt`; `path` names the file in errors.
pub fn parse_points3d_text(bytes: &[u8], path: &Path) -> Result<BTreeMap<u64, Point3D>> {
    let mut points = BTreeMap::new();
    for (no, line) in text_lines(bytes, path)? {
        if is_skippable(&line) {
            continue;
        }
        let mut tok = line.split_ascii_whitespace();
        let id: u64 = num(path, no, tok.next(), "POINT3D_ID")?;
        let x: f64 = num(path, no, tok.next(), "X")?;
        let y: f64 = num(path, no, tok.next(), "Y")?;
        let z: f64 = num(path, no, tok.next(), "Z")?;
        let r: u8 = num(path, no, tok.next(), "R")?;
        let g: u8 = num(path, no, tok.next(), "G")?;
        let b: u8 = num(path, no, tok.next(), "B")?;
        let error: f64 = num(path, no, tok.next(), "ERROR")?;
        if ![x, y, z].iter().all(|v| v.is_finite()) {
            return Err(IoError::invalid(
                path,
                Some(no),
                format!("point {id} has a non-finite position"),
            ));
        }
        let rest: Vec<&str> = tok.collect();
        if !rest.len().is_multiple_of(2) {
            return Err(IoError::parse(
                path,
                Some(no),
                format!(
                    "TRACK has {} values, not pairs of IMAGE_ID POINT2D_IDX",
                    rest.len()
                ),
            ));
        }
        let track = rest
            .chunks_exact(2)
            .map(|c| {
                Ok((
                    num(path, no, Some(c[0]), "TRACK IMAGE_ID")?,
                    num(path, no, Some(c[1]), "TRACK POINT2D_IDX")?,
                ))
            })
            .collect::<Result<Vec<(u32, u32)>>>()?;
        let p = Point3D {
            id,
            p_in_world: Vec3::new(x, y, z),
            rgb: [r, g, b],
            error,
            track,
        };
        if points.insert(id, p).is_some() {
            return Err(IoError::invalid(
                path,
                Some(no),
                format!("duplicate POINT3D_ID {id}"),
            ));
        }
    }
    Ok(points)
}

/// Write `cameras.txt`, `images.txt` and `points3D.txt` into `dir` (which must exist), each
/// atomically, with COLMAP's header comments and every f64 in its shortest exact form (so that
/// [`read_model_text`] gives back an equal model).
pub fn write_model_text(model: &SparseModel, dir: &Path) -> Result<()> {
    let images_path = dir.join("images.txt");
    if let Some(img) = model
        .images
        .values()
        .find(|i| i.name.is_empty() || i.name.contains(['\n', '\r']) || i.name.trim() != i.name)
    {
        return Err(IoError::invalid(
            &images_path,
            None,
            format!(
                "image {} has a name COLMAP text cannot hold: {:?}",
                img.id, img.name
            ),
        ));
    }
    write_atomic(&dir.join("cameras.txt"), |w| {
        writeln!(w, "# Camera list with one line of data per camera:")?;
        writeln!(w, "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]")?;
        writeln!(w, "# Number of cameras: {}", model.cameras.len())?;
        for c in model.cameras.values() {
            write!(w, "{} {} {} {}", c.id, c.model.name(), c.width, c.height)?;
            for p in c.params() {
                write!(w, " {p}")?;
            }
            writeln!(w)?;
        }
        Ok(())
    })?;
    write_atomic(&images_path, |w| {
        let obs: usize = model.images.values().map(|i| i.points2d.len()).sum();
        let mean = if model.images.is_empty() {
            0.0
        } else {
            obs as f64 / model.images.len() as f64
        };
        writeln!(w, "# Image list with two lines of data per image:")?;
        writeln!(
            w,
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME"
        )?;
        writeln!(w, "#   POINTS2D[] as (X, Y, POINT3D_ID)")?;
        writeln!(
            w,
            "# Number of images: {}, mean observations per image: {mean}",
            model.images.len()
        )?;
        for img in model.images.values() {
            let q = img.cam_from_world.colmap_quaternion();
            let t = img.cam_from_world.translation;
            writeln!(
                w,
                "{} {} {} {} {} {} {} {} {} {}",
                img.id, q[0], q[1], q[2], q[3], t.x, t.y, t.z, img.camera_id, img.name
            )?;
            let mut first = true;
            for p in &img.points2d {
                if !first {
                    write!(w, " ")?;
                }
                first = false;
                match p.point3d_id {
                    Some(id) => write!(w, "{} {} {id}", p.xy.x, p.xy.y)?,
                    None => write!(w, "{} {} -1", p.xy.x, p.xy.y)?,
                }
            }
            writeln!(w)?;
        }
        Ok(())
    })?;
    write_atomic(&dir.join("points3D.txt"), |w| {
        let len: usize = model.points3d.values().map(|p| p.track.len()).sum();
        let mean = if model.points3d.is_empty() {
            0.0
        } else {
            len as f64 / model.points3d.len() as f64
        };
        writeln!(w, "# 3D point list with one line of data per point:")?;
        writeln!(
            w,
            "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"
        )?;
        writeln!(
            w,
            "# Number of points: {}, mean track length: {mean}",
            model.points3d.len()
        )?;
        for p in model.points3d.values() {
            let x = p.p_in_world;
            write!(
                w,
                "{} {} {} {} {} {} {} {}",
                p.id, x.x, x.y, x.z, p.rgb[0], p.rgb[1], p.rgb[2], p.error
            )?;
            for (i, k) in &p.track {
                write!(w, " {i} {k}")?;
            }
            writeln!(w)?;
        }
        Ok(())
    })
}

/// A little-endian cursor over a binary file, with errors naming the file and the byte offset.
struct Cursor<'a> {
    path: &'a Path,
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        if self.bytes.len() - self.pos < n {
            return Err(IoError::truncated(
                self.path,
                None,
                format!(
                    "the file ends inside {what} (at byte {} of {})",
                    self.pos,
                    self.bytes.len()
                ),
            ));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn arr<const N: usize>(&mut self, what: &str) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }
    fn u8(&mut self, what: &str) -> Result<u8> {
        Ok(self.arr::<1>(what)?[0])
    }
    fn u32(&mut self, what: &str) -> Result<u32> {
        Ok(u32::from_le_bytes(self.arr(what)?))
    }
    fn i32(&mut self, what: &str) -> Result<i32> {
        Ok(i32::from_le_bytes(self.arr(what)?))
    }
    fn u64(&mut self, what: &str) -> Result<u64> {
        Ok(u64::from_le_bytes(self.arr(what)?))
    }
    fn i64(&mut self, what: &str) -> Result<i64> {
        Ok(i64::from_le_bytes(self.arr(what)?))
    }
    fn f64(&mut self, what: &str) -> Result<f64> {
        Ok(f64::from_le_bytes(self.arr(what)?))
    }
    /// A count of records of at least `min_size` bytes each, checked against the bytes left.
    fn count(&mut self, min_size: usize, what: &str) -> Result<usize> {
        let at = self.pos;
        let n = self.u64(what)?;
        let left = (self.bytes.len() - self.pos) as u128;
        if u128::from(n) * min_size as u128 > left {
            return Err(IoError::truncated(
                self.path,
                None,
                format!(
                    "{what} = {n} at byte {at} needs at least {} bytes, but only {left} remain",
                    u128::from(n) * min_size as u128
                ),
            ));
        }
        usize::try_from(n).map_err(|_| IoError::TooLarge {
            path: self.path.to_path_buf(),
            line: None,
            message: format!("{what} = {n}"),
        })
    }
    fn finish(&self) -> Result<()> {
        if self.pos != self.bytes.len() {
            return Err(IoError::parse(
                self.path,
                None,
                format!(
                    "{} unexpected bytes after the last record",
                    self.bytes.len() - self.pos
                ),
            ));
        }
        Ok(())
    }
}

/// A whole model file: text files through the bounded line reader
/// ([`crate::text::read_text_file`]), binary ones whole; a directory, FIFO or symlink loop is
/// named as such.
fn read_file(path: &Path) -> Result<Vec<u8>> {
    if path.extension().is_some_and(|e| e == "txt") {
        return crate::text::read_text_file(path);
    }
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(&mut crate::paths::open_input(path)?, &mut bytes)
        .map_err(|e| IoError::io(path, e))?;
    Ok(bytes)
}

/// Read `cameras.bin`, `images.bin` and `points3D.bin` from `dir` (COLMAP's little-endian layout).
pub fn read_model_binary(dir: &Path) -> Result<SparseModel> {
    let path = dir.join("cameras.bin");
    let cameras = parse_cameras_binary(&read_file(&path)?, &path)?;
    let path = dir.join("images.bin");
    let images = parse_images_binary(&read_file(&path)?, &path, &cameras)?;
    let path = dir.join("points3D.bin");
    let points3d = parse_points3d_binary(&read_file(&path)?, &path)?;
    Ok(SparseModel {
        cameras,
        images,
        points3d,
    })
}

/// Parse the contents of a `cameras.bin`; `path` names the file in errors.
pub fn parse_cameras_binary(bytes: &[u8], path: &Path) -> Result<BTreeMap<u32, Camera>> {
    let mut cameras = BTreeMap::new();
    let mut c = Cursor {
        path,
        bytes,
        pos: 0,
    };
    let n = c.count(24, "number of cameras")?;
    for _ in 0..n {
        let id = c.u32("camera_id")?;
        let model_id = c.i32("model_id")?;
        let cm = CameraModel::from_colmap_id(model_id).map_err(|e| IoError::core(path, None, e))?;
        let width = c.u64("width")?;
        let height = c.u64("height")?;
        let mut params = Vec::with_capacity(cm.num_params());
        for _ in 0..cm.num_params() {
            params.push(c.f64("params")?);
        }
        let (Ok(w), Ok(h)) = (u32::try_from(width), u32::try_from(height)) else {
            return Err(IoError::invalid(
                path,
                None,
                format!("camera {id}: size {width}x{height} is too large"),
            ));
        };
        let cam =
            Camera::from_params(id, cm, w, h, &params).map_err(|e| IoError::core(path, None, e))?;
        if cameras.insert(id, cam).is_some() {
            return Err(IoError::invalid(
                path,
                None,
                format!("duplicate camera_id {id}"),
            ));
        }
    }
    c.finish()?;
    Ok(cameras)
}

/// Parse the contents of an `images.bin`; every image's camera must be in `cameras` (from
/// `cameras.bin`). `path` names the file in errors.
pub fn parse_images_binary(
    bytes: &[u8],
    path: &Path,
    cameras: &BTreeMap<u32, Camera>,
) -> Result<BTreeMap<u32, Image>> {
    let mut images = BTreeMap::new();
    let mut c = Cursor {
        path,
        bytes,
        pos: 0,
    };
    let n = c.count(4 + 56 + 4 + 1 + 8, "number of images")?;
    for _ in 0..n {
        let id = c.u32("image_id")?;
        let mut v = [0f64; 7];
        for x in &mut v {
            *x = c.f64("the pose")?;
        }
        let camera_id = c.u32("camera_id")?;
        let rest = &c.bytes[c.pos..];
        let len = rest.iter().position(|&b| b == 0).ok_or_else(|| {
            IoError::truncated(
                path,
                None,
                format!("image {id}: the name is not NUL-terminated"),
            )
        })?;
        let name = std::str::from_utf8(&rest[..len])
            .map_err(|_| {
                IoError::parse(
                    path,
                    None,
                    format!("image {id}: the name is not valid UTF-8"),
                )
            })?
            .to_string();
        c.pos += len + 1;
        let np = c.count(24, "num_points2D")?;
        let mut points2d = Vec::with_capacity(np);
        for _ in 0..np {
            let at = c.pos;
            let x = c.f64("points2D")?;
            let y = c.f64("points2D")?;
            let pid = c.i64("points2D")?;
            if !x.is_finite() || !y.is_finite() {
                return Err(IoError::invalid(
                    path,
                    None,
                    format!("image {id}: non-finite points2D coordinate (at byte {at})"),
                ));
            }
            points2d.push(Point2D {
                xy: Vec2::new(x, y),
                point3d_id: (pid >= 0).then_some(pid as u64),
            });
        }
        let cam_from_world = pose([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]])
            .map_err(|e| IoError::invalid(path, None, format!("image {id}: {e}")))?;
        if !cameras.contains_key(&camera_id) {
            return Err(IoError::invalid(
                path,
                None,
                format!(
                    "image {id} refers to camera {camera_id}, which cameras.bin does not define"
                ),
            ));
        }
        let img = Image {
            id,
            camera_id,
            name,
            cam_from_world,
            points2d,
        };
        if images.insert(id, img).is_some() {
            return Err(IoError::invalid(
                path,
                None,
                format!("duplicate image_id {id}"),
            ));
        }
    }
    c.finish()?;
    Ok(images)
}

/// Parse the contents of a `points3D.bin`; `path` names the file in errors.
pub fn parse_points3d_binary(bytes: &[u8], path: &Path) -> Result<BTreeMap<u64, Point3D>> {
    let mut points = BTreeMap::new();
    let mut c = Cursor {
        path,
        bytes,
        pos: 0,
    };
    let n = c.count(8 + 24 + 3 + 8 + 8, "number of points")?;
    for _ in 0..n {
        let id = c.u64("point3D_id")?;
        let at = c.pos;
        let x = c.f64("xyz")?;
        let y = c.f64("xyz")?;
        let z = c.f64("xyz")?;
        if ![x, y, z].iter().all(|v| v.is_finite()) {
            return Err(IoError::invalid(
                path,
                None,
                format!("point {id} has a non-finite position (at byte {at})"),
            ));
        }
        let rgb = [c.u8("rgb")?, c.u8("rgb")?, c.u8("rgb")?];
        let error = c.f64("error")?;
        let nt = c.count(8, "track_length")?;
        let mut track = Vec::with_capacity(nt);
        for _ in 0..nt {
            track.push((c.u32("track")?, c.u32("track")?));
        }
        let p = Point3D {
            id,
            p_in_world: Vec3::new(x, y, z),
            rgb,
            error,
            track,
        };
        if points.insert(id, p).is_some() {
            return Err(IoError::invalid(
                path,
                None,
                format!("duplicate point3D_id {id}"),
            ));
        }
    }
    c.finish()?;
    Ok(points)
}

/// Write `cameras.bin`, `images.bin` and `points3D.bin` into `dir` in COLMAP's layout, each
/// atomically.
pub fn write_model_binary(model: &SparseModel, dir: &Path) -> Result<()> {
    write_atomic(&dir.join("cameras.bin"), |w| {
        w.write_all(&(model.cameras.len() as u64).to_le_bytes())?;
        for cam in model.cameras.values() {
            w.write_all(&cam.id.to_le_bytes())?;
            w.write_all(&cam.model.colmap_id().to_le_bytes())?;
            w.write_all(&u64::from(cam.width).to_le_bytes())?;
            w.write_all(&u64::from(cam.height).to_le_bytes())?;
            for p in cam.params() {
                w.write_all(&p.to_le_bytes())?;
            }
        }
        Ok(())
    })?;
    write_atomic(&dir.join("images.bin"), |w| {
        w.write_all(&(model.images.len() as u64).to_le_bytes())?;
        for img in model.images.values() {
            w.write_all(&img.id.to_le_bytes())?;
            for v in img.cam_from_world.colmap_quaternion() {
                w.write_all(&v.to_le_bytes())?;
            }
            for v in img.cam_from_world.translation.iter() {
                w.write_all(&v.to_le_bytes())?;
            }
            w.write_all(&img.camera_id.to_le_bytes())?;
            w.write_all(img.name.as_bytes())?;
            w.write_all(&[0])?;
            w.write_all(&(img.points2d.len() as u64).to_le_bytes())?;
            for p in &img.points2d {
                w.write_all(&p.xy.x.to_le_bytes())?;
                w.write_all(&p.xy.y.to_le_bytes())?;
                let id = p.point3d_id.map_or(-1i64, |i| i as i64);
                w.write_all(&id.to_le_bytes())?;
            }
        }
        Ok(())
    })?;
    write_atomic(&dir.join("points3D.bin"), |w| {
        w.write_all(&(model.points3d.len() as u64).to_le_bytes())?;
        for p in model.points3d.values() {
            w.write_all(&p.id.to_le_bytes())?;
            for v in p.p_in_world.iter() {
                w.write_all(&v.to_le_bytes())?;
            }
            w.write_all(&p.rgb)?;
            w.write_all(&p.error.to_le_bytes())?;
            w.write_all(&(p.track.len() as u64).to_le_bytes())?;
            for (i, k) in &p.track {
                w.write_all(&i.to_le_bytes())?;
                w.write_all(&k.to_le_bytes())?;
            }
        }
        Ok(())
    })
}
