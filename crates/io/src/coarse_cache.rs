//! The backbone's low-resolution prediction of each view, cached in a depth folder so that the
//! shards of a sharded run (and a resumed run) sweep each view once: a shard reads its source
//! views' predictions, and its own views' where an earlier shard swept them as its sources,
//! instead of running the backbone on them again.
//!
//! # Layout
//!
//! For a view named `NAME`, the file `DIR/.coarse/NAME.coarse.bin` holds, in this order:
//!
//! - the line `retrofit-coarse 2` (format and version);
//! - the fingerprint (hex, as [`crate::depthdir::Fingerprint::digest`] gives it) on its own line;
//! - the view's name on its own line;
//! - the caller's tag on its own line (the pipeline writes the uncertainty's source there);
//! - the number of maps `K` on its own line, then `K` lines `MAPNAME W H C` (no spaces in the
//!   map's name);
//! - each map's `W·H·C` little-endian float32 in that order, row-major with the `C` channels
//!   of a pixel side by side;
//! - the SHA-256 of everything before it (32 bytes).
//!
//! It is written atomically ([`crate::atomic::write_bytes_atomic`]). Concurrent writers of one
//! view write the same bytes, so a race leaves one of them, complete. A file that is
//! truncated, corrupted, of another format, another view or another fingerprint is not used
//! ([`read_coarse`] says why, naming the file): the caller computes the view again.

use crate::atomic::write_bytes_atomic;
use crate::depthdir::DepthDirError;
use sha2::{Digest, Sha256};
use std::path::{Component, Path, PathBuf};

/// The first line of every cache file.
pub const MAGIC: &str = "retrofit-coarse 2";
/// The folder of the cache inside a depth folder.
pub const FOLDER: &str = ".coarse";

type Result<T> = std::result::Result<T, DepthDirError>;

/// One map of a cached prediction: `width × height` pixels of `channels` float32 each.
#[derive(Debug, Clone, PartialEq)]
pub struct CachedMap {
    /// No whitespace.
    pub name: String,
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    /// Row-major, the channels of a pixel side by side.
    pub data: Vec<f32>,
}

/// A view's cached prediction: the caller's tag (one line) and its maps.
#[derive(Debug, Clone, PartialEq)]
pub struct CachedPrediction {
    pub tag: String,
    pub maps: Vec<CachedMap>,
}

/// The cache file of view `name` in the depth folder `dir`. A name must be a relative path of
/// plain components, as image names are.
pub fn coarse_path(dir: &Path, name: &str) -> Result<PathBuf> {
    let plain = !name.is_empty()
        && !name.contains('\n')
        && Path::new(name)
            .components()
            .all(|c| matches!(c, Component::Normal(_)));
    if !plain {
        return Err(DepthDirError::InvalidInput {
            path: dir.to_path_buf(),
            message: format!(
                "view name {name:?} is not a relative path of plain components (no \"..\", no root)"
            ),
        });
    }
    Ok(dir.join(FOLDER).join(format!("{name}.coarse.bin")))
}

/// Store view `name`'s prediction (folders created as needed).
pub fn write_coarse(
    dir: &Path,
    name: &str,
    pred: &CachedPrediction,
    fingerprint: &str,
) -> Result<()> {
    let path = coarse_path(dir, name)?;
    let invalid = |message: String| DepthDirError::InvalidInput {
        path: path.clone(),
        message,
    };
    if pred.tag.contains('\n') {
        return Err(invalid("the tag has a line break".into()));
    }
    let mut head = format!(
        "{MAGIC}\n{fingerprint}\n{name}\n{}\n{}\n",
        pred.tag,
        pred.maps.len()
    );
    let mut len = 0usize;
    for m in &pred.maps {
        if m.name.is_empty() || m.name.contains(char::is_whitespace) {
            return Err(invalid(format!(
                "map name {:?} is empty or has whitespace",
                m.name
            )));
        }
        if m.width * m.height * m.channels != m.data.len() {
            return Err(invalid(format!(
                "map {} is {}x{}x{} but has {} values",
                m.name,
                m.width,
                m.height,
                m.channels,
                m.data.len()
            )));
        }
        head.push_str(&format!(
            "{} {} {} {}\n",
            m.name, m.width, m.height, m.channels
        ));
        len += m.data.len();
    }
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| DepthDirError::Io {
            path: parent.to_path_buf(),
            source: e,
        })?;
    }
    let mut bytes = Vec::with_capacity(head.len() + 4 * len + 32);
    bytes.extend_from_slice(head.as_bytes());
    for m in &pred.maps {
        bytes.extend(m.data.iter().flat_map(|v| v.to_le_bytes()));
    }
    let sum = Sha256::digest(&bytes);
    bytes.extend_from_slice(&sum);
    write_bytes_atomic(&path, &bytes)?;
    Ok(())
}

