//! Stage 6: the answer. Puts each detection's result back in request order
//! with the echoed ids, rescaled to the span validation chose (in
//! `dronedar-core`, as the trainer's evaluation does), units converted in
//! `dronedar-core`, and timings.

use std::fmt::Write as _;

use dronedar_core::contract::range_variance_ft2;
use dronedar_core::span::rescale;
use dronedar_core::units::{ft_to_m, variance_ft2_to_m2};

use crate::backend::Inference;
use crate::error::ServerError;
use crate::limits::Limits;
use crate::proto;
use crate::request::{DetectionIds, RequestMeta, Skip};

/// What became of one detection.
#[derive(Debug)]
pub enum Outcome {
    Ranged(Inference),
    Skipped(Skip),
}

/// Request-level timings gathered along the way.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    pub decode_us: u64,
    pub preprocess_us: u64,
    pub total_us: u64,
}

/// The model's identity, echoed in every response.
#[derive(Debug, Clone, Default)]
pub struct ModelIdentity {
    pub name: String,
    pub version: String,
}

/// Model answers accepted as ranges, ft. A model answers something for any
/// input, including boxes and pixels far from anything it was trained on;
/// an answer outside these bounds is reported as no range at all.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeBounds {
    pub min_ft: f64,
    pub max_ft: f64,
    /// Where the bounds come from, for the status message.
    pub source: &'static str,
}

impl RangeBounds {
    /// The training span (from the model's metadata) widened by
    /// `limits.range_margin`, else the configured fallback.
    pub fn new(training_range_ft: Option<(f64, f64)>, limits: &Limits) -> Self {
        match training_range_ft {
            Some((lo, hi)) => Self {
                min_ft: lo / limits.range_margin,
                max_ft: hi * limits.range_margin,
                source: "the model's training range widened by limits.range_margin",
            },
            None => Self {
                min_ft: limits.fallback_min_range_ft,
                max_ft: limits.fallback_max_range_ft,
                source: "limits.fallback_*_range_ft; the model records no training range",
            },
        }
    }

    /// The same bounds in metres, for what is derived from ranges (the
    /// track filter's output).
    pub fn metres(&self) -> (f64, f64) {
        (
            self.min_ft * dronedar_core::units::METRES_PER_FOOT,
            self.max_ft * dronedar_core::units::METRES_PER_FOOT,
        )
    }

    fn reject(&self, range_ft: f32) -> Option<Skip> {
        let r = f64::from(range_ft);
        // NaN fails both comparisons, so it is caught by the negation.
        if r.is_finite() && r >= self.min_ft && r <= self.max_ft {
            return None;
        }
        Some(Skip {
            status: proto::DetectionStatus::ImplausibleRange,
            message: format!(
                "the model answered {range_ft} ft, outside the plausible {}..={} ft ({})",
                self.min_ft, self.max_ft, self.source
            ),
        })
    }
}

impl Default for RangeBounds {
    fn default() -> Self {
        Self::new(None, &Limits::default())
    }
}

/// A model's answer as the response gives it: rescaled to the span
/// validation chose (exactly, for a model whose range ∝ span), then
/// bounded. The bounds hold ranges (a model's training ranges are true
/// ranges, whatever span it was anchored on), so they apply to the answer
/// as answered, not to the model's output at its prior.
fn answered(
    inf: &Inference,
    ids: &DetectionIds,
    bounds: &RangeBounds,
) -> Result<(f32, Option<f32>), Skip> {
    // log_var is the log of the range variance in ft² (contract).
    let variance = inf.log_var.and_then(range_variance_ft2);
    let (range_ft, variance) = match ids.span.scale {
        Some((prior, used)) => rescale(inf.range_ft, variance, prior, used),
        None => (inf.range_ft, variance),
    };
    match bounds.reject(range_ft) {
        None => Ok((range_ft, variance)),
        Some(mut skip) => {
            if let Some((prior, used)) = ids.span.scale
                && (used.span_m != prior.prior_m || used.ratio != 1.0)
            {
                let _ = write!(
                    skip.message,
                    "; the model's {} ft at its {} m prior span, rescaled to {} m",
                    inf.range_ft, prior.prior_m, used.span_m
                );
                if used.ratio != 1.0 {
                    let _ = write!(skip.message, " and ×{} for its class", used.ratio);
                }
            }
            Err(skip)
        }
    }
}

