//! Stage 0, the gRPC adapter: `dronedar.v1.Ranging` over the
//! [`Pipeline`]. It adds only what belongs to a call: the caller's
//! deadline (`deadline`), the request span and its caller's trace, the
//! request metrics, and on `EstimateStream` the pipelining, the per-track
//! filter and a failed request's answer in place of the stream's end.
//! Failures become statuses through `ServerError`, in one place.

use std::pin::Pin;
use std::sync::Arc;

use futures::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};
use tracing::Instrument;

use crate::deadline;
use crate::error::ServerError;
use crate::pipeline::Pipeline;
use crate::proto::{self, ranging_server::Ranging};
use crate::request::RequestMeta;
use crate::response::{self, ModelIdentity};
use crate::telemetry::Caller;
use crate::tracking::{TrackBudget, Tracker, TrackingConfig};

/// How streams are served.
#[derive(Debug)]
pub struct StreamSettings {
    /// Requests a stream works on at once (`server.stream_pipeline_depth`).
    pub depth: usize,
    pub tracking: TrackingConfig,
    /// Track state of every stream together (`tracking.max_total_track_bytes`).
    pub track_budget: Arc<TrackBudget>,
}

/// The `dronedar.v1.Ranging` implementation.
#[derive(Debug, Clone)]
pub struct RangingService {
    pipeline: Arc<Pipeline>,
    streams: Arc<StreamSettings>,
}

impl RangingService {
    pub fn new(pipeline: Arc<Pipeline>, streams: StreamSettings) -> Self {
        Self {
            pipeline,
            streams: Arc::new(streams),
        }
    }
}

fn record(method: &'static str, code: tonic::Code, started: std::time::Instant) {
    metrics::counter!(crate::metrics::REQUESTS, "method" => method, "code" => format!("{code:?}"))
        .increment(1);
    metrics::histogram!(crate::metrics::REQUEST_SECONDS, "method" => method)
        .record(started.elapsed().as_secs_f64());
}

/// Takes the truth reports a request carries (`EstimateRequest.truths`)
/// before its detections are answered. `refused` is asked only when there
/// are some: whether the caller may report. More reports than
/// `max_detections` fail the request as too many detections do.
async fn take_truths(
    pipeline: &Pipeline,
    req: &mut proto::EstimateRequest,
    refused: impl FnOnce() -> Option<ServerError>,
) -> Result<Vec<proto::TruthAck>, ServerError> {
    if req.truths.is_empty() {
        return Ok(Vec::new());
    }
    let limits = &pipeline.limits;
    if req.truths.len() > limits.max_detections {
        return Err(ServerError::ResourceExhausted(format!(
            "{} truth reports in one request, above the limit of {} (limits.max_detections)",
            req.truths.len(),
            limits.max_detections
        )));
    }
    let truths = std::mem::take(&mut req.truths);
    let refused = refused();
    let acks = pipeline
        .calibration
        .report_all(&truths, refused.as_ref(), limits.max_id_bytes);
    if acks.iter().any(taken) {
        pipeline.calibration.durable().await?;
    }
    Ok(acks)
}

/// An ack that says the report counts: ACCEPTED, or DUPLICATE (a resend of
/// one taken before, whose write may have failed or whose ack was lost).
/// Either is sent only once the state file holds it.
fn taken(ack: &proto::TruthAck) -> bool {
    ack.status == proto::TruthStatus::Accepted as i32
        || ack.status == proto::TruthStatus::Duplicate as i32
}

/// A unary call's end: its metrics, and its result as tonic wants it.
fn answer<T>(
    method: &'static str,
    started: std::time::Instant,
    result: Result<T, ServerError>,
) -> Result<Response<T>, Status> {
    let code = result
        .as_ref()
        .map_or_else(ServerError::code, |_| tonic::Code::Ok);
    record(method, code, started);
    result.map(Response::new).map_err(Status::from)
}

type ResponseStream = Pin<Box<dyn Stream<Item = Result<proto::EstimateResponse, Status>> + Send>>;

#[tonic::async_trait]
impl Ranging for RangingService {
    async fn estimate(
        &self,
        request: Request<proto::EstimateRequest>,
    ) -> Result<Response<proto::EstimateResponse>, Status> {
        let started = std::time::Instant::now();
        let deadline = deadline::of(&request);
        let peer = request.remote_addr();
        let (metadata, _, mut req) = request.into_parts();
        let pipeline = &self.pipeline;
        let acks = match take_truths(pipeline, &mut req, || {
            pipeline.calibration.check_caller(&metadata, peer).err()
        })
        .await
        {
            Ok(acks) => acks,
            Err(e) => {
                record("Estimate", e.code(), started);
                return Err(e.into());
            }
        };
        let meta = RequestMeta::echoed(&req, &pipeline.limits);
        let span =
            tracing::info_span!("estimate", camera_id = %meta.camera_id, frame_id = meta.frame_id);
        Caller::from_metadata(&metadata).adopt(&span);
        let work = pipeline.estimate(req, meta, deadline).instrument(span);
        let result = match deadline::give_up(deadline) {
            Some(give_up) => tokio::time::timeout_at(give_up, work)
                .await
                .unwrap_or(Err(ServerError::DeadlineExceeded)),
            None => work.await,
        }
        .and_then(|r| response::check_size(&r, &pipeline.limits).map(|()| r));
        if let Err(e) = &result {
            tracing::debug!(error = %e, "estimate failed");
        }
        let code = result
            .as_ref()
            .map_or_else(ServerError::code, |_| tonic::Code::Ok);
        record("Estimate", code, started);
        result
            .map(|mut r| {
                r.truth_acks = acks;
                Response::new(r)
            })
            .map_err(Status::from)
    }

