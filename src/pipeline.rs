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
use dronedar_core::geometry::FrameSize;
use dronedar_core::sample::InputSpec;
use tokio::sync::watch;
use tokio::time::Instant;

use crate::backend::Inference;
use crate::calibration::Calibration;
use crate::cameras::CameraTable;
use crate::decode_budget::DecodeBudget;
use crate::engine::Engine;
use crate::error::ServerError;
use crate::limits::Limits;
use crate::preprocess::{PreparedRequest, Slot};
use crate::proto;
use crate::queue::{Admission, Queue};
use crate::request::{RequestMeta, Skip, box_px};
use crate::response::{self, ModelIdentity, Outcome, StageTimes};
use crate::span::Spans;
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
    /// Span per detector class; the engine joins it with the model's prior.
    pub classes: dronedar_core::span::ClassTable,
    /// Decoded pixels of every request together (`limits.max_decoded_bytes_*`).
    pub decode_budget: DecodeBudget,
    /// Flips to true when shutdown starts.
    pub draining: watch::Receiver<bool>,
    /// `server.inline_prepare_bytes`.
    pub inline_prepare_bytes: usize,
    /// Recent answers and each camera's factor (`[calibration]`).
    pub calibration: Arc<Calibration>,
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
        let queued = if prepares_inline(
            &req,
            self.inline_prepare_bytes,
            engine.spec.size,
            self.limits.max_detections,
        ) {
            metrics::counter!(crate::metrics::PREPARED, "on" => "runtime").increment(1);
            self.prepare(req, meta, &parent, &cancel, deadline)?
        } else {
            metrics::counter!(crate::metrics::PREPARED, "on" => "pool").increment(1);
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
        let mut resp = response::build(
            prepared.meta,
            &engine.identity,
            &engine.bounds,
            prepared.ids,
            outcomes,
            StageTimes {
                decode_us: prepared.decode_us,
                preprocess_us: prepared.preprocess_us,
                total_us: 0,
            },
        );
        self.calibration.answered(&mut resp, engine.bounds.metres());
        if let Some(t) = resp.timings.as_mut() {
            t.total_us = started.elapsed().as_micros() as u64;
        }
        Ok(resp)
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
            .in_scope(|| {
                let tables = validate::Tables {
                    cameras: &self.cameras,
                    spans: &engine.spans,
                };
                validate::request(req, meta, &self.limits, tables, &engine.spec)
            })?;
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
    spans: &Spans,
    spec: &InputSpec,
    cancel: &Cancel,
) -> Result<PreparedRequest, ServerError> {
    let meta = RequestMeta::echoed(&req, limits);
    let tables = validate::Tables { cameras, spans };
    let valid = validate::request(req, meta, limits, tables, spec)?;
    let decoded = decode::request(valid, limits.max_pixels, cancel)?;
    Ok(preprocess::request(decoded, spec))
}

/// Whether a request is cheap enough to prepare without the blocking pool
/// (`server.inline_prepare_bytes`): see [`inline_work_bytes`]. One pre-cut
/// crop at the model's size costs tens of microseconds to check, copy and
/// resize, less than sending it to the blocking pool and back, which a lone
/// crop waits out twice. Checked on the message as it arrived, before
/// validation, so it costs the others nothing.
fn prepares_inline(
    req: &proto::EstimateRequest,
    limit: usize,
    size: u32,
    max_detections: usize,
) -> bool {
    // Too many detections is refused by validation; counting them all here
    // would itself be work on the runtime.
    limit > 0
        && req.detections.len() <= max_detections
        && work_within(req, size, limit as u64).is_some_and(|w| w <= limit as u64)
}

/// Bytes that preparing `req` for a model of `size`² input touches, as a
/// bound on its CPU time; `None` if any image is encoded (parsing and
/// decoding are unbounded, so always the blocking pool's). Per detection:
/// the bytes of its raw crop if it has one, the resampler's work on its
/// source rectangle (the box clipped to the frame, or the whole crop) and
/// the crop it writes. The work is not the source's bytes: the resampler
/// makes two separable passes, and the intermediate one holds
/// max(w, S) · max(h, S) pixels in the worst order, so a 65535 × 1 box
/// resized to 64² costs what a 65535 × 64 one does (4–5 ms each, issue
/// 35). Boxes validation will refuse cost nothing; a raw frame costs
/// nothing by itself (it is viewed where it lies, never copied).
pub fn inline_work_bytes(req: &proto::EstimateRequest, size: u32) -> Option<u64> {
    work_within(req, size, u64::MAX)
}

/// [`inline_work_bytes`], counted only until it passes `stop` (any count
/// above `stop` is returned as soon as it is reached).
fn work_within(req: &proto::EstimateRequest, size: u32, stop: u64) -> Option<u64> {
    use proto::estimate_request::Image as Frame;
    let frame = match &req.image {
        Some(Frame::Encoded(_)) => return None,
        Some(Frame::Raw(r)) => FrameSize::new(r.width, r.height).ok(),
        None => None,
    };
    let mut bytes = 0u64;
    for d in &req.detections {
        let source = match d.crop.as_ref().and_then(|c| c.kind.as_ref()) {
            Some(proto::image::Kind::Encoded(_)) => return None,
            Some(proto::image::Kind::Raw(r)) => {
                bytes = bytes.saturating_add(r.data.len() as u64);
                Some((r.width, r.height))
            }
            None => frame.and_then(|f| {
                let r = box_px(d).crop_rect(f).ok()?;
                Some((r.width, r.height))
            }),
        };
        if let Some((w, h)) = source {
            bytes = bytes.saturating_add(resample_bytes(w, h, size));
        }
        if bytes > stop {
            break;
        }
    }
    Some(bytes)
}

