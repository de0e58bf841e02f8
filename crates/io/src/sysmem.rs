//! The memory this process may still allocate: the one place every memory guard (`eval`,
//! `reconstruct`) asks. It is the smallest of
//! - `MemAvailable` of `/proc/meminfo` (what the system can give without swapping),
//! - `RLIMIT_AS` less the address space in use (`VmSize` of `/proc/self/status`),
//! - `RLIMIT_DATA` less the data in use (`VmData`),
//! - for the process's cgroup and each of its ancestors: cgroup v2 `memory.max` less
//!   `memory.current`, or cgroup v1 `memory.limit_in_bytes` less `memory.usage_in_bytes`.
//!
//! An allocation past `ulimit -v` or a container's limit aborts the process (or gets it
//! killed) instead of returning an error, so a guard that read only `MemAvailable` let such a
//! run start and die at the first big allocation.

use std::path::{Path, PathBuf};

/// A memory limit in bytes and where it comes from (for messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryLimit {
    pub bytes: u64,
    pub source: &'static str,
}

/// A memory size given in GiB (`--max-memory-gib`) in bytes: it must be a finite, positive
/// number (NaN, infinities, 0 and negative sizes are refused with the reason).
pub fn gib_to_bytes(gib: f64) -> Result<u64, String> {
    if !(gib.is_finite() && gib > 0.0) {
        return Err(format!("{gib} is not a positive, finite size in GiB"));
    }
    let bytes = gib * (1u64 << 30) as f64;
    if bytes < 1.0 || bytes >= u64::MAX as f64 {
        return Err(format!("{gib} GiB is out of range"));
    }
    Ok(bytes as u64)
}

/// The value in bytes of a `/proc` line `key: N kB` (`/proc/meminfo`, `/proc/self/status`).
pub fn parse_kib_field(text: &str, key: &str) -> Option<u64> {
    text.lines().find_map(|l| {
        let rest = l.strip_prefix(key)?.strip_prefix(':')?;
        let mut it = rest.split_whitespace();
        let n: u64 = it.next()?.parse().ok()?;
        match it.next() {
            Some("kB") | None => n.checked_mul(1024),
            Some(_) => None,
        }
    })
}

/// A cgroup limit file's value: a byte count, or `None` for `max` (no limit) and anything
/// unreadable. cgroup v1 writes "no limit" as a huge number, which is kept (the minimum ignores
/// it).
pub fn parse_cgroup_value(text: &str) -> Option<u64> {
    let t = text.trim();
    if t == "max" {
        return None;
    }
    t.parse().ok()
}

/// The process's cgroups from `/proc/self/cgroup`: the v2 path (`0::/PATH`) and the v1 memory
/// controller's path (`N:...memory...:/PATH`).
pub fn parse_proc_cgroup(text: &str) -> (Option<String>, Option<String>) {
    let (mut v2, mut v1) = (None, None);
    for l in text.lines() {
        let mut f = l.splitn(3, ':');
        let (Some(id), Some(ctrl), Some(path)) = (f.next(), f.next(), f.next()) else {
            continue;
        };
        if id == "0" && ctrl.is_empty() {
            v2 = Some(path.to_string());
        } else if ctrl.split(',').any(|c| c == "memory") {
            v1 = Some(path.to_string());
        }
    }
    (v2, v1)
}

/// `limit - used` (0 if used is above), where a limit exists.
fn headroom(limit: Option<u64>, used: Option<u64>) -> Option<u64> {
    Some(limit?.saturating_sub(used.unwrap_or(0)))
}

/// The smallest headroom over a cgroup folder and its ancestors up to `root`.
fn cgroup_headroom(root: &Path, rel: &str, limit_file: &str, used_file: &str) -> Option<u64> {
    let mut dir: PathBuf = root.join(rel.trim_start_matches('/'));
    let mut best: Option<u64> = None;
    loop {
        let read = |f: &str| {
            std::fs::read_to_string(dir.join(f))
                .ok()
                .and_then(|s| parse_cgroup_value(&s))
        };
        if let Some(h) = headroom(read(limit_file), read(used_file)) {
            best = Some(best.map_or(h, |b| b.min(h)));
        }
        if dir == root || !dir.pop() || !dir.starts_with(root) {
            return best;
        }
    }
}

/// The limits in force, each with its source; the caller takes the smallest
/// ([`available_memory`]).
pub fn memory_limits() -> Vec<MemoryLimit> {
    let mut out = Vec::new();
    let mut push = |bytes: Option<u64>, source| {
        if let Some(bytes) = bytes {
            out.push(MemoryLimit { bytes, source });
        }
    };
    let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
    push(
        parse_kib_field(&meminfo, "MemAvailable"),
        "available memory (/proc/meminfo)",
    );
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let rlimit = |r: rustix::process::Resource| rustix::process::getrlimit(r).current;
    push(
        headroom(
            rlimit(rustix::process::Resource::As),
            parse_kib_field(&status, "VmSize"),
        ),
        "the address-space limit (ulimit -v, RLIMIT_AS)",
    );
    push(
        headroom(
            rlimit(rustix::process::Resource::Data),
            parse_kib_field(&status, "VmData"),
        ),
        "the data-segment limit (ulimit -d, RLIMIT_DATA)",
    );
    let cgroup = std::fs::read_to_string("/proc/self/cgroup").unwrap_or_default();
    let (v2, v1) = parse_proc_cgroup(&cgroup);
    if let Some(p) = v2 {
        push(
            cgroup_headroom(
                Path::new("/sys/fs/cgroup"),
                &p,
                "memory.max",
                "memory.current",
            ),
            "the cgroup's memory.max",
        );
    }
    if let Some(p) = v1 {
        push(
            cgroup_headroom(
                Path::new("/sys/fs/cgroup/memory"),
                &p,
                "memory.limit_in_bytes",
                "memory.usage_in_bytes",
            ),
            "the cgroup's memory.limit_in_bytes",
        );
    }
    out
}

