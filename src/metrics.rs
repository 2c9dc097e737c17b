//! Metric names and the Prometheus endpoint. Names are constants so the code
//! that records and the docs that explain them cannot drift.

use std::sync::OnceLock;

use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};

use crate::error::ServerError;

/// Requests by `method` and gRPC `code`.
pub const REQUESTS: &str = "dronedar_requests_total";
/// Request wall time by `method`, seconds.
pub const REQUEST_SECONDS: &str = "dronedar_request_duration_seconds";
/// Crops sent to the model.
pub const CROPS: &str = "dronedar_crops_total";
/// Detections skipped by `status`.
pub const SKIPPED: &str = "dronedar_detections_skipped_total";
/// Crops per model batch.
pub const BATCH_SIZE: &str = "dronedar_batch_size";
/// Time a crop waited in the queue, seconds.
pub const QUEUE_SECONDS: &str = "dronedar_queue_wait_seconds";
/// Time to normalise a formed batch's crops into its input tensor, seconds.
pub const ASSEMBLY_SECONDS: &str = "dronedar_batch_assembly_seconds";
/// Model execution time per batch, seconds.
pub const INFERENCE_SECONDS: &str = "dronedar_inference_seconds";
/// Crops dropped before inference by `reason` (`cancelled`, `deadline`).
pub const DROPPED: &str = "dronedar_dropped_total";
/// Crops admitted and not yet answered.
pub const IN_FLIGHT: &str = "dronedar_in_flight_crops";
/// Trace spans dropped because the export queue was full
/// (`telemetry.max_queue_spans`; a slow or unreachable collector).
pub const SPANS_DROPPED: &str = "dronedar_trace_spans_dropped_total";
/// Connections closed after `server.idle_timeout_s` with no call open.
pub const IDLE_CLOSED: &str = "dronedar_idle_connections_closed_total";
/// Connections open now (`server.max_connections` bounds it).
pub const CONNECTIONS_OPEN: &str = "dronedar_connections_open";
/// Connections closed at accept because `server.max_connections` were open.
pub const CONNECTIONS_REFUSED: &str = "dronedar_connections_refused_total";
/// Requests prepared (validated, decoded, cropped) by `on`: `runtime`
/// (inline, `server.inline_prepare_bytes`) or `pool` (the blocking pool).
pub const PREPARED: &str = "dronedar_requests_prepared_total";
/// Truth reports (ReportTruth) by `status` (the TruthStatus name).
pub const TRUTH_REPORTS: &str = "dronedar_truth_reports_total";
/// A camera's field-calibration factor (1 until it is applied), by
/// `camera_id`; `calibration.max_cameras` bounds its series.
pub const CALIBRATION_FACTOR: &str = "dronedar_calibration_factor";
/// Bytes of recent answers kept for truth reports to join with.
pub const CALIBRATION_WINDOW_BYTES: &str = "dronedar_calibration_window_bytes";
/// 1 while the model is loaded and warm.
pub const READY: &str = "dronedar_model_ready";

static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();

/// Installs the process-wide recorder once (tests start several servers in
/// one process; they share it) and returns the handle that renders it.
pub fn handle() -> Result<PrometheusHandle, ServerError> {
    if let Some(h) = HANDLE.get() {
        return Ok(h.clone());
    }
    // Serialise first installs: without it, a thread that lost
    // `set_global_recorder` could look at HANDLE before the winner stored
    // it and fail a server start (seen with concurrent test servers).
    static INSTALL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = INSTALL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some(h) = HANDLE.get() {
        return Ok(h.clone());
    }
    let seconds = [
        0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5,
        5.0, 10.0,
    ];
    let sizes = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0];
    let recorder = PrometheusBuilder::new()
        .set_buckets(&seconds)
        .and_then(|b| {
            b.set_buckets_for_metric(
                metrics_exporter_prometheus::Matcher::Full(BATCH_SIZE.into()),
                &sizes,
            )
        })
        .map_err(|e| ServerError::Internal(format!("metrics: {e}")))?
        .build_recorder();
    let h = recorder.handle();
    match metrics::set_global_recorder(recorder) {
        Ok(()) => {
            let _ = HANDLE.set(h.clone());
            Ok(h)
        }
        // Under the lock, a recorder we did not install is someone else's.
        Err(_) => Err(ServerError::Internal(
            "a foreign metrics recorder is installed".into(),
        )),
    }
}

/// How often histogram samples are folded into their buckets.
const UPKEEP_EVERY: std::time::Duration = std::time::Duration::from_secs(5);

/// Folds the recorder's histogram samples into their buckets every
/// [`UPKEEP_EVERY`] until `shutdown` resolves. The recorder keeps each
/// observation until a render or an upkeep drains it (the exporter's own
/// `install` runs this task; `build_recorder` leaves it to the caller), so a
/// server whose metrics nobody scrapes, or that serves none
/// (`server.metrics_listen = ""`), grew by every sample it recorded.
pub async fn upkeep(handle: PrometheusHandle, shutdown: impl std::future::Future<Output = ()>) {
    let mut tick = tokio::time::interval(UPKEEP_EVERY);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = tick.tick() => handle.run_upkeep(),
            () = &mut shutdown => return,
        }
    }
}

/// Serves `GET /metrics` until `shutdown` resolves.
pub async fn serve(
    listener: tokio::net::TcpListener,
    handle: PrometheusHandle,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), ServerError> {
    use axum::routing::get;
    let app = axum::Router::new().route(
        "/metrics",
        get(move || {
            let h = handle.clone();
            async move { h.render() }
        }),
    );
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown)
        .await
        .map_err(|e| ServerError::Transport(format!("metrics endpoint: {e}")))
}
