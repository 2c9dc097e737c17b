//! Stages 1–6 for one request, apart from any transport (as
//! text-embeddings-inference's `infer` sits apart from its HTTP and gRPC
//! servers): validate → admit (crops, then decoded bytes) → decode →
//! preprocess → enqueue → await the model → response. The gRPC service
//! calls [`Pipeline::estimate`] and only adds what belongs to the call:
//! its deadline, span, metrics and, on streams, tracking.
//!
//! The stages before the wait run on the blocking pool, or inline on the
//! runtime for a request of a few raw pixels (`server.inline_prepare_bytes`);
//! either way the crops are queued from the task that prepared them, so
//! the batcher sees them before the caller's task has been woken.

use std::sync::{Arc, OnceLock};

use dronedar_core::cancel::Cancel;
use dronedar_core::sample::InputSpec;
use tokio::sync::watch;
use tokio::time::Instant;

use crate::backend::Inference;
use crate::cameras::CameraTable;
use crate::decode_budget::DecodeBudget;
use crate::engine::Engine;
use crate::error::ServerError;
use crate::limits::Limits;
use crate::preprocess::{PreparedRequest, Slot};
use crate::proto;
use crate::queue::{Admission, Queue};
use crate::request::{RequestMeta, Skip};
use crate::response::{self, ModelIdentity, Outcome, StageTimes};
use crate::{deadline, decode, preprocess, telemetry, validate};

/// Everything a request needs besides itself, shared by every call.
#[derive(Debug)]
pub struct Pipeline {
    /// Set once the model is loaded and warm; until then requests are
    /// UNAVAILABLE.
    pub engine: OnceLock<Engine>,
    pub limits: Limits,
    /// Focal lengths per camera for requests without intrinsics.
    pub cameras: CameraTable,
    /// Decoded pixels of every request together (`limits.max_decoded_bytes_*`).
    pub decode_budget: DecodeBudget,
    /// Flips to true when shutdown starts.
    pub draining: watch::Receiver<bool>,
    /// `server.inline_prepare_bytes`.
    pub inline_prepare_bytes: usize,
}

impl Pipeline {
    /// The engine, unless the server is draining or still loading.
    pub fn engine(&self) -> Result<&Engine, ServerError> {
        if *self.draining.borrow() {
            return Err(ServerError::Unavailable(
                "the server is shutting down".into(),
            ));
        }
        self.engine
            .get()
            .ok_or_else(|| ServerError::Unavailable("the model is still loading".into()))
    }

    /// Who answers, for a failed request's answer: the loaded model's
    /// identity, or none before it has loaded.
    pub fn identity(&self) -> ModelIdentity {
        self.engine
            .get()
            .map(|e| e.identity.clone())
            .unwrap_or_default()
    }

    /// One request through every stage. `meta` is its identity, taken once
    /// by the caller ([`RequestMeta::echoed`]) for its span and echoed in
    /// the answer.
    pub async fn estimate(
        self: &Arc<Self>,
        req: proto::EstimateRequest,
        meta: RequestMeta,
        deadline: Option<Instant>,
    ) -> Result<proto::EstimateResponse, ServerError> {
        let started = std::time::Instant::now();
        let engine = self.engine()?;
        // Dropping this future (the caller left) does not stop a blocking
        // task; the guard's cancel, polled by the decoder, does.
        let cancel = Cancel::with_deadline(deadline::give_up(deadline).map(Instant::into_std));
        let _stop_when_dropped = cancel.on_drop();
        let parent = tracing::Span::current();
        let crop_bytes = 3 * (engine.spec.size as usize).pow(2);
        let queued = if prepares_inline(&req, self.inline_prepare_bytes, crop_bytes) {
            self.prepare(req, meta, &parent, &cancel, deadline)?
        } else {
            // Validation reads image headers (libjpeg's marker walk, a scan
            // count over up to `max_message_bytes`) and decoding is
            // unbounded in time, so they run on the blocking pool rather
            // than on the runtime's few workers, where they would delay
            // every other connection.
            let pipeline = Arc::clone(self);
            tokio::task::spawn_blocking(move || {
                pipeline.prepare(req, meta, &parent, &cancel, deadline)
            })
            .await
            .map_err(|e| ServerError::Internal(format!("preprocessing task failed: {e}")))??
        };
        let Queued {
            prepared,
            pending,
            admission,
        } = queued;
        let mut outcomes = Vec::with_capacity(pending.len());
        for (i, p) in pending.into_iter().enumerate() {
            outcomes.push(match p {
                Ok((enqueued, rx)) => {
                    let inf = rx.await.map_err(|_| {
                        ServerError::Internal("the model worker dropped the request".into())
                    })??;
                    let m = &prepared.meta;
                    telemetry::record_crop(enqueued, &inf, &m.camera_id, m.frame_id, i);
                    Outcome::Ranged(inf)
                }
                Err(skip) => Outcome::Skipped(skip),
            });
        }
        drop(admission);
        Ok(response::build(
            prepared.meta,
            &engine.identity,
            &engine.bounds,
            prepared.ids,
            outcomes,
            StageTimes {
                decode_us: prepared.decode_us,
                preprocess_us: prepared.preprocess_us,
                total_us: started.elapsed().as_micros() as u64,
            },
        ))
    }

