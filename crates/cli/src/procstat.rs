//! This process's resources as Linux's `/proc` reports them, for the benchmark commands
//! (`retrofit bench`, and the benchmarks' `retrofit-bench-recon`). Every reader returns `None`
//! (or `false`) where `/proc` is missing or unreadable: a figure is left out, never invented.

/// Linux's clock tick of `/proc` CPU times (`USER_HZ`, 100 on every mainstream architecture).
const USER_HZ: f64 = 100.0;

/// This process's CPU time (user + system, all threads) in seconds, from `/proc/self/stat`.
pub fn cpu_s() -> Option<f64> {
    cpu_of_stat(&std::fs::read_to_string("/proc/self/stat").ok()?)
}

/// utime + stime of a `/proc/PID/stat` line (fields 14 and 15), in seconds.
pub fn cpu_of_stat(stat: &str) -> Option<f64> {
    // the command name (field 2) may hold spaces and parentheses: count from its last ')'
    let f: Vec<&str> = stat[stat.rfind(')')? + 1..].split_whitespace().collect();
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / USER_HZ)
}

/// CPU time the hypervisor has stolen from this machine (all CPUs) in seconds, from
/// `/proc/stat`: on a shared VM it says how much of a slow run was the host's doing.
pub fn steal_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/stat").ok()?;
    let line = s.lines().find(|l| l.starts_with("cpu "))?;
    Some(line.split_whitespace().nth(8)?.parse::<f64>().ok()? / USER_HZ)
}

/// A `kB` field of `/proc/self/status` (`VmHWM`, `VmRSS`, …) in MiB.
fn status_mib(field: &str) -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.split(':').next() == Some(field))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Peak resident memory of this process (VmHWM) in MiB.
pub fn peak_mib() -> Option<f64> {
    status_mib("VmHWM")
}

/// Current resident memory (VmRSS) in MiB.
pub fn rss_mib() -> Option<f64> {
    status_mib("VmRSS")
}

/// Resets VmHWM to the current RSS (Linux `clear_refs` 5); false where unsupported.
pub fn reset_peak() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// The 1, 5 and 15 minute load averages, as `/proc/loadavg` writes them, or "unknown".
pub fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_time_from_proc_stat() {
        // a command name with a space and a ")" in it; utime 1234, stime 56 ticks
        let line = "4242 (my (odd) prog) R 1 4242 4242 0 -1 4194304 100 0 0 0 1234 56 0 0 20 0 3 0";
        assert_eq!(cpu_of_stat(line), Some(12.9));
        assert_eq!(cpu_of_stat("4242 (short) R 1 2"), None);
        assert_eq!(cpu_of_stat("garbage"), None);
        if std::path::Path::new("/proc/self/stat").exists() {
            // busy work shows up as CPU time (within 10 s of wall time, however loaded)
            let before = cpu_s().expect("this process's CPU time");
            let t = std::time::Instant::now();
            let mut x = 0u64;
            while cpu_s().expect("cpu") - before < 0.05 && t.elapsed().as_secs() < 10 {
                for _ in 0..100_000 {
                    x = x.wrapping_add(std::hint::black_box(1));
                }
            }
            std::hint::black_box(x);
            assert!(
                cpu_s().expect("cpu") - before >= 0.05,
                "no CPU time counted"
            );
        }
    }

    #[test]
    fn memory_fields_are_read_by_name() {
        if std::path::Path::new("/proc/self/status").exists() {
            let (rss, peak) = (rss_mib().expect("VmRSS"), peak_mib().expect("VmHWM"));
            assert!(rss > 0.0 && peak >= rss * 0.5, "rss {rss} peak {peak}");
        }
        assert_eq!(status_mib("NoSuchField"), None);
    }
}
