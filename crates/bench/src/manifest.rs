//! `MANIFEST.toml`: the scenes × configurations of a benchmark.
//!
//! ```toml
//! # paths are relative to the manifest's folder
//! tolerances = [0.01, 0.02, 0.05]   # optional: ETH3D tolerances in metres (eval's default list)
//! rank-tolerance = 0.02             # optional: the leaderboard's order (0.02 if listed, else the first)
//!
//! [[scene]]
//! path = "scenes/boxes"             # a scene in ETH3D layout
//! name = "boxes"                    # optional: the folder's name
//! gt = "scenes/boxes/scan_alignment.mlp"   # optional: the scene's own scan alignment
//! calibration = "..."               # optional: as `reconstruct --calibration`
//!
//! [[config]]
//! name = "entropy-15"
//! # any option of `retrofit reconstruct`, named as its flag without the dashes
//! mode = "sparse"
//! selector = "entropy"
//! fraction = 0.15
//! refine-radius = 3                 # `refine_radius` is the same key
//! ```
//!
//! Parsing ([`Manifest::parse`]) checks the structure, the names (letters, digits, `.`, `_`, `-`,
//! no `__`, unique) and the tolerances, and keeps the line of every scene, configuration and
//! option, so that the caller, which knows the reconstruction's options and can open the
//! scenes, reports its own findings at the right line too ([`Manifest::error`]).

use crate::error::{BenchError, Result};
use serde::Deserialize;
use std::collections::{BTreeMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// ETH3D tolerances when the manifest gives none: `retrofit eval`'s default list.
pub const DEFAULT_TOLERANCES: [f64; 6] = [0.01, 0.02, 0.05, 0.1, 0.2, 0.5];

/// The default ranking tolerance, where the manifest lists it (the ETH3D website's default).
pub const DEFAULT_RANK_TOLERANCE: f64 = 0.02;

/// A parsed manifest.
#[derive(Debug, Clone, PartialEq)]
pub struct Manifest {
    /// The manifest's path, as given (for messages).
    pub path: PathBuf,
    pub tolerances: Vec<f64>,
    pub rank_tolerance: f64,
    pub scenes: Vec<SceneEntry>,
    pub configs: Vec<ConfigEntry>,
}

/// One `[[scene]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneEntry {
    pub name: String,
    /// The scene's folder, relative paths resolved against the manifest's folder.
    pub path: PathBuf,
    /// The GT scans' `.mlp`, if the manifest names one (else the scene's own).
    pub gt: Option<PathBuf>,
    /// A calibration folder, if the manifest names one.
    pub calibration: Option<PathBuf>,
    /// The line of the `[[scene]]` table's `path`.
    pub line: usize,
    /// `path`, `gt` and `calibration` as written (the fingerprint's input: stable when the
    /// manifest is read from another working directory).
    written: String,
}

/// One `[[config]]`: a name and reconstruction options.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigEntry {
    pub name: String,
    /// The line of its `name`.
    pub line: usize,
    /// The options in manifest order, keys with `_` written as `-`.
    pub options: Vec<ConfigOption>,
}

/// One option of a configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigOption {
    /// The flag name without dashes (`refine-radius`).
    pub key: String,
    pub value: OptionValue,
    pub line: usize,
}

/// An option's value.
#[derive(Debug, Clone, PartialEq)]
pub enum OptionValue {
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    /// A list, given on the command line comma-separated (`depth-range = [0.5, 8.0]`).
    List(Vec<OptionValue>),
}

