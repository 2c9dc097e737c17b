//! Stage 7, on streams: per-track temporal filtering. Trackers fuse
//! measurements over time, so a stream keeps one constant-velocity Kalman
//! filter on range per (camera, track) and returns the filtered range
//! beside the raw one.
//!
//! State `[r, ṙ]` (m, m/s); process noise is white acceleration with
//! spectral density `σ_a²` (the discrete Q below); the measurement is the
//! model's range with its variance, or `(relative_sigma · r)²` when the
//! model has no uncertainty output. Time comes from `capture_time`, so
//! dropped frames widen the prediction honestly.
//!
//! A range model's error is not white: much of it persists along a track
//! (the same airframe against the same background is misjudged the same way
//! frame after frame), and averaging cannot remove that part. A filter that
//! treats all of it as independent noise reports a variance that shrinks
//! with every frame while the error does not, which misleads a tracker that
//! fuses by covariance. `persistent_error_fraction` (ρ) splits each
//! measurement variance R: the filter runs on the white part (1 − ρ)·R and
//! the reported variance adds the persistent part back, P + ρ·R. ρ = 0 is
//! the textbook filter. Memory is bounded: tracks
//! idle longer than `idle_timeout` are forgotten, and at most `max_tracks`
//! tracks and `max_stream_track_bytes` bytes are kept per stream (the least
//! recently seen is evicted). Ids make a track's size, not its count, so
//! bytes are charged per track ([`track_bytes`]) and all streams together
//! draw on one [`TrackBudget`] of `max_total_track_bytes`.
//!
//! A track whose capture time jumps by more than `max_time_jump_s` is
//! restarted from the new measurement: a filter cannot predict backwards,
//! so one frame stamped far in the future would otherwise leave every later
//! frame "in the past" and the track frozen at that instant.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use serde::Deserialize;

use crate::error::ServerError;
use crate::proto;

/// Filter settings (`[tracking]` in the config).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TrackingConfig {
    /// Filter tracked detections on streams.
    pub enabled: bool,
    /// Tracks remembered per stream.
    pub max_tracks: usize,
    /// Forget a track not seen for this long (capture time), seconds.
    pub idle_timeout_s: f64,
    /// Standard deviation of the target's range acceleration, m/s².
    pub accel_sigma_mps2: f64,
    /// Measurement σ as a fraction of range when the model gives no variance.
    pub relative_sigma: f64,
    /// Fraction ρ ∈ [0, 1) of each measurement's variance that persists
    /// along a track instead of averaging out (see the module docs).
    pub persistent_error_fraction: f64,
    /// A capture time this far (seconds) before or after a track's last
    /// one restarts the track from the new measurement.
    pub max_time_jump_s: f64,
    /// Track state one stream may hold, bytes ([`track_bytes`] per track).
    pub max_stream_track_bytes: usize,
    /// Track state all streams together may hold, bytes.
    pub max_total_track_bytes: usize,
}

/// Fixed cost charged per track beside its ids: the key's two `String`
/// headers, the filter state and the hash table's slack.
pub const TRACK_OVERHEAD_BYTES: usize = 128;

/// Bytes one track is charged, from the lengths of its two ids.
pub const fn track_bytes(camera_id_len: usize, track_id_len: usize) -> usize {
    camera_id_len + track_id_len + TRACK_OVERHEAD_BYTES
}

/// Track bytes held by every stream of the server together.
#[derive(Debug)]
pub struct TrackBudget {
    used: AtomicUsize,
    limit: usize,
}

impl TrackBudget {
    pub fn new(limit: usize) -> Self {
        Self {
            used: AtomicUsize::new(0),
            limit,
        }
    }

    /// Bytes currently charged.
    pub fn used(&self) -> usize {
        self.used.load(Ordering::Relaxed)
    }

    fn try_take(&self, n: usize) -> bool {
        self.used
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |u| {
                u.checked_add(n).filter(|&v| v <= self.limit)
            })
            .is_ok()
    }

    fn give(&self, n: usize) {
        self.used.fetch_sub(n, Ordering::AcqRel);
    }
}

impl Default for TrackingConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_tracks: 256,
            idle_timeout_s: 5.0,
            accel_sigma_mps2: 3.0,
            relative_sigma: 0.15,
            persistent_error_fraction: 0.0,
            max_time_jump_s: 5.0,
            max_stream_track_bytes: 1 << 20,
            max_total_track_bytes: 64 << 20,
        }
    }
}

