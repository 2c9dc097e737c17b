//! Whether the soak passed: the criteria over the samples and the
//! per-minute latencies, each as a row of measured against limit.
//!
//! Windows are whole minutes after the warm-up: the first window and the
//! last, each ten minutes, or a third of what follows the warm-up in a
//! shorter run. Counts that move with the traffic (descriptors while a
//! dropped connection closes, threads of the blocking pool) "grow" when the
//! last window's median is above the first window's maximum: a leak moves
//! the median, one connection open at the wrong moment does not. Metrics
//! series may grow by 2 %: a status code first seen late (one hostile
//! request's RESOURCE_EXHAUSTED) adds a series to a bounded label set, a
//! leaking label (per track, per connection) adds one per item.

use crate::child::Sample;
use crate::record::{Minute, quantile};

pub struct Check {
    pub name: &'static str,
    pub measured: String,
    pub limit: &'static str,
    pub pass: bool,
}

/// The minutes the criteria compare.
#[derive(Clone, Copy, Debug)]
pub struct Windows {
    pub warm_min: usize,
    pub window_min: usize,
    /// Whole minutes of traffic.
    pub total_min: usize,
}

impl Windows {
    pub fn new(seconds: u64, warm_s: u64) -> Result<Self, String> {
        let total_min = (seconds / 60) as usize;
        let warm_min = warm_s.div_ceil(60) as usize;
        let after = total_min.saturating_sub(warm_min);
        let window_min = (after / 3).min(10);
        if window_min == 0 {
            return Err(format!(
                "--seconds {seconds} leaves no window after a {warm_s} s warm-up: at least {} s",
                (warm_min + 3) * 60
            ));
        }
        Ok(Self {
            warm_min,
            window_min,
            total_min,
        })
    }

    pub fn first(&self) -> std::ops::Range<usize> {
        self.warm_min..self.warm_min + self.window_min
    }

    pub fn last(&self) -> std::ops::Range<usize> {
        self.total_min - self.window_min..self.total_min
    }
}

fn in_minutes(s: &[Sample], r: std::ops::Range<usize>) -> Vec<&Sample> {
    let (lo, hi) = (r.start as f64 * 60.0, r.end as f64 * 60.0);
    s.iter().filter(|x| x.t_s >= lo && x.t_s < hi).collect()
}

fn median(mut v: Vec<u64>) -> Option<u64> {
    v.sort_unstable();
    v.get(v.len().checked_sub(1)? / 2).copied()
}

/// Last window's median ≤ first window's maximum × (1 + `slack`).
fn no_growth(
    name: &'static str,
    samples: &[Sample],
    w: Windows,
    get: fn(&Sample) -> u64,
    slack: f64,
) -> Check {
    let first = in_minutes(samples, w.first()).into_iter().map(get).max();
    let last = median(in_minutes(samples, w.last()).into_iter().map(get).collect());
    let limit = if slack > 0.0 {
        "last median ≤ first max + 2 %"
    } else {
        "last median ≤ first max"
    };
    match (first, last) {
        (Some(f), Some(l)) => Check {
            name,
            measured: format!("first window max {f}, last window median {l}"),
            limit,
            pass: l as f64 <= f as f64 * (1.0 + slack),
        },
        _ => Check {
            name,
            measured: "no samples in a window".into(),
            limit,
            pass: false,
        },
    }
}

fn latencies(minutes: &[Minute], r: std::ops::Range<usize>) -> Vec<f32> {
    minutes
        .get(r)
        .unwrap_or_default()
        .iter()
        .flat_map(|m| m.latencies_ms.iter().copied())
        .collect()
}

