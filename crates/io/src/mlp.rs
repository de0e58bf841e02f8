//! MeshLab projects (`.mlp`), read the way ETH3D's evaluator reads its ground truth: the first
//! `<MeshGroup>`, each `<MLMesh filename="...">` with an `<MLMatrix44>` of 16 numbers, row-major,
//! which is `global_from_scan` and must be rigid.

use crate::atomic::write_atomic;
use crate::{IoError, Result};
use rayon::prelude::*;
use retrofit_core::Rigid3;
use retrofit_core::nalgebra::Matrix4;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Tolerance on the rigidity of `<MLMatrix44>` (last row, orthonormality, determinant).
pub const RIGID_TOLERANCE: f64 = 1e-4;

/// One scan of a MeshLab project.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanRef {
    /// The scan's PLY, resolved relative to the .mlp's folder unless absolute.
    pub path: PathBuf,
    /// `p_in_global = global_from_scan * p_in_scan`.
    pub global_from_scan: Rigid3,
}

/// 1-based line of byte offset `pos` in `text`.
fn line_at(text: &str, pos: usize) -> usize {
    text.as_bytes()[..pos.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// [`line_at`] for increasing offsets, counting each byte once (a project of many meshes would
/// otherwise be scanned from the start for every mesh: quadratic).
struct Lines<'a> {
    text: &'a str,
    pos: usize,
    line: usize,
}

impl Lines<'_> {
    fn at(&mut self, pos: usize) -> usize {
        let pos = pos.min(self.text.len());
        if pos < self.pos {
            return line_at(self.text, pos);
        }
        self.line += self.text.as_bytes()[self.pos..pos]
            .iter()
            .filter(|&&b| b == b'\n')
            .count();
        self.pos = pos;
        self.line
    }
}

/// Find the next tag named `name` (`<name` followed by whitespace, `>` or `/`) from `from`.
fn find_tag(text: &str, name: &str, from: usize) -> Option<usize> {
    let pat = format!("<{name}");
    let mut at = from;
    while let Some(i) = text[at..].find(&pat) {
        let start = at + i;
        let after = text.as_bytes().get(start + pat.len()).copied();
        if matches!(after, Some(b) if b.is_ascii_whitespace() || b == b'>' || b == b'/') {
            return Some(start);
        }
        at = start + pat.len();
    }
    None
}

