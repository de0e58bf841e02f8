//! The scan-label sidecar of a synthetic scene (`dslr_scan_eval/scan_labels.txt`): for every GT
//! scan point, the primitive (scene object) it lies on and the surface normal there, beside the
//! scans that the ETH3D evaluator reads (which it leaves alone). Text, one line per point:
//!
//! ```text
//! # retrofit scan labels 1
//! primitives 2
//! 0 ground ground 0 -
//! 1 pole1 pole 1 0.012
//! scan scan1.ply 3
//! 0 0.0012 -0.0034 0.9999
//! 1 0.7071 0.7071 0
//! 0 0.0012 -0.0034 0.9999
//! ```
//!
//! - `primitives N`, then N lines `id name kind thin diameter_m`: ids `0..N` in order, names and
//!   kinds without white space, `thin` 0 or 1, the diameter in metres of a thin structure or `-`;
//! - per scan of `scan_alignment.mlp`, `scan <file name> <points>`, then one line per point of
//!   that PLY, in its order: `primitive nx ny nz`, the unit normal in the **global** frame
//!   (oriented towards the scanner).
//!
//! Lines starting with `#` and blank lines are ignored. Errors name the file and the line.

use crate::atomic::write_atomic;
use crate::{IoError, Result};
use std::io::Write as _;
use std::path::Path;

/// File name of the sidecar inside `dslr_scan_eval/`.
pub const SCAN_LABELS_FILE: &str = "scan_labels.txt";

/// One primitive (scene object).
#[derive(Debug, Clone, PartialEq)]
pub struct Primitive {
    /// Its index in [`ScanLabels::primitives`].
    pub id: u32,
    /// A readable name like `"pole1"`.
    pub name: String,
    /// Its kind in lower case (`"ground"`, `"wall"`, `"pole"`…).
    pub kind: String,
    /// A thin structure (pole, cable, rail).
    pub thin: bool,
    /// The diameter of a thin structure, metres.
    pub diameter_m: Option<f64>,
}

/// The label of one scan point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointLabel {
    /// Index into [`ScanLabels::primitives`].
    pub primitive: u32,
    /// Unit surface normal at the point, global frame.
    pub normal: [f32; 3],
}

/// The whole sidecar.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ScanLabels {
    pub primitives: Vec<Primitive>,
    /// `(scan file name, one label per point of that scan, in its order)`.
    pub scans: Vec<(String, Vec<PointLabel>)>,
}

impl ScanLabels {
    /// The labels of scan `filename`, if it is listed.
    pub fn scan(&self, filename: &str) -> Option<&[PointLabel]> {
        self.scans
            .iter()
            .find(|(n, _)| n == filename)
            .map(|(_, l)| l.as_slice())
    }
}

fn is_word(s: &str) -> bool {
    !s.is_empty() && !s.chars().any(char::is_whitespace)
}

/// Write `labels` to `path`, atomically. Names and kinds must be words without white space.
pub fn write_scan_labels(path: &Path, labels: &ScanLabels) -> Result<()> {
    for (i, p) in labels.primitives.iter().enumerate() {
        if p.id as usize != i {
            return Err(IoError::invalid(
                path,
                None,
                format!("primitive {} has id {}: ids must be 0..N in order", i, p.id),
            ));
        }
        if !(is_word(&p.name) && is_word(&p.kind)) {
            return Err(IoError::invalid(
                path,
                None,
                format!(
                    "primitive name {:?} / kind {:?} must be words",
                    p.name, p.kind
                ),
            ));
        }
    }
    if let Some((n, _)) = labels.scans.iter().find(|(n, _)| !is_word(n)) {
        return Err(IoError::invalid(
            path,
            None,
            format!("invalid scan file name {n:?}"),
        ));
    }
    write_atomic(path, |w| {
        writeln!(w, "# retrofit scan labels 1")?;
        writeln!(
            w,
            "# per primitive: id name kind thin diameter_m; per scan point: primitive nx ny nz (global frame)"
        )?;
        writeln!(w, "primitives {}", labels.primitives.len())?;
        for p in &labels.primitives {
            let d = p
                .diameter_m
                .map_or_else(|| "-".to_string(), |d| d.to_string());
            writeln!(w, "{} {} {} {} {d}", p.id, p.name, p.kind, u8::from(p.thin))?;
        }
        for (name, pts) in &labels.scans {
            writeln!(w, "scan {name} {}", pts.len())?;
            for l in pts {
                let [x, y, z] = l.normal;
                writeln!(w, "{} {x:.4} {y:.4} {z:.4}", l.primitive)?;
            }
        }
        Ok(())
    })
}