/// Bytes the resampler writes to bring a `w`×`h` RGB rectangle to
/// `size`²: its intermediate pass (which bounds the copy of the rectangle
/// too) and the crop.
fn resample_bytes(w: u32, h: u32, size: u32) -> u64 {
    // Sides past 65535 are refused by validation (which runs after this,
    // on whatever a client declared); saturating keeps the count an upper
    // bound without overflowing.
    let (w, h, s) = (u64::from(w), u64::from(h), u64::from(size));
    w.max(s)
        .saturating_mul(h.max(s))
        .saturating_add(s * s)
        .saturating_mul(3)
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

    fn raw(w: u32, h: u32) -> proto::RawImage {
        proto::RawImage {
            width: w,
            height: h,
            data: vec![0; 3 * (w * h) as usize],
            format: proto::PixelFormat::Rgb8 as i32,
            ..Default::default()
        }
    }

    fn crop(kind: proto::image::Kind) -> proto::Detection {
        proto::Detection {
            crop: Some(proto::Image { kind: Some(kind) }),
            ..Default::default()
        }
    }

    fn boxed(x: f32, y: f32, w: f32, h: f32) -> proto::Detection {
        proto::Detection {
            x_min: x,
            y_min: y,
            width: w,
            height: h,
            ..Default::default()
        }
    }

    #[test]
    fn inline_work_counts_each_detections_resampling_not_the_frames_bytes() {
        let s = 64;
        let crop_out = 3 * 64 * 64;
        // A 4K raw frame with one small box: the frame is only viewed.
        let small = proto::EstimateRequest {
            image: Some(Frame::Raw(raw(3840, 2160))),
            detections: vec![boxed(100.0, 100.0, 32.0, 16.0)],
            ..Default::default()
        };
        assert_eq!(inline_work_bytes(&small, s), Some(3 * 64 * 64 + crop_out));
        // Issue 35's case: a 65535×1 frame, 37 boxes over all of it. The
        // frame is 196 KB; the work is 37 intermediates of 65535×64.
        let mut wide = proto::EstimateRequest {
            image: Some(Frame::Raw(raw(65535, 1))),
            detections: vec![boxed(-10.0, -10.0, 70000.0, 30.0); 37],
            ..Default::default()
        };
        let per_box = 3 * 65535 * 64 + crop_out;
        assert_eq!(inline_work_bytes(&wide, s), Some(37 * per_box));
        assert!(!prepares_inline(&wide, 512 << 10, s, 64));
        // Boxes validation refuses (off the frame, not finite) cost nothing.
        wide.detections = vec![
            boxed(70000.0, 0.0, 5.0, 5.0),
            boxed(f32::NAN, 0.0, 1.0, 1.0),
        ];
        assert_eq!(inline_work_bytes(&wide, s), Some(0));
        // A pre-cut crop: its bytes, and its own resampling.
        let one = proto::EstimateRequest {
            detections: vec![crop(proto::image::Kind::Raw(raw(64, 64)))],
            ..Default::default()
        };
        let one_work = 3 * 64 * 64 + 3 * 64 * 64 + crop_out;
        assert_eq!(inline_work_bytes(&one, s), Some(one_work));
        assert!(prepares_inline(&one, one_work as usize, s, 64));
        assert!(!prepares_inline(&one, one_work as usize - 1, s, 64));
        assert!(
            !prepares_inline(&one, 0, s, 64),
            "0 sends every request to the pool"
        );
        // The default bound takes one pre-cut crop at a 220² model's size.
        let paper = proto::EstimateRequest {
            detections: vec![crop(proto::image::Kind::Raw(raw(220, 220)))],
            ..Default::default()
        };
        assert!(prepares_inline(&paper, 512 << 10, 220, 64));
        assert!(
            !prepares_inline(&paper, 512 << 10, 220, 0),
            "more detections than validation takes"
        );
        // Declared sides far past validation's limits count as the most
        // work, without overflowing.
        let huge = proto::EstimateRequest {
            detections: vec![crop(proto::image::Kind::Raw(proto::RawImage {
                width: u32::MAX,
                height: u32::MAX,
                data: vec![0; 3],
                ..Default::default()
            }))],
            ..Default::default()
        };
        assert_eq!(inline_work_bytes(&huge, 64), Some(u64::MAX));
        assert!(!prepares_inline(&huge, 4 << 20, 64, 64));
    }

    #[test]
    fn an_encoded_image_anywhere_goes_to_the_pool() {
        let encoded = || proto::EncodedImage { data: vec![0; 16] };
        let frame = proto::EstimateRequest {
            image: Some(Frame::Encoded(encoded())),
            ..Default::default()
        };
        assert_eq!(inline_work_bytes(&frame, 64), None);
        let crops = proto::EstimateRequest {
            detections: vec![
                crop(proto::image::Kind::Raw(raw(2, 2))),
                crop(proto::image::Kind::Encoded(encoded())),
            ],
            ..Default::default()
        };
        assert_eq!(inline_work_bytes(&crops, 64), None);
        assert!(!prepares_inline(&crops, usize::MAX, 64, 64));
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
        let prepared = prepare_offline(
            req.clone(),
            &limits,
            &cameras,
            &Spans::default(),
            &spec,
            &cancel,
        )
        .unwrap();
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
        let e = prepare_offline(
            too_many,
            &limits,
            &cameras,
            &Spans::default(),
            &spec,
            &cancel,
        )
        .unwrap_err();
        assert!(matches!(e, ServerError::ResourceExhausted(_)), "{e}");
    }
}