    type EstimateStreamStream = ResponseStream;

    async fn estimate_stream(
        &self,
        request: Request<Streaming<proto::EstimateRequest>>,
    ) -> Result<Response<Self::EstimateStreamStream>, Status> {
        let pipeline = self.pipeline.clone();
        let mut draining = pipeline.draining.clone();
        // On shutdown, stop reading; requests already read are still answered.
        let stop = async move {
            let _ = draining.wait_for(|d| *d).await;
        };
        // The caller's trace, from the stream's metadata, for every request.
        let peer = request.remote_addr();
        let (metadata, _, requests) = request.into_parts();
        let caller = Caller::from_metadata(&metadata);
        // Whether the stream's caller may report truth, decided once.
        let refused: Arc<Option<ServerError>> =
            Arc::new(pipeline.calibration.check_caller(&metadata, peer).err());
        let out = requests
            .take_until(stop)
            .map(move |item| {
                let pipeline = pipeline.clone();
                let caller = caller.clone();
                let refused = refused.clone();
                async move {
                    let started = std::time::Instant::now();
                    let mut req = item?;
                    let meta = RequestMeta::echoed(&req, &pipeline.limits);
                    let acks = match take_truths(&pipeline, &mut req, || {
                        (*refused).as_ref().map(|e| ServerError::PermissionDenied(e.to_string()))
                    })
                    .await
                    {
                        Ok(acks) => acks,
                        Err(e) => {
                            record("EstimateStream", e.code(), started);
                            return Ok(response::failed(meta, &pipeline.identity(), &e));
                        }
                    };
                    let span = tracing::info_span!("estimate_stream", camera_id = %meta.camera_id, frame_id = meta.frame_id);
                    caller.adopt(&span);
                    let result = pipeline
                        .estimate(req, meta.clone(), None)
                        .instrument(span)
                        .await;
                    let code = result.as_ref().map_or_else(ServerError::code, |_| tonic::Code::Ok);
                    record("EstimateStream", code, started);
                    // A bad request fails only its own response; the stream goes on.
                    let mut resp = result
                        .unwrap_or_else(|e| response::failed(meta, &pipeline.identity(), &e));
                    resp.truth_acks = acks;
                    Ok(resp)
                }
            })
            .buffered(self.streams.depth);
        // Filtering runs after `buffered`, which yields in request order, so
        // each track sees its measurements in capture order.
        let mut tracker = Tracker::with_budget(
            self.streams.tracking.clone(),
            self.streams.track_budget.clone(),
        );
        let pipeline = self.pipeline.clone();
        let out = out.map(move |r: Result<proto::EstimateResponse, Status>| {
            r.map(|mut resp| {
                // A response without an engine is an error, which the
                // tracker leaves alone.
                if let Some(engine) = pipeline.engine.get() {
                    tracker.apply(&mut resp, engine.bounds.metres());
                }
                match response::check_size(&resp, &pipeline.limits) {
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
                        // The reports were taken: their acks still go back.
                        let mut failed = response::failed(meta, &model, &e);
                        failed.truth_acks = resp.truth_acks;
                        failed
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
        let result = self.pipeline.engine().map(|e| proto::ModelInfo {
            calibrations: self.pipeline.calibration.describe(),
            ..e.info.clone()
        });
        answer("GetModelInfo", started, result)
    }

    async fn report_truth(
        &self,
        request: Request<proto::TruthReport>,
    ) -> Result<Response<proto::TruthAck>, Status> {
        let started = std::time::Instant::now();
        let peer = request.remote_addr();
        let (metadata, _, report) = request.into_parts();
        let calibration = &self.pipeline.calibration;
        let mut result = calibration
            .check_caller(&metadata, peer)
            .and_then(|()| calibration.report(&report, self.pipeline.limits.max_id_bytes));
        if matches!(&result, Ok(ack) if taken(ack)) {
            result = calibration.durable().await.and(result);
        }
        answer("ReportTruth", started, result)
    }

    async fn reset_calibration(
        &self,
        request: Request<proto::ResetCalibrationRequest>,
    ) -> Result<Response<proto::CameraCalibration>, Status> {
        let started = std::time::Instant::now();
        let peer = request.remote_addr();
        let (metadata, _, req) = request.into_parts();
        let calibration = &self.pipeline.calibration;
        let max = self.pipeline.limits.max_id_bytes;
        let result =
            calibration.check_caller(&metadata, peer).and_then(
                |()| match crate::validate::id_over("camera_id", &req.camera_id, max) {
                    Some(why) => Err(ServerError::InvalidArgument(why)),
                    None => Ok(calibration.reset(&req.camera_id)),
                },
            );
        let result = match result {
            Ok(c) => calibration.durable().await.map(|()| c),
            Err(e) => Err(e),
        };
        answer("ResetCalibration", started, result)
    }
}
