//! The API end to end: unary and streaming calls, model info, health,
//! reflection, and answers that match the model's definition.

mod common;

use common::*;
use dronedar_core::geometry::BoxPx;
use dronedar_server::proto::{self, DetectionStatus, EstimateRequest, estimate_request::Image};

fn frame_request(frame_id: u64, dets: Vec<proto::Detection>) -> EstimateRequest {
    EstimateRequest {
        camera_id: "cam-7".into(),
        frame_id,
        capture_time: Some(prost_types::Timestamp {
            seconds: 1_700_000_000 + frame_id as i64,
            nanos: 5,
        }),
        image: Some(Image::Encoded(encoded(png_frame(160, 120)))),
        detections: dets,
        ..Default::default()
    }
}

#[tokio::test]
async fn unary_estimate_matches_the_model_and_echoes_ids() {
    let server = TestServer::start(config(write_model(true))).await;
    let mut client = server.client().await;
    let boxes = [(10.0, 20.0, 30.0, 15.0), (100.5, 60.25, 40.0, 50.0)];
    let dets = boxes
        .iter()
        .enumerate()
        .map(|(i, b)| detection(&format!("d{i}"), b.0, b.1, b.2, b.3))
        .collect();
    let resp = client
        .estimate(frame_request(42, dets))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(resp.camera_id, "cam-7");
    assert_eq!(resp.frame_id, 42);
    assert_eq!(resp.capture_time.unwrap().seconds, 1_700_000_042);
    assert_eq!(
        (resp.model_name.as_str(), resp.model_version.as_str()),
        ("test-linear", "0.0.1")
    );
    assert_eq!(resp.estimates.len(), 2);
    let rgb = raw_frame(160, 120);
    for (i, (e, b)) in resp.estimates.iter().zip(boxes).enumerate() {
        assert_eq!(e.detection_id, format!("d{i}"));
        assert_eq!(e.track_id, format!("track-d{i}"));
        assert_eq!(e.status, DetectionStatus::Ok as i32, "{}", e.status_message);
        let want = expected_range(
            &rgb,
            160,
            120,
            BoxPx {
                x_min: b.0,
                y_min: b.1,
                width: b.2,
                height: b.3,
            },
        );
        assert!(
            (e.range_ft - want).abs() < 1e-3 * want.abs(),
            "{} vs {want}",
            e.range_ft
        );
        assert!((e.range_m - want * 0.3048).abs() < 1e-3 * want.abs());
        // exp(2) ft² in m².
        let var = e.range_variance_m2.expect("model has log_var");
        assert!((var - 2.0f32.exp() * 0.092_903_04).abs() < 1e-4, "{var}");
    }
    let t = resp.timings.unwrap();
    assert!(t.total_us >= t.decode_us && t.total_us > 0);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn jpeg_frames_decoded_by_rows_answer_as_if_decoded_whole() {
    let server = TestServer::start(config(write_model(false))).await;
    let mut client = server.client().await;
    let (w, h) = (640u32, 480u32);
    // 640 px at 16-px MCUs: 40 MCUs a row, one restart segment per row
    // (decoded by restart bands); 0: no restart markers (rows skipped).
    for interval in [40, 0] {
        let jpeg = jpeg_with_restarts(w, h, interval);
        let whole = dronedar_core::decode::decode_rgb8(&jpeg, 1 << 20).unwrap();
        // Boxes far apart, at the top and bottom edges, and half off the frame.
        let dets = vec![
            detection("top", 10.4, 0.0, 30.0, 9.5),
            detection("mid", 300.25, 201.7, 41.0, 23.0),
            detection("low", 600.0, 470.5, 30.0, 20.0),
        ];
        let mut by_rows = frame_request(1, dets.clone());
        by_rows.image = Some(Image::Encoded(encoded(jpeg)));
        let mut raw = frame_request(1, dets);
        raw.image = Some(Image::Raw(proto::RawImage {
            width: w,
            height: h,
            format: proto::PixelFormat::Rgb8 as i32,
            row_stride: 0,
            data: whole.data,
        }));
        let a = client.estimate(by_rows).await.unwrap().into_inner();
        let b = client.estimate(raw).await.unwrap().into_inner();
        assert_eq!(a.estimates.len(), 3);
        for (x, y) in a.estimates.iter().zip(&b.estimates) {
            assert_eq!(x.status, DetectionStatus::Ok as i32, "{x:?}");
            assert_eq!(
                x.range_ft, y.range_ft,
                "interval {interval}: {}",
                x.detection_id
            );
        }
    }
    server.stop().await.unwrap();
}

#[tokio::test]
async fn raw_frames_and_precut_crops_give_the_same_answer() {
    let server = TestServer::start(config(write_model(false))).await;
    let mut client = server.client().await;
    let (w, h) = (160u32, 120u32);
    let rgb = raw_frame(w, h);
    // The crop of box (20, 30, 25, 12), cut by hand.
    let mut crop = Vec::new();
    for y in 30..42u32 {
        let s = ((y * w + 20) * 3) as usize;
        crop.extend_from_slice(&rgb[s..s + 25 * 3]);
    }
    let raw = |data: Vec<u8>, width, height| proto::RawImage {
        width,
        height,
        format: proto::PixelFormat::Rgb8 as i32,
        row_stride: 0,
        data,
    };
    let mut from_raw = frame_request(1, vec![detection("a", 20.0, 30.0, 25.0, 12.0)]);
    from_raw.image = Some(Image::Raw(raw(rgb.clone(), w, h)));
    let mut precut = detection("a", 20.0, 30.0, 25.0, 12.0);
    precut.crop = Some(proto::Image {
        kind: Some(proto::image::Kind::Raw(raw(crop, 25, 12))),
    });
    let from_crop = EstimateRequest {
        camera_id: "c".into(),
        frame_width: w,
        frame_height: h,
        detections: vec![precut],
        ..Default::default()
    };
    // Small raw requests are prepared on the runtime (the PNG one on the
    // blocking pool); a server told to send everything to the pool must
    // answer them the same.
    let mut cfg = config(write_model(false));
    cfg.server.inline_prepare_bytes = 0;
    let pooled = TestServer::start(cfg).await;
    let mut pooled_client = pooled.client().await;
    let a = client
        .estimate(from_raw.clone())
        .await
        .unwrap()
        .into_inner();
    let b = client
        .estimate(from_crop.clone())
        .await
        .unwrap()
        .into_inner();
    let c = client
        .estimate(frame_request(
            1,
            vec![detection("a", 20.0, 30.0, 25.0, 12.0)],
        ))
        .await
        .unwrap()
        .into_inner();
    let a_pooled = pooled_client.estimate(from_raw).await.unwrap().into_inner();
    let b_pooled = pooled_client
        .estimate(from_crop)
        .await
        .unwrap()
        .into_inner();
    assert_eq!(a.estimates[0].status, DetectionStatus::Ok as i32);
    assert_eq!(a.estimates[0].range_ft, b.estimates[0].range_ft);
    assert_eq!(a.estimates[0].range_ft, c.estimates[0].range_ft);
    assert_eq!(a.estimates[0].range_ft, a_pooled.estimates[0].range_ft);
    assert_eq!(b.estimates[0].range_ft, b_pooled.estimates[0].range_ft);
    assert_eq!(a.estimates[0].range_variance_m2, None);
    server.stop().await.unwrap();
    pooled.stop().await.unwrap();
}

#[tokio::test]
async fn stream_answers_in_order_one_per_request() {
    let server = TestServer::start(config(write_model(false))).await;
    let mut client = server.client().await;
    let reqs: Vec<EstimateRequest> = (0..20)
        .map(|i| {
            frame_request(
                i,
                vec![detection(&format!("d{i}"), 5.0 + i as f32, 5.0, 20.0, 10.0)],
            )
        })
        .collect();
    let mut out = client
        .estimate_stream(tokio_stream::iter(reqs))
        .await
        .unwrap()
        .into_inner();
    let mut ids = Vec::new();
    while let Some(r) = out.message().await.unwrap() {
        assert_eq!(r.estimates.len(), 1);
        assert_eq!(r.estimates[0].detection_id, format!("d{}", r.frame_id));
        ids.push(r.frame_id);
    }
    assert_eq!(ids, (0..20).collect::<Vec<_>>());
    server.stop().await.unwrap();
}

#[tokio::test]
async fn model_info_describes_the_loaded_model() {
    let server = TestServer::start(config(write_model(true))).await;
    let info = server
        .client()
        .await
        .get_model_info(proto::GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(info.name, "test-linear");
    assert_eq!(info.architecture, "linear-probe");
    assert_eq!(info.input_size, SIZE);
    assert_eq!(info.box_features, "wh_area_aspect");
    assert_eq!(info.box_feature_dim, 4);
    assert_eq!(info.output_unit, "ft");
    assert!(info.has_uncertainty);
    assert_eq!(info.execution_provider, "cpu");
    assert_eq!(info.max_batch_size, 16);
    assert!(info.training_summary.contains("test model"));
    server.stop().await.unwrap();
}

#[tokio::test]
async fn health_goes_serving_then_not_serving_on_shutdown() {
    use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    let mut server = TestServer::start(config(write_model(false))).await;
    assert_eq!(server.health("").await, 1);
    assert_eq!(server.health("dronedar.v1.Ranging").await, 1);
    let mut watch = HealthClient::new(server.channel().await)
        .watch(HealthCheckRequest {
            service: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(watch.message().await.unwrap().unwrap().status, 1);
    server.signal_shutdown();
    // NOT_SERVING = 2.
    assert_eq!(watch.message().await.unwrap().unwrap().status, 2);
    drop(watch);
    tokio::time::timeout(std::time::Duration::from_secs(20), server.handle)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
}

#[tokio::test]
async fn reflection_lists_the_services() {
    use tonic_reflection::pb::v1::{
        ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
        server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
    };
    let server = TestServer::start(config(write_model(false))).await;
    let mut client = ServerReflectionClient::new(server.channel().await);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut resp = client
        .server_reflection_info(tokio_stream::iter(vec![req]))
        .await
        .unwrap()
        .into_inner();
    let msg = resp.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = msg.message_response else {
        panic!("unexpected reflection answer {msg:?}");
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    assert!(
        names.contains(&"dronedar.v1.Ranging".to_string()),
        "{names:?}"
    );
    assert!(
        names.contains(&"grpc.health.v1.Health".to_string()),
        "{names:?}"
    );
    server.stop().await.unwrap();
}

#[tokio::test]
async fn streams_add_track_filtered_ranges_and_unary_calls_do_not() {
    let server = TestServer::start(config(write_model(true))).await;
    let mut client = server.client().await;
    let reqs: Vec<EstimateRequest> = (0..5)
        .map(|i| {
            let mut tracked = detection("t", 10.0 + i as f32, 10.0, 30.0, 15.0);
            tracked.track_id = "track-1".into();
            let mut untracked = detection("u", 50.0, 50.0, 20.0, 20.0);
            untracked.track_id = String::new();
            frame_request(i, vec![tracked, untracked])
        })
        .collect();
    let mut out = client
        .estimate_stream(tokio_stream::iter(reqs.clone()))
        .await
        .unwrap()
        .into_inner();
    let mut n = 0;
    while let Some(r) = out.message().await.unwrap() {
        let (t, u) = (&r.estimates[0], &r.estimates[1]);
        let f = t.filtered_range_m.expect("tracked detection is filtered");
        assert!(f.is_finite() && f > 0.0);
        assert!(t.filtered_range_variance_m2.unwrap() > 0.0);
        if n == 0 {
            assert_eq!(f, t.range_m, "a new track starts at its measurement");
        }
        assert_eq!(u.filtered_range_m, None);
        n += 1;
    }
    assert_eq!(n, 5);
    let unary = client.estimate(reqs[0].clone()).await.unwrap().into_inner();
    assert_eq!(unary.estimates[0].filtered_range_m, None);
    server.stop().await.unwrap();
}
