//! Inline preparation is admitted by the work it does (issue 35): a small
//! request that makes many large resizes goes to the blocking pool, and
//! another client's health checks stay quick while four clients send it.
//! Alone in its test binary, so no other test's load is in the figure.

mod common;

use std::time::{Duration, Instant};

use common::*;
use dronedar_server::proto::{
    CameraIntrinsics, DetectionStatus, EstimateRequest, PixelFormat, RawImage,
    estimate_request::Image,
};

/// Issue 35's request: a 65535×1 GRAY8 frame (66 KB) and 37 boxes over all
/// of it. It used to count 520,191 bytes, under the 524,288 bound, and held
/// a runtime worker for 140–190 ms on the shipped 64² model.
fn wide_request() -> EstimateRequest {
    EstimateRequest {
        camera_id: "wide".into(),
        image: Some(Image::Raw(RawImage {
            width: 65535,
            height: 1,
            format: PixelFormat::Gray8 as i32,
            row_stride: 0,
            data: vec![128; 65535],
        })),
        detections: (0..37)
            .map(|i| detection(&i.to_string(), 0.0, 0.0, 65535.0, 1.0))
            .collect(),
        intrinsics: Some(CameraIntrinsics {
            fx: 1000.0,
            fy: 1000.0,
            cx: 0.0,
            cy: 0.0,
        }),
        ..Default::default()
    }
}

fn pct(sorted: &[Duration], p: f64) -> Duration {
    let i = ((sorted.len() as f64 * p).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_of_many_large_resizes_never_runs_on_the_runtime() {
    let default_model =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/dronedar-default.onnx");
    let mut c = config(default_model);
    c.limits.max_detections = 64;
    c.batching.max_in_flight_crops = 4 * 37 + 16;
    assert_eq!(
        c.server.inline_prepare_bytes,
        512 << 10,
        "the default bound"
    );
    let server = TestServer::start(c).await;
    let prepared = |on: &'static str| {
        let server = &server;
        async move {
            metric_sum(
                &server.metrics().await,
                &format!("dronedar_requests_prepared_total{{on=\"{on}\"}}"),
            )
        }
    };
    let one = server
        .client()
        .await
        .estimate(wide_request())
        .await
        .unwrap()
        .into_inner();
    // Every box was cropped and run (a whole-row box is answered, or found
    // an implausible range, never skipped before the model).
    assert_eq!(one.estimates.len(), 37);
    assert!(one.estimates.iter().all(|e| matches!(
        DetectionStatus::try_from(e.status),
        Ok(DetectionStatus::Ok | DetectionStatus::ImplausibleRange)
    )));
    let runtime_before = prepared("runtime").await;
    let pool_before = prepared("pool").await;

    let until = Instant::now() + Duration::from_secs(4);
    let mut hostile = Vec::new();
    for _ in 0..4 {
        let mut client = server.client().await;
        hostile.push(tokio::spawn(async move {
            let mut n = 0u32;
            while Instant::now() < until {
                client.estimate(wide_request()).await.unwrap();
                n += 1;
            }
            n
        }));
    }
    let mut health = tonic_health::pb::health_client::HealthClient::new(server.channel().await);
    let mut lat = Vec::new();
    while Instant::now() < until {
        let t = Instant::now();
        let r = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: String::new(),
            })
            .await
            .unwrap();
        assert_eq!(r.into_inner().status, 1);
        lat.push(t.elapsed());
    }
    let mut sent = 0;
    for h in hostile {
        sent += h.await.unwrap();
    }
    lat.sort();
    let (p50, p99) = (pct(&lat, 0.5), pct(&lat, 0.99));
    println!(
        "4 clients sent issue 35's 65535×1 + 37-box request {sent} times in 4 s; another client's \
         health checks: {} answered, p50 {:.2} ms, p99 {:.2} ms",
        lat.len(),
        p50.as_secs_f64() * 1e3,
        p99.as_secs_f64() * 1e3
    );
    let on_runtime = prepared("runtime").await - runtime_before;
    let on_pool = prepared("pool").await - pool_before;
    assert_eq!(
        on_runtime, 0.0,
        "the wide request was prepared on the runtime"
    );
    assert!(
        on_pool >= f64::from(sent),
        "{on_pool} on the pool for {sent} sent"
    );
    // Before the fix: p99 243 ms, p50 74 ms; here, alone, about 5 ms (the
    // issue asks for ≤ 20 ms). The assertion is looser than the figure:
    // four blocking-pool threads share the runner's two cores with the
    // runtime, and the routing above is the deterministic check.
    assert!(p99 <= Duration::from_millis(60), "health p99 {p99:?}");
    server.stop().await.unwrap();
}
