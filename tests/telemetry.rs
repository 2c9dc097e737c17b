//! OpenTelemetry export, black-box: the server binary with `[telemetry]`
//! exports to an in-process OTLP receiver (a tonic server of the
//! collector's TraceService), and a dead collector slows nothing.

mod common;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{ChildServer, detection, encoded, png_frame, scrape, write_model};
use dronedar_server::proto::{EstimateRequest, estimate_request::Image};
use opentelemetry_proto::tonic::collector::trace::v1::trace_service_server::{
    TraceService, TraceServiceServer,
};
use opentelemetry_proto::tonic::collector::trace::v1::{
    ExportTraceServiceRequest, ExportTraceServiceResponse,
};
use opentelemetry_proto::tonic::common::v1::any_value::Value;
use opentelemetry_proto::tonic::trace::v1::Span;

const TRACE_ID: &str = "4bf92f3577b34da6a3ce929d0e0e4736";
const CALLER_SPAN: &str = "00f067aa0ba902b7";

/// What the receiver got: spans and the `service.name` they came with.
#[derive(Clone, Default)]
struct Receiver {
    spans: Arc<Mutex<Vec<(String, Span)>>>,
}

#[tonic::async_trait]
impl TraceService for Receiver {
    async fn export(
        &self,
        request: tonic::Request<ExportTraceServiceRequest>,
    ) -> Result<tonic::Response<ExportTraceServiceResponse>, tonic::Status> {
        let mut spans = self.spans.lock().unwrap();
        for rs in request.into_inner().resource_spans {
            let service = rs
                .resource
                .iter()
                .flat_map(|r| &r.attributes)
                .find(|a| a.key == "service.name")
                .map(|a| string(a.value.as_ref().and_then(|v| v.value.as_ref())))
                .unwrap_or_default();
            for ss in rs.scope_spans {
                spans.extend(ss.spans.into_iter().map(|s| (service.clone(), s)));
            }
        }
        Ok(tonic::Response::new(ExportTraceServiceResponse {
            partial_success: None,
        }))
    }
}

fn string(v: Option<&Value>) -> String {
    match v {
        Some(Value::StringValue(s)) => s.clone(),
        Some(Value::IntValue(i)) => i.to_string(),
        other => format!("{other:?}"),
    }
}

