//! What the traffic records, shared by every task of the soak: each
//! well-behaved call's latency in the minute it was due, each of its
//! failures with a message, and tallies of how the other traffic (hostile
//! requests, dropped streams, truth acks) was answered.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::time::Instant;

/// The well-behaved calls of one minute.
#[derive(Clone, Debug, Default)]
pub struct Minute {
    pub latencies_ms: Vec<f32>,
    pub failed: u64,
}

/// First failure messages kept for the report; the count is kept whole.
const KEPT_MESSAGES: usize = 20;

pub struct Recorder {
    t0: Instant,
    minutes: Mutex<Vec<Minute>>,
    messages: Mutex<Vec<String>>,
    tallies: Mutex<BTreeMap<String, u64>>,
}

impl Recorder {
    pub fn new(t0: Instant) -> Self {
        Self {
            t0,
            minutes: Mutex::default(),
            messages: Mutex::default(),
            tallies: Mutex::default(),
        }
    }

    fn with_minute(&self, due: Instant, f: impl FnOnce(&mut Minute)) {
        let m = (due.saturating_duration_since(self.t0).as_secs() / 60) as usize;
        let mut minutes = self.minutes.lock().unwrap_or_else(|p| p.into_inner());
        if minutes.len() <= m {
            minutes.resize_with(m + 1, Minute::default);
        }
        f(&mut minutes[m]);
    }

    /// A well-behaved call due at `due` was answered correctly now. Latency
    /// counts from when it was due, not when it went out, so a stalled
    /// server shows as latency rather than as calls never sent.
    pub fn ok(&self, due: Instant) {
        let ms = due.elapsed().as_secs_f32() * 1e3;
        self.with_minute(due, |m| m.latencies_ms.push(ms));
    }

    /// A well-behaved call due at `due` failed: every one fails the soak.
    pub fn failed(&self, due: Instant, what: impl Into<String>) {
        self.with_minute(due, |m| m.failed += 1);
        let mut msgs = self.messages.lock().unwrap_or_else(|p| p.into_inner());
        if msgs.len() < KEPT_MESSAGES {
            let t = due.saturating_duration_since(self.t0).as_secs_f64();
            msgs.push(format!("t = {t:.1} s: {}", what.into()));
        }
    }

    pub fn tally(&self, key: impl Into<String>) {
        *self
            .tallies
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .entry(key.into())
            .or_default() += 1;
    }

    pub fn minutes(&self) -> Vec<Minute> {
        self.minutes
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    pub fn messages(&self) -> Vec<String> {
        self.messages
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    pub fn tallies(&self) -> BTreeMap<String, u64> {
        self.tallies
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
}

/// The `p` quantile (0..=1) of `ms`, nearest rank; NaN when empty.
pub fn quantile(ms: &[f32], p: f64) -> f64 {
    if ms.is_empty() {
        return f64::NAN;
    }
    let mut v = ms.to_vec();
    v.sort_by(f32::total_cmp);
    let i = ((v.len() as f64 * p).ceil() as usize).clamp(1, v.len()) - 1;
    f64::from(v[i])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_nearest_rank() {
        let v: Vec<f32> = (1..=100).map(|i| i as f32).collect();
        assert_eq!(quantile(&v, 0.5), 50.0);
        assert_eq!(quantile(&v, 0.99), 99.0);
        assert_eq!(quantile(&v, 1.0), 100.0);
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn calls_land_in_the_minute_they_were_due() {
        let t0 = Instant::now() - std::time::Duration::from_secs(125);
        let r = Recorder::new(t0);
        r.ok(t0 + std::time::Duration::from_secs(61));
        r.failed(t0 + std::time::Duration::from_secs(121), "boom");
        let m = r.minutes();
        assert_eq!(m.len(), 3);
        assert!(m[0].latencies_ms.is_empty());
        assert_eq!(m[1].latencies_ms.len(), 1);
        assert_eq!(m[2].failed, 1);
        assert!(r.messages()[0].contains("boom"));
    }
}