    /// Validate, admit, decode, preprocess and enqueue: everything before
    /// the wait for the model. The crops are queued from here, so the
    /// batcher sees them before the caller's task has been woken.
    fn prepare(
        &self,
        req: proto::EstimateRequest,
        meta: RequestMeta,
        parent: &tracing::Span,
        cancel: &Cancel,
        deadline: Option<Instant>,
    ) -> Result<Queued, ServerError> {
        let engine = self.engine.get().ok_or_else(|| {
            ServerError::Internal("the model was loaded and is not any more".into())
        })?;
        // Each stage's span records the request's identity from what the
        // stage is handed, before the stage takes it.
        let valid = tracing::info_span!(parent: parent, "validate", camera_id = %meta.camera_id, frame_id = meta.frame_id)
            .in_scope(|| validate::request(req, meta, &self.limits, &self.cameras, &engine.spec))?;
        let admission = engine.queue.admit(valid.crops_needed())?;
        // Released with the pixels, when this returns, even if the caller
        // left before.
        let _decoded = self.decode_budget.admit(valid.decoded_bytes)?;
        let m = &valid.meta;
        let d = tracing::info_span!(parent: parent, "decode", camera_id = %m.camera_id, frame_id = m.frame_id)
            .in_scope(|| decode::request(valid, self.limits.max_pixels, cancel))?;
        let m = &d.meta;
        let prepared = tracing::info_span!(parent: parent, "preprocess", camera_id = %m.camera_id, frame_id = m.frame_id)
            .in_scope(|| preprocess::request(d, &engine.spec));
        Queued::enqueue(prepared, admission, &engine.queue, deadline)
    }
}

/// Stages 1–3 alone (validate, decode, crop and features), with no model,
/// queue or admission: what the fuzz targets run every client input
/// through, so that they exercise the server's own code and not a copy.
pub fn prepare_offline(
    req: proto::EstimateRequest,
    limits: &Limits,
    cameras: &CameraTable,
    spec: &InputSpec,
    cancel: &Cancel,
) -> Result<PreparedRequest, ServerError> {
    let meta = RequestMeta::echoed(&req, limits);
    let valid = validate::request(req, meta, limits, cameras, spec)?;
    let decoded = decode::request(valid, limits.max_pixels, cancel)?;
    Ok(preprocess::request(decoded, spec))
}

/// Whether a request is cheap enough to prepare without the blocking pool
/// (`server.inline_prepare_bytes`): no encoded image anywhere (no header to
/// parse, nothing to decode), and the raw pixels read plus the crops made
/// (`crop_bytes` per detection) come to at most `limit` bytes. One pre-cut
/// 220² crop (145 KB in, 145 KB out) costs tens of microseconds to check,
/// copy and resize, less than sending it to the blocking pool and back,
/// which a lone crop waits out twice. Checked on the message as it arrived,
/// before validation, so it costs the others nothing.
fn prepares_inline(req: &proto::EstimateRequest, limit: usize, crop_bytes: usize) -> bool {
    use proto::estimate_request::Image as Frame;
    if limit == 0 {
        return false;
    }
    let mut bytes = match &req.image {
        Some(Frame::Encoded(_)) => return false,
        Some(Frame::Raw(r)) => r.data.len(),
        None => 0,
    };
    for d in &req.detections {
        bytes = bytes.saturating_add(crop_bytes);
        match d.crop.as_ref().and_then(|c| c.kind.as_ref()) {
            Some(proto::image::Kind::Encoded(_)) => return false,
            Some(proto::image::Kind::Raw(r)) => bytes = bytes.saturating_add(r.data.len()),
            None => {}
        }
        if bytes > limit {
            return false;
        }
    }
    bytes <= limit
}

/// A prepared request whose crops are in the queue: per detection, when
/// its crop was queued and where its answer comes, or why it was skipped.
struct Queued {
    /// The request, its slots moved into `pending`.
    prepared: PreparedRequest,
    pending: Vec<Result<(std::time::SystemTime, QueueReply), Skip>>,
    /// Held until the answer is built (or the caller leaves).
    admission: Admission,
}

type QueueReply = tokio::sync::oneshot::Receiver<Result<Inference, ServerError>>;

