//! Shard specs: `--shard I/N` (0-based index `I` of `N` shards) or `--shard auto`, which reads
//! the index and count from the scheduler that started the process.
//!
//! `auto` looks, in this order, at
//! - a **Slurm array job**: `SLURM_ARRAY_TASK_ID`, with the count from `SLURM_ARRAY_TASK_COUNT`
//!   or from `SLURM_ARRAY_TASK_MIN` / `SLURM_ARRAY_TASK_MAX` (and `SLURM_ARRAY_TASK_STEP`, 1 if
//!   unset). The index is `(ID − MIN) / STEP`, so `--array=0-2`, `--array=1-3` and
//!   `--array=0-8:4` all give shards 0, 1, 2 of 3. An array that is not one evenly stepped range
//!   (`--array=1,4,5`) is refused: its tasks cannot be numbered 0..N from the variables;
//! - a **Kubernetes Indexed Job**: `JOB_COMPLETION_INDEX`, with the count given by the caller
//!   (the Job's `completions`, which Kubernetes does not put in the environment; the CLI's
//!   `--shard-count`).
//!
//! The environment is an explicit argument ([`Env`]), so that resolving a spec is a pure function.

use crate::error::{BenchError, Result};
use std::collections::HashMap;
use std::fmt;
use std::str::FromStr;

/// The process environment as a map (the CLI passes `std::env::vars().collect()`).
pub type Env = HashMap<String, String>;

/// One shard: the `index`-th (0-based) of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shard {
    index: usize,
    count: usize,
}

impl Shard {
    /// Shard `index` of `count`; `count` ≥ 1 and `index` < `count`.
    pub fn new(index: usize, count: usize) -> Result<Self> {
        let spec = format!("{index}/{count}");
        if count == 0 {
            return Err(BenchError::ShardSpec {
                spec,
                reason: "the shard count N must be at least 1".into(),
            });
        }
        if index >= count {
            return Err(BenchError::ShardSpec {
                spec,
                reason: format!(
                    "the shard index {index} is out of range: shards are numbered 0 to {} (I/N is 0-based)",
                    count - 1
                ),
            });
        }
        Ok(Self { index, count })
    }

    /// The whole job in one process: shard 0 of 1.
    pub fn whole() -> Self {
        Self { index: 0, count: 1 }
    }

    /// 0-based index.
    pub fn index(&self) -> usize {
        self.index
    }

    /// Number of shards.
    pub fn count(&self) -> usize {
        self.count
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// What `--shard` says: a fixed shard, or "ask the scheduler".
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShardSpec {
    Fixed(Shard),
    Auto,
}

impl FromStr for ShardSpec {
    type Err = BenchError;

    fn from_str(s: &str) -> Result<Self> {
        let t = s.trim();
        if t.eq_ignore_ascii_case("auto") {
            return Ok(Self::Auto);
        }
        let bad = |reason: String| BenchError::ShardSpec {
            spec: s.to_string(),
            reason,
        };
        let (i, n) = t
            .split_once('/')
            .ok_or_else(|| bad("expected I/N (e.g. 0/4) or auto".into()))?;
        let parse = |x: &str, what: &str| {
            x.trim()
                .parse::<usize>()
                .map_err(|_| bad(format!("{what} {x:?} is not a non-negative integer")))
        };
        let (i, n) = (parse(i, "the index")?, parse(n, "the count")?);
        Shard::new(i, n).map(Self::Fixed).map_err(|e| match e {
            BenchError::ShardSpec { reason, .. } => bad(reason),
            other => other,
        })
    }
}

impl fmt::Display for ShardSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Fixed(s) => s.fmt(f),
            Self::Auto => f.write_str("auto"),
        }
    }
}

/// Where a resolved shard came from (for the log).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShardSource {
    Flag,
    Slurm,
    Kubernetes,
}

