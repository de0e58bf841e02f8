//! Depth and scalar maps: ETH3D raw float32, PFM, and colour-mapped PNG previews.

use crate::atomic::write_atomic;
use crate::{IoError, Result};
use image::ImageEncoder;
use image::codecs::png::PngEncoder;
use retrofit_core::Map2;
use retrofit_core::scene::percentile_range;
use std::io::Write;
use std::path::Path;

/// Read an ETH3D ground-truth depth map: raw little-endian f32, row-major, `width × height` (the
/// size from the calibration), `+inf` where there is no depth. A file of any other size is a
/// [`IoError::SizeMismatch`] naming the expected size.
pub fn read_depth_raw(path: &Path, width: usize, height: usize) -> Result<Map2<f32>> {
    let expected = (width as u128) * (height as u128) * 4;
    let len = std::fs::metadata(path)
        .map_err(|e| IoError::io(path, e))?
        .len();
    if u128::from(len) != expected {
        return Err(IoError::SizeMismatch {
            path: path.to_path_buf(),
            message: format!(
                "raw depth map has {len} bytes, expected {width}×{height}×4 = {expected} bytes (size from the calibration)"
            ),
        });
    }
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    if bytes.len() as u128 != expected {
        return Err(IoError::SizeMismatch {
            path: path.to_path_buf(),
            message: format!(
                "raw depth map changed size while reading ({} bytes, expected {expected})",
                bytes.len()
            ),
        });
    }
    parse_depth_raw(&bytes, width, height, path)
}

/// [`read_depth_raw`] on the contents of a raw depth map held in memory: `bytes` must hold exactly
/// `width × height` little-endian f32, else a [`IoError::SizeMismatch`] naming `path`. For fuzzing.
pub fn parse_depth_raw(
    bytes: &[u8],
    width: usize,
    height: usize,
    path: &Path,
) -> Result<Map2<f32>> {
    let expected = (width as u128) * (height as u128) * 4;
    if bytes.len() as u128 != expected {
        return Err(IoError::SizeMismatch {
            path: path.to_path_buf(),
            message: format!(
                "raw depth map has {} bytes, expected {width}×{height}×4 = {expected} bytes (size from the calibration)",
                bytes.len()
            ),
        });
    }
    let data: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    Map2::from_vec(width, height, data).map_err(|e| IoError::core(path, None, e))
}

/// Write a raw little-endian f32 depth map (ETH3D's layout), atomically.
pub fn write_depth_raw(path: &Path, depth: &Map2<f32>) -> Result<()> {
    write_atomic(path, |w| {
        for chunk in depth.as_slice().chunks(1 << 16) {
            let bytes: Vec<u8> = chunk.iter().flat_map(|v| v.to_le_bytes()).collect();
            w.write_all(&bytes)?;
        }
        Ok(())
    })
}

/// Write a greyscale PFM (`Pf`, scale −1 = little-endian, rows bottom to top), atomically.
pub fn write_pfm(path: &Path, map: &Map2<f32>) -> Result<()> {
    write_atomic(path, |w| {
        write!(w, "Pf\n{} {}\n-1\n", map.width(), map.height())?;
        let mut row = Vec::with_capacity(map.width() * 4);
        for r in (0..map.height()).rev() {
            row.clear();
            row.extend(map.row(r).iter().flat_map(|v| v.to_le_bytes()));
            w.write_all(&row)?;
        }
        Ok(())
    })
}

/// Read a greyscale PFM (`Pf`; either byte order; rows bottom to top) into a top-to-bottom map.
pub fn read_pfm(path: &Path) -> Result<Map2<f32>> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    parse_pfm(&bytes, path)
}

/// [`read_pfm`] on the contents of a PFM held in memory (same checks and errors, naming `path`).
/// For fuzzing.
pub fn parse_pfm(bytes: &[u8], path: &Path) -> Result<Map2<f32>> {
    // "Pf", width, height, scale: whitespace-separated tokens, then exactly one whitespace byte
    let mut pos = 0usize;
    let mut line = 1usize;
    let mut toks: Vec<String> = Vec::with_capacity(4);
    while toks.len() < 4 {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            line += usize::from(bytes[pos] == b'\n');
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() && pos - start < 64 {
            pos += 1;
        }
        if start == pos || pos >= bytes.len() {
            return Err(IoError::truncated(
                path,
                Some(line),
                "the PFM header is incomplete",
            ));
        }
        toks.push(String::from_utf8_lossy(&bytes[start..pos]).into_owned());
    }
    if !bytes[pos].is_ascii_whitespace() {
        return Err(IoError::parse(
            path,
            Some(line),
            "a PFM header token is too long",
        ));
    }
    let [magic, w, h, scale] = [&toks[0], &toks[1], &toks[2], &toks[3]];
    if magic == "PF" {
        return Err(IoError::parse(
            path,
            Some(1),
            "colour PFM (PF) is not supported; expected greyscale Pf",
        ));
    }
    if magic != "Pf" {
        return Err(IoError::parse(
            path,
            Some(1),
            format!("not a greyscale PFM (magic {magic:?}, expected \"Pf\")"),
        ));
    }
    let width: usize = w.parse().map_err(|_| {
        IoError::parse(
            path,
            Some(line),
            format!("PFM width {w:?} is not an integer"),
        )
    })?;
    let height: usize = h.parse().map_err(|_| {
        IoError::parse(
            path,
            Some(line),
            format!("PFM height {h:?} is not an integer"),
        )
    })?;
    let scale: f64 = scale
        .parse()
        .ok()
        .filter(|s: &f64| s.is_finite() && *s != 0.0)
        .ok_or_else(|| {
            IoError::parse(
                path,
                Some(line),
                format!("PFM scale {scale:?} is not a non-zero number"),
            )
        })?;
    if width == 0 || height == 0 {
        // refused rather than read: a 0×N map would make every row loop run N times for nothing
        return Err(IoError::invalid(
            path,
            Some(line),
            format!("PFM size {width}×{height} has no pixels"),
        ));
    }
    let big = scale > 0.0;
    let data_start = pos + 1;
    let expected = (width as u128) * (height as u128) * 4;
    let have = (bytes.len() - data_start.min(bytes.len())) as u128;
    if have != expected {
        let kind_msg =
            format!("PFM {width}×{height} needs {expected} data bytes, the file has {have}");
        return Err(if have < expected {
            IoError::truncated(path, None, kind_msg)
        } else {
            IoError::SizeMismatch {
                path: path.to_path_buf(),
                message: kind_msg,
            }
        });
    }
    let body = &bytes[data_start..];
    let mut data = vec![0f32; width * height];
    for r in 0..height {
        let src = &body[(height - 1 - r) * width * 4..(height - r) * width * 4];
        for (d, b) in data[r * width..(r + 1) * width]
            .iter_mut()
            .zip(src.chunks_exact(4))
        {
            let a = [b[0], b[1], b[2], b[3]];
            *d = if big {
                f32::from_be_bytes(a)
            } else {
                f32::from_le_bytes(a)
            };
        }
    }
    Map2::from_vec(width, height, data).map_err(|e| IoError::core(path, None, e))
}