/// Read the sidecar at `path`.
pub fn read_scan_labels(path: &Path) -> Result<ScanLabels> {
    let bytes = crate::text::read_text_file(path)?;
    parse_scan_labels(&bytes, path)
}

/// Parse the sidecar's bytes (`path` names it in errors).
pub fn parse_scan_labels(bytes: &[u8], path: &Path) -> Result<ScanLabels> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| IoError::parse(path, None, format!("not UTF-8 text: {e}")))?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !(l.is_empty() || l.starts_with('#')));
    let last_line = text.lines().count().max(1);
    let mut next = |what: &str| {
        lines.next().ok_or_else(|| {
            IoError::truncated(
                path,
                Some(last_line),
                format!("the file ends where {what} was expected"),
            )
        })
    };
    let parse_err = |line: usize, msg: String| IoError::parse(path, Some(line), msg);
    let count = |line: usize, s: Option<&str>| -> Result<usize> {
        s.and_then(|v| v.parse::<usize>().ok())
            .ok_or_else(|| parse_err(line, format!("expected a count, got {s:?}")))
    };

    let (line, l) = next("the `primitives N` line")?;
    let mut f = l.split_whitespace();
    if f.next() != Some("primitives") {
        return Err(parse_err(
            line,
            format!("expected `primitives N`, got {l:?}"),
        ));
    }
    let n_prim = count(line, f.next())?;
    if n_prim > u32::MAX as usize || n_prim > bytes.len() {
        return Err(IoError::TooLarge {
            path: path.to_path_buf(),
            line: Some(line),
            message: format!("{n_prim} primitives cannot be real"),
        });
    }
    let mut out = ScanLabels::default();
    for i in 0..n_prim {
        let (line, l) = next("a primitive line")?;
        let f: Vec<&str> = l.split_whitespace().collect();
        let [id, name, kind, thin, d] = f[..] else {
            return Err(parse_err(
                line,
                format!("expected `id name kind thin diameter_m`, got {l:?}"),
            ));
        };
        if id.parse::<usize>().ok() != Some(i) {
            return Err(parse_err(
                line,
                format!("expected primitive id {i}, got {id:?}"),
            ));
        }
        let thin = match thin {
            "0" => false,
            "1" => true,
            _ => {
                return Err(parse_err(
                    line,
                    format!("thin must be 0 or 1, got {thin:?}"),
                ));
            }
        };
        let diameter_m = match d {
            "-" => None,
            _ => Some(
                d.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite() && *v > 0.0)
                    .ok_or_else(|| {
                        parse_err(line, format!("diameter must be positive or -, got {d:?}"))
                    })?,
            ),
        };
        out.primitives.push(Primitive {
            id: i as u32,
            name: name.to_string(),
            kind: kind.to_string(),
            thin,
            diameter_m,
        });
    }
    while let Some((line, l)) = lines.next() {
        let mut f = l.split_whitespace();
        let (Some("scan"), Some(name)) = (f.next(), f.next()) else {
            return Err(parse_err(
                line,
                format!("expected `scan NAME N`, got {l:?}"),
            ));
        };
        let n = count(line, f.next())?;
        // a point line takes at least 8 bytes: refuse counts the file cannot hold
        if n > bytes.len() / 8 {
            return Err(IoError::truncated(
                path,
                Some(line),
                format!("scan {name} declares {n} points, more than the file holds"),
            ));
        }
        let mut pts = Vec::with_capacity(n);
        for _ in 0..n {
            let (pl, p) = lines.next().ok_or_else(|| {
                IoError::truncated(
                    path,
                    Some(last_line),
                    format!(
                        "scan {name}: the file ends after {} of {n} points",
                        pts.len()
                    ),
                )
            })?;
            pts.push(parse_point(p).ok_or_else(|| {
                parse_err(
                    pl,
                    format!("expected `primitive nx ny nz` with a finite normal, got {p:?}"),
                )
            })?);
            if pts.last().is_some_and(|x| x.primitive as usize >= n_prim) {
                return Err(IoError::invalid(
                    path,
                    Some(pl),
                    format!("primitive id past the {n_prim} primitives: {p:?}"),
                ));
            }
        }
        out.scans.push((name.to_string(), pts));
    }
    Ok(out)
}