impl fmt::Display for ShardSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Flag => "--shard",
            Self::Slurm => "Slurm array job",
            Self::Kubernetes => "Kubernetes Indexed Job",
        })
    }
}

impl ShardSpec {
    /// The shard this process runs. `count_flag` is the shard count given on the command line
    /// (`--shard-count`): required for a Kubernetes Indexed Job, and checked against Slurm's count
    /// when both are given.
    pub fn resolve(&self, env: &Env, count_flag: Option<usize>) -> Result<(Shard, ShardSource)> {
        match self {
            Self::Fixed(s) => {
                if let Some(n) = count_flag.filter(|n| *n != s.count()) {
                    return Err(BenchError::ShardSpec {
                        spec: s.to_string(),
                        reason: format!("--shard-count {n} disagrees with the count {}", s.count()),
                    });
                }
                Ok((*s, ShardSource::Flag))
            }
            Self::Auto => resolve_auto(env, count_flag),
        }
    }
}

fn var<'a>(env: &'a Env, name: &str) -> Option<&'a str> {
    env.get(name).map(|s| s.trim()).filter(|s| !s.is_empty())
}

fn int(env: &Env, name: &str) -> Result<Option<i64>> {
    var(env, name)
        .map(|v| {
            v.parse::<i64>()
                .map_err(|_| BenchError::ShardEnv(format!("{name}={v:?} is not an integer")))
        })
        .transpose()
}

fn resolve_auto(env: &Env, count_flag: Option<usize>) -> Result<(Shard, ShardSource)> {
    if let Some(id) = int(env, "SLURM_ARRAY_TASK_ID")? {
        let shard = slurm(env, id)?;
        if let Some(n) = count_flag.filter(|n| *n != shard.count()) {
            return Err(BenchError::ShardEnv(format!(
                "--shard-count {n} disagrees with the Slurm array's {} tasks",
                shard.count()
            )));
        }
        return Ok((shard, ShardSource::Slurm));
    }
    if let Some(v) = var(env, "JOB_COMPLETION_INDEX") {
        let index: usize = v.parse().map_err(|_| {
            BenchError::ShardEnv(format!(
                "JOB_COMPLETION_INDEX={v:?} is not a non-negative integer"
            ))
        })?;
        let count = count_flag.ok_or_else(|| {
            BenchError::ShardEnv(
                "a Kubernetes Indexed Job (JOB_COMPLETION_INDEX is set) needs the shard count: \
                 pass --shard-count with the Job's completions"
                    .into(),
            )
        })?;
        let shard = Shard::new(index, count).map_err(|e| {
            BenchError::ShardEnv(format!(
                "JOB_COMPLETION_INDEX={index} with --shard-count {count}: {}",
                match e {
                    BenchError::ShardSpec { reason, .. } => reason,
                    other => other.to_string(),
                }
            ))
        })?;
        return Ok((shard, ShardSource::Kubernetes));
    }
    Err(BenchError::ShardEnv(
        "no scheduler found: neither a Slurm array job (SLURM_ARRAY_TASK_ID) nor a Kubernetes \
         Indexed Job (JOB_COMPLETION_INDEX) is in the environment; pass --shard I/N instead"
            .into(),
    ))
}

