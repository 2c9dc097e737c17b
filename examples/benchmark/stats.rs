//! Statistics over measured durations, shared by every section: the
//! percentile of sorted latencies, milliseconds as the report prints them,
//! and the median of repeated calls.

use std::time::{Duration, Instant};

use crate::inproc::BoxError;

/// Median milliseconds of `reps` calls of `f`.
pub(crate) fn median_ms(
    reps: usize,
    mut f: impl FnMut() -> Result<(), BoxError>,
) -> Result<f64, BoxError> {
    let mut took = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        f()?;
        took.push(t.elapsed());
    }
    took.sort();
    Ok(ms(pct(&took, 0.5)))
}

pub(crate) fn pct(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

pub(crate) fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}