fn attr(s: &Span, key: &str) -> String {
    s.attributes
        .iter()
        .find(|a| a.key == key)
        .map(|a| string(a.value.as_ref().and_then(|v| v.value.as_ref())))
        .unwrap_or_default()
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn request(camera_id: &str, frame_id: u64) -> EstimateRequest {
    EstimateRequest {
        camera_id: camera_id.into(),
        frame_id,
        image: Some(Image::Encoded(encoded(png_frame(64, 48)))),
        detections: vec![
            detection("a", 4.0, 4.0, 16.0, 12.0),
            detection("b", 30.0, 20.0, 20.0, 16.0),
        ],
        ..Default::default()
    }
}

fn toml(otlp: &str, metrics_port: u16, extra: &str) -> String {
    format!(
        "[server]\nmetrics_listen = \"127.0.0.1:{metrics_port}\"\ndrain_timeout_s = 5\n\
         [model]\npath = {:?}\nintra_threads = 1\nwarmup = false\n\
         [telemetry]\notlp_endpoint = \"{otlp}\"\nservice_name = \"dronedar-test\"\n{extra}",
        write_model(false).display().to_string()
    )
}

async fn sigterm_and_wait(server: &mut ChildServer) -> Duration {
    let t = Instant::now();
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &server.pid()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = tokio::time::timeout(Duration::from_secs(20), server.child.wait())
        .await
        .expect("the server exits within 20 s")
        .unwrap();
    assert!(status.success(), "exit {status:?}: {}", server.log().await);
    t.elapsed()
}

#[tokio::test]
async fn a_traceparent_makes_the_stage_spans_children_of_the_callers_span() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let otlp = format!("http://{}", listener.local_addr().unwrap());
    let receiver = Receiver::default();
    tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(TraceServiceServer::new(receiver.clone()))
            .serve_with_incoming(tonic::transport::server::TcpIncoming::from(listener)),
    );
    let mut server = ChildServer::start(&toml(&otlp, free_port(), "")).await;
    let mut client = server.client(request("probe", 1)).await;

    let mut call = tonic::Request::new(request("cam-otel", 42));
    call.metadata_mut().insert(
        "traceparent",
        format!("00-{TRACE_ID}-{CALLER_SPAN}-01").parse().unwrap(),
    );
    let answer = client.estimate(call).await.unwrap().into_inner();
    assert_eq!(answer.estimates.len(), 2);
    // Shutdown flushes the export queue.
    sigterm_and_wait(&mut server).await;

    let mine: Vec<(String, Span)> = receiver
        .spans
        .lock()
        .unwrap()
        .iter()
        .filter(|(_, s)| hex(&s.trace_id) == TRACE_ID)
        .cloned()
        .collect();
    let log = server.log().await;
    let request_span = mine
        .iter()
        .map(|(_, s)| s)
        .find(|s| s.name == "estimate")
        .unwrap_or_else(|| panic!("no estimate span in {mine:?}\nserver log:\n{log}"));

    println!("span tree of the request (trace {TRACE_ID}, caller span {CALLER_SPAN}):");
    println!(
        "{:<12} span {} parent {}",
        request_span.name,
        hex(&request_span.span_id),
        hex(&request_span.parent_span_id)
    );
    for (_, s) in mine.iter().filter(|(_, s)| s.name != "estimate") {
        println!(
            "  {:<10} span {} parent {}  camera_id={} frame_id={} detection_index={} batch_id={} {:.0} µs",
            s.name,
            hex(&s.span_id),
            hex(&s.parent_span_id),
            attr(s, "camera_id"),
            attr(s, "frame_id"),
            attr(s, "detection_index"),
            attr(s, "batch_id"),
            (s.end_time_unix_nano.saturating_sub(s.start_time_unix_nano)) as f64 / 1000.0,
        );
    }

    assert_eq!(hex(&request_span.parent_span_id), CALLER_SPAN);
    assert!(mine.iter().all(|(service, _)| service == "dronedar-test"));
    let mut names: BTreeMap<&str, usize> = BTreeMap::new();
    for (_, s) in &mine {
        *names.entry(s.name.as_str()).or_default() += 1;
        if s.name == "estimate" {
            continue;
        }
        assert_eq!(
            s.parent_span_id, request_span.span_id,
            "{} is not a child of the request span",
            s.name
        );
        assert_eq!(attr(s, "camera_id"), "cam-otel", "{}", s.name);
        assert_eq!(attr(s, "frame_id"), "42", "{}", s.name);
        assert!(s.start_time_unix_nano >= request_span.start_time_unix_nano);
        assert!(s.end_time_unix_nano <= request_span.end_time_unix_nano + 1_000_000);
    }
    let want: BTreeMap<&str, usize> = [
        ("estimate", 1),
        ("validate", 1),
        ("decode", 1),
        ("preprocess", 1),
        ("queue", 2),
        ("inference", 2),
    ]
    .into();
    assert_eq!(names, want);
}

#[tokio::test]
async fn a_dead_collector_neither_slows_nor_fails_requests() {
    // Accepts TCP connections (the kernel's backlog) and never answers:
    // every export waits out its timeout, the worst a collector can do.
    let blackhole = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let otlp = format!("http://{}", blackhole.local_addr().unwrap());
    let metrics_port = free_port();
    let mut server = ChildServer::start(&toml(
        &otlp,
        metrics_port,
        "max_queue_spans = 4\nexport_timeout_ms = 5000\n",
    ))
    .await;
    let mut client = server.client(request("probe", 1)).await;

    let mut times = Vec::new();
    for frame in 0..20 {
        let mut call = tonic::Request::new(request("cam-dead", frame));
        call.metadata_mut().insert(
            "traceparent",
            format!("00-{TRACE_ID}-{CALLER_SPAN}-01").parse().unwrap(),
        );
        let t = Instant::now();
        let answer = client.estimate(call).await.expect("request succeeds");
        times.push(t.elapsed());
        assert_eq!(answer.get_ref().estimates.len(), 2);
    }
    times.sort();
    let (p50, max) = (times[times.len() / 2], times[times.len() - 1]);
    println!("20 requests with a dead collector: p50 {p50:?}, max {max:?}");
    // An export blocking a request would cost it the 5 s export timeout.
    assert!(max < Duration::from_secs(2), "max {max:?}");

    let metrics = scrape(("127.0.0.1", metrics_port)).await;
    let dropped = common::metric_sum(&metrics, "dronedar_trace_spans_dropped_total");
    println!("dronedar_trace_spans_dropped_total {dropped}");
    assert!(dropped > 0.0, "{metrics}");

    // Exit waits for the last spans at most briefly.
    let exit = sigterm_and_wait(&mut server).await;
    println!("exit after SIGTERM with a dead collector: {exit:?}");
    assert!(exit < Duration::from_secs(8), "{exit:?}");
    drop(blackhole);
}
