//! The gRPC handler: runs each request through the stages in order —
//! validate + decode + preprocess + enqueue (blocking pool, or inline for a
//! few raw pixels) → (batcher, model) → response — and maps failures to
//! statuses through `ServerError`.

use std::pin::Pin;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use dronedar_core::cancel::Cancel;
use dronedar_core::sample::InputSpec;
use futures::{Stream, StreamExt};
use tokio::sync::watch;
use tokio::time::Instant;
use tonic::{Request, Response, Status, Streaming};
use tracing::Instrument;

use crate::config::Limits;
use crate::error::ServerError;
use crate::preprocess::{PreparedRequest, Slot};
use crate::proto::{self, ranging_server::Ranging};
use crate::queue::Queue;
use crate::response::{self, ModelIdentity, Outcome, RangeBounds, StageTimes};
use crate::validate::{self, RequestMeta};
use crate::{decode, preprocess};

/// What exists once the model is loaded and warm.
#[derive(Debug)]
pub struct Engine {
    pub queue: Queue,
    pub spec: InputSpec,
    pub identity: ModelIdentity,
    pub info: proto::ModelInfo,
    /// Model answers accepted as ranges.
    pub bounds: RangeBounds,
}

/// State shared by every handler.
#[derive(Debug)]
pub struct Shared {
    pub engine: OnceLock<Engine>,
    pub limits: Limits,
    /// Focal lengths per camera for requests without intrinsics.
    pub cameras: crate::cameras::CameraTable,
    pub stream_depth: usize,
    pub tracking: crate::tracking::TrackingConfig,
    /// Track state of every stream together (`tracking.max_total_track_bytes`).
    pub track_budget: Arc<crate::tracking::TrackBudget>,
    /// Decoded pixels of every request together (`limits.max_decoded_bytes_*`).
    pub decode_budget: crate::decode_budget::DecodeBudget,
    /// Flips to true when shutdown starts.
    pub draining: watch::Receiver<bool>,
    /// `server.inline_prepare_bytes`.
    pub inline_prepare_bytes: usize,
}

/// The `dronedar.v1.Ranging` implementation.
#[derive(Debug, Clone)]
pub struct RangingService {
    shared: Arc<Shared>,
}

impl RangingService {
    pub fn new(shared: Arc<Shared>) -> Self {
        Self { shared }
    }
}

impl Shared {
    fn engine(&self) -> Result<&Engine, ServerError> {
        if *self.draining.borrow() {
            return Err(ServerError::Unavailable(
                "the server is shutting down".into(),
            ));
        }
        self.engine
            .get()
            .ok_or_else(|| ServerError::Unavailable("the model is still loading".into()))
    }

    /// OUT_OF_RANGE when `resp` would not fit `limits.max_message_bytes`.
    /// tonic would refuse to encode it too, but on a stream that ends the
    /// whole stream; checked here, it fails only its own request.
    fn check_size(&self, resp: &proto::EstimateResponse) -> Result<(), ServerError> {
        let len = prost::Message::encoded_len(resp);
        if len > self.limits.max_message_bytes {
            return Err(ServerError::OutOfRange(format!(
                "the answer would be {len} bytes, above the limit of {} (limits.max_message_bytes)",
                self.limits.max_message_bytes
            )));
        }
        Ok(())
    }