fn estimate(ids: DetectionIds, outcome: Outcome, bounds: &RangeBounds) -> proto::RangeEstimate {
    let answer = match outcome {
        Outcome::Ranged(inf) => answered(&inf, &ids, bounds),
        Outcome::Skipped(skip) => Err(skip),
    };
    match answer {
        Ok((range_ft, variance)) => {
            proto::RangeEstimate {
                detection_id: ids.detection_id,
                track_id: ids.track_id,
                status: proto::DetectionStatus::Ok as i32,
                status_message: String::new(),
                range_m: ft_to_m(range_ft),
                range_ft,
                range_variance_m2: variance.map(variance_ft2_to_m2),
                span_m_used: ids.span.scale.map(|(_, used)| used.span_m as f32),
                span_spread_used: ids.span.scale.map(|(_, used)| used.spread as f32),
                class_ratio_used: ids
                    .span
                    .scale
                    .and_then(|(_, used)| (used.ratio != 1.0).then_some(used.ratio as f32)),
                span_source: ids.span.source as i32,
                span_message: ids.span.message,
                // Filled by the stream's tracker, which sees responses in order.
                ..Default::default()
            }
        }
        Err(mut skip) => {
            metrics::counter!(crate::metrics::SKIPPED, "status" => skip.status.as_str_name())
                .increment(1);
            // span_message is for OK answers; a skipped one keeps what it
            // said (an unknown class_id) in its status message.
            if !ids.span.message.is_empty() {
                let _ = write!(skip.message, "; {}", ids.span.message);
            }
            proto::RangeEstimate {
                detection_id: ids.detection_id,
                track_id: ids.track_id,
                status: skip.status as i32,
                status_message: skip.message,
                ..Default::default()
            }
        }
    }
}

/// Builds the response. Queue and inference times are the longest queue
/// wait of the request's crops and the summed run time of the distinct
/// batches that held them.
pub fn build(
    meta: RequestMeta,
    model: &ModelIdentity,
    bounds: &RangeBounds,
    ids: Vec<DetectionIds>,
    outcomes: Vec<Outcome>,
    times: StageTimes,
) -> proto::EstimateResponse {
    let mut queue_us = 0;
    let mut batches: Vec<(u64, u64)> = Vec::new();
    for o in &outcomes {
        if let Outcome::Ranged(inf) = o {
            queue_us = queue_us.max(inf.queue_us);
            if !batches.iter().any(|(id, _)| *id == inf.batch_id) {
                batches.push((inf.batch_id, inf.inference_us));
            }
        }
    }
    proto::EstimateResponse {
        camera_id: meta.camera_id,
        frame_id: meta.frame_id,
        capture_time: meta.capture_time,
        estimates: ids
            .into_iter()
            .zip(outcomes)
            .map(|(i, o)| estimate(i, o, bounds))
            .collect(),
        model_name: model.name.clone(),
        model_version: model.version.clone(),
        timings: Some(proto::Timings {
            decode_us: times.decode_us,
            preprocess_us: times.preprocess_us,
            queue_us,
            inference_us: batches.iter().map(|(_, us)| us).sum(),
            total_us: times.total_us,
        }),
        error: None,
        truth_acks: Vec::new(),
    }
}

/// A stream's answer to a request that failed as a whole.
pub fn failed(
    meta: RequestMeta,
    model: &ModelIdentity,
    err: &ServerError,
) -> proto::EstimateResponse {
    proto::EstimateResponse {
        camera_id: meta.camera_id,
        frame_id: meta.frame_id,
        capture_time: meta.capture_time,
        model_name: model.name.clone(),
        model_version: model.version.clone(),
        error: Some(proto::RequestError {
            code: err.code() as i32,
            message: err.to_string(),
        }),
        ..Default::default()
    }
}

