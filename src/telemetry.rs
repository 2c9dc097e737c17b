//! OpenTelemetry traces: the request spans exported over OTLP/gRPC, off
//! unless `[telemetry] otlp_endpoint` (or `OTEL_EXPORTER_OTLP_ENDPOINT`) is
//! set. A W3C `traceparent` in the request metadata makes the request span
//! a child of the caller's; the stage spans (validate, decode, preprocess,
//! and per crop queue and inference) are its children.
//!
//! Queue and inference happen in the batcher task and the model threads,
//! for many requests at once; their spans are not carried there but
//! recorded afterwards, under the request span, from the timings each
//! crop's answer brings back ([`Inference::queue_us`],
//! [`Inference::inference_us`]), with explicit start and end times.
//!
//! Export never holds a request up: a span is handed to a bounded queue
//! (`telemetry.max_queue_spans`) drained by the SDK's batch processor on
//! its own thread; a span that finds the queue full is dropped and counted
//! in [`crate::metrics::SPANS_DROPPED`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, SystemTime};

use opentelemetry::propagation::{Extractor, TextMapPropagator};
use opentelemetry::trace::{Span as _, Tracer as _, TracerProvider as _};
use opentelemetry::{Context, KeyValue};
use opentelemetry_otlp::WithExportConfig;
use opentelemetry_sdk::error::OTelSdkResult;
use opentelemetry_sdk::propagation::TraceContextPropagator;
use opentelemetry_sdk::trace::{
    BatchConfigBuilder, BatchSpanProcessor, Sampler, SdkTracerProvider, SpanData, SpanExporter,
    SpanProcessor,
};
use serde::Deserialize;
use tracing_opentelemetry::OpenTelemetrySpanExt;
use tracing_subscriber::Layer;

use crate::backend::Inference;
use crate::error::ServerError;

/// Read when `telemetry.otlp_endpoint` is empty.
pub const ENDPOINT_VAR: &str = "OTEL_EXPORTER_OTLP_ENDPOINT";
/// Read when `telemetry.service_name` is empty.
pub const SERVICE_NAME_VAR: &str = "OTEL_SERVICE_NAME";
/// The service name when neither the key nor the variable gives one.
pub const DEFAULT_SERVICE_NAME: &str = "dronedar-server";
/// Instrumentation scope of every span.
const SCOPE: &str = "dronedar-server";

/// `[telemetry]`: trace export.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetryConfig {
    /// OTLP/gRPC collector, `http://host:4317`; empty: no export (unless
    /// `OTEL_EXPORTER_OTLP_ENDPOINT` is set).
    pub otlp_endpoint: String,
    /// `service.name` of the spans; empty: `OTEL_SERVICE_NAME`, else
    /// `dronedar-server`.
    pub service_name: String,
    /// Fraction of traces the server starts that are kept; a caller's
    /// sampled flag always decides for its own traces.
    pub sampling_ratio: f64,
    /// Spans waiting for export at most; beyond it spans are dropped.
    pub max_queue_spans: usize,
    /// Longest one export may take, ms.
    pub export_timeout_ms: u64,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        Self {
            otlp_endpoint: String::new(),
            service_name: String::new(),
            sampling_ratio: 1.0,
            max_queue_spans: 2048,
            export_timeout_ms: 5000,
        }
    }
}

impl TelemetryConfig {
    /// Fills the empty endpoint and service name from the standard
    /// `OTEL_*` variables, as `var` gives them (`std::env::var` in main).
    pub fn with_env(mut self, var: impl Fn(&str) -> Option<String>) -> Self {
        if self.otlp_endpoint.is_empty()
            && let Some(e) = var(ENDPOINT_VAR)
        {
            self.otlp_endpoint = e;
        }
        if self.service_name.is_empty()
            && let Some(n) = var(SERVICE_NAME_VAR)
        {
            self.service_name = n;
        }
        self
    }