    /// One request through every stage. `camera_id` is the request's, as
    /// echoed (`validate::echoable_id`), which the caller already made for
    /// its span.
    pub async fn estimate(
        self: &Arc<Self>,
        req: proto::EstimateRequest,
        camera_id: String,
        deadline: Option<Instant>,
    ) -> Result<proto::EstimateResponse, ServerError> {
        let started = std::time::Instant::now();
        let engine = self.engine()?;
        let frame_id = req.frame_id;
        // Dropping this future (the caller left) does not stop a blocking
        // task; the guard's cancel, polled by the decoder, does.
        let cancel = Cancel::with_deadline(
            deadline
                .and_then(|d| d.checked_sub(DEADLINE_MARGIN))
                .map(Instant::into_std),
        );
        let _stop_when_dropped = cancel.on_drop();
        let parent = tracing::Span::current();
        let crop_bytes = 3 * (engine.spec.size as usize).pow(2);
        let queued = if prepares_inline(&req, self.inline_prepare_bytes, crop_bytes) {
            self.prepare(req, &camera_id, &parent, &cancel, deadline)?
        } else {
            // Validation reads image headers (libjpeg's marker walk, a scan
            // count over up to `max_message_bytes`) and decoding is
            // unbounded in time, so they run on the blocking pool rather
            // than on the runtime's few workers, where they would delay
            // every other connection.
            let (shared, camera) = (Arc::clone(self), camera_id.clone());
            tokio::task::spawn_blocking(move || {
                shared.prepare(req, &camera, &parent, &cancel, deadline)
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
                    crate::telemetry::record_crop(enqueued, &inf, &camera_id, frame_id, i);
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
}

impl Shared {
    /// Validate, admit, decode, preprocess and enqueue: everything before
    /// the wait for the model. The crops are queued from here, so the
    /// batcher sees them before the caller's task has been woken.
    fn prepare(
        &self,
        req: proto::EstimateRequest,
        camera: &str,
        parent: &tracing::Span,
        cancel: &Cancel,
        deadline: Option<Instant>,
    ) -> Result<Queued, ServerError> {
        let engine = self.engine.get().ok_or_else(|| {
            ServerError::Internal("the model was loaded and is not any more".into())
        })?;
        let frame_id = req.frame_id;
        let valid = tracing::info_span!(parent: parent, "validate", camera_id = %camera, frame_id)
            .in_scope(|| validate::request(req, &self.limits, &self.cameras, &engine.spec))?;
        let admission = engine.queue.admit(valid.crops_needed())?;
        // Released with the pixels, when this returns, even if the caller
        // left before.
        let _decoded = self.decode_budget.admit(valid.decoded_bytes)?;
        let d = tracing::info_span!(parent: parent, "decode", camera_id = %camera, frame_id)
            .in_scope(|| decode::request(valid, self.limits.max_pixels, cancel))?;
        let prepared =
            tracing::info_span!(parent: parent, "preprocess", camera_id = %camera, frame_id)
                .in_scope(|| preprocess::request(d, &engine.spec));
        Queued::enqueue(prepared, admission, &engine.queue, deadline)
    }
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
    pending: Vec<Result<(std::time::SystemTime, QueueReply), validate::Skip>>,
    /// Held until the answer is built (or the caller leaves).
    admission: crate::queue::Admission,
}

type QueueReply = tokio::sync::oneshot::Receiver<Result<crate::queue::Inference, ServerError>>;

impl Queued {
    /// Enqueues every crop first, so that they can share batches.
    fn enqueue(
        mut prepared: PreparedRequest,
        admission: crate::queue::Admission,
        queue: &Queue,
        deadline: Option<Instant>,
    ) -> Result<Self, ServerError> {
        let slots = std::mem::take(&mut prepared.slots);
        let mut pending = Vec::with_capacity(slots.len());
        for slot in slots {
            pending.push(match slot {
                Slot::Ready(sample) => Ok((
                    std::time::SystemTime::now(),
                    queue.enqueue(sample, deadline)?,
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

/// The caller's timeout from the `grpc-timeout` header ("100m" = 100 ms).
fn timeout(metadata: &tonic::metadata::MetadataMap) -> Option<Duration> {
    let v = metadata.get("grpc-timeout")?.to_str().ok()?;
    if v.len() < 2 {
        return None;
    }
    let (digits, unit) = v.split_at(v.len() - 1);
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n.checked_mul(3600)?),
        "M" => Duration::from_secs(n.checked_mul(60)?),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// The caller's deadline, from the `grpc-timeout` header.
fn deadline<T>(req: &Request<T>) -> Option<Instant> {
    Instant::now().checked_add(timeout(req.metadata())?)
}

/// tonic's server enforces `grpc-timeout` itself, but answers CANCELLED
/// ("Timeout expired") when it fires, where gRPC and this API say
/// DEADLINE_EXCEEDED. The server therefore gives up this much before the
/// caller's deadline, so that its own DEADLINE_EXCEEDED comes first; the
/// caller, whose deadline it is, loses nothing.
pub const DEADLINE_MARGIN: Duration = Duration::from_millis(5);

/// Interceptor of the Ranging service: a call whose deadline is (all but)
/// past on arrival is DEADLINE_EXCEEDED at once, before tonic reads the
/// body and while its own timer could still win.
pub fn refuse_expired(req: Request<()>) -> Result<Request<()>, Status> {
    match timeout(req.metadata()) {
        Some(t) if t <= DEADLINE_MARGIN => Err(ServerError::DeadlineExceeded.into()),
        _ => Ok(req),
    }
}

fn record(method: &'static str, code: tonic::Code, started: std::time::Instant) {
    metrics::counter!(crate::metrics::REQUESTS, "method" => method, "code" => format!("{code:?}"))
        .increment(1);
    metrics::histogram!(crate::metrics::REQUEST_SECONDS, "method" => method)
        .record(started.elapsed().as_secs_f64());
}

type ResponseStream = Pin<Box<dyn Stream<Item = Result<proto::EstimateResponse, Status>> + Send>>;

#[tonic::async_trait]
impl Ranging for RangingService {
    async fn estimate(
        &self,
        request: Request<proto::EstimateRequest>,
    ) -> Result<Response<proto::EstimateResponse>, Status> {
        let started = std::time::Instant::now();
        let deadline = deadline(&request);
        let (metadata, _, req) = request.into_parts();
        let camera_id = validate::echoable_id(&req.camera_id, &self.shared.limits);
        let span = tracing::info_span!("estimate", camera_id = %camera_id, frame_id = req.frame_id);
        crate::telemetry::Caller::from_metadata(&metadata).adopt(&span);
        let work = self
            .shared
            .estimate(req, camera_id, deadline)
            .instrument(span);
        let result = match deadline.and_then(|d| d.checked_sub(DEADLINE_MARGIN)) {
            Some(give_up) => tokio::time::timeout_at(give_up, work)
                .await
                .unwrap_or(Err(ServerError::DeadlineExceeded)),
            None => work.await,
        }
        .and_then(|r| self.shared.check_size(&r).map(|()| r));
        if let Err(e) = &result {
            tracing::debug!(error = %e, "estimate failed");
        }
        let code = result
            .as_ref()
            .map_or_else(ServerError::code, |_| tonic::Code::Ok);
        record("Estimate", code, started);
        result.map(Response::new).map_err(Status::from)
    }

    type EstimateStreamStream = ResponseStream;

    async fn estimate_stream(
        &self,
        request: Request<Streaming<proto::EstimateRequest>>,
    ) -> Result<Response<Self::EstimateStreamStream>, Status> {
        let shared = self.shared.clone();
        let mut draining = shared.draining.clone();
        // On shutdown, stop reading; requests already read are still answered.
        let stop = async move {
            let _ = draining.wait_for(|d| *d).await;
        };
        let depth = shared.stream_depth;
        // The caller's trace, from the stream's metadata, for every request.
        let (metadata, _, requests) = request.into_parts();
        let caller = crate::telemetry::Caller::from_metadata(&metadata);
        let out = requests
            .take_until(stop)
            .map(move |item| {
                let shared = shared.clone();
                let caller = caller.clone();
                async move {
                    let started = std::time::Instant::now();
                    let req = item?;
                    let meta = RequestMeta {
                        camera_id: validate::echoable_id(&req.camera_id, &shared.limits),
                        frame_id: req.frame_id,
                        capture_time: req.capture_time,
                    };
                    let span = tracing::info_span!("estimate_stream", camera_id = %meta.camera_id, frame_id = meta.frame_id);
                    caller.adopt(&span);
                    let result = shared
                        .estimate(req, meta.camera_id.clone(), None)
                        .instrument(span)
                        .await;
                    let code = result.as_ref().map_or_else(ServerError::code, |_| tonic::Code::Ok);
                    record("EstimateStream", code, started);
                    // A bad request fails only its own response; the stream goes on.
                    Ok(result.unwrap_or_else(|e| {
                        let identity = shared
                            .engine
                            .get()
                            .map(|e| e.identity.clone())
                            .unwrap_or_default();
                        response::failed(meta, &identity, &e)
                    }))
                }
            })
            .buffered(depth);
        // Filtering runs after `buffered`, which yields in request order, so
        // each track sees its measurements in capture order.
        let mut tracker = crate::tracking::Tracker::with_budget(
            self.shared.tracking.clone(),
            self.shared.track_budget.clone(),
        );
        let shared = self.shared.clone();
        let out = out.map(move |r: Result<proto::EstimateResponse, Status>| {
            r.map(|mut resp| {
                tracker.apply(&mut resp);
                match shared.check_size(&resp) {
                    Ok(()) => resp,
                    Err(e) => {
                        let meta = RequestMeta {
                            camera_id: resp.camera_id,
                            frame_id: resp.frame_id,
                            capture_time: resp.capture_time,
                        };
                        let model = ModelIdentity {
                            name: resp.model_name,
                            version: resp.model_version,
                        };
                        response::failed(meta, &model, &e)
                    }
                }
            })
        });
        Ok(Response::new(Box::pin(out)))
    }

    async fn get_model_info(
        &self,
        _request: Request<proto::GetModelInfoRequest>,
    ) -> Result<Response<proto::ModelInfo>, Status> {
        let started = std::time::Instant::now();
        let result = self.shared.engine().map(|e| e.info.clone());
        let code = result
            .as_ref()
            .map_or_else(ServerError::code, |_| tonic::Code::Ok);
        record("GetModelInfo", code, started);
        result.map(Response::new).map_err(Status::from)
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
}
