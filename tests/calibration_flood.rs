//! A flood of answers and truth reports through the real server: the
//! window of kept answers stays within its bytes (read from the metrics,
//! so this test has its process, and the process-wide recorder, to
//! itself) and another client is answered throughout.

mod calibration_fixture;
mod common;

use calibration_fixture::{pinhole, report, request, served, target};
use common::{TestServer, config};
use dronedar_server::proto::{DetectionStatus, GetModelInfoRequest, TruthReport, TruthStatus};

/// A flood of answers and reports from one client: the window stays within
/// its bytes, and another client is answered throughout.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_reports_is_bounded_and_others_are_answered() {
    let mut cfg = served(config(pinhole()));
    cfg.calibration.window_bytes = 64 << 10;
    cfg.calibration.window_bytes_per_camera = 16 << 10;
    cfg.calibration.max_cameras = 8;
    let server = TestServer::start(cfg).await;
    let client = server.client().await;
    let flood = {
        let mut client = client.clone();
        tokio::spawn(async move {
            let (truth, w) = target(7);
            let mut statuses = std::collections::BTreeMap::new();
            for i in 0..1500u64 {
                let camera = format!("flood-{}", (i / 3) % 12);
                client.estimate(request(&camera, i, w, None)).await.unwrap();
                let ack = client
                    .report_truth(TruthReport {
                        detection_id: if i % 3 == 0 {
                            "d".into()
                        } else {
                            format!("x{i}")
                        },
                        ..report(&camera, i, truth)
                    })
                    .await
                    .unwrap()
                    .into_inner();
                *statuses.entry(ack.status).or_insert(0) += 1;
            }
            statuses
        })
    };
    let mut other = client.clone();
    let (_, w) = target(3);
    let mut answered = 0;
    // At least once, however fast the flood ends.
    loop {
        let r = other
            .estimate(request("other", answered, w, None))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.estimates[0].status, DetectionStatus::Ok as i32);
        answered += 1;
        let bytes =
            common::metric_sum(&server.metrics().await, "dronedar_calibration_window_bytes");
        assert!(bytes <= f64::from(64u32 << 10), "{bytes}");
        if flood.is_finished() {
            break;
        }
    }
    let statuses = flood.await.unwrap();
    println!("flood: acks by status {statuses:?}; the other client answered {answered} times");
    assert!(answered > 0);
    assert!(
        statuses
            .get(&(TruthStatus::Accepted as i32))
            .is_some_and(|&n| n > 0)
    );
    assert!(
        statuses
            .get(&(TruthStatus::NoMatch as i32))
            .is_some_and(|&n| n > 0)
    );
    assert_eq!(statuses.values().sum::<i32>(), 1500);
    // 12 cameras reported on, 8 may hold state.
    assert!(
        statuses
            .get(&(TruthStatus::CameraLimit as i32))
            .is_some_and(|&n| n > 0)
    );
    let info = client
        .clone()
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(info.calibrations.len(), 8);
    server.stop().await.unwrap();
}