    pub fn enabled(&self) -> bool {
        !self.otlp_endpoint.is_empty()
    }

    /// Checks the keys, naming the bad one.
    pub fn check(&self) -> Result<(), ServerError> {
        let bad = |key: &str, reason: String| ServerError::Config {
            key: format!("telemetry.{key}"),
            reason,
        };
        if self.enabled() {
            let e = &self.otlp_endpoint;
            let uri: http::Uri = e.parse().map_err(|err| {
                bad(
                    "otlp_endpoint",
                    format!("{e:?} (or {ENDPOINT_VAR}) is not a URL: {err}"),
                )
            })?;
            if uri.scheme_str() != Some("http") || uri.authority().is_none() {
                return Err(bad(
                    "otlp_endpoint",
                    format!("{e:?} (or {ENDPOINT_VAR}) must be http://host:port"),
                ));
            }
        }
        if !(0.0..=1.0).contains(&self.sampling_ratio) {
            return Err(bad("sampling_ratio", "must be in [0, 1]".into()));
        }
        if self.max_queue_spans == 0 || self.max_queue_spans > 1 << 20 {
            return Err(bad("max_queue_spans", "must be within 1..=1048576".into()));
        }
        if self.export_timeout_ms == 0 || self.export_timeout_ms > 60_000 {
            return Err(bad("export_timeout_ms", "must be within 1..=60000".into()));
        }
        Ok(())
    }
}

/// Whether spans are exported (set once, by [`start`]).
static ENABLED: AtomicBool = AtomicBool::new(false);

/// The running export; [`Telemetry::shutdown`] flushes it.
#[derive(Debug)]
pub struct Telemetry {
    provider: SdkTracerProvider,
}

/// The `tracing` layer that turns the server's spans into OpenTelemetry's.
pub type BoxedLayer = Box<dyn Layer<tracing_subscriber::Registry> + Send + Sync>;

/// Starts export when the config enables it (call inside the tokio
/// runtime: the gRPC channel lives on it). Returns the layer to install
/// next to the log layer.
pub fn start(c: &TelemetryConfig) -> Result<Option<(Telemetry, BoxedLayer)>, ServerError> {
    if !c.enabled() {
        return Ok(None);
    }
    c.check()?;
    // The drop counter needs the recorder; installing it here is idempotent.
    crate::metrics::handle()?;
    let exporter = opentelemetry_otlp::SpanExporter::builder()
        .with_tonic()
        .with_endpoint(c.otlp_endpoint.clone())
        .with_timeout(Duration::from_millis(c.export_timeout_ms))
        .build()
        // Fails on a bad endpoint or an OTEL_EXPORTER_OTLP_* variable the
        // exporter cannot honour (gzip or zstd compression is not built in).
        .map_err(|e| ServerError::Config {
            key: "telemetry".into(),
            reason: format!("the OTLP exporter for {}: {e}", c.otlp_endpoint),
        })?;
    let pending = Arc::new(AtomicUsize::new(0));
    let batch = BatchConfigBuilder::default()
        .with_max_queue_size(c.max_queue_spans)
        .with_max_export_batch_size(c.max_queue_spans.min(512))
        .build();
    let processor = BatchSpanProcessor::builder(Counted {
        inner: exporter,
        pending: pending.clone(),
    })
    .with_batch_config(batch)
    .build();
    let name = if c.service_name.is_empty() {
        DEFAULT_SERVICE_NAME.to_owned()
    } else {
        c.service_name.clone()
    };
    let provider = SdkTracerProvider::builder()
        .with_span_processor(Bounded {
            inner: processor,
            pending,
            capacity: c.max_queue_spans,
        })
        .with_sampler(Sampler::ParentBased(Box::new(Sampler::TraceIdRatioBased(
            c.sampling_ratio,
        ))))
        .with_resource(
            opentelemetry_sdk::Resource::builder_empty()
                .with_service_name(name)
                .build(),
        )
        .build();
    opentelemetry::global::set_tracer_provider(provider.clone());
    metrics::counter!(crate::metrics::SPANS_DROPPED).increment(0);
    ENABLED.store(true, Ordering::Relaxed);
    let layer = tracing_opentelemetry::layer()
        .with_tracer(provider.tracer(SCOPE))
        .with_filter(
            tracing_subscriber::filter::Targets::new()
                .with_target("dronedar_server", tracing::Level::INFO),
        )
        .boxed();
    Ok(Some((Telemetry { provider }, layer)))
}

