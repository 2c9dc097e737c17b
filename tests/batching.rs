//! Concurrent clients share model batches (its own test binary: the batch
//! metrics are process-wide).

mod common;

use common::*;
use dronedar_server::proto::{
    DetectionStatus, EstimateRequest, PixelFormat, RawImage, estimate_request::Image,
};

#[tokio::test]
async fn concurrent_requests_are_batched_together() {
    let mut cfg = config(write_model(false));
    // A generous window so all eight land in one batch on a loaded machine.
    cfg.batching.max_queue_delay_us = 200_000;
    cfg.batching.max_batch_size = 16;
    let server = TestServer::start(cfg).await;
    let mut tasks = Vec::new();
    for i in 0..8u64 {
        let mut client = server.client().await;
        tasks.push(tokio::spawn(async move {
            let req = EstimateRequest {
                frame_id: i,
                image: Some(Image::Raw(RawImage {
                    width: 20,
                    height: 20,
                    format: PixelFormat::Gray8 as i32,
                    row_stride: 0,
                    data: vec![(i * 20) as u8; 400],
                })),
                detections: vec![detection("d", 2.0, 2.0, 10.0, 10.0)],
                ..Default::default()
            };
            client.estimate(req).await.unwrap().into_inner()
        }));
    }
    for t in tasks {
        let r = t.await.unwrap();
        assert_eq!(r.estimates[0].status, DetectionStatus::Ok as i32);
    }
    let m = server.metrics().await;
    let count = metric_sum(&m, "dronedar_batch_size_count");
    let sum = metric_sum(&m, "dronedar_batch_size_sum");
    assert_eq!(sum, 8.0, "{m}");
    assert!(
        count < 8.0,
        "8 crops in {count} batches: no batching happened\n{m}"
    );
    assert!(sum / count > 1.0);
    assert_eq!(metric_sum(&m, "dronedar_in_flight_crops"), 0.0);
    server.stop().await.unwrap();
}