pub fn checks(
    samples: &[Sample],
    minutes: &[Minute],
    w: Windows,
    hostile_wrong: u64,
    exit: &Result<String, String>,
) -> Vec<Check> {
    let failed: u64 = minutes.iter().map(|m| m.failed).sum();
    let answered: usize = minutes.iter().map(|m| m.latencies_ms.len()).sum();
    let mut out = vec![Check {
        name: "well-behaved calls failed",
        measured: format!("{failed} of {}", answered as u64 + failed),
        limit: "0",
        pass: failed == 0 && answered > 0,
    }];
    let rss = |r: std::ops::Range<usize>| {
        let end = r.start + 1;
        median(
            in_minutes(samples, r.start..end)
                .into_iter()
                .map(|s| s.rss_kib)
                .collect(),
        )
    };
    let last = w.total_min.saturating_sub(1)..w.total_min;
    out.push(match (rss(w.first()), rss(last)) {
        (Some(a), Some(b)) if a > 0 => {
            let growth = b as f64 / a as f64 - 1.0;
            Check {
                name: "RSS growth after warm-up",
                measured: format!(
                    "{:+.1} % ({:.1} → {:.1} MiB, medians of the first minute after warm-up and the last)",
                    growth * 100.0,
                    a as f64 / 1024.0,
                    b as f64 / 1024.0
                ),
                limit: "≤ +5 %",
                pass: growth <= 0.05,
            }
        }
        _ => Check {
            name: "RSS growth after warm-up",
            measured: "no samples".into(),
            limit: "≤ +5 %",
            pass: false,
        },
    });
    // The idle connections opened at the start close at the server's idle
    // timeout, inside the first window: counted, they would hide a leak.
    out.push(no_growth(
        "open descriptors besides connections",
        samples,
        w,
        |s| s.fds.saturating_sub(s.connections),
        0.0,
    ));
    out.push(no_growth("threads", samples, w, |s| s.threads, 0.0));
    out.push(no_growth("metrics series", samples, w, |s| s.series, 0.02));
    let (p_first, p_last) = (
        quantile(&latencies(minutes, w.first()), 0.99),
        quantile(&latencies(minutes, w.last()), 0.99),
    );
    let ratio = p_last / p_first;
    out.push(Check {
        name: "p99, last window ÷ first window",
        measured: format!("{ratio:.2} ({p_last:.1} ms ÷ {p_first:.1} ms)"),
        limit: "≤ 1.2",
        pass: ratio <= 1.2,
    });
    out.push(Check {
        name: "hostile requests answered wrongly",
        measured: hostile_wrong.to_string(),
        limit: "0 (each gets its error status)",
        pass: hostile_wrong == 0,
    });
    out.push(Check {
        name: "server: alive to the end, exits 0 on SIGTERM",
        measured: match exit {
            Ok(s) => s.clone(),
            Err(e) => e.clone(),
        },
        limit: "exit status: 0",
        pass: exit.as_ref().is_ok_and(|s| s == "exit status: 0"),
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An hour: a sample every 5 s, `rss(t)` and `fds(t)` as given, and
    /// 100 calls a minute of latency `lat(minute)`.
    fn run(
        rss: fn(f64) -> u64,
        fds: fn(f64) -> u64,
        lat: fn(usize) -> f32,
    ) -> (Vec<Sample>, Vec<Minute>) {
        let samples = (0..720)
            .map(|i| {
                let t = i as f64 * 5.0;
                Sample {
                    t_s: t,
                    rss_kib: rss(t),
                    threads: 20,
                    fds: fds(t),
                    series: 300,
                    cpu_s: 0.0,
                    ..Default::default()
                }
            })
            .collect();
        let minutes = (0..60)
            .map(|m| Minute {
                latencies_ms: vec![lat(m); 100],
                failed: 0,
            })
            .collect();
        (samples, minutes)
    }

    fn verdict(samples: &[Sample], minutes: &[Minute]) -> Vec<(&'static str, bool)> {
        let w = Windows::new(3600, 60).unwrap();
        checks(samples, minutes, w, 0, &Ok("exit status: 0".into()))
            .into_iter()
            .map(|c| (c.name, c.pass))
            .collect()
    }

    #[test]
    fn windows_are_ten_minutes_or_a_third() {
        let w = Windows::new(3600, 60).unwrap();
        assert_eq!((w.first(), w.last()), (1..11, 50..60));
        let w = Windows::new(600, 60).unwrap();
        assert_eq!((w.first(), w.last()), (1..4, 7..10));
        assert!(Windows::new(120, 60).is_err());
    }

    #[test]
    fn a_steady_server_passes_everything() {
        let (s, m) = run(|_| 300_000, |t| 40 + (t as u64 / 5) % 3, |_| 5.0);
        assert!(verdict(&s, &m).iter().all(|c| c.1), "{:?}", verdict(&s, &m));
    }

    #[test]
    fn each_kind_of_creep_fails_its_own_check() {
        let slow_leak = run(|t| 300_000 + (t * 6.0) as u64, |_| 40, |_| 5.0);
        let fd_leak = run(|_| 300_000, |t| 40 + (t / 60.0) as u64, |_| 5.0);
        let p99_creep = run(|_| 300_000, |_| 40, |m| 5.0 + m as f32 * 0.1);
        for ((s, m), failing) in [
            (slow_leak, "RSS growth after warm-up"),
            (fd_leak, "open descriptors besides connections"),
            (p99_creep, "p99, last window ÷ first window"),
        ] {
            let v = verdict(&s, &m);
            let failed: Vec<_> = v.iter().filter(|c| !c.1).map(|c| c.0).collect();
            assert_eq!(failed, [failing]);
        }
    }

    #[test]
    fn one_failed_call_or_an_unclean_exit_fails() {
        let (s, mut m) = run(|_| 300_000, |_| 40, |_| 5.0);
        m[30].failed = 1;
        assert!(!verdict(&s, &m)[0].1);
        let w = Windows::new(3600, 60).unwrap();
        let c = checks(&s, &m, w, 0, &Ok("signal: 9 (SIGKILL)".into()));
        assert!(!c.last().unwrap().pass);
    }
}