impl Telemetry {
    /// Exports what is queued, waiting at most `timeout`. Blocks: call it
    /// from a blocking thread while the runtime still runs.
    pub fn shutdown(self, timeout: Duration) {
        if let Err(e) = self.provider.shutdown_with_timeout(timeout) {
            tracing::warn!(error = %e, "trace export did not finish at shutdown");
        }
    }
}

/// The caller's trace, from a W3C `traceparent` in the request metadata
/// (none when export is off or the header is absent or invalid).
#[derive(Clone, Default)]
pub(crate) struct Caller(Option<Context>);

impl Caller {
    pub fn from_metadata(metadata: &tonic::metadata::MetadataMap) -> Self {
        if !ENABLED.load(Ordering::Relaxed) {
            return Self(None);
        }
        let cx = TraceContextPropagator::new()
            .extract_with_context(&Context::new(), &Metadata(metadata));
        Self(Some(cx))
    }

    /// Makes `span` (not entered yet) a child of the caller's span.
    pub fn adopt(&self, span: &tracing::Span) {
        if let Some(cx) = &self.0 {
            // Fails only for a disabled (filtered out) span: nothing to parent.
            let _ = span.set_parent(cx.clone());
        }
    }
}

struct Metadata<'a>(&'a tonic::metadata::MetadataMap);

impl Extractor for Metadata<'_> {
    fn get(&self, key: &str) -> Option<&str> {
        self.0.get(key)?.to_str().ok()
    }

    fn keys(&self) -> Vec<&str> {
        self.0
            .keys()
            .filter_map(|k| match k {
                tonic::metadata::KeyRef::Ascii(k) => Some(k.as_str()),
                tonic::metadata::KeyRef::Binary(_) => None,
            })
            .collect()
    }
}

/// Records a crop's `queue` and `inference` spans under the current
/// (request) span, from its answer's timings; `enqueued` is when it entered
/// the queue.
pub(crate) fn record_crop(
    enqueued: SystemTime,
    inf: &Inference,
    camera_id: &str,
    frame_id: u64,
    i: usize,
) {
    if !ENABLED.load(Ordering::Relaxed) {
        return;
    }
    let cx = tracing::Span::current().context();
    let tracer = opentelemetry::global::tracer(SCOPE);
    let attrs = |more: Vec<KeyValue>| {
        let mut a = vec![
            KeyValue::new("camera_id", camera_id.to_owned()),
            KeyValue::new("frame_id", frame_id as i64),
            KeyValue::new("detection_index", i as i64),
        ];
        a.extend(more);
        a
    };
    let queued = enqueued + Duration::from_micros(inf.queue_us);
    let done = queued + Duration::from_micros(inf.inference_us);
    let mut q = tracer
        .span_builder("queue")
        .with_start_time(enqueued)
        .with_attributes(attrs(Vec::new()))
        .start_with_context(&tracer, &cx);
    q.end_with_timestamp(queued);
    let mut m = tracer
        .span_builder("inference")
        .with_start_time(queued)
        .with_attributes(attrs(vec![
            KeyValue::new("batch_id", inf.batch_id as i64),
            KeyValue::new("batch_size", inf.batch_size as i64),
        ]))
        .start_with_context(&tracer, &cx);
    m.end_with_timestamp(done);
}

