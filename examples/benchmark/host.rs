//! This process and this machine as `/proc` reports them: a `key:` line's
//! kibibytes (the header's RAM, the overload section's RSS) and this
//! process's resident memory in MiB.

pub(crate) fn proc_kib(file: &str, key: &str) -> Option<u64> {
    std::fs::read_to_string(file)
        .ok()?
        .lines()
        .find(|l| l.starts_with(key))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

pub(crate) fn rss_mib() -> f64 {
    proc_kib("/proc/self/status", "VmRSS:").map_or(0.0, |k| k as f64 / 1024.0)
}
