//! `[tracking]`: the filter's settings and their checks.

use serde::Deserialize;

use crate::error::ServerError;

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