/// The span queue's bound: spans handed on and not yet given to the
/// exporter are counted, and one beyond the capacity is dropped (and
/// counted) here, so the batch processor's own queue never fills.
#[derive(Debug)]
struct Bounded {
    inner: BatchSpanProcessor,
    pending: Arc<AtomicUsize>,
    capacity: usize,
}

impl SpanProcessor for Bounded {
    fn on_start(&self, span: &mut opentelemetry_sdk::trace::Span, cx: &Context) {
        self.inner.on_start(span, cx);
    }

    fn on_end(&self, span: SpanData) {
        if self.pending.fetch_add(1, Ordering::AcqRel) >= self.capacity {
            self.pending.fetch_sub(1, Ordering::AcqRel);
            metrics::counter!(crate::metrics::SPANS_DROPPED).increment(1);
            return;
        }
        self.inner.on_end(span);
    }

    fn force_flush(&self) -> OTelSdkResult {
        self.inner.force_flush()
    }

    fn shutdown_with_timeout(&self, timeout: Duration) -> OTelSdkResult {
        self.inner.shutdown_with_timeout(timeout)
    }

    fn set_resource(&mut self, resource: &opentelemetry_sdk::Resource) {
        self.inner.set_resource(resource);
    }
}

/// The exporter, telling [`Bounded`] when spans leave the queue.
#[derive(Debug)]
struct Counted<E> {
    inner: E,
    pending: Arc<AtomicUsize>,
}

impl<E: SpanExporter> SpanExporter for Counted<E> {
    async fn export(&self, batch: Vec<SpanData>) -> OTelSdkResult {
        self.pending.fetch_sub(batch.len(), Ordering::AcqRel);
        self.inner.export(batch).await
    }

    fn shutdown_with_timeout(&mut self, timeout: Duration) -> OTelSdkResult {
        self.inner.shutdown_with_timeout(timeout)
    }

    fn force_flush(&mut self) -> OTelSdkResult {
        self.inner.force_flush()
    }

    fn set_resource(&mut self, resource: &opentelemetry_sdk::Resource) {
        self.inner.set_resource(resource);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_win_over_the_environment_and_bad_values_are_named() {
        let env = |k: &str| match k {
            ENDPOINT_VAR => Some("http://collector:4317".to_owned()),
            SERVICE_NAME_VAR => Some("from-env".to_owned()),
            _ => None,
        };
        let c = TelemetryConfig::default().with_env(env);
        assert_eq!(c.otlp_endpoint, "http://collector:4317");
        assert_eq!(c.service_name, "from-env");
        let c = TelemetryConfig {
            otlp_endpoint: "http://mine:4317".into(),
            service_name: "mine".into(),
            ..TelemetryConfig::default()
        }
        .with_env(env);
        assert_eq!(
            (c.otlp_endpoint.as_str(), c.service_name.as_str()),
            ("http://mine:4317", "mine")
        );
        assert!(!TelemetryConfig::default().with_env(|_| None).enabled());

        type Mutation = fn(&mut TelemetryConfig);
        let cases: [(Mutation, &str); 5] = [
            (
                |c| c.otlp_endpoint = "not a url".into(),
                "telemetry.otlp_endpoint",
            ),
            (
                |c| c.otlp_endpoint = "https://x:4317".into(),
                "telemetry.otlp_endpoint",
            ),
            (|c| c.sampling_ratio = 1.5, "telemetry.sampling_ratio"),
            (|c| c.max_queue_spans = 0, "telemetry.max_queue_spans"),
            (|c| c.export_timeout_ms = 0, "telemetry.export_timeout_ms"),
        ];
        for (mutate, key) in cases {
            let mut c = TelemetryConfig::default();
            mutate(&mut c);
            let e = c.check().unwrap_err().to_string();
            assert!(e.contains(key), "{e} should name {key}");
        }
        TelemetryConfig {
            otlp_endpoint: "http://127.0.0.1:4317".into(),
            ..TelemetryConfig::default()
        }
        .check()
        .unwrap();
    }
}