fn slurm(env: &Env, id: i64) -> Result<Shard> {
    let count = int(env, "SLURM_ARRAY_TASK_COUNT")?;
    let min = int(env, "SLURM_ARRAY_TASK_MIN")?;
    let max = int(env, "SLURM_ARRAY_TASK_MAX")?;
    let step = int(env, "SLURM_ARRAY_TASK_STEP")?.unwrap_or(1);
    let bad = |m: String| BenchError::ShardEnv(format!("Slurm array task {id}: {m}"));
    if step < 1 {
        return Err(bad(format!("SLURM_ARRAY_TASK_STEP={step} is not positive")));
    }
    // the range's count, where MIN and MAX are known
    let range = match (min, max) {
        (Some(lo), Some(hi)) if hi >= lo && (hi - lo) % step == 0 => {
            Some((lo, (hi - lo) / step + 1))
        }
        (Some(lo), Some(hi)) => {
            return Err(bad(format!(
                "SLURM_ARRAY_TASK_MIN={lo} and SLURM_ARRAY_TASK_MAX={hi} are not a range with step {step}"
            )));
        }
        _ => None,
    };
    let (lo, n) = match (range, count) {
        (Some((lo, n)), Some(c)) if c != n => {
            return Err(bad(format!(
                "the array has {c} tasks (SLURM_ARRAY_TASK_COUNT) but spans {n} steps from {lo} to {} \
                 (SLURM_ARRAY_TASK_MIN/MAX): it is not one evenly stepped range; submit it as --array=0-{}",
                max.unwrap_or(lo),
                c - 1
            )));
        }
        (Some((lo, n)), _) => (lo, n),
        (None, Some(c)) => (min.unwrap_or(0), c),
        (None, None) => {
            return Err(bad(
                "neither SLURM_ARRAY_TASK_COUNT nor SLURM_ARRAY_TASK_MIN/MAX is set: the shard count is unknown"
                    .into(),
            ));
        }
    };
    let offset = id - lo;
    if offset < 0 || offset % step != 0 || offset / step >= n {
        return Err(bad(format!(
            "the task is not in the array's range (first {lo}, step {step}, {n} tasks)"
        )));
    }
    let (index, count) = (
        usize::try_from(offset / step).map_err(|_| bad("index out of range".into()))?,
        usize::try_from(n).map_err(|_| bad(format!("task count {n} is not positive")))?,
    );
    Shard::new(index, count).map_err(|e| bad(e.to_string()))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn env(pairs: &[(&str, &str)]) -> Env {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    fn fixed(s: &str) -> Result<Shard> {
        match s.parse::<ShardSpec>()? {
            ShardSpec::Fixed(s) => Ok(s),
            ShardSpec::Auto => panic!("{s} parsed as auto"),
        }
    }

    #[test]
    fn parses_fixed_and_auto() {
        assert_eq!(fixed("0/1").unwrap(), Shard::whole());
        assert_eq!(fixed(" 2/3 ").unwrap(), Shard::new(2, 3).unwrap());
        assert_eq!("auto".parse::<ShardSpec>().unwrap(), ShardSpec::Auto);
        assert_eq!("AUTO".parse::<ShardSpec>().unwrap(), ShardSpec::Auto);
        assert_eq!(Shard::new(4, 7).unwrap().to_string(), "4/7");
    }

    #[test]
    fn bad_specs_say_why() {
        let msg = |s: &str| fixed(s).unwrap_err().to_string();
        assert!(msg("3/3").contains("out of range"), "{}", msg("3/3"));
        assert!(msg("3/3").contains("0 to 2"));
        assert!(msg("0/0").contains("at least 1"), "{}", msg("0/0"));
        assert!(msg("-1/3").contains("not a non-negative integer"));
        assert!(msg("1of3").contains("expected I/N"));
        assert!(msg("a/3").contains("\"a\""));
        assert!(msg("").contains("expected I/N"));
    }

    #[test]
    fn fixed_ignores_the_environment_but_checks_the_count_flag() {
        let e = env(&[
            ("SLURM_ARRAY_TASK_ID", "5"),
            ("SLURM_ARRAY_TASK_COUNT", "9"),
        ]);
        let spec: ShardSpec = "1/2".parse().unwrap();
        assert_eq!(
            spec.resolve(&e, None).unwrap(),
            (Shard::new(1, 2).unwrap(), ShardSource::Flag)
        );
        assert!(spec.resolve(&e, Some(3)).is_err());
    }

    #[test]
    fn slurm_count_or_min_max() {
        let r = |pairs: &[(&str, &str)]| ShardSpec::Auto.resolve(&env(pairs), None);
        let s = |i, n| (Shard::new(i, n).unwrap(), ShardSource::Slurm);
        // as Slurm 22.05 sets them for --array=0-2 (docs/slurm-local.md)
        let full = [
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "2"),
        ];
        assert_eq!(r(&full).unwrap(), s(1, 3));
        assert_eq!(
            r(&[
                ("SLURM_ARRAY_TASK_ID", "2"),
                ("SLURM_ARRAY_TASK_COUNT", "3")
            ])
            .unwrap(),
            s(2, 3)
        );
        // --array=1-3: 1-based ids
        let one_based = [
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_MAX", "3"),
        ];
        assert_eq!(r(&one_based).unwrap(), s(2, 3));
        // --array=0-8:4
        let stepped = [
            ("SLURM_ARRAY_TASK_ID", "4"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "8"),
            ("SLURM_ARRAY_TASK_STEP", "4"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ];
        assert_eq!(r(&stepped).unwrap(), s(1, 3));
        // the count flag agrees or is refused
        assert!(ShardSpec::Auto.resolve(&env(&full), Some(3)).is_ok());
        let e = ShardSpec::Auto.resolve(&env(&full), Some(4)).unwrap_err();
        assert!(e.to_string().contains("disagrees"), "{e}");
    }

    #[test]
    fn slurm_inconsistent_arrays_are_refused() {
        let r = |pairs: &[(&str, &str)]| {
            ShardSpec::Auto
                .resolve(&env(pairs), None)
                .unwrap_err()
                .to_string()
        };
        // --array=1,4,5: three tasks spanning 1..5
        let holes = r(&[
            ("SLURM_ARRAY_TASK_ID", "4"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_MAX", "5"),
        ]);
        assert!(holes.contains("not one evenly stepped range"), "{holes}");
        let no_count = r(&[("SLURM_ARRAY_TASK_ID", "0")]);
        assert!(no_count.contains("count is unknown"), "{no_count}");
        let outside = r(&[
            ("SLURM_ARRAY_TASK_ID", "7"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "2"),
        ]);
        assert!(outside.contains("not in the array's range"), "{outside}");
        let garbage = r(&[
            ("SLURM_ARRAY_TASK_ID", "x"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]);
        assert!(garbage.contains("SLURM_ARRAY_TASK_ID=\"x\""), "{garbage}");
    }

    #[test]
    fn kubernetes_needs_the_count_flag() {
        let e = env(&[("JOB_COMPLETION_INDEX", "2")]);
        assert_eq!(
            ShardSpec::Auto.resolve(&e, Some(3)).unwrap(),
            (Shard::new(2, 3).unwrap(), ShardSource::Kubernetes)
        );
        let missing = ShardSpec::Auto.resolve(&e, None).unwrap_err().to_string();
        assert!(missing.contains("--shard-count"), "{missing}");
        let out = ShardSpec::Auto
            .resolve(&e, Some(2))
            .unwrap_err()
            .to_string();
        assert!(out.contains("out of range"), "{out}");
        let zero = ShardSpec::Auto
            .resolve(&e, Some(0))
            .unwrap_err()
            .to_string();
        assert!(zero.contains("at least 1"), "{zero}");
    }

    #[test]
    fn auto_without_a_scheduler_is_a_clear_error() {
        let e = env(&[("HOME", "/root"), ("SLURM_JOB_ID", "12")]);
        let msg = ShardSpec::Auto.resolve(&e, None).unwrap_err().to_string();
        assert!(msg.contains("no scheduler found"), "{msg}");
        assert!(msg.contains("SLURM_ARRAY_TASK_ID") && msg.contains("JOB_COMPLETION_INDEX"));
        // an empty variable counts as unset
        let empty = env(&[("SLURM_ARRAY_TASK_ID", ""), ("JOB_COMPLETION_INDEX", " ")]);
        assert!(ShardSpec::Auto.resolve(&empty, Some(2)).is_err());
    }
}
