//! The soak's report: `soak-<S>s.md` (setup, verdict, one row a minute,
//! how the other traffic was answered) beside two CSVs for the plot
//! (`-samples.csv` every few seconds, `-minutes.csv` one row a minute).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::BoxError;
use crate::child::Sample;
use crate::record::{Minute, quantile};
use crate::verdict::{Check, Windows};

/// What the run was, for the report's head.
pub struct Setup {
    pub seconds: u64,
    pub model: String,
    pub capacity_rps: f64,
    pub load: f64,
    pub unary_rps: f64,
    pub cameras: usize,
    pub fps: f64,
    pub windows: Windows,
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let rev = std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        .unwrap_or_else(|| "unknown".into());
    format!("{cpu}, {cores} cores visible; revision `{rev}`")
}

/// The last sample taken in minute `m`.
fn at_end_of(samples: &[Sample], m: usize) -> Option<&Sample> {
    samples.iter().rev().find(|s| s.t_s < (m + 1) as f64 * 60.0)
}

pub fn paths(out: &Path, seconds: u64) -> (PathBuf, PathBuf, PathBuf) {
    let stem = out.join(format!("soak-{seconds}s"));
    let with = |suffix: &str| PathBuf::from(format!("{}{suffix}", stem.display()));
    (with(".md"), with("-samples.csv"), with("-minutes.csv"))
}

#[allow(clippy::too_many_arguments)]
pub fn write(
    out: &Path,
    setup: &Setup,
    checks: &[Check],
    samples: &[Sample],
    minutes: &[Minute],
    messages: &[String],
    tallies: &std::collections::BTreeMap<String, u64>,
    notes: &[String],
) -> Result<String, BoxError> {
    std::fs::create_dir_all(out)?;
    let (md_path, samples_csv, minutes_csv) = paths(out, setup.seconds);
    let pass = checks.iter().all(|c| c.pass);
    let mut md = String::new();
    let s = setup;
    writeln!(md, "# Soak: {} s under mixed load\n", s.seconds)?;
    writeln!(
        md,
        "Produced by `{}` on {}. Server: the release binary as a child process on `{}`, \
         default config but `calibration.window_s = {}` (default 600; see `examples/soak/child.rs`).\n",
        std::env::args().collect::<Vec<_>>().join(" "),
        machine(),
        s.model,
        crate::child::WINDOW_S
    )?;
    writeln!(
        md,
        "Capacity, measured first (16 closed-loop callers, the unary mix): {:.1} requests/s. \
         The soak offers {:.0} % of it: {:.1} unary requests/s (open loop: each is due at its \
         tick, and its latency counts from then) and {} camera streams at {:.1} frames/s each; \
         beside them one hostile request a second, a vanishing client every 5 s, 8 idle HTTP/2 \
         connections and 4 silent TCP ones. Warm-up: {} min; windows compared: minutes \
         {:?} and {:?}.\n",
        s.capacity_rps,
        s.load * 100.0,
        s.unary_rps,
        s.cameras,
        s.fps,
        s.windows.warm_min,
        s.windows.first(),
        s.windows.last(),
    )?;
    writeln!(
        md,
        "Mix: JPEG 1280×720 25 %, PNG 640×512 15 %, raw RGB 640×480 20 %, pre-cut crops 40 %, 1–3 boxes each; streams alternate JPEG frames and crops, tracks live 5–30 s (1–3 at a time), one answer in 25 gets a truth report (ReportTruth), which must be ACCEPTED.\n"
    )?;
    writeln!(md, "## Verdict: {}\n", if pass { "PASS" } else { "FAIL" })?;
    writeln!(
        md,
        "| criterion | measured | limit | result |\n| --- | --- | --- | --- |"
    )?;
    for c in checks {
        let r = if c.pass { "pass" } else { "FAIL" };
        writeln!(md, "| {} | {} | {} | {r} |", c.name, c.measured, c.limit)?;
    }
    writeln!(
        md,
        "\nPlot: `soak-{}s.png` (from the CSVs beside this file).\n",
        s.seconds
    )?;
    writeln!(md, "## Per minute\n")?;
    writeln!(
        md,
        "Well-behaved calls due in the minute; process figures from the minute's last sample.\n\n\
         | minute | calls | failed | p50 (ms) | p99 (ms) | server CPU (cores) | RSS (MiB) | fds | threads | series |\n\
         | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    let mut csv =
        String::from("minute,calls,failed,p50_ms,p99_ms,cpu_cores,rss_mib,fds,threads,series\n");
    let mut cpu_before = samples.first().map_or(0.0, |s| s.cpu_s);
    for (i, m) in minutes.iter().enumerate().take(s.windows.total_min) {
        let (p50, p99) = (
            quantile(&m.latencies_ms, 0.5),
            quantile(&m.latencies_ms, 0.99),
        );
        let end = at_end_of(samples, i).cloned().unwrap_or_default();
        let cores = (end.cpu_s - cpu_before) / 60.0;
        cpu_before = end.cpu_s;
        let rss = end.rss_kib as f64 / 1024.0;
        let calls = m.latencies_ms.len() as u64 + m.failed;
        writeln!(
            md,
            "| {i} | {calls} | {} | {p50:.1} | {p99:.1} | {cores:.2} | {rss:.1} | {} | {} | {} |",
            m.failed, end.fds, end.threads, end.series
        )?;
        writeln!(
            csv,
            "{i},{calls},{},{p50:.3},{p99:.3},{cores:.3},{rss:.2},{},{},{}",
            m.failed, end.fds, end.threads, end.series
        )?;
    }
    std::fs::write(&minutes_csv, csv)?;
    let mut csv = String::from("t_s,rss_mib,fds,threads,series,cpu_s,connections,window_mib\n");
    for x in samples {
        writeln!(
            csv,
            "{:.1},{:.2},{},{},{},{:.2},{},{:.2}",
            x.t_s,
            x.rss_kib as f64 / 1024.0,
            x.fds,
            x.threads,
            x.series,
            x.cpu_s,
            x.connections,
            x.window_bytes as f64 / 1048576.0
        )?;
    }
    std::fs::write(&samples_csv, csv)?;
    writeln!(md, "\n## The other traffic\n")?;
    writeln!(md, "| what | count |\n| --- | ---: |")?;
    for (k, v) in tallies {
        writeln!(md, "| {k} | {v} |")?;
    }
    writeln!(md)?;
    for n in notes {
        writeln!(md, "- {n}")?;
    }
    if !messages.is_empty() {
        writeln!(md, "\n## First failures\n")?;
        for m in messages {
            writeln!(md, "- {m}")?;
        }
    }
    std::fs::write(&md_path, &md)?;
    Ok(md)
}