/// View `name`'s cached prediction: `Ok(None)` when there is none, an error naming the file
/// when it is damaged or was made for another view or fingerprint.
pub fn read_coarse(dir: &Path, name: &str, fingerprint: &str) -> Result<Option<CachedPrediction>> {
    let path = coarse_path(dir, name)?;
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(DepthDirError::Io { path, source: e }),
    };
    let bad = |message: String| DepthDirError::Corrupted {
        path: path.clone(),
        message,
    };
    if bytes.len() < 32 {
        return Err(DepthDirError::Truncated {
            path: path.clone(),
            message: format!("{} bytes", bytes.len()),
        });
    }
    let (body, sum) = bytes.split_at(bytes.len() - 32);
    if Sha256::digest(body).as_slice() != sum {
        return Err(bad(
            "its checksum does not match (truncated or damaged)".into()
        ));
    }
    let mut rest = body;
    let mut line = || -> Option<String> {
        let k = rest.iter().position(|&b| b == b'\n')?;
        let (l, r) = rest.split_at(k);
        rest = &r[1..];
        String::from_utf8(l.to_vec()).ok()
    };
    let (Some(magic), Some(fp), Some(view), Some(tag), Some(count)) =
        (line(), line(), line(), line(), line())
    else {
        return Err(bad("no header".into()));
    };
    if magic != MAGIC {
        return Err(DepthDirError::FormatVersion {
            path: path.clone(),
            found: magic,
        });
    }
    if fp != fingerprint || view != name {
        return Err(DepthDirError::Mismatch {
            path: path.clone(),
            differences: vec!["made for another view or other inputs".into()],
        });
    }
    let count: usize = count.parse().map_err(|_| bad("a bad map count".into()))?;
    let mut maps = Vec::new();
    let mut total = 0usize;
    for _ in 0..count.min(1024) {
        let l = line().ok_or_else(|| bad("a missing map line".into()))?;
        let f: Vec<&str> = l.split(' ').collect();
        let num = |s: &str| s.parse::<usize>().ok();
        let (Some(w), Some(h), Some(c)) = (
            f.get(1).and_then(|s| num(s)),
            f.get(2).and_then(|s| num(s)),
            f.get(3).and_then(|s| num(s)),
        ) else {
            return Err(bad(format!("a bad map line {l:?}")));
        };
        let n = w
            .checked_mul(h)
            .and_then(|x| x.checked_mul(c))
            .ok_or_else(|| bad(format!("a bad map line {l:?}")))?;
        total = total.saturating_add(n);
        maps.push(CachedMap {
            name: f[0].to_string(),
            width: w,
            height: h,
            channels: c,
            data: Vec::new(),
        });
    }
    if maps.len() != count || total.checked_mul(4) != Some(rest.len()) {
        return Err(DepthDirError::SizeMismatch {
            path: path.clone(),
            message: format!("{total} values announced, {} bytes of data", rest.len()),
        });
    }
    for m in &mut maps {
        let n = 4 * m.width * m.height * m.channels;
        let (data, r) = rest.split_at(n);
        rest = r;
        m.data = data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
    }
    Ok(Some(CachedPrediction { tag, maps }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depthdir::DepthDirErrorKind;

    fn pred() -> CachedPrediction {
        let depth: Vec<f32> = (0..35)
            .map(|k| {
                if k % 7 == 3 {
                    f32::NAN
                } else {
                    k as f32 * 0.37 + 1.1e-3
                }
            })
            .collect();
        CachedPrediction {
            tag: "logit-entropy 48".into(),
            maps: vec![
                CachedMap {
                    name: "depth".into(),
                    width: 7,
                    height: 5,
                    channels: 1,
                    data: depth,
                },
                CachedMap {
                    name: "points".into(),
                    width: 2,
                    height: 1,
                    channels: 3,
                    data: vec![1.0, -2.5, f32::INFINITY, 0.0, -0.0, 3.25],
                },
                CachedMap {
                    name: "empty".into(),
                    width: 0,
                    height: 0,
                    channels: 1,
                    data: Vec::new(),
                },
            ],
        }
    }

    fn bits(p: &CachedPrediction) -> Vec<(String, usize, usize, usize, Vec<u32>)> {
        p.maps
            .iter()
            .map(|m| {
                let b = m.data.iter().map(|v| v.to_bits()).collect();
                (m.name.clone(), m.width, m.height, m.channels, b)
            })
            .collect()
    }

    #[test]
    fn round_trip_is_bit_exact_and_damage_is_named() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        let name = "images/v0.png";
        assert!(read_coarse(dir, name, "fp").expect("absent").is_none());
        let p = pred();
        write_coarse(dir, name, &p, "fp").expect("write");
        let back = read_coarse(dir, name, "fp")
            .expect("read")
            .expect("present");
        assert_eq!(back.tag, p.tag);
        assert_eq!(bits(&back), bits(&p));
        // another fingerprint or view name: refused
        let e = read_coarse(dir, name, "other").expect_err("other fingerprint");
        assert_eq!(e.kind(), DepthDirErrorKind::Mismatch);
        let f = coarse_path(dir, name).expect("path");
        std::fs::copy(&f, coarse_path(dir, "images/v1.png").expect("path")).expect("copy");
        let e = read_coarse(dir, "images/v1.png", "fp").expect_err("other view");
        assert_eq!(e.kind(), DepthDirErrorKind::Mismatch);
        // truncated and flipped bytes: named, never used
        let bytes = std::fs::read(&f).expect("read");
        std::fs::write(&f, &bytes[..bytes.len() - 9]).expect("truncate");
        let e = read_coarse(dir, name, "fp").expect_err("truncated");
        assert!(e.to_string().contains("v0.png.coarse.bin"), "{e}");
        let mut flipped = bytes.clone();
        let k = bytes.len() - 40;
        flipped[k] ^= 1;
        std::fs::write(&f, &flipped).expect("flip");
        assert_eq!(
            read_coarse(dir, name, "fp").expect_err("flipped").kind(),
            DepthDirErrorKind::Corrupted
        );
        std::fs::write(&f, b"short").expect("short");
        assert!(read_coarse(dir, name, "fp").is_err());
        // rewritten: good again
        write_coarse(dir, name, &p, "fp").expect("rewrite");
        let back = read_coarse(dir, name, "fp")
            .expect("read")
            .expect("present");
        assert_eq!(bits(&back), bits(&p));
        // bad names and maps are refused before anything is written
        assert!(coarse_path(dir, "../x").is_err());
        assert!(write_coarse(dir, "/abs", &p, "fp").is_err());
        let mut q = pred();
        q.maps[0].data.pop();
        assert!(write_coarse(dir, "q.png", &q, "fp").is_err());
        let mut q = pred();
        q.maps[1].name = "two words".into();
        assert!(write_coarse(dir, "q.png", &q, "fp").is_err());
        assert!(!coarse_path(dir, "q.png").expect("path").exists());
    }
}
