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
//!
//! A filtered range is bounded as a raw one is: a constant-velocity
//! prediction across a gap (an approach at 60 m/s from 40 m predicts
//! −254 m 4.9 s later), or an update, that leaves the model's span of
//! plausible ranges or is not finite restarts the track from the
//! measurement, and the answer says so (`TRACK_UPDATE_RESTARTED`). A
//! `track_id` on several detections of one frame filters none of them
//! (`TRACK_UPDATE_NOT_FILTERED`): which target is the track cannot be
//! told, and updating one filter with both would answer a range between
//! them with a variance that claims twice the evidence.

mod budget;
mod config;
mod filter;

use std::collections::HashMap;
use std::sync::Arc;

use crate::proto;

pub use budget::{TrackBudget, track_bytes};
pub use config::TrackingConfig;
use filter::Track;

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
    /// `plausible_m` bounds every filtered range as a raw one is bounded
    /// (the model's span of plausible ranges, metres).
    pub fn apply(&mut self, resp: &mut proto::EstimateResponse, plausible_m: (f64, f64)) {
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
        let counts = track_id_counts(&resp.estimates);
        for (e, n) in resp.estimates.iter_mut().zip(counts) {
            if e.track_id.is_empty() || e.status != proto::DetectionStatus::Ok as i32 {
                continue;
            }
            if n > 1 {
                e.track_update = proto::TrackUpdate::NotFiltered as i32;
                e.track_message = format!(
                    "this track_id is on {n} detections of this frame: none of them is filtered"
                );
                continue;
            }
            let z = f64::from(e.range_m);
            // The class spread's share of the variance is the target's
            // unknown size: the same on every frame of a track, so it
            // persists whole, however many frames the filter averages.
            let spread = f64::from(e.span_spread_used.unwrap_or(0.0));
            let span_var = if spread.is_finite() {
                (z * spread).powi(2)
            } else {
                0.0
            };
            let var = match e.range_variance_m2 {
                Some(v) if v.is_finite() && v > 0.0 => (f64::from(v) - span_var).max(1e-6),
                _ => (self.cfg.relative_sigma * z).powi(2).max(1e-6),
            };
            let key = (resp.camera_id.clone(), e.track_id.clone());
            let Some((track, update, message)) = self.step(
                key,
                (z, var),
                (e.span_m_used, e.class_ratio_used),
                t,
                plausible_m,
            ) else {
                e.track_update = proto::TrackUpdate::NotFiltered as i32;
                e.track_message = "the server's track memory is full \
                                   (tracking.max_total_track_bytes)"
                    .into();
                continue;
            };
            let rho = self.cfg.persistent_error_fraction;
            // Finite as f32: after an update P ≤ (1 − ρ)·R, so P + ρ·R ≤ R,
            // and R is a finite positive f32 (or the fallback).
            let reported = (track.p00 + rho * var + span_var) as f32;
            e.filtered_range_m = Some(track.r as f32);
            e.filtered_range_variance_m2 = Some(reported);
            e.filtered_range_rate_mps = Some(track.v as f32);
            e.track_update = update as i32;
            e.track_message = message;
        }
    }

    /// One measurement `z` (variance `var`, the span's share taken out) of
    /// the track `key` at `t`, answered with target span `span_m` and class
    /// ratio `class_ratio`: the
    /// track's new state, what happened and why; `None` when a new track
    /// does not fit the server's budget.
    fn step(
        &mut self,
        key: (String, String),
        (z, var): (f64, f64),
        (span_m, class_ratio): (Option<f32>, Option<f32>),
        t: f64,
        plausible_m: (f64, f64),
    ) -> Option<(Track, proto::TrackUpdate, String)> {
        let q = self.cfg.accel_sigma_mps2 * self.cfg.accel_sigma_mps2;
        let white = (1.0 - self.cfg.persistent_error_fraction) * var;
        let jump = self.cfg.max_time_jump_s;
        let fresh = Track {
            span_m,
            class_ratio,
            ..Track::new(z, white, t)
        };
        if let Some(tr) = self.tracks.get_mut(&key) {
            let dt = t - tr.t;
            let next = if dt.abs() > jump {
                Err(format!(
                    "restarted: capture_time moved {dt:.3} s from the track's last \
                     (tracking.max_time_jump_s = {jump})"
                ))
            } else if tr.span_m != span_m {
                // Every range scales with the span: a track answered with
                // another span (a class that flickered, a span_m that
                // arrived) would read the step as motion.
                Err(format!(
                    "restarted: the target span changed from {} to {} m",
                    span_name(tr.span_m),
                    span_name(span_m)
                ))
            } else if tr.class_ratio != class_ratio {
                // The same span read with another class's geometry (a
                // class that flickered in or out of the table): the same.
                Err(format!(
                    "restarted: the class ratio changed from {} to {}",
                    tr.class_ratio.unwrap_or(1.0),
                    class_ratio.unwrap_or(1.0)
                ))
            } else {
                tr.measured(t, z, white, q, plausible_m)
            };
            return Some(match next {
                Ok(next) => {
                    *tr = next;
                    (next, proto::TrackUpdate::Updated, String::new())
                }
                Err(why) => {
                    *tr = fresh;
                    (*tr, proto::TrackUpdate::Restarted, why)
                }
            });
        }
        if !self.make_room(key_bytes(&key)) {
            // Every byte of the server-wide budget is held by other
            // streams: this detection goes unfiltered.
            return None;
        }
        let tr = fresh;
        self.tracks.insert(key, tr);
        Some((tr, proto::TrackUpdate::Started, String::new()))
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

/// Per detection, how many detections of the frame carry its track id.
/// Counted over every detection, ranged or not, so that whether a track is
/// filtered never depends on the order of the boxes.
fn track_id_counts(estimates: &[proto::RangeEstimate]) -> Vec<usize> {
    let mut n: HashMap<&str, usize> = HashMap::new();
    for e in estimates.iter().filter(|e| !e.track_id.is_empty()) {
        *n.entry(e.track_id.as_str()).or_default() += 1;
    }
    estimates
        .iter()
        .map(|e| n.get(e.track_id.as_str()).copied().unwrap_or(0))
        .collect()
}

/// A track's span for a restart message.
fn span_name(span_m: Option<f32>) -> String {
    span_m.map_or_else(|| "none".into(), |s| s.to_string())
}

impl Drop for Tracker {
    fn drop(&mut self) {
        self.budget.give(self.bytes);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Plausible ranges, m: the default fallback bounds (1..=20000 ft).
    const SPAN: (f64, f64) = (0.3048, 6096.0);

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
            tracker.apply(&mut r, SPAN);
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
        tracker.apply(&mut r, SPAN);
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
        tracker.apply(&mut response(0.0, vec![("a", 10.0, None)]), SPAN);
        tracker.apply(&mut response(0.1, vec![("b", 20.0, None)]), SPAN);
        tracker.apply(&mut response(0.2, vec![("c", 30.0, None)]), SPAN);
        assert_eq!(tracker.len(), 2, "cap of 2 tracks");
        // "a" (oldest) was evicted: it restarts from its measurement.
        let mut r = response(0.3, vec![("a", 99.0, None)]);
        tracker.apply(&mut r, SPAN);
        assert_eq!(r.estimates[0].filtered_range_m, Some(99.0));
        // Two seconds later every track is idle and forgotten.
        tracker.apply(&mut response(2.5, vec![]), SPAN);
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
            plain.apply(&mut a, SPAN);
            split.apply(&mut b, SPAN);
            p = a.estimates[0].filtered_range_variance_m2.unwrap();
            s = b.estimates[0].filtered_range_variance_m2.unwrap();
        }
        // Textbook: R / 50. Split: the white half averages (50 / 50 = 1),
        // the persistent half (50) stays.
        assert!((p - 2.0).abs() < 1e-3, "{p}");
        assert!((s - 51.0).abs() < 1e-3, "{s}");
        // A single measurement reports its full variance either way.
        let mut one = response(5.0, vec![("new", 10.0, Some(100.0))]);
        Tracker::new(cfg(0.5)).apply(&mut one, SPAN);
        assert_eq!(one.estimates[0].filtered_range_variance_m2, Some(100.0));
    }

    #[test]
    fn a_time_jump_restarts_the_track_instead_of_freezing_it() {
        let mut tracker = Tracker::new(TrackingConfig::default());
        for i in 0..10 {
            let t = f64::from(i) * 0.1;
            tracker.apply(
                &mut response(100.0 + t, vec![("a", 50.0 + t as f32, None)]),
                SPAN,
            );
        }
        // Year 9999, then back to the real clock.
        let mut far = response(253_402_300_000.0, vec![("a", 51.0, None)]);
        tracker.apply(&mut far, SPAN);
        assert_eq!(far.estimates[0].filtered_range_m, Some(51.0));
        let mut back = response(101.1, vec![("a", 61.0, None)]);
        tracker.apply(&mut back, SPAN);
        let e = &back.estimates[0];
        assert_eq!(
            e.filtered_range_m,
            Some(61.0),
            "restarted from the measurement"
        );
        assert_eq!(e.filtered_range_rate_mps, Some(0.0));
        let mut next = response(102.1, vec![("a", 71.0, None)]);
        tracker.apply(&mut next, SPAN);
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
            a.apply(
                &mut response(f64::from(i as u32), vec![(name.as_str(), 10.0, None)]),
                SPAN,
            );
        }
        assert_eq!(a.len(), 3, "per-stream bytes evict the oldest");
        assert_eq!(budget.used(), 3 * track_bytes(3, 100));
        let mut b = Tracker::with_budget(cfg.clone(), budget.clone());
        let mut r = response(1.0, vec![(id(1).as_str(), 10.0, None)]);
        b.apply(&mut r, SPAN);
        assert_eq!(r.estimates[0].filtered_range_m, Some(10.0));
        // The server-wide budget is spent: a third stream goes unfiltered.
        let mut c = Tracker::with_budget(cfg, budget.clone());
        let mut r = response(1.0, vec![(id(1).as_str(), 10.0, None)]);
        c.apply(&mut r, SPAN);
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
        tracker.apply(&mut response(1.0, vec![("a", 10.0, Some(4.0))]), SPAN);
        let mut r = response(1.0, vec![("a", 12.0, Some(4.0))]);
        tracker.apply(&mut r, SPAN);
        // Same instant: a plain average of two equal-variance measurements.
        assert!((r.estimates[0].filtered_range_m.unwrap() - 11.0).abs() < 1e-4);
        let mut off = Tracker::new(TrackingConfig {
            enabled: false,
            ..Default::default()
        });
        let mut r = response(1.0, vec![("a", 10.0, None)]);
        off.apply(&mut r, SPAN);
        assert_eq!(r.estimates[0].filtered_range_m, None);
    }

    fn update(e: &proto::RangeEstimate) -> proto::TrackUpdate {
        proto::TrackUpdate::try_from(e.track_update).unwrap()
    }

    #[test]
    fn no_gap_or_ramp_gives_a_filtered_range_outside_the_span() {
        let mut checked = 0;
        for speed in [-400.0, -120.0, -60.0, -10.0, 10.0, 60.0, 400.0] {
            for gap in [0.5, 1.0, 2.0, 3.0, 4.9] {
                for after in [1.0, 40.0, 400.0, 6000.0] {
                    let mut tracker = Tracker::new(TrackingConfig::default());
                    let start = if speed < 0.0 { 4000.0 } else { 40.0 };
                    let mut t = 0.0;
                    for i in 0..40 {
                        t = f64::from(i) * 0.1;
                        let z = (start + speed * t).clamp(1.0, 6000.0);
                        tracker.apply(&mut response(t, vec![("a", z as f32, None)]), SPAN);
                    }
                    let mut r = response(t + gap, vec![("a", after, None)]);
                    tracker.apply(&mut r, SPAN);
                    let e = &r.estimates[0];
                    let f = f64::from(e.filtered_range_m.unwrap());
                    let v = e.filtered_range_variance_m2.unwrap();
                    assert!(
                        (SPAN.0..=SPAN.1).contains(&f) && v.is_finite() && v > 0.0,
                        "speed {speed}, gap {gap}, then {after} m: {f} m, {v} m²"
                    );
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 140);
    }

    #[test]
    fn a_gap_the_filter_cannot_bridge_restarts_the_track_and_says_so() {
        // Issue 35's case: approaching at 60 m/s from 400 m to 40 m at
        // 10 fps, then one frame 4.9 s later measuring 400 m.
        let mut tracker = Tracker::new(TrackingConfig::default());
        let mut t = 0.0;
        for i in 0..61 {
            t = f64::from(i) * 0.1;
            let mut r = response(t, vec![("a", (400.0 - 60.0 * t) as f32, None)]);
            tracker.apply(&mut r, SPAN);
            let want = if i == 0 {
                proto::TrackUpdate::Started
            } else {
                proto::TrackUpdate::Updated
            };
            assert_eq!(update(&r.estimates[0]), want, "frame {i}");
        }
        let mut r = response(t + 4.9, vec![("a", 400.0, None)]);
        tracker.apply(&mut r, SPAN);
        let e = &r.estimates[0];
        assert_eq!(update(e), proto::TrackUpdate::Restarted);
        assert!(
            e.track_message.contains("predicted across 4.900 s"),
            "{}",
            e.track_message
        );
        assert_eq!(
            e.filtered_range_m,
            Some(400.0),
            "restarted from the measurement"
        );
        assert_eq!(e.filtered_range_rate_mps, Some(0.0));
    }

    #[test]
    fn a_time_jump_is_reported_as_a_restart() {
        // With the defaults a jump past max_time_jump_s also passes the
        // idle timeout, and the track is forgotten first (STARTED again).
        let mut tracker = Tracker::new(TrackingConfig {
            idle_timeout_s: 1000.0,
            ..Default::default()
        });
        tracker.apply(&mut response(1.0, vec![("a", 50.0, None)]), SPAN);
        let mut r = response(100.0, vec![("a", 60.0, None)]);
        tracker.apply(&mut r, SPAN);
        let e = &r.estimates[0];
        assert_eq!(update(e), proto::TrackUpdate::Restarted);
        assert!(
            e.track_message.contains("max_time_jump_s"),
            "{}",
            e.track_message
        );
    }

    #[test]
    fn a_track_id_shared_by_two_detections_filters_neither_in_any_order() {
        let mut tracker = Tracker::new(TrackingConfig::default());
        tracker.apply(&mut response(0.0, vec![("a", 100.0, None)]), SPAN);
        let before = tracker.tracks.clone();
        for order in [[100.0, 400.0], [400.0, 100.0]] {
            let mut r = response(
                0.1,
                vec![
                    ("a", order[0], None),
                    ("a", order[1], None),
                    ("b", 50.0, None),
                ],
            );
            // A skipped detection with the same id still counts.
            r.estimates.push(proto::RangeEstimate {
                track_id: "b".into(),
                status: proto::DetectionStatus::BoxOutsideFrame as i32,
                ..Default::default()
            });
            tracker.apply(&mut r, SPAN);
            for e in &r.estimates[..3] {
                assert_eq!(update(e), proto::TrackUpdate::NotFiltered);
                assert_eq!(e.filtered_range_m, None);
                assert!(
                    e.track_message.contains("2 detections"),
                    "{}",
                    e.track_message
                );
            }
            assert_eq!(
                r.estimates[3].track_update, 0,
                "a skipped detection is not tracked"
            );
        }
        assert_eq!(tracker.tracks, before, "the track is left as it was");
        // Alone again, the track goes on from where it was.
        let mut r = response(0.2, vec![("a", 101.0, None)]);
        tracker.apply(&mut r, SPAN);
        assert_eq!(update(&r.estimates[0]), proto::TrackUpdate::Updated);
    }

    /// Track "a" at 100 m, 20 frames 0.1 s apart, every answer with
    /// variance `var` of which the class spread's (100 · spread)² is a part.
    fn class_track(spread: Option<f32>, var: f32) -> proto::RangeEstimate {
        let mut tracker = Tracker::new(TrackingConfig::default());
        let mut last = None;
        for i in 0..20 {
            let mut r = response(f64::from(i) * 0.1, vec![("a", 100.0, Some(var))]);
            r.estimates[0].span_m_used = Some(1.4);
            r.estimates[0].span_spread_used = spread;
            tracker.apply(&mut r, SPAN);
            last = r.estimates.pop();
        }
        last.expect("twenty frames")
    }

    #[test]
    fn the_class_spread_persists_along_a_track() {
        // 400 m² of which 0.1² · 100² = 100 m² is the class's unknown size.
        let with = class_track(Some(0.1), 400.0);
        let without = class_track(None, 300.0);
        let (w, wo) = (
            with.filtered_range_variance_m2.expect("filtered"),
            without.filtered_range_variance_m2.expect("filtered"),
        );
        // The white 300 m² averages down the same way in both; the span's
        // 100 m² is added back whole, not averaged over 20 frames.
        assert!((w - wo - 100.0).abs() < 1e-3, "{w} vs {wo}");
        assert!(w > 100.0 && wo < 100.0, "{w} {wo}");
    }

    #[test]
    fn a_changed_span_restarts_the_track() {
        let mut tracker = Tracker::new(TrackingConfig::default());
        let frame = |t: f64, r: f32, span: Option<f32>| {
            let mut resp = response(t, vec![("a", r, Some(25.0))]);
            resp.estimates[0].span_m_used = span;
            resp
        };
        tracker.apply(&mut frame(0.0, 100.0, Some(0.4)), SPAN);
        let mut same = frame(0.1, 101.0, Some(0.4));
        tracker.apply(&mut same, SPAN);
        assert_eq!(update(&same.estimates[0]), proto::TrackUpdate::Updated);
        // The class flickered to a span 3.5 × larger: every range with it.
        let mut other = frame(0.2, 354.0, Some(1.4));
        tracker.apply(&mut other, SPAN);
        let e = &other.estimates[0];
        assert_eq!(update(e), proto::TrackUpdate::Restarted);
        assert_eq!(e.filtered_range_m, Some(354.0), "from the measurement");
        assert!(
            e.track_message.contains("from 0.4 to 1.4 m"),
            "{}",
            e.track_message
        );
    }

    #[test]
    fn a_changed_class_ratio_restarts_the_track() {
        let mut tracker = Tracker::new(TrackingConfig::default());
        let frame = |t: f64, r: f32, ratio: Option<f32>| {
            let mut resp = response(t, vec![("a", r, Some(25.0))]);
            resp.estimates[0].span_m_used = Some(1.0);
            resp.estimates[0].class_ratio_used = ratio;
            resp
        };
        tracker.apply(&mut frame(0.0, 100.0, Some(0.8)), SPAN);
        let mut same = frame(0.1, 101.0, Some(0.8));
        tracker.apply(&mut same, SPAN);
        assert_eq!(update(&same.estimates[0]), proto::TrackUpdate::Updated);
        // The same span_m, its class no longer named: ×1.25 on every range.
        let mut other = frame(0.2, 126.0, None);
        tracker.apply(&mut other, SPAN);
        let e = &other.estimates[0];
        assert_eq!(update(e), proto::TrackUpdate::Restarted);
        assert!(
            e.track_message
                .contains("class ratio changed from 0.8 to 1"),
            "{}",
            e.track_message
        );
    }
}
