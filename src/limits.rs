//! `[limits]`: what one request may ask of the server, checked before any
//! work is done for it (validation, decode admission, the answer's size).
//! A leaf: every stage that enforces a limit reads it from here, and the
//! config only aggregates it.

use dronedar_core::decode::PROGRESSIVE_BYTES_PER_PIXEL;
use serde::Deserialize;

use crate::error::ServerError;

/// Request limits, checked before work is done.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Largest accepted gRPC message, bytes.
    pub max_message_bytes: usize,
    /// Most detections in one request.
    pub max_detections: usize,
    /// Most pixels an image (frame or crop) may declare.
    pub max_pixels: u64,
    /// Most bytes one request's images may decode to (3 a pixel, plus a
    /// progressive JPEG's coefficients), costed from their headers.
    pub max_decoded_bytes_per_request: u64,
    /// Most decoded bytes of all requests being decoded at once.
    pub max_decoded_bytes_in_flight: u64,
    /// Longest `camera_id`, `detection_id` or `track_id`, bytes. Ids are
    /// echoed and streams key track state on them, so an unbounded id is
    /// unbounded memory and an unbounded answer.
    pub max_id_bytes: usize,
    /// A box wider or taller than this many frame widths or heights is
    /// INVALID_BOX: no detector draws one, and the model was never shown
    /// box features that large.
    pub max_box_frame_ratio: f64,
    /// Answers are accepted within [min ÷ margin, max × margin] of the
    /// training range the model's metadata records.
    pub range_margin: f64,
    /// Plausible answers for a model whose metadata records no training
    /// range, ft.
    pub fallback_min_range_ft: f64,
    /// See `fallback_min_range_ft`.
    pub fallback_max_range_ft: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_message_bytes: 16 * 1024 * 1024,
            max_detections: 64,
            // Two 4K frames' worth: room for 4K plus odd sensor sizes.
            max_pixels: 2 * 3840 * 2160,
            // A largest-allowed progressive frame (9 bytes a pixel) fits.
            max_decoded_bytes_per_request: 256 * 1024 * 1024,
            // 768 MiB: with the decoders' working memory, under 1 GB.
            max_decoded_bytes_in_flight: 768 * 1024 * 1024,
            max_id_bytes: 256,
            max_box_frame_ratio: 4.0,
            range_margin: 2.0,
            // 0.3 m to 6 km: beyond what a camera detector resolves a
            // drone at, either way.
            fallback_min_range_ft: 1.0,
            fallback_max_range_ft: 20_000.0,
        }
    }
}

impl Limits {
    /// Checks values that parse but cannot work, naming the key.
    pub fn check(&self) -> Result<(), ServerError> {
        if self.max_detections == 0 {
            return Err(ServerError::config("limits.max_detections", "must be ≥ 1"));
        }
        if self.max_message_bytes < 1024 {
            return Err(ServerError::config(
                "limits.max_message_bytes",
                "must be ≥ 1024",
            ));
        }
        if self.max_pixels == 0 {
            return Err(ServerError::config("limits.max_pixels", "must be ≥ 1"));
        }
        let largest = self.max_pixels.saturating_mul(PROGRESSIVE_BYTES_PER_PIXEL);
        if self.max_decoded_bytes_per_request < largest {
            return Err(ServerError::config(
                "limits.max_decoded_bytes_per_request",
                format!(
                    "must be ≥ {largest} (limits.max_pixels × {PROGRESSIVE_BYTES_PER_PIXEL} bytes, \
                     a largest progressive JPEG) or such a frame could never be admitted"
                ),
            ));
        }
        if self.max_decoded_bytes_in_flight < self.max_decoded_bytes_per_request {
            return Err(ServerError::config(
                "limits.max_decoded_bytes_in_flight",
                "must be ≥ limits.max_decoded_bytes_per_request or a full request could never be admitted",
            ));
        }
        if self.max_id_bytes == 0 || self.max_id_bytes > 65_536 {
            return Err(ServerError::config(
                "limits.max_id_bytes",
                "must be within 1..=65536",
            ));
        }
        if !(self.max_box_frame_ratio.is_finite() && self.max_box_frame_ratio >= 1.0) {
            return Err(ServerError::config(
                "limits.max_box_frame_ratio",
                "must be ≥ 1",
            ));
        }
        if !(self.range_margin.is_finite() && self.range_margin >= 1.0) {
            return Err(ServerError::config("limits.range_margin", "must be ≥ 1"));
        }
        if !(self.fallback_min_range_ft.is_finite() && self.fallback_min_range_ft > 0.0) {
            return Err(ServerError::config(
                "limits.fallback_min_range_ft",
                "must be > 0",
            ));
        }
        if !(self.fallback_max_range_ft.is_finite()
            && self.fallback_max_range_ft > self.fallback_min_range_ft)
        {
            return Err(ServerError::config(
                "limits.fallback_max_range_ft",
                "must be finite and > limits.fallback_min_range_ft",
            ));
        }
        Ok(())
    }

    /// `id` if it is within `max_id_bytes`, else empty: what is safe to
    /// echo or log before validation has refused it.
    pub fn echoable_id(&self, id: &str) -> String {
        if id.len() > self.max_id_bytes {
            String::new()
        } else {
            id.to_owned()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_pass_and_each_bad_value_names_its_key() {
        Limits::default().check().unwrap();
        type Mutation = fn(&mut Limits);
        let cases: [(Mutation, &str); 8] = [
            (|l| l.max_detections = 0, "limits.max_detections"),
            (|l| l.max_message_bytes = 10, "limits.max_message_bytes"),
            (|l| l.max_pixels = 0, "limits.max_pixels"),
            (
                |l| l.max_decoded_bytes_per_request = 1,
                "limits.max_decoded_bytes_per_request",
            ),
            (
                |l| l.max_decoded_bytes_in_flight = 1,
                "limits.max_decoded_bytes_in_flight",
            ),
            (|l| l.max_id_bytes = 65_537, "limits.max_id_bytes"),
            (|l| l.range_margin = f64::INFINITY, "limits.range_margin"),
            (
                |l| l.fallback_max_range_ft = f64::NAN,
                "limits.fallback_max_range_ft",
            ),
        ];
        for (mutate, key) in cases {
            let mut l = Limits::default();
            mutate(&mut l);
            let e = l.check().unwrap_err().to_string();
            assert!(e.contains(key), "{e} should name {key}");
        }
    }

    #[test]
    fn over_long_ids_are_not_echoed() {
        let l = Limits {
            max_id_bytes: 4,
            ..Limits::default()
        };
        assert_eq!(l.echoable_id("abcd"), "abcd");
        assert_eq!(l.echoable_id("abcde"), "");
    }
}