/// Anchor colours of the turbo-like colour map (t = 0, 1/8, ..., 1).
const ANCHORS: [[f32; 3]; 9] = [
    [48.0, 18.0, 59.0],
    [65.0, 105.0, 226.0],
    [39.0, 175.0, 240.0],
    [31.0, 229.0, 171.0],
    [122.0, 254.0, 82.0],
    [203.0, 232.0, 52.0],
    [253.0, 169.0, 47.0],
    [227.0, 83.0, 17.0],
    [122.0, 4.0, 3.0],
];

/// The colour of `t ∈ [0, 1]` (clamped) in a turbo-like map: dark blue → cyan → green → yellow →
/// red, piecewise linear between nine anchors.
pub fn colormap(t: f32) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (ANCHORS.len() - 1) as f32;
    let i = (x.floor() as usize).min(ANCHORS.len() - 2);
    let f = x - i as f32;
    let (a, b) = (ANCHORS[i], ANCHORS[i + 1]);
    [0, 1, 2].map(|k| (a[k] + (b[k] - a[k]) * f).round().clamp(0.0, 255.0) as u8)
}

fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    bytes: &[u8],
    color: image::ExtendedColorType,
) -> Result<()> {
    let (Ok(w), Ok(h)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(IoError::invalid(
            path,
            None,
            format!("image {width}×{height} is too large for PNG"),
        ));
    };
    if width == 0 || height == 0 {
        return Err(IoError::invalid(
            path,
            None,
            format!("cannot write an empty {width}×{height} PNG"),
        ));
    }
    write_atomic(path, |wr| {
        PngEncoder::new(wr)
            .write_image(bytes, w, h, color)
            .map_err(std::io::Error::other)
    })
}

/// Colour-map `map` over `range` (values below/above clamp; `valid(v)` false → black) and write a PNG.
fn write_mapped_png(
    path: &Path,
    map: &Map2<f32>,
    range: (f32, f32),
    valid: impl Fn(f32) -> bool,
) -> Result<()> {
    let (lo, hi) = range;
    if !lo.is_finite() || !hi.is_finite() {
        return Err(IoError::invalid(
            path,
            None,
            format!("colour range ({lo}, {hi}) is not finite"),
        ));
    }
    let span = hi - lo;
    let mut rgb = Vec::with_capacity(map.len() * 3);
    for &v in map.as_slice() {
        let c = if !valid(v) {
            [0, 0, 0]
        } else if span > 0.0 {
            colormap((v - lo) / span)
        } else {
            colormap(0.5)
        };
        rgb.extend_from_slice(&c);
    }
    write_png(
        path,
        map.width(),
        map.height(),
        &rgb,
        image::ExtendedColorType::Rgb8,
    )
}

/// Write a colour-mapped depth PNG; invalid depths (non-finite or ≤ 0) are black. `range`
/// defaults to the 2nd–98th percentile of the valid depths.
pub fn write_depth_png(path: &Path, depth: &Map2<f32>, range: Option<(f32, f32)>) -> Result<()> {
    let valid = |v: f32| v.is_finite() && v > 0.0;
    let range = match range {
        Some(r) => r,
        None => {
            let vals: Vec<f64> = depth
                .as_slice()
                .iter()
                .copied()
                .filter(|&v| valid(v))
                .map(f64::from)
                .collect();
            percentile_range(&vals, 2.0, 98.0).map_or((0.0, 1.0), |(a, b)| (a as f32, b as f32))
        }
    };
    write_mapped_png(path, depth, range, valid)
}

/// Write a colour-mapped scalar PNG (entropy, error...) over `range`; non-finite values are black.
pub fn write_scalar_png(path: &Path, map: &Map2<f32>, range: (f32, f32)) -> Result<()> {
    write_mapped_png(path, map, range, f32::is_finite)
}

/// Write a mask as a greyscale PNG: true white, false black.
pub fn write_mask_png(path: &Path, mask: &Map2<bool>) -> Result<()> {
    let bytes: Vec<u8> = mask
        .as_slice()
        .iter()
        .map(|&b| if b { 255 } else { 0 })
        .collect();
    write_png(
        path,
        mask.width(),
        mask.height(),
        &bytes,
        image::ExtendedColorType::L8,
    )
}