/// OUT_OF_RANGE when `resp` would not fit `limits.max_message_bytes`.
/// tonic would refuse to encode it too, but on a stream that ends the
/// whole stream; checked here, it fails only its own request.
pub fn check_size(resp: &proto::EstimateResponse, limits: &Limits) -> Result<(), ServerError> {
    let len = prost::Message::encoded_len(resp);
    if len > limits.max_message_bytes {
        return Err(ServerError::OutOfRange(format!(
            "the answer would be {len} bytes, above the limit of {} (limits.max_message_bytes)",
            limits.max_message_bytes
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn answers_that_are_no_range_get_their_own_status() {
        let bounds = RangeBounds::new(Some((15.0, 660.0)), &Limits::default());
        assert_eq!((bounds.min_ft, bounds.max_ft), (7.5, 1320.0));
        for bad in [f32::NAN, f32::INFINITY, -9.83, 0.0, 7.0, 1400.0, 1e30] {
            let e = estimate(ids("a"), Outcome::Ranged(inf(bad, 1, 0)), &bounds);
            assert_eq!(
                e.status,
                proto::DetectionStatus::ImplausibleRange as i32,
                "{bad}"
            );
            assert_eq!(
                (e.range_ft, e.range_m, e.range_variance_m2),
                (0.0, 0.0, None)
            );
            assert!(
                e.status_message.contains("plausible"),
                "{}",
                e.status_message
            );
        }
        let e = estimate(ids("a"), Outcome::Ranged(inf(8.0, 1, 0)), &bounds);
        assert_eq!(e.status, proto::DetectionStatus::Ok as i32);
    }

    fn ids(d: &str) -> DetectionIds {
        DetectionIds {
            detection_id: d.into(),
            track_id: format!("t-{d}"),
            span: Default::default(),
        }
    }

    fn inf(range_ft: f32, batch_id: u64, queue_us: u64) -> Inference {
        Inference {
            range_ft,
            log_var: Some(0.0),
            queue_us,
            inference_us: 100,
            batch_id,
            batch_size: 2,
        }
    }

    #[test]
    fn order_units_and_timings() {
        let r = build(
            RequestMeta {
                camera_id: "cam".into(),
                frame_id: 7,
                capture_time: None,
            },
            &ModelIdentity {
                name: "m".into(),
                version: "1".into(),
            },
            &RangeBounds::default(),
            vec![ids("a"), ids("b"), ids("c")],
            vec![
                Outcome::Ranged(inf(100.0, 3, 50)),
                Outcome::Skipped(Skip {
                    status: proto::DetectionStatus::BoxOutsideFrame,
                    message: "outside".into(),
                }),
                Outcome::Ranged(inf(200.0, 4, 80)),
            ],
            StageTimes {
                decode_us: 1,
                preprocess_us: 2,
                total_us: 9,
            },
        );
        assert_eq!((r.camera_id.as_str(), r.frame_id), ("cam", 7));
        let e = &r.estimates;
        assert_eq!(e[0].detection_id, "a");
        assert_eq!(e[0].track_id, "t-a");
        assert_eq!(e[0].range_ft, 100.0);
        assert_eq!(e[0].range_m, 30.48);
        // exp(0) = 1 ft² = 0.09290304 m².
        assert!((e[0].range_variance_m2.unwrap() - 0.092_903_04).abs() < 1e-7);
        assert_eq!(e[1].status, proto::DetectionStatus::BoxOutsideFrame as i32);
        assert_eq!(e[1].range_variance_m2, None);
        assert_eq!(e[2].range_ft, 200.0);
        let t = r.timings.unwrap();
        assert_eq!((t.queue_us, t.inference_us), (80, 200));
    }
}