fn unescape(s: &str) -> String {
    s.replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&amp;", "&")
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('"', "&quot;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// The value of attribute `name` in a start tag's text (between `<` and `>`).
fn attribute(tag: &str, name: &str) -> Option<String> {
    let mut rest = tag;
    while let Some(i) = rest.find(name) {
        let before_ok = i == 0 || rest.as_bytes()[i - 1].is_ascii_whitespace();
        let after = rest[i + name.len()..].trim_start();
        if before_ok && let Some(after_eq) = after.strip_prefix('=') {
            let v = after_eq.trim_start();
            let quote = v.chars().next()?;
            if quote == '"' || quote == '\'' {
                let end = v[1..].find(quote)?;
                return Some(unescape(&v[1..1 + end]));
            }
            return None;
        }
        rest = &rest[i + name.len()..];
    }
    None
}

/// The scans of a MeshLab project (the first `<MeshGroup>`). Errors name the .mlp and the line; a
/// scan whose PLY does not exist is a [`IoError::MissingFile`] naming it.
pub fn read_mlp(path: &Path) -> Result<Vec<ScanRef>> {
    let bytes = crate::text::read_text_file(path)?;
    parse_mlp_with(&bytes, path, |p| p.is_file())
}

/// [`read_mlp`] on the contents of a `.mlp` held in memory, without touching the filesystem:
/// the scans' paths are resolved against `path`'s folder but not checked to exist. Otherwise the
/// same checks and errors, naming `path`. For fuzzing.
pub fn parse_mlp(bytes: &[u8], path: &Path) -> Result<Vec<ScanRef>> {
    parse_mlp_with(bytes, path, |_| true)
}

/// The parser; `exists` says whether a scan's resolved path is a file.
fn parse_mlp_with(
    bytes: &[u8],
    path: &Path,
    exists: impl Fn(&Path) -> bool,
) -> Result<Vec<ScanRef>> {
    crate::text::check_line_lengths(bytes, path, 1, crate::text::MAX_LINE)?;
    let text = std::str::from_utf8(bytes).map_err(|e| {
        let pos = e.valid_up_to();
        let line = bytes[..pos].iter().filter(|&&b| b == b'\n').count() + 1;
        IoError::parse(path, Some(line), "not valid UTF-8")
    })?;
    let dir = path.parent().unwrap_or(Path::new(""));
    let group = find_tag(text, "MeshGroup", 0)
        .ok_or_else(|| IoError::parse(path, None, "no <MeshGroup> element"))?;
    let group_open_end = text[group..].find('>').map(|i| group + i).ok_or_else(|| {
        IoError::parse(
            path,
            Some(line_at(text, group)),
            "unterminated <MeshGroup> tag",
        )
    })?;
    if text.as_bytes()[group_open_end.saturating_sub(1)] == b'/' {
        return Err(IoError::parse(
            path,
            Some(line_at(text, group)),
            "the first <MeshGroup> is empty (no <MLMesh>)",
        ));
    }
    let group_end = text[group_open_end..]
        .find("</MeshGroup>")
        .map(|i| group_open_end + i)
        .ok_or_else(|| {
            IoError::parse(
                path,
                Some(line_at(text, group)),
                "<MeshGroup> is not closed",
            )
        })?;
    let mut scans = Vec::new();
    let mut lines = Lines {
        text,
        pos: 0,
        line: 1,
    };
    let mut at = group_open_end;
    while let Some(mesh) = find_tag(text, "MLMesh", at).filter(|&m| m < group_end) {
        let line = lines.at(mesh);
        let err = |m: String| IoError::parse(path, Some(line), m);
        let tag_end = text[mesh..]
            .find('>')
            .map(|i| mesh + i)
            .ok_or_else(|| err("unterminated <MLMesh> tag".into()))?;
        let tag = &text[mesh + 1..tag_end];
        let filename = attribute(tag, "filename")
            .filter(|f| !f.is_empty())
            .ok_or_else(|| err("<MLMesh> has no filename attribute".into()))?;
        if tag.ends_with('/') {
            return Err(err(format!(
                "<MLMesh filename={filename:?}> has no <MLMatrix44>"
            )));
        }
        let mesh_end = text[tag_end..]
            .find("</MLMesh>")
            .map(|i| tag_end + i)
            .filter(|&e| e <= group_end)
            .ok_or_else(|| err(format!("<MLMesh filename={filename:?}> is not closed")))?;
        let m_open = find_tag(text, "MLMatrix44", tag_end)
            .filter(|&m| m < mesh_end)
            .ok_or_else(|| {
                err(format!(
                    "<MLMesh filename={filename:?}> has no <MLMatrix44>"
                ))
            })?;
        let m_line = lines.at(m_open);
        let m_start = text[m_open..]
            .find('>')
            .map(|i| m_open + i + 1)
            .unwrap_or(mesh_end);
        let m_end = text[m_start..]
            .find("</MLMatrix44>")
            .map(|i| m_start + i)
            .filter(|&e| e <= mesh_end)
            .ok_or_else(|| IoError::parse(path, Some(m_line), "<MLMatrix44> is not closed"))?;
        let mut values = Vec::with_capacity(16);
        for tok in text[m_start..m_end].split_ascii_whitespace() {
            let v: f64 = tok.parse().map_err(|_| {
                IoError::parse(
                    path,
                    Some(m_line),
                    format!("<MLMatrix44>: {tok:?} is not a number"),
                )
            })?;
            values.push(v);
        }
        if values.len() != 16 {
            return Err(IoError::parse(
                path,
                Some(m_line),
                format!("<MLMatrix44> has {} numbers, expected 16", values.len()),
            ));
        }
        let m = Matrix4::from_row_slice(&values);
        let global_from_scan = Rigid3::from_matrix4(&m, RIGID_TOLERANCE)
            .map_err(|e| IoError::core(path, Some(m_line), e))?;
        let scan_path = if Path::new(&filename).is_absolute() {
            PathBuf::from(&filename)
        } else {
            dir.join(&filename)
        };
        if !exists(&scan_path) {
            return Err(IoError::MissingFile {
                path: path.to_path_buf(),
                line: Some(line),
                what: "scan file",
                missing: scan_path,
            });
        }
        scans.push(ScanRef {
            path: scan_path,
            global_from_scan,
        });
        at = mesh_end;
    }
    if scans.is_empty() {
        return Err(IoError::parse(
            path,
            Some(line_at(text, group)),
            "the first <MeshGroup> has no <MLMesh>",
        ));
    }
    Ok(scans)
}

/// Write a MeshLab project with one `<MLMesh>` per `(filename as written, global_from_scan)`,
/// atomically. Matrices are written at full f64 precision.
pub fn write_mlp(path: &Path, scans: &[(String, Rigid3)]) -> Result<()> {
    if let Some((name, _)) = scans.iter().find(|(n, _)| n.is_empty() || n.contains('\n')) {
        return Err(IoError::invalid(
            path,
            None,
            format!("invalid scan filename {name:?}"),
        ));
    }
    write_atomic(path, |w| {
        w.write_all(b"<!DOCTYPE MeshLabDocument>\n<MeshLabProject>\n <MeshGroup>\n")?;
        for (name, rigid) in scans {
            let name = escape(name);
            writeln!(w, "  <MLMesh label=\"{name}\" filename=\"{name}\">")?;
            writeln!(w, "   <MLMatrix44>")?;
            let m = rigid.to_matrix4();
            for r in 0..4 {
                writeln!(
                    w,
                    "{} {} {} {} ",
                    m[(r, 0)],
                    m[(r, 1)],
                    m[(r, 2)],
                    m[(r, 3)]
                )?;
            }
            writeln!(w, "</MLMatrix44>")?;
            writeln!(w, "  </MLMesh>")?;
        }
        w.write_all(b" </MeshGroup>\n <RasterGroup/>\n</MeshLabProject>\n")
    })
}

/// Read a project and every scan's positions (in scanner-local coordinates), in parallel.
pub fn read_scans(path: &Path) -> Result<Vec<(ScanRef, Vec<[f32; 3]>)>> {
    let scans = read_mlp(path)?;
    scans
        .into_par_iter()
        .map(|s| {
            let pts = crate::ply::read_ply_positions(&s.path)?;
            Ok((s, pts))
        })
        .collect()
}