/// The memory this process may still allocate: the smallest of [`memory_limits`], or `None`
/// where the system says nothing (not Linux).
pub fn available_memory() -> Option<MemoryLimit> {
    smallest(memory_limits())
}

/// A run's default memory budget: 75 % of physical memory (`MemTotal`), or the process's limit
/// ([`memory_limits`] but `MemAvailable`: `ulimit -v`, `ulimit -d`, the cgroup) where it is
/// lower; `None` where the system says nothing.
pub fn default_budget() -> Option<MemoryLimit> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
    let physical = parse_kib_field(&meminfo, "MemTotal").map(|b| MemoryLimit {
        bytes: b / 4 * 3,
        source: "75 % of physical memory",
    });
    let limits = memory_limits()
        .into_iter()
        .filter(|l| !l.source.starts_with("available memory"));
    smallest(physical.into_iter().chain(limits).collect())
}

/// The tightest of `limits` (the first of equal ones).
fn smallest(limits: Vec<MemoryLimit>) -> Option<MemoryLimit> {
    limits.into_iter().min_by_key(|l| l.bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_proc_and_cgroup_files() {
        let meminfo =
            "MemTotal:       24576000 kB\nMemFree:  100 kB\nMemAvailable:   21600000 kB\n";
        assert_eq!(
            parse_kib_field(meminfo, "MemAvailable"),
            Some(21_600_000 * 1024)
        );
        assert_eq!(parse_kib_field(meminfo, "MemFree"), Some(100 * 1024));
        assert_eq!(parse_kib_field(meminfo, "Mem"), None);
        assert_eq!(parse_kib_field(meminfo, "SwapFree"), None);
        let status = "Name:\tretrofit\nVmPeak:\t  9000 kB\nVmSize:\t  8000 kB\nVmData:\t  300 kB\n";
        assert_eq!(parse_kib_field(status, "VmSize"), Some(8000 * 1024));
        assert_eq!(parse_kib_field(status, "VmData"), Some(300 * 1024));
        assert_eq!(parse_cgroup_value("max\n"), None);
        assert_eq!(parse_cgroup_value("8589934592\n"), Some(8 << 30));
        assert_eq!(parse_cgroup_value("garbage"), None);
        assert_eq!(
            parse_proc_cgroup("0::/user.slice/session-3.scope\n"),
            (Some("/user.slice/session-3.scope".into()), None)
        );
        assert_eq!(
            parse_proc_cgroup(
                "12:pids:/a\n4:cpu,cpuacct:/b\n3:memory:/docker/abc\n1:name=systemd:/c\n"
            ),
            (None, Some("/docker/abc".into()))
        );
        assert_eq!(headroom(Some(100), Some(30)), Some(70));
        assert_eq!(headroom(Some(10), Some(30)), Some(0));
        assert_eq!(headroom(None, Some(30)), None);
    }

    #[test]
    fn gib_sizes_are_validated() {
        assert_eq!(gib_to_bytes(1.0), Ok(1 << 30));
        assert_eq!(gib_to_bytes(0.5), Ok(1 << 29));
        for bad in [f64::NAN, f64::INFINITY, -1.0, 0.0, 1e-300, 1e30] {
            assert!(gib_to_bytes(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn cgroup_limits_of_ancestors_apply() {
        let root = tempfile::tempdir().expect("tempdir");
        let leaf = root.path().join("a/b");
        std::fs::create_dir_all(&leaf).expect("mkdir");
        std::fs::write(leaf.join("memory.max"), "max\n").expect("write");
        std::fs::write(leaf.join("memory.current"), "100\n").expect("write");
        std::fs::write(root.path().join("a/memory.max"), "1000\n").expect("write");
        std::fs::write(root.path().join("a/memory.current"), "400\n").expect("write");
        assert_eq!(
            cgroup_headroom(root.path(), "/a/b", "memory.max", "memory.current"),
            Some(600)
        );
        assert_eq!(
            cgroup_headroom(root.path(), "/a/b/c", "memory.max", "memory.current"),
            Some(600)
        );
    }

    #[test]
    fn the_limit_is_the_smallest_and_real() {
        let l = |bytes, source| MemoryLimit { bytes, source };
        let limits = vec![
            l(900, "meminfo"),
            l(300, "cgroup"),
            l(300, "rlimit"),
            l(500, "as"),
        ];
        assert_eq!(smallest(limits), Some(l(300, "cgroup")));
        assert_eq!(smallest(Vec::new()), None);
        // The live readings (they move between two reads, so only their shape is checked):
        // MemAvailable is always among them, and no limit exceeds the machine's memory.
        if let Ok(meminfo) = std::fs::read_to_string("/proc/meminfo") {
            let total = parse_kib_field(&meminfo, "MemTotal").expect("MemTotal");
            let live = memory_limits();
            assert!(
                live.iter().any(|l| l.source.contains("meminfo")),
                "{live:?}"
            );
            let meminfo_limit = live
                .iter()
                .find(|l| l.source.contains("meminfo"))
                .expect("checked above");
            assert!(meminfo_limit.bytes <= total, "{live:?} vs total {total}");
        }
    }
}