impl TrackingConfig {
    /// Checks values that parse but cannot work, naming the key. That one
    /// track with the longest allowed ids fits `max_stream_track_bytes`
    /// depends on `[limits]` and is checked by the config.
    pub fn check(&self) -> Result<(), ServerError> {
        if self.max_tracks == 0 {
            return Err(ServerError::config("tracking.max_tracks", "must be ≥ 1"));
        }
        if !(self.idle_timeout_s.is_finite() && self.idle_timeout_s > 0.0) {
            return Err(ServerError::config(
                "tracking.idle_timeout_s",
                "must be > 0",
            ));
        }
        if !(self.accel_sigma_mps2.is_finite() && self.accel_sigma_mps2 > 0.0) {
            return Err(ServerError::config(
                "tracking.accel_sigma_mps2",
                "must be > 0",
            ));
        }
        if !(self.relative_sigma.is_finite() && self.relative_sigma > 0.0) {
            return Err(ServerError::config(
                "tracking.relative_sigma",
                "must be > 0",
            ));
        }
        if !(self.max_time_jump_s.is_finite() && self.max_time_jump_s > 0.0) {
            return Err(ServerError::config(
                "tracking.max_time_jump_s",
                "must be > 0",
            ));
        }
        if self.max_total_track_bytes < self.max_stream_track_bytes {
            return Err(ServerError::config(
                "tracking.max_total_track_bytes",
                "must be ≥ tracking.max_stream_track_bytes",
            ));
        }
        if !(0.0..1.0).contains(&self.persistent_error_fraction) {
            return Err(ServerError::config(
                "tracking.persistent_error_fraction",
                "must be in [0, 1)",
            ));
        }
        Ok(())
    }
}

/// One track's filter.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    r: f64,
    v: f64,
    /// Covariance [[p00, p01], [p01, p11]].
    p00: f64,
    p01: f64,
    p11: f64,
    t: f64,
}

impl Track {
    fn new(z: f64, var: f64, t: f64) -> Self {
        // Unknown initial rate: a wide prior (30 m/s σ) lets the first
        // few measurements set it.
        Self {
            r: z,
            v: 0.0,
            p00: var,
            p01: 0.0,
            p11: 900.0,
            t,
        }
    }

    fn predict(&mut self, dt: f64, q: f64) {
        if dt <= 0.0 {
            return;
        }
        let (dt2, dt3, dt4) = (dt * dt, dt * dt * dt, dt * dt * dt * dt);
        self.r += self.v * dt;
        let p00 = self.p00 + 2.0 * dt * self.p01 + dt2 * self.p11 + q * dt4 / 4.0;
        let p01 = self.p01 + dt * self.p11 + q * dt3 / 2.0;
        let p11 = self.p11 + q * dt2;
        (self.p00, self.p01, self.p11) = (p00, p01, p11);
    }

    fn update(&mut self, z: f64, var: f64) {
        let s = self.p00 + var;
        let (k0, k1) = (self.p00 / s, self.p01 / s);
        let innovation = z - self.r;
        self.r += k0 * innovation;
        self.v += k1 * innovation;
        let (p00, p01, p11) = (self.p00, self.p01, self.p11);
        self.p00 = (1.0 - k0) * p00;
        self.p01 = (1.0 - k0) * p01;
        self.p11 = p11 - k1 * p01;
    }
}

/// The filters of one stream.
#[derive(Debug)]
pub struct Tracker {
    cfg: TrackingConfig,
    tracks: HashMap<(String, String), Track>,
    /// Bytes charged for `tracks`, also taken from `budget`.
    bytes: usize,
    budget: Arc<TrackBudget>,
    /// Server clock at the first frame without capture_time, as a fallback.
    epoch: std::time::Instant,
}

fn key_bytes(k: &(String, String)) -> usize {
    track_bytes(k.0.len(), k.1.len())
}

fn seconds(ts: Option<&prost_types::Timestamp>, epoch: std::time::Instant) -> f64 {
    match ts {
        Some(t) => t.seconds as f64 + f64::from(t.nanos) * 1e-9,
        None => epoch.elapsed().as_secs_f64(),
    }
}

impl Tracker {
    /// A tracker with a server-wide budget of its own.
    pub fn new(cfg: TrackingConfig) -> Self {
        let budget = Arc::new(TrackBudget::new(cfg.max_total_track_bytes));
        Self::with_budget(cfg, budget)
    }