impl Queued {
    /// Enqueues every crop first, so that they can share batches.
    fn enqueue(
        mut prepared: PreparedRequest,
        admission: Admission,
        queue: &Queue,
        deadline: Option<Instant>,
    ) -> Result<Self, ServerError> {
        let slots = std::mem::take(&mut prepared.slots);
        let mut pending = Vec::with_capacity(slots.len());
        for slot in slots {
            pending.push(match slot {
                Slot::Ready(input) => Ok((
                    std::time::SystemTime::now(),
                    queue.enqueue(input, deadline)?,
                )),
                Slot::Skipped(skip) => Err(skip),
            });
        }
        Ok(Self {
            prepared,
            pending,
            admission,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::estimate_request::Image as Frame;

    const LIMIT: usize = 256 << 10;

    fn raw(len: usize) -> proto::RawImage {
        proto::RawImage {
            data: vec![0; len],
            ..Default::default()
        }
    }

    fn crop(kind: proto::image::Kind) -> proto::Detection {
        proto::Detection {
            crop: Some(proto::Image { kind: Some(kind) }),
            ..Default::default()
        }
    }

    #[test]
    fn only_small_raw_requests_skip_the_blocking_pool() {
        let mut req = proto::EstimateRequest {
            image: Some(Frame::Raw(raw(LIMIT))),
            detections: vec![proto::Detection::default()],
            ..Default::default()
        };
        assert!(prepares_inline(&req, LIMIT, 0), "a raw frame at the limit");
        req.detections.push(crop(proto::image::Kind::Raw(raw(1))));
        assert!(
            !prepares_inline(&req, LIMIT, 0),
            "frame and crops count together"
        );
        req.image = None;
        assert!(prepares_inline(&req, LIMIT, 0), "raw crops under the limit");
        req.detections
            .push(crop(proto::image::Kind::Encoded(proto::EncodedImage {
                data: vec![0; 16],
            })));
        assert!(
            !prepares_inline(&req, LIMIT, 0),
            "an encoded crop, however small"
        );
        req.detections.pop();
        req.image = Some(Frame::Encoded(proto::EncodedImage { data: vec![0; 16] }));
        assert!(
            !prepares_inline(&req, LIMIT, 0),
            "an encoded frame, however small"
        );
        let many = proto::EstimateRequest {
            detections: (0..3)
                .map(|_| crop(proto::image::Kind::Raw(raw(LIMIT / 2))))
                .collect(),
            ..Default::default()
        };
        assert!(
            !prepares_inline(&many, LIMIT, 0),
            "crops adding up past the limit"
        );
        let one = proto::EstimateRequest {
            detections: vec![crop(proto::image::Kind::Raw(raw(1)))],
            ..Default::default()
        };
        assert!(prepares_inline(&one, 1, 0));
        assert!(
            !prepares_inline(&one, 0, 0),
            "0 sends every request to the pool"
        );
        // The crops a request makes count too: a small raw frame with many
        // boxes is many resizes.
        let boxes = proto::EstimateRequest {
            image: Some(Frame::Raw(raw(1000))),
            detections: vec![proto::Detection::default(); 4],
            ..Default::default()
        };
        assert!(prepares_inline(&boxes, 1000 + 4 * 100, 100));
        assert!(!prepares_inline(&boxes, 1000 + 4 * 100 - 1, 100));
    }

    /// The fuzz targets' entry: a good crop comes out ready for the model,
    /// a box off the frame as its own skip, a bad request as an error.
    #[test]
    fn prepare_offline_runs_the_stages_before_the_queue() {
        use dronedar_core::features::BoxFeatureSet;
        let spec = InputSpec {
            size: 16,
            box_features: BoxFeatureSet::WhAreaAspect,
        };
        let (w, h) = (24u32, 12u32);
        let detection = |x_min: f32, crop: Option<proto::Image>| proto::Detection {
            detection_id: format!("d{x_min}"),
            x_min,
            y_min: 10.0,
            width: w as f32,
            height: h as f32,
            crop,
            ..Default::default()
        };
        let raw_crop = proto::Image {
            kind: Some(proto::image::Kind::Raw(proto::RawImage {
                data: vec![128; (w * h * 3) as usize],
                width: w,
                height: h,
                format: proto::PixelFormat::Rgb8 as i32,
                row_stride: 0,
            })),
        };
        let req = proto::EstimateRequest {
            camera_id: "cam".into(),
            frame_width: 640,
            frame_height: 480,
            detections: vec![
                detection(100.0, Some(raw_crop.clone())),
                detection(1e6, Some(raw_crop)),
            ],
            ..Default::default()
        };
        let (limits, cameras, cancel) =
            (Limits::default(), CameraTable::default(), Cancel::default());
        let prepared = prepare_offline(req.clone(), &limits, &cameras, &spec, &cancel).unwrap();
        assert_eq!(prepared.meta.camera_id, "cam");
        assert_eq!(prepared.slots.len(), 2);
        match &prepared.slots[0] {
            Slot::Ready(input) => {
                assert_eq!(input.crop.len(), spec.crop_len());
                assert_eq!(input.features.len(), spec.feature_len());
                assert!(input.features.iter().all(|v| v.is_finite()));
            }
            Slot::Skipped(skip) => panic!("a good crop was skipped: {skip:?}"),
        }
        match &prepared.slots[1] {
            Slot::Skipped(skip) => {
                assert_eq!(
                    skip.status,
                    proto::DetectionStatus::BoxOutsideFrame,
                    "{skip:?}"
                )
            }
            Slot::Ready(_) => panic!("a box off the frame was prepared"),
        }
        let too_many = proto::EstimateRequest {
            detections: vec![proto::Detection::default(); limits.max_detections + 1],
            ..req
        };
        let e = prepare_offline(too_many, &limits, &cameras, &spec, &cancel).unwrap_err();
        assert!(matches!(e, ServerError::ResourceExhausted(_)), "{e}");
    }
}
