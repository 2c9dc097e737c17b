//! Deadlines, cancellation, overload and shutdown: nothing admitted is
//! lost, nothing leaks. The tests share process-wide metrics, so they run
//! one at a time.

mod common;

use std::time::Duration;

use common::*;
use dronedar_server::proto::{
    DetectionStatus, EstimateRequest, PixelFormat, RawImage, estimate_request::Image,
};
use tokio::sync::Mutex;
use tonic::Code;

static SERIAL: Mutex<()> = Mutex::const_new(());

fn request(i: u64, detections: usize) -> EstimateRequest {
    EstimateRequest {
        frame_id: i,
        image: Some(Image::Raw(RawImage {
            width: 20,
            height: 20,
            format: PixelFormat::Rgb8 as i32,
            row_stride: 0,
            data: vec![77; 1200],
        })),
        detections: (0..detections)
            .map(|d| detection(&d.to_string(), 1.0, 1.0, 8.0, 8.0))
            .collect(),
        ..Default::default()
    }
}

fn slow_batching() -> dronedar_server::Config {
    let mut cfg = config(write_model(false));
    cfg.batching.max_queue_delay_us = 300_000;
    cfg.batching.max_batch_size = 64;
    cfg
}

async fn wait_in_flight(server: &TestServer, want: f64) {
    for _ in 0..200 {
        if metric_sum(&server.metrics().await, "dronedar_in_flight_crops") == want {
            return;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("in-flight gauge never reached {want}");
}

#[tokio::test]
async fn expired_deadline_is_dropped_before_inference() {
    let _g = SERIAL.lock().await;
    let server = TestServer::start(slow_batching()).await;
    let before = server.metrics().await;
    let mut req = tonic::Request::new(request(1, 1));
    req.set_timeout(Duration::from_millis(50));
    let err = server.client().await.estimate(req).await.unwrap_err();
    assert!(
        matches!(err.code(), Code::DeadlineExceeded | Code::Cancelled),
        "{err:?}"
    );
    // Let the batch window close so the batcher sees the dead entry.
    tokio::time::sleep(Duration::from_millis(400)).await;
    let after = server.metrics().await;
    let dropped = |m: &str| metric_sum(m, "dronedar_dropped_total");
    let crops = |m: &str| metric_sum(m, "dronedar_crops_total");
    assert_eq!(dropped(&after) - dropped(&before), 1.0, "{after}");
    assert_eq!(
        crops(&after),
        crops(&before),
        "the model must not run the dead crop"
    );
    wait_in_flight(&server, 0.0).await;
    server.stop().await.unwrap();
}

#[tokio::test]
async fn cancelled_call_is_dropped_and_nothing_leaks() {
    let _g = SERIAL.lock().await;
    let server = TestServer::start(slow_batching()).await;
    let before = server.metrics().await;
    let mut client = server.client().await;
    let call = tokio::spawn(async move { client.estimate(request(2, 3)).await });
    wait_in_flight(&server, 3.0).await;
    call.abort();
    let _ = call.await;
    tokio::time::sleep(Duration::from_millis(400)).await;
    let after = server.metrics().await;
    let cancelled = |m: &str| metric_sum(m, "dronedar_dropped_total{reason=\"cancelled\"}");
    assert_eq!(cancelled(&after) - cancelled(&before), 3.0, "{after}");
    wait_in_flight(&server, 0.0).await;
    server.stop().await.unwrap();
}

#[tokio::test]
async fn overload_sheds_with_resource_exhausted_and_admitted_work_completes() {
    let _g = SERIAL.lock().await;
    let mut cfg = slow_batching();
    cfg.batching.max_in_flight_crops = 16;
    let server = TestServer::start(cfg).await;
    let mut tasks = Vec::new();
    for i in 0..10u64 {
        let mut client = server.client().await;
        tasks.push(tokio::spawn(
            async move { client.estimate(request(i, 8)).await },
        ));
    }
    let (mut ok, mut shed) = (0, 0);
    for t in tasks {
        match t.await.unwrap() {
            Ok(r) => {
                assert!(
                    r.get_ref()
                        .estimates
                        .iter()
                        .all(|e| e.status == DetectionStatus::Ok as i32)
                );
                ok += 1;
            }
            Err(s) => {
                assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
                assert!(s.message().contains("in-flight crops"), "{s:?}");
                shed += 1;
            }
        }
    }
    // 16 crops of room, 8 per request: at least two fit at once, and the
    // burst of ten cannot all fit.
    assert!(ok >= 2 && shed >= 1, "ok {ok}, shed {shed}");
    wait_in_flight(&server, 0.0).await;
    server.stop().await.unwrap();
}

#[tokio::test]
async fn shutdown_answers_everything_admitted() {
    let _g = SERIAL.lock().await;
    let mut server = TestServer::start(slow_batching()).await;
    let mut tasks = Vec::new();
    for i in 0..6u64 {
        let mut client = server.client().await;
        tasks.push(tokio::spawn(
            async move { client.estimate(request(i, 2)).await },
        ));
    }
    wait_in_flight(&server, 12.0).await;
    server.signal_shutdown();
    for t in tasks {
        let r = t
            .await
            .unwrap()
            .expect("admitted request answered during drain");
        assert_eq!(r.get_ref().estimates.len(), 2);
        assert!(
            r.get_ref()
                .estimates
                .iter()
                .all(|e| e.status == DetectionStatus::Ok as i32)
        );
    }
    let result = tokio::time::timeout(Duration::from_secs(20), server.handle)
        .await
        .unwrap()
        .unwrap();
    assert!(result.is_ok(), "{result:?}");
}

#[tokio::test]
async fn model_file_replaced_or_corrupted_on_disk_does_not_disturb_the_running_model() {
    let _g = SERIAL.lock().await;
    let cfg = config(write_model(false));
    let path = cfg.model.path.clone();
    let server = TestServer::start(cfg).await;
    let mut client = server.client().await;
    let range = |r: &dronedar_server::proto::EstimateResponse| r.estimates[0].range_ft;
    let before = client.estimate(request(1, 1)).await.unwrap().into_inner();
    assert_eq!(before.estimates[0].status, DetectionStatus::Ok as i32);
    // Truncated mid-file, then garbage, then removed: the server holds the
    // model it loaded, not the file.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 3]).unwrap();
    let truncated = client.estimate(request(2, 1)).await.unwrap().into_inner();
    std::fs::write(&path, b"not an onnx model").unwrap();
    let garbage = client.estimate(request(3, 1)).await.unwrap().into_inner();
    std::fs::remove_file(&path).unwrap();
    let removed = client.estimate(request(4, 1)).await.unwrap().into_inner();
    for r in [&truncated, &garbage, &removed] {
        assert_eq!(r.estimates[0].status, DetectionStatus::Ok as i32);
        assert_eq!(range(r), range(&before));
    }
    server.stop().await.unwrap();
}

#[tokio::test]
async fn client_vanishing_mid_stream_leaks_nothing() {
    let _g = SERIAL.lock().await;
    let server = TestServer::start(slow_batching()).await;
    let before = server.metrics().await;
    let mut client = server.client().await;
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    tx.send(request(0, 2)).await.unwrap();
    let mut responses = client
        .estimate_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    assert!(
        responses.message().await.unwrap().is_some(),
        "frame 0 answered"
    );
    for i in 1..4u64 {
        tx.send(request(i, 2)).await.unwrap();
    }
    // Three frames (six crops) wait in the batch window; the client goes.
    wait_in_flight(&server, 6.0).await;
    drop((responses, tx, client));
    wait_in_flight(&server, 0.0).await;
    // Let the batch window close so the batcher sees the dead entries.
    tokio::time::sleep(Duration::from_millis(400)).await;
    let after = server.metrics().await;
    let cancelled = |m: &str| metric_sum(m, "dronedar_dropped_total{reason=\"cancelled\"}");
    let crops = |m: &str| metric_sum(m, "dronedar_crops_total");
    assert_eq!(cancelled(&after) - cancelled(&before), 6.0, "{after}");
    assert_eq!(
        crops(&after) - crops(&before),
        2.0,
        "only frame 0 reached the model"
    );
    // And it keeps serving.
    let r = server.client().await.estimate(request(9, 1)).await.unwrap();
    assert_eq!(r.get_ref().estimates[0].status, DetectionStatus::Ok as i32);
    server.stop().await.unwrap();
}