    /// A stream's tracker, drawing on the server's shared budget.
    pub fn with_budget(cfg: TrackingConfig, budget: Arc<TrackBudget>) -> Self {
        Self {
            cfg,
            tracks: HashMap::new(),
            bytes: 0,
            budget,
            epoch: std::time::Instant::now(),
        }
    }

    /// Bytes charged for this stream's tracks.
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// Tracks currently held.
    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }

    /// Filters every tracked, ranged detection of one response, in place.
    /// Responses must be applied in capture order (streams do).
    pub fn apply(&mut self, resp: &mut proto::EstimateResponse) {
        if !self.cfg.enabled || resp.error.is_some() {
            return;
        }
        let t = seconds(resp.capture_time.as_ref(), self.epoch);
        let (idle, jump) = (self.cfg.idle_timeout_s, self.cfg.max_time_jump_s);
        // A track stamped further ahead than a jump would be restarted when
        // seen anyway; dropping it now keeps it from outliving idle_timeout.
        let mut freed = 0;
        self.tracks.retain(|k, tr| {
            let keep = t - tr.t <= idle && tr.t - t <= jump;
            if !keep {
                freed += key_bytes(k);
            }
            keep
        });
        self.release(freed);
        let q = self.cfg.accel_sigma_mps2 * self.cfg.accel_sigma_mps2;
        for e in &mut resp.estimates {
            if e.track_id.is_empty() || e.status != proto::DetectionStatus::Ok as i32 {
                continue;
            }
            let z = f64::from(e.range_m);
            let var = match e.range_variance_m2 {
                Some(v) if v.is_finite() && v > 0.0 => f64::from(v),
                _ => (self.cfg.relative_sigma * z).powi(2).max(1e-6),
            };
            let rho = self.cfg.persistent_error_fraction;
            let white = (1.0 - rho) * var;
            let key = (resp.camera_id.clone(), e.track_id.clone());
            let track = if let Some(tr) = self.tracks.get_mut(&key) {
                if (t - tr.t).abs() > jump {
                    *tr = Track::new(z, white, t);
                } else {
                    tr.predict(t - tr.t, q);
                    tr.update(z, white);
                    tr.t = tr.t.max(t);
                }
                *tr
            } else {
                if !self.make_room(key_bytes(&key)) {
                    // Every byte of the server-wide budget is held by other
                    // streams: this detection goes unfiltered.
                    continue;
                }
                let tr = Track::new(z, white, t);
                self.tracks.insert(key, tr);
                tr
            };
            e.filtered_range_m = Some(track.r as f32);
            e.filtered_range_variance_m2 = Some((track.p00 + rho * var) as f32);
            e.filtered_range_rate_mps = Some(track.v as f32);
        }
    }

    /// Evicts this stream's least recently seen tracks until a new track of
    /// `cost` bytes fits its own limits and the server-wide budget; false
    /// when it cannot fit even with this stream's tracks all gone.
    fn make_room(&mut self, cost: usize) -> bool {
        while !self.tracks.is_empty()
            && (self.tracks.len() >= self.cfg.max_tracks
                || self.bytes + cost > self.cfg.max_stream_track_bytes)
        {
            self.evict_oldest();
        }
        if self.bytes + cost > self.cfg.max_stream_track_bytes {
            return false;
        }
        while !self.budget.try_take(cost) {
            if self.tracks.is_empty() {
                return false;
            }
            self.evict_oldest();
        }
        self.bytes += cost;
        true
    }

    fn release(&mut self, n: usize) {
        self.bytes -= n;
        self.budget.give(n);
    }

    fn evict_oldest(&mut self) {
        if let Some(k) = self
            .tracks
            .iter()
            .min_by(|a, b| a.1.t.total_cmp(&b.1.t))
            .map(|(k, _)| k.clone())
        {
            self.tracks.remove(&k);
            self.release(key_bytes(&k));
        }
    }
}