impl fmt::Display for OptionValue {
    /// The value as a command-line argument.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Bool(b) => write!(f, "{b}"),
            Self::Int(i) => write!(f, "{i}"),
            Self::Float(x) => write!(f, "{x}"),
            Self::Str(s) => f.write_str(s),
            Self::List(v) => {
                for (i, x) in v.iter().enumerate() {
                    if i > 0 {
                        f.write_str(",")?;
                    }
                    x.fmt(f)?;
                }
                Ok(())
            }
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct RawManifest {
    tolerances: Option<Spanned<Vec<f64>>>,
    rank_tolerance: Option<Spanned<f64>>,
    #[serde(default)]
    scene: Vec<Spanned<RawScene>>,
    #[serde(default)]
    config: Vec<Spanned<BTreeMap<Spanned<String>, Spanned<toml::Value>>>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScene {
    path: Spanned<String>,
    name: Option<Spanned<String>>,
    gt: Option<Spanned<String>>,
    calibration: Option<Spanned<String>>,
}

/// 1-based line of byte offset `at` in `text`.
fn line_of(text: &str, at: usize) -> usize {
    let at = at.min(text.len());
    1 + text.as_bytes()[..at]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}

/// Why `name` cannot name a scene or a configuration (it becomes part of a file name,
/// `<scene>__<config>.json`), if it cannot.
pub fn check_name(name: &str) -> Option<String> {
    if name.is_empty() {
        return Some("the name is empty".into());
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-')))
    {
        return Some(format!(
            "{name:?} has the character {c:?}: use letters, digits, '.', '_' and '-'"
        ));
    }
    if name.starts_with('.') {
        return Some(format!("{name:?} starts with '.'"));
    }
    if name.contains("__") {
        return Some(format!(
            "{name:?} contains \"__\", which separates the scene from the configuration in result names"
        ));
    }
    None
}

impl Manifest {
    /// Parse the text of the manifest at `path` (used for messages and to resolve relative
    /// paths; nothing is read from disk).
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let err = |line: usize, message: String| BenchError::Manifest {
            path: path.to_path_buf(),
            line,
            message,
        };
        let at = |span: std::ops::Range<usize>| line_of(text, span.start);
        let raw: RawManifest = toml::from_str(text).map_err(|e| {
            let line = e.span().map_or(1, &at);
            err(line, e.message().trim().to_string())
        })?;
        let base = path.parent().unwrap_or(Path::new(""));
        let resolve = |p: &str| {
            let p = Path::new(p);
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                base.join(p)
            }
        };

        let (tolerances, tol_line) = match &raw.tolerances {
            Some(t) => (t.get_ref().clone(), at(t.span())),
            None => (DEFAULT_TOLERANCES.to_vec(), 1),
        };
        if tolerances.is_empty() {
            return Err(err(tol_line, "tolerances: the list is empty".into()));
        }
        if let Some(t) = tolerances.iter().find(|t| !(t.is_finite() && **t > 0.0)) {
            return Err(err(
                tol_line,
                format!("tolerances: {t} is not a positive length"),
            ));
        }
        if tolerances.windows(2).any(|w| w[0] >= w[1]) {
            return Err(err(
                tol_line,
                "tolerances: the list must be strictly ascending".into(),
            ));
        }
        let rank_tolerance = match &raw.rank_tolerance {
            Some(r) => {
                let t = *r.get_ref();
                if !tolerances.contains(&t) {
                    return Err(err(
                        at(r.span()),
                        format!("rank-tolerance {t} is not one of the tolerances {tolerances:?}"),
                    ));
                }
                t
            }
            None if tolerances.contains(&DEFAULT_RANK_TOLERANCE) => DEFAULT_RANK_TOLERANCE,
            None => tolerances[0],
        };

        if raw.scene.is_empty() {
            return Err(err(1, "no [[scene]]: the manifest lists no scene".into()));
        }
        if raw.config.is_empty() {
            return Err(err(
                1,
                "no [[config]]: the manifest lists no configuration".into(),
            ));
        }

        let mut scenes = Vec::with_capacity(raw.scene.len());
        let mut names = HashSet::new();
        for s in &raw.scene {
            let s = s.get_ref();
            let line = at(s.path.span());
            let (name, name_line) = match &s.name {
                Some(n) => (n.get_ref().clone(), at(n.span())),
                None => (
                    Path::new(s.path.get_ref())
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default(),
                    line,
                ),
            };
            if let Some(why) = check_name(&name) {
                let hint = if s.name.is_none() {
                    " (the scene's folder name; give it a `name`)"
                } else {
                    ""
                };
                return Err(err(name_line, format!("scene name {why}{hint}")));
            }
            if !names.insert(name.clone()) {
                return Err(err(
                    name_line,
                    format!("a second scene named {name:?}: names must be unique"),
                ));
            }
            let opt = |o: &Option<Spanned<String>>| o.as_ref().map(|p| p.get_ref().clone());
            scenes.push(SceneEntry {
                name,
                path: resolve(s.path.get_ref()),
                gt: s.gt.as_ref().map(|p| resolve(p.get_ref())),
                calibration: s.calibration.as_ref().map(|p| resolve(p.get_ref())),
                line,
                written: format!(
                    "path={:?} gt={:?} calibration={:?}",
                    s.path.get_ref(),
                    opt(&s.gt),
                    opt(&s.calibration)
                ),
            });
        }

        let mut configs = Vec::with_capacity(raw.config.len());
        let mut names = HashSet::new();
        for c in &raw.config {
            let table_line = at(c.span());
            let mut entries: Vec<_> = c.get_ref().iter().collect();
            entries.sort_by_key(|(k, _)| k.span().start);
            let mut name = None;
            let mut options: Vec<ConfigOption> = Vec::new();
            for (k, v) in entries {
                let line = at(k.span());
                let key = k.get_ref().replace('_', "-");
                if key == "name" {
                    match v.get_ref() {
                        toml::Value::String(s) => name = Some((s.clone(), line)),
                        other => {
                            return Err(err(
                                line,
                                format!(
                                    "a configuration's name is a string, not {}",
                                    other.type_str()
                                ),
                            ));
                        }
                    }
                    continue;
                }
                if let Some(prev) = options.iter().find(|o| o.key == key) {
                    return Err(err(
                        line,
                        format!(
                            "option {key:?} is given twice (also at line {}; `_` and `-` are the same)",
                            prev.line
                        ),
                    ));
                }
                let value = convert(v.get_ref())
                    .map_err(|why| err(line, format!("option {key:?}: {why}")))?;
                options.push(ConfigOption { key, value, line });
            }
            let (name, line) = name.ok_or_else(|| {
                err(
                    table_line,
                    "a [[config]] without a name: give it `name = \"...\"`".into(),
                )
            })?;
            if let Some(why) = check_name(&name) {
                return Err(err(line, format!("configuration name {why}")));
            }
            if !names.insert(name.clone()) {
                return Err(err(
                    line,
                    format!("a second configuration named {name:?}: names must be unique"),
                ));
            }
            configs.push(ConfigEntry {
                name,
                line,
                options,
            });
        }
        Ok(Self {
            path: path.to_path_buf(),
            tolerances,
            rank_tolerance,
            scenes,
            configs,
        })
    }

    /// An error at `line` of this manifest.
    pub fn error(&self, line: usize, message: impl Into<String>) -> BenchError {
        BenchError::Manifest {
            path: self.path.clone(),
            line,
            message: message.into(),
        }
    }

    /// Every (scene, configuration) pair, scenes outer, in manifest order.
    pub fn pairs(&self) -> Vec<(usize, usize)> {
        (0..self.scenes.len())
            .flat_map(|s| (0..self.configs.len()).map(move |c| (s, c)))
            .collect()
    }

    /// What a result of (`scene`, `config`) depends on, hashed: the scene's entry as written,
    /// the configuration's options (order-independent) and the tolerances. A result whose
    /// fingerprint differs was made from another manifest and is run again.
    pub fn fingerprint(&self, scene: usize, config: usize) -> String {
        let s = &self.scenes[scene];
        let c = &self.configs[config];
        let mut opts: Vec<String> = c
            .options
            .iter()
            .map(|o| format!("{}={:?}", o.key, o.value))
            .collect();
        opts.sort();
        let canon = format!(
            "scene={:?} {} | config={:?} {} | tolerances={:?}",
            s.name,
            s.written,
            c.name,
            opts.join(" "),
            self.tolerances
        );
        format!("{:016x}", fnv1a(canon.as_bytes()))
    }
}

/// The result name of a pair: `<scene>__<config>`.
pub fn pair_key(scene: &str, config: &str) -> String {
    format!("{scene}__{config}")
}

/// 64-bit FNV-1a (a fixed, documented hash: the fingerprints must not change between builds).
fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn convert(v: &toml::Value) -> std::result::Result<OptionValue, String> {
    Ok(match v {
        toml::Value::Boolean(b) => OptionValue::Bool(*b),
        toml::Value::Integer(i) => OptionValue::Int(*i),
        toml::Value::Float(x) => OptionValue::Float(*x),
        toml::Value::String(s) => OptionValue::Str(s.clone()),
        toml::Value::Array(a) => OptionValue::List(
            a.iter()
                .map(|x| match x {
                    toml::Value::Array(_) | toml::Value::Table(_) => {
                        Err("a list of lists or tables is not an option value".to_string())
                    }
                    x => convert(x),
                })
                .collect::<std::result::Result<_, _>>()?,
        ),
        other => return Err(format!("a {} is not an option value", other.type_str())),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const GOOD: &str = r#"# a benchmark
tolerances = [0.01, 0.02, 0.05]

[[scene]]
path = "scenes/boxes"

[[scene]]
name = "thin-1"
path = "/abs/thin"
gt = "gt/thin.mlp"

[[config]]
name = "sparse-15"
mode = "sparse"
selector = "entropy"
fraction = 0.15
refine_radius = 3
depth-range = [0.5, 8.0]
align-centres-only = true

[[config]]
name = "coarse"
mode = "coarse"
"#;

    fn parse(text: &str) -> Result<Manifest> {
        Manifest::parse(text, Path::new("bench/MANIFEST.toml"))
    }

    fn line_and_message(text: &str) -> (usize, String) {
        match parse(text).unwrap_err() {
            BenchError::Manifest { line, message, .. } => (line, message),
            other => panic!("not a manifest error: {other}"),
        }
    }

    #[test]
    fn parses_scenes_configs_and_lines() {
        let m = parse(GOOD).unwrap();
        assert_eq!(m.tolerances, vec![0.01, 0.02, 0.05]);
        assert_eq!(m.rank_tolerance, 0.02);
        assert_eq!(m.scenes.len(), 2);
        assert_eq!(m.scenes[0].name, "boxes");
        assert_eq!(m.scenes[0].path, Path::new("bench/scenes/boxes"));
        assert_eq!(m.scenes[0].line, 5);
        assert_eq!(m.scenes[1].name, "thin-1");
        assert_eq!(m.scenes[1].path, Path::new("/abs/thin"));
        assert_eq!(
            m.scenes[1].gt.as_deref(),
            Some(Path::new("bench/gt/thin.mlp"))
        );
        let c = &m.configs[0];
        assert_eq!((c.name.as_str(), c.line), ("sparse-15", 13));
        let keys: Vec<(&str, usize, String)> = c
            .options
            .iter()
            .map(|o| (o.key.as_str(), o.line, o.value.to_string()))
            .collect();
        assert_eq!(
            keys,
            vec![
                ("mode", 14, "sparse".into()),
                ("selector", 15, "entropy".into()),
                ("fraction", 16, "0.15".into()),
                ("refine-radius", 17, "3".into()),
                ("depth-range", 18, "0.5,8".into()),
                ("align-centres-only", 19, "true".into()),
            ]
        );
        assert_eq!(m.pairs().len(), 4);
        assert_eq!(m.pairs()[1], (0, 1));
    }

    #[test]
    fn defaults_for_tolerances_and_ranking() {
        let m = parse("[[scene]]\npath = \"a\"\n[[config]]\nname = \"x\"\n").unwrap();
        assert_eq!(m.tolerances, DEFAULT_TOLERANCES.to_vec());
        assert_eq!(m.rank_tolerance, 0.02);
        let m =
            parse("tolerances = [0.1, 0.2]\n[[scene]]\npath = \"a\"\n[[config]]\nname = \"x\"\n")
                .unwrap();
        assert_eq!(m.rank_tolerance, 0.1);
    }

    #[test]
    fn fingerprints_follow_the_inputs_not_their_order() {
        let m = parse(GOOD).unwrap();
        let f = m.fingerprint(0, 0);
        assert_eq!(f.len(), 16);
        assert_ne!(f, m.fingerprint(0, 1));
        assert_ne!(f, m.fingerprint(1, 0));
        // the same options in another order, `_` for `-`: the same fingerprint
        let reordered = GOOD.replace(
            "mode = \"sparse\"\nselector = \"entropy\"",
            "selector = \"entropy\"\nmode = \"sparse\"",
        );
        assert_ne!(reordered, GOOD);
        assert_eq!(parse(&reordered).unwrap().fingerprint(0, 0), f);
        // another value: another fingerprint
        let other = GOOD.replace("fraction = 0.15", "fraction = 0.2");
        assert_ne!(parse(&other).unwrap().fingerprint(0, 0), f);
        let tol = GOOD.replace("0.05]", "0.1]");
        assert_ne!(parse(&tol).unwrap().fingerprint(0, 0), f);
        // fixed hash: this value must not change between builds
        assert_eq!(format!("{:016x}", fnv1a(b"retrofit")), "795f5b72d9b43db6");
    }

    #[test]
    fn errors_name_the_line() {
        // an unknown top-level key
        let (line, msg) = line_and_message("tolerances = [0.01]\nmystery = 3\n");
        assert_eq!(line, 2, "{msg}");
        assert!(msg.contains("mystery"), "{msg}");
        // an unknown scene field
        let (line, msg) = line_and_message("[[scene]]\npath = \"a\"\npaht = \"b\"\n");
        assert_eq!(line, 3, "{msg}");
        assert!(msg.contains("paht"), "{msg}");
        // a scene without path
        let (line, msg) = line_and_message("[[config]]\nname = \"x\"\n[[scene]]\nname = \"a\"\n");
        assert!(msg.contains("path"), "{msg}");
        assert!((3..=4).contains(&line), "line {line}: {msg}");
        // bad TOML
        let (line, _) = line_and_message("[[scene]]\npath = \"a\"\nfraction = = 2\n");
        assert_eq!(line, 3);
        // duplicate names
        let dup =
            "[[scene]]\npath = \"a/x\"\n[[scene]]\npath = \"b/x\"\n[[config]]\nname = \"c\"\n";
        let (line, msg) = line_and_message(dup);
        assert_eq!(line, 4, "{msg}");
        assert!(msg.contains("unique"));
        let dup = "[[scene]]\npath = \"a\"\n[[config]]\nname = \"c\"\n[[config]]\nname = \"c\"\n";
        assert_eq!(line_and_message(dup).0, 6);
        // an option twice, once as snake case
        let twice = "[[scene]]\npath = \"a\"\n[[config]]\nname = \"c\"\nrefine-radius = 2\nrefine_radius = 3\n";
        let (line, msg) = line_and_message(twice);
        assert_eq!(line, 6, "{msg}");
        assert!(msg.contains("line 5"), "{msg}");
        // a table as an option value
        let table = "[[scene]]\npath = \"a\"\n[[config]]\nname = \"c\"\nmode = { a = 1 }\n";
        assert_eq!(line_and_message(table).0, 5);
        // a config without a name
        let (line, msg) =
            line_and_message("[[scene]]\npath = \"a\"\n[[config]]\nmode = \"coarse\"\n");
        assert!(msg.contains("without a name"), "{msg}");
        assert!((3..=4).contains(&line), "line {line}");
        // bad names
        let (line, msg) =
            line_and_message("[[scene]]\npath = \"a\"\n[[config]]\nname = \"a__b\"\n");
        assert_eq!(line, 4);
        assert!(msg.contains("__"));
        let (line, msg) =
            line_and_message("[[scene]]\npath = \"my scene\"\n[[config]]\nname = \"c\"\n");
        assert_eq!(line, 2);
        assert!(msg.contains("give it a `name`"), "{msg}");
        // tolerances
        let (line, msg) = line_and_message("\ntolerances = [0.02, 0.01]\n");
        assert_eq!(line, 2);
        assert!(msg.contains("ascending"));
        let (line, msg) = line_and_message("tolerances = [0.01]\nrank-tolerance = 0.03\n");
        assert_eq!(line, 2);
        assert!(msg.contains("not one of the tolerances"), "{msg}");
        // nothing to do
        assert!(
            line_and_message("[[config]]\nname = \"c\"\n")
                .1
                .contains("no [[scene]]")
        );
        assert!(
            line_and_message("[[scene]]\npath = \"a\"\n")
                .1
                .contains("no [[config]]")
        );
        // the message names the file
        let e = parse("mystery = 1\n").unwrap_err().to_string();
        assert!(e.starts_with("bench/MANIFEST.toml:1: "), "{e}");
    }

    #[test]
    fn manifest_errors_from_the_caller() {
        let m = parse(GOOD).unwrap();
        let e = m.error(m.configs[0].options[0].line, "unknown option \"mode\"");
        assert_eq!(
            e.to_string(),
            "bench/MANIFEST.toml:14: unknown option \"mode\""
        );
    }
}