fn parse_point(l: &str) -> Option<PointLabel> {
    let mut f = l.split_whitespace();
    let primitive = f.next()?.parse::<u32>().ok()?;
    let mut normal = [0f32; 3];
    for v in &mut normal {
        *v = f.next()?.parse::<f32>().ok().filter(|x| x.is_finite())?;
    }
    f.next()
        .is_none()
        .then_some(PointLabel { primitive, normal })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::IoErrorKind;

    fn sample() -> ScanLabels {
        ScanLabels {
            primitives: vec![
                Primitive {
                    id: 0,
                    name: "ground".into(),
                    kind: "ground".into(),
                    thin: false,
                    diameter_m: None,
                },
                Primitive {
                    id: 1,
                    name: "pole1".into(),
                    kind: "pole".into(),
                    thin: true,
                    diameter_m: Some(0.012),
                },
            ],
            scans: vec![
                (
                    "scan1.ply".into(),
                    vec![
                        PointLabel {
                            primitive: 0,
                            normal: [0.0, 0.0, 1.0],
                        },
                        PointLabel {
                            primitive: 1,
                            normal: [0.6, -0.8, 0.0],
                        },
                    ],
                ),
                ("scan2.ply".into(), vec![]),
            ],
        }
    }

    #[test]
    fn round_trip() {
        let dir = tempfile::tempdir().expect("known answer");
        let p = dir.path().join(SCAN_LABELS_FILE);
        write_scan_labels(&p, &sample()).expect("known answer");
        let back = read_scan_labels(&p).expect("known answer");
        assert_eq!(back, sample());
        assert_eq!(
            back.scan("scan1.ply").expect("known answer")[1].primitive,
            1
        );
        assert!(back.scan("scan3.ply").is_none());
    }

    #[test]
    fn malformed_and_truncated_name_file_and_line() {
        let p = Path::new("/x/scan_labels.txt");
        let good = "primitives 1\n0 ground ground 0 -\nscan scan1.ply 2\n0 0 0 1\n0 0 0 1\n";
        assert_eq!(
            parse_scan_labels(good.as_bytes(), p)
                .expect("known answer")
                .scans[0]
                .1
                .len(),
            2
        );
        let cases: [(&str, IoErrorKind, usize); 7] = [
            // the last point line missing
            (
                "primitives 1\n0 ground ground 0 -\nscan scan1.ply 2\n0 0 0 1\n",
                IoErrorKind::Truncated,
                4,
            ),
            // a primitive line missing
            (
                "primitives 2\n0 ground ground 0 -\n",
                IoErrorKind::Truncated,
                2,
            ),
            ("primitive 1\n", IoErrorKind::Parse, 1),
            ("primitives 1\n0 ground ground 2 -\n", IoErrorKind::Parse, 2),
            (
                "primitives 1\n0 ground ground 0 -\nscan scan1.ply 1\n0 0 nan 1\n",
                IoErrorKind::Parse,
                4,
            ),
            (
                "primitives 1\n0 ground ground 0 -\nscan scan1.ply 1\n1 0 0 1\n",
                IoErrorKind::InvalidValue,
                4,
            ),
            (
                "primitives 1\n0 ground ground 0 -\nscan scan1.ply 99999\n0 0 0 1\n",
                IoErrorKind::Truncated,
                3,
            ),
        ];
        for (text, kind, line) in cases {
            let e = parse_scan_labels(text.as_bytes(), p).expect_err("must fail");
            assert_eq!(e.kind(), kind, "{text:?}: {e}");
            assert_eq!(e.line(), Some(line), "{text:?}: {e}");
            assert!(
                e.to_string()
                    .starts_with(&format!("/x/scan_labels.txt:{line}: ")),
                "{e}"
            );
        }
    }

    #[test]
    fn writer_refuses_names_with_spaces() {
        let dir = tempfile::tempdir().expect("known answer");
        let p = dir.path().join(SCAN_LABELS_FILE);
        let mut l = sample();
        l.primitives[0].name = "two words".into();
        assert_eq!(
            write_scan_labels(&p, &l).expect_err("must fail").kind(),
            IoErrorKind::InvalidValue
        );
        assert!(!p.exists());
        // ids out of order would silently relabel the points
        let mut l = sample();
        l.primitives[0].id = 5;
        assert_eq!(
            write_scan_labels(&p, &l).expect_err("must fail").kind(),
            IoErrorKind::InvalidValue
        );
        assert!(!p.exists());
    }
}