impl Drop for Tracker {
    fn drop(&mut self) {
        self.budget.give(self.bytes);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn response(t: f64, estimates: Vec<(&str, f32, Option<f32>)>) -> proto::EstimateResponse {
        proto::EstimateResponse {
            camera_id: "cam".into(),
            capture_time: Some(prost_types::Timestamp {
                seconds: t.floor() as i64,
                nanos: ((t - t.floor()) * 1e9) as i32,
            }),
            estimates: estimates
                .into_iter()
                .map(|(track, r, var)| proto::RangeEstimate {
                    track_id: track.into(),
                    status: proto::DetectionStatus::Ok as i32,
                    range_m: r,
                    range_variance_m2: var,
                    ..Default::default()
                })
                .collect(),
            ..Default::default()
        }
    }

    /// A deterministic noise sequence in [-1, 1].
    fn noise(i: u64) -> f64 {
        let x = (i
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407)
            >> 11) as f64;
        2.0 * (x / (1u64 << 53) as f64) - 1.0
    }

    #[test]
    fn filtering_a_noisy_constant_velocity_track_beats_raw() {
        let mut tracker = Tracker::new(TrackingConfig::default());
        let (mut raw_err, mut filt_err) = (0.0, 0.0);
        for i in 0..200u64 {
            let t = i as f64 * 0.2; // 5 fps
            let truth = 40.0 + 6.0 * t; // receding at 6 m/s
            let z = truth + 8.0 * noise(i); // uniform ±8 m, σ ≈ 4.6 m
            let mut r = response(t, vec![("a", z as f32, Some(21.3))]);
            tracker.apply(&mut r);
            let e = &r.estimates[0];
            if i >= 20 {
                raw_err += (z - truth).abs();
                filt_err += (f64::from(e.filtered_range_m.unwrap()) - truth).abs();
            }
            if i == 199 {
                let rate = f64::from(e.filtered_range_rate_mps.unwrap());
                assert!((rate - 6.0).abs() < 1.5, "rate {rate}");
            }
        }
        assert!(
            filt_err < 0.6 * raw_err,
            "filtered {filt_err} vs raw {raw_err}"
        );
    }

    #[test]
    fn first_measurement_passes_through_and_untracked_are_left_alone() {
        let mut tracker = Tracker::new(TrackingConfig::default());
        let mut r = response(10.0, vec![("a", 100.0, None), ("", 50.0, None)]);
        r.estimates.push(proto::RangeEstimate {
            track_id: "b".into(),
            status: proto::DetectionStatus::BoxOutsideFrame as i32,
            ..Default::default()
        });
        tracker.apply(&mut r);
        assert_eq!(r.estimates[0].filtered_range_m, Some(100.0));
        // Fallback variance: (0.15 · 100)².
        assert_eq!(r.estimates[0].filtered_range_variance_m2, Some(225.0));
        assert_eq!(r.estimates[1].filtered_range_m, None);
        assert_eq!(r.estimates[2].filtered_range_m, None);
        assert_eq!(tracker.len(), 1);
    }

    #[test]
    fn idle_tracks_expire_and_the_cap_evicts_the_oldest() {
        let cfg = TrackingConfig {
            max_tracks: 2,
            idle_timeout_s: 1.0,
            ..Default::default()
        };
        let mut tracker = Tracker::new(cfg);
        tracker.apply(&mut response(0.0, vec![("a", 10.0, None)]));
        tracker.apply(&mut response(0.1, vec![("b", 20.0, None)]));
        tracker.apply(&mut response(0.2, vec![("c", 30.0, None)]));
        assert_eq!(tracker.len(), 2, "cap of 2 tracks");
        // "a" (oldest) was evicted: it restarts from its measurement.
        let mut r = response(0.3, vec![("a", 99.0, None)]);
        tracker.apply(&mut r);
        assert_eq!(r.estimates[0].filtered_range_m, Some(99.0));
        // Two seconds later every track is idle and forgotten.
        tracker.apply(&mut response(2.5, vec![]));
        assert!(tracker.is_empty());
    }

    #[test]
    fn the_persistent_error_part_is_never_averaged_away() {
        let cfg = |rho| TrackingConfig {
            persistent_error_fraction: rho,
            ..Default::default()
        };
        let (mut plain, mut split) = (Tracker::new(cfg(0.0)), Tracker::new(cfg(0.5)));
        let (mut p, mut s) = (0.0, 0.0);
        // 50 measurements of R = 100 m² at one instant.
        for _ in 0..50 {
            let mut a = response(1.0, vec![("a", 10.0, Some(100.0))]);
            let mut b = a.clone();
            plain.apply(&mut a);
            split.apply(&mut b);
            p = a.estimates[0].filtered_range_variance_m2.unwrap();
            s = b.estimates[0].filtered_range_variance_m2.unwrap();
        }
        // Textbook: R / 50. Split: the white half averages (50 / 50 = 1),
        // the persistent half (50) stays.
        assert!((p - 2.0).abs() < 1e-3, "{p}");
        assert!((s - 51.0).abs() < 1e-3, "{s}");
        // A single measurement reports its full variance either way.
        let mut one = response(5.0, vec![("new", 10.0, Some(100.0))]);
        Tracker::new(cfg(0.5)).apply(&mut one);
        assert_eq!(one.estimates[0].filtered_range_variance_m2, Some(100.0));
    }

    #[test]
    fn a_time_jump_restarts_the_track_instead_of_freezing_it() {
        let mut tracker = Tracker::new(TrackingConfig::default());
        for i in 0..10 {
            let t = f64::from(i) * 0.1;
            tracker.apply(&mut response(100.0 + t, vec![("a", 50.0 + t as f32, None)]));
        }
        // Year 9999, then back to the real clock.
        let mut far = response(253_402_300_000.0, vec![("a", 51.0, None)]);
        tracker.apply(&mut far);
        assert_eq!(far.estimates[0].filtered_range_m, Some(51.0));
        let mut back = response(101.1, vec![("a", 61.0, None)]);
        tracker.apply(&mut back);
        let e = &back.estimates[0];
        assert_eq!(
            e.filtered_range_m,
            Some(61.0),
            "restarted from the measurement"
        );
        assert_eq!(e.filtered_range_rate_mps, Some(0.0));
        let mut next = response(102.1, vec![("a", 71.0, None)]);
        tracker.apply(&mut next);
        let rate = next.estimates[0].filtered_range_rate_mps.unwrap();
        assert!(rate > 1.0, "the filter moves on: rate {rate}");
        assert_eq!(tracker.len(), 1);
    }

    #[test]
    fn track_bytes_are_bounded_per_stream_and_server_wide() {
        let cfg = TrackingConfig {
            max_stream_track_bytes: 3 * track_bytes(3, 100),
            max_total_track_bytes: 4 * track_bytes(3, 100),
            ..Default::default()
        };
        let budget = Arc::new(TrackBudget::new(cfg.max_total_track_bytes));
        let id = |i: usize| format!("{i:0100}");
        let mut a = Tracker::with_budget(cfg.clone(), budget.clone());
        for i in 0..10 {
            let name = id(i);
            a.apply(&mut response(
                f64::from(i as u32),
                vec![(name.as_str(), 10.0, None)],
            ));
        }
        assert_eq!(a.len(), 3, "per-stream bytes evict the oldest");
        assert_eq!(budget.used(), 3 * track_bytes(3, 100));
        let mut b = Tracker::with_budget(cfg.clone(), budget.clone());
        let mut r = response(1.0, vec![(id(1).as_str(), 10.0, None)]);
        b.apply(&mut r);
        assert_eq!(r.estimates[0].filtered_range_m, Some(10.0));
        // The server-wide budget is spent: a third stream goes unfiltered.
        let mut c = Tracker::with_budget(cfg, budget.clone());
        let mut r = response(1.0, vec![(id(1).as_str(), 10.0, None)]);
        c.apply(&mut r);
        assert_eq!(r.estimates[0].filtered_range_m, None);
        assert_eq!((c.len(), c.bytes()), (0, 0));
        assert_eq!(budget.used(), 4 * track_bytes(3, 100));
        drop(a);
        assert_eq!(budget.used(), track_bytes(3, 100));
        drop(b);
        assert_eq!(budget.used(), 0);
    }

    #[test]
    fn repeated_timestamps_and_disabled_filtering() {
        let mut tracker = Tracker::new(TrackingConfig::default());
        tracker.apply(&mut response(1.0, vec![("a", 10.0, Some(4.0))]));
        let mut r = response(1.0, vec![("a", 12.0, Some(4.0))]);
        tracker.apply(&mut r);
        // Same instant: a plain average of two equal-variance measurements.
        assert!((r.estimates[0].filtered_range_m.unwrap() - 11.0).abs() < 1e-4);
        let mut off = Tracker::new(TrackingConfig {
            enabled: false,
            ..Default::default()
        });
        let mut r = response(1.0, vec![("a", 10.0, None)]);
        off.apply(&mut r);
        assert_eq!(r.estimates[0].filtered_range_m, None);
    }
}
