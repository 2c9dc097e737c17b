//! Hostile clients: each case from the "hostile clients" issue gets its
//! documented status, memory stays bounded, and a normal request is still
//! answered afterwards. Fixtures are generated here; no binary blobs.

mod common;

use std::time::{Duration, Instant};

use common::*;
use dronedar_core::contract::ModelContract;
use dronedar_server::proto::{
    self, DetectionStatus, EstimateRequest, EstimateResponse, PixelFormat, RawImage,
    estimate_request::Image,
};
use prost_types::Timestamp;
use tonic::Code;

const W: u32 = 64;
const H: u32 = 48;

fn frame_request(dets: Vec<proto::Detection>) -> EstimateRequest {
    EstimateRequest {
        camera_id: "cam".into(),
        image: Some(Image::Raw(RawImage {
            width: W,
            height: H,
            format: PixelFormat::Rgb8 as i32,
            row_stride: 0,
            data: raw_frame(W, H),
        })),
        detections: dets,
        ..Default::default()
    }
}

fn normal() -> EstimateRequest {
    frame_request(vec![detection("ok", 4.0, 4.0, 16.0, 12.0)])
}

/// A normal request is answered OK on a fresh connection.
async fn still_answers(server: &TestServer) {
    let r = server
        .client()
        .await
        .estimate(normal())
        .await
        .expect("a normal request after the hostile ones")
        .into_inner();
    assert_eq!(r.estimates[0].status, DetectionStatus::Ok as i32);
}

async fn expect_code(server: &TestServer, req: EstimateRequest, code: Code, needles: &[&str]) {
    let err = server.client().await.estimate(req).await.unwrap_err();
    assert_eq!(err.code(), code, "{err:?}");
    for n in needles {
        assert!(err.message().contains(n), "{:?} lacks {n:?}", err.message());
    }
}

fn status_of(e: &proto::RangeEstimate) -> DetectionStatus {
    DetectionStatus::try_from(e.status).unwrap_or(DetectionStatus::Unspecified)
}

// (4) Ids have a length limit; track state is bounded in bytes.

#[tokio::test]
async fn over_long_ids_are_refused_and_never_echoed() {
    let server = TestServer::start(config(write_model(false))).await;
    let long = "x".repeat(257);
    expect_code(
        &server,
        EstimateRequest {
            camera_id: long.clone(),
            ..normal()
        },
        Code::InvalidArgument,
        &["camera_id", "257 bytes", "256"],
    )
    .await;
    let mut by_det = detection("d", 4.0, 4.0, 16.0, 12.0);
    by_det.detection_id = long.clone();
    let mut by_track = detection("t", 4.0, 4.0, 16.0, 12.0);
    by_track.track_id = long.clone();
    let r = server
        .client()
        .await
        .estimate(frame_request(vec![
            by_det,
            by_track,
            detection("fine", 4.0, 4.0, 16.0, 12.0),
        ]))
        .await
        .unwrap()
        .into_inner();
    let e = &r.estimates;
    assert_eq!(status_of(&e[0]), DetectionStatus::InvalidId);
    assert!(
        e[0].status_message.contains("detection_id"),
        "{}",
        e[0].status_message
    );
    assert!(e[0].detection_id.is_empty());
    assert_eq!(status_of(&e[1]), DetectionStatus::InvalidId);
    assert!(
        e[1].status_message.contains("track_id"),
        "{}",
        e[1].status_message
    );
    assert_eq!(
        (e[1].detection_id.as_str(), e[1].track_id.as_str()),
        ("t", "")
    );
    assert_eq!(status_of(&e[2]), DetectionStatus::Ok);

    // The tester's case: 1 MiB camera_ids and 64 new track ids on a stream.
    let huge = "c".repeat(1 << 20);
    let reqs: Vec<EstimateRequest> = (0..6)
        .map(|i| EstimateRequest {
            camera_id: huge.clone(),
            frame_id: i,
            ..frame_request(
                (0..16)
                    .map(|j| detection(&format!("{i}-{j}"), 4.0, 4.0, 16.0, 12.0))
                    .collect(),
            )
        })
        .chain([EstimateRequest {
            frame_id: 6,
            ..normal()
        }])
        .collect();
    let got = server.stream(reqs).await;
    assert_eq!(got.len(), 7);
    for r in &got[..6] {
        let err = r.error.as_ref().expect("an error response");
        assert_eq!(err.code, Code::InvalidArgument as i32);
        assert!(err.message.contains("camera_id"), "{}", err.message);
        assert!(
            r.camera_id.is_empty(),
            "the over-long camera_id is not echoed"
        );
    }
    assert!(got[6].error.is_none());
    assert_eq!(status_of(&got[6].estimates[0]), DetectionStatus::Ok);
    still_answers(&server).await;
    server.stop().await.unwrap();
}

#[tokio::test]
async fn track_state_is_bounded_in_bytes_per_stream_and_server_wide() {
    let one = dronedar_server::track_bytes(3, 256);
    let mut cfg = config(write_model(false));
    cfg.tracking.max_stream_track_bytes = 4 * one;
    cfg.tracking.max_total_track_bytes = 4 * one;
    let server = TestServer::start(cfg).await;
    let tracked = |frame_id: u64, track: String| {
        let mut d = detection("d", 4.0, 4.0, 16.0, 12.0);
        d.track_id = track;
        EstimateRequest {
            frame_id,
            capture_time: Some(Timestamp {
                seconds: 1000 + frame_id as i64,
                nanos: 0,
            }),
            ..frame_request(vec![d])
        }
    };
    // Stream A stays open holding the whole server-wide budget: 64 new
    // 256-byte track ids, of which it keeps the last 4.
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    let mut a = server
        .client()
        .await
        .estimate_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    for i in 0..64u64 {
        tx.send(tracked(i, format!("{i:0256}"))).await.unwrap();
        let r = a.message().await.unwrap().unwrap();
        let e = &r.estimates[0];
        assert_eq!(status_of(e), DetectionStatus::Ok);
        assert!(
            e.filtered_range_m.is_some(),
            "stream A tracks within its own bound"
        );
    }
    // Stream B gets no room while A holds it all: answered, unfiltered.
    let got = server.stream(vec![tracked(0, format!("{:0256}", 1))]).await;
    assert_eq!(status_of(&got[0].estimates[0]), DetectionStatus::Ok);
    assert_eq!(got[0].estimates[0].filtered_range_m, None);
    // Once A closes its budget is returned.
    drop(tx);
    assert!(a.message().await.unwrap().is_none());
    drop(a);
    let mut filtered = None;
    for _ in 0..100 {
        let got = server.stream(vec![tracked(0, format!("{:0256}", 2))]).await;
        filtered = got[0].estimates[0].filtered_range_m;
        if filtered.is_some() {
            break;
        }
        // The server drops A's tracker when it notices the stream ended.
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(filtered.is_some(), "budget returned after stream A closed");
    still_answers(&server).await;
    server.stop().await.unwrap();
}

// (7) Timestamps are validated; a time jump restarts a track.

#[tokio::test]
async fn timestamps_outside_protobufs_range_are_invalid_argument() {
    let server = TestServer::start(config(write_model(false))).await;
    for (seconds, nanos) in [
        (0, -1),
        (0, 2_000_000_000),
        (i64::MAX, 0),
        (i64::MIN, 0),
        (253_402_300_800, 0),
        (-62_135_596_801, 0),
    ] {
        expect_code(
            &server,
            EstimateRequest {
                capture_time: Some(Timestamp { seconds, nanos }),
                ..normal()
            },
            Code::InvalidArgument,
            &["capture_time", "valid range"],
        )
        .await;
    }
    // The ends of the range are valid.
    for (seconds, nanos) in [(253_402_300_799, 999_999_999), (-62_135_596_800, 0)] {
        let r = server
            .client()
            .await
            .estimate(EstimateRequest {
                capture_time: Some(Timestamp { seconds, nanos }),
                ..normal()
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(status_of(&r.estimates[0]), DetectionStatus::Ok);
    }
    still_answers(&server).await;
    server.stop().await.unwrap();
}

#[tokio::test]
async fn a_far_future_frame_restarts_the_track_instead_of_freezing_it() {
    let server = TestServer::start(config(write_model(false))).await;
    // A receding target: the box shrinks frame by frame, 10 fps.
    let frame = |i: u64, seconds: i64, nanos: i32| {
        let side = 30.0 - i as f32;
        let mut d = detection("d", 2.0, 2.0, side, side * 0.75);
        d.track_id = "target".into();
        EstimateRequest {
            frame_id: i,
            capture_time: Some(Timestamp { seconds, nanos }),
            ..frame_request(vec![d])
        }
    };
    let at = |i: u64| {
        frame(
            i,
            1_700_000_000 + (i / 10) as i64,
            (i % 10) as i32 * 100_000_000,
        )
    };
    let mut reqs: Vec<EstimateRequest> = (0..10).map(at).collect();
    // Year 9999, valid but absurd.
    reqs.push(frame(10, 253_402_300_000, 0));
    reqs.extend((11..16).map(at));
    let got = server.stream(reqs).await;
    assert_eq!(got.len(), 16);
    assert!(got.iter().all(|r| r.error.is_none()));
    let est = |i: usize| &got[i].estimates[0];
    // Frame 11, back on the real clock, restarts from its own measurement.
    assert_eq!(est(11).filtered_range_m, Some(est(11).range_m));
    assert_eq!(est(11).filtered_range_rate_mps, Some(0.0));
    // And the filter runs again instead of sitting frozen in year 9999.
    for i in 12..16 {
        let e = est(i);
        assert_ne!(
            e.filtered_range_rate_mps,
            Some(0.0),
            "frame {i} is filtered"
        );
        assert_ne!(e.filtered_range_m, est(i - 1).filtered_range_m);
    }
    still_answers(&server).await;
    server.stop().await.unwrap();
}

// (8) Model answers are checked; absurd boxes are refused.

/// A linear model whose answer, 100 − 1000·(w/W) + 100·aspect ft (aspect
/// = (w/W) ÷ (h/H)), goes
/// negative for wide boxes and far above its training range for flat ones.
fn signed_model() -> std::path::PathBuf {
    let contract = ModelContract {
        training: Some(r#"{"dataset":"none","range_ft":{"min":15.0,"max":660.0}}"#.into()),
        span: None,
        ..contract()
    };
    let weights = [0.0, 0.0, 0.0, -1000.0, 0.0, 0.0, 100.0];
    let bytes = dronedar_core::onnx::tiny_range_model(&contract, &weights, 100.0, None).unwrap();
    let p = temp_dir("signed").join("model.onnx");
    std::fs::write(&p, bytes).unwrap();
    p
}

#[tokio::test]
async fn answers_that_are_no_range_are_never_ok() {
    let server = TestServer::start(config(signed_model())).await;
    let r = server
        .client()
        .await
        .estimate(frame_request(vec![
            // 100 − 62.5 + 75 = 112.5 ft: within 7.5 ..= 1320.
            detection("fine", 0.0, 0.0, 4.0, 4.0),
            // 100 − 937.5 + 75 < 0.
            detection("negative", 0.0, 0.0, 60.0, 60.0),
            // 100 − 500 + 2400 = 2000 ft > 660 × 2.
            detection("too-far", 0.0, 0.0, 32.0, 1.0),
            // The tester's box: 20×4800 on a 64×48 frame.
            detection("tall", 0.0, 0.0, 20.0, 4800.0),
            // Features that overflow f32 (item 11).
            detection("overflow", 0.0, 0.0, 3.4e38, 3.4e38),
        ]))
        .await
        .unwrap()
        .into_inner();
    let got: Vec<(&str, DetectionStatus)> = r
        .estimates
        .iter()
        .map(|e| (e.detection_id.as_str(), status_of(e)))
        .collect();
    use DetectionStatus as S;
    assert_eq!(
        got,
        [
            ("fine", S::Ok),
            ("negative", S::ImplausibleRange),
            ("too-far", S::ImplausibleRange),
            ("tall", S::InvalidBox),
            ("overflow", S::InvalidBox),
        ]
    );
    assert!(
        (r.estimates[0].range_ft - 112.5).abs() < 0.01,
        "{:?}",
        r.estimates[0]
    );
    for e in &r.estimates[1..] {
        assert_eq!((e.range_ft, e.range_m), (0.0, 0.0));
        assert!(!e.status_message.is_empty());
    }
    assert!(
        r.estimates[1]
            .status_message
            .contains("plausible 7.5..=1320"),
        "{}",
        r.estimates[1].status_message
    );
    assert!(
        r.estimates[3]
            .status_message
            .contains("max_box_frame_ratio")
    );
    // The model's own normal answer, afterwards.
    let r = server
        .client()
        .await
        .estimate(frame_request(vec![detection("fine", 0.0, 0.0, 4.0, 4.0)]))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(status_of(&r.estimates[0]), DetectionStatus::Ok);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn the_pinhole_model_answers_no_absurd_ranges() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/pinhole-hfov50.onnx");
    let server = TestServer::start(config(path)).await;
    let r = server
        .client()
        .await
        .estimate(frame_request(vec![
            detection("tiny", 1.0, 1.0, 1e-31, 4.0),
            detection("huge", 0.0, 0.0, 1e38, 4.0),
            detection("fine", 0.0, 0.0, 4.0, 4.0),
        ]))
        .await
        .unwrap()
        .into_inner();
    let e = &r.estimates;
    assert_eq!(
        status_of(&e[0]),
        DetectionStatus::ImplausibleRange,
        "{}",
        e[0].status_message
    );
    assert_eq!(status_of(&e[1]), DetectionStatus::InvalidBox);
    assert_eq!(status_of(&e[2]), DetectionStatus::Ok);
    server.stop().await.unwrap();
}

/// The issue's sweep on the shipped model: no OK answer is a non-positive
/// or non-finite range. 40 × 40 (w, h) pairs, log-spaced over 0.01 ..= 5000
/// px, plus the tester's 20×4800: 1,601 shapes, not the issue's 3,000, as
/// 3,250 took 72–117 s in a debug build on the shared 2-core machine
/// (the crop resampling in dronedar-core is unoptimised there).
#[tokio::test]
async fn shipped_model_sweep_has_no_impossible_ok_range() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/dronedar-default.onnx");
    let mut cfg = config(path);
    cfg.limits.max_detections = 64;
    cfg.batching.max_in_flight_crops = 512;
    // The shipped model ranges from angular size: the camera table gives
    // `cam` its focal length, as an operator's config would.
    cfg.cameras.insert(
        "cam".into(),
        dronedar_server::CameraConfig {
            fx: Some(1000.0),
            ..Default::default()
        },
    );
    // onnxruntime's own thread count: the sweep is the model's work.
    cfg.model.intra_threads = 0;
    let server = TestServer::start(cfg).await;
    // 55² + 1 = 3,026 boxes: issue 18 asks for a 3,000-box sweep.
    const N: i32 = 55;
    let sides: Vec<f32> = (0..N)
        .map(|i| (0.01f64 * (5000.0f64 / 0.01).powf(f64::from(i) / f64::from(N - 1))) as f32)
        .collect();
    let mut shapes: Vec<(f32, f32)> = sides
        .iter()
        .flat_map(|&w| sides.iter().map(move |&h| (w, h)))
        .collect();
    shapes.push((20.0, 4800.0));
    assert_eq!(shapes.len(), 3026);
    let reqs: Vec<EstimateRequest> = shapes
        .chunks(64)
        .enumerate()
        .map(|(i, c)| EstimateRequest {
            frame_id: i as u64,
            ..frame_request(
                c.iter()
                    .map(|&(w, h)| detection(&format!("{w}x{h}"), 0.0, 0.0, w, h))
                    .collect(),
            )
        })
        .collect();
    let started = Instant::now();
    let got = server.stream(reqs).await;
    let mut counts = std::collections::BTreeMap::<&str, usize>::new();
    for r in &got {
        assert!(r.error.is_none(), "{:?}", r.error);
        for e in &r.estimates {
            let s = status_of(e);
            if s == DetectionStatus::Ok {
                assert!(
                    e.range_m.is_finite() && e.range_m > 0.0,
                    "{} answered OK with {} m",
                    e.detection_id,
                    e.range_m
                );
            }
            *counts.entry(s.as_str_name()).or_default() += 1;
        }
    }
    assert_eq!(counts.values().sum::<usize>(), shapes.len());
    println!(
        "sweep of {} shapes in {:.1} s: {counts:?}",
        shapes.len(),
        started.elapsed().as_secs_f64()
    );
    still_answers(&server).await;
    server.stop().await.unwrap();
}

// (9) An oversized answer fails only its own request.

#[tokio::test]
async fn an_oversized_answer_fails_its_request_and_the_stream_goes_on() {
    let long = |c: char, i: usize| format!("{i:03}{}", c.to_string().repeat(253));
    // Boxes outside the frame: each answer carries a status message the
    // request did not, so the answer outgrows the request.
    // A 2×2 frame, so the request is mostly ids.
    let small = |dets: Vec<proto::Detection>| EstimateRequest {
        camera_id: "cam".into(),
        image: Some(Image::Raw(RawImage {
            width: 2,
            height: 2,
            format: PixelFormat::Gray8 as i32,
            row_stride: 0,
            data: vec![0; 4],
        })),
        detections: dets,
        ..Default::default()
    };
    let big = small(
        (0..16)
            .map(|i| {
                let mut d = detection(&long('d', i), 500.0, 500.0, 4.0, 4.0);
                d.track_id = long('t', i);
                d
            })
            .collect(),
    );
    let fine = || small(vec![detection("ok", 0.0, 0.0, 2.0, 2.0)]);
    let mut cfg = config(write_model(false));
    cfg.limits.max_message_bytes = prost::Message::encoded_len(&big) + 256;
    let server = TestServer::start(cfg).await;
    expect_code(
        &server,
        big.clone(),
        Code::OutOfRange,
        &["answer", "max_message_bytes"],
    )
    .await;
    let got = server
        .stream(vec![
            EstimateRequest { frame_id: 1, ..big },
            EstimateRequest {
                frame_id: 2,
                ..fine()
            },
        ])
        .await;
    assert_eq!(got.len(), 2);
    let err = got[0].error.as_ref().expect("an error response");
    assert_eq!(err.code, Code::OutOfRange as i32);
    assert_eq!(got[0].frame_id, 1);
    assert!(got[1].error.is_none());
    assert_eq!(status_of(&got[1].estimates[0]), DetectionStatus::Ok);
    let r = server
        .client()
        .await
        .estimate(fine())
        .await
        .unwrap()
        .into_inner();
    assert_eq!(status_of(&r.estimates[0]), DetectionStatus::Ok);
    server.stop().await.unwrap();
}

// (11) Statuses as the proto documents them.

/// A small JPEG whose SOF declares `w`×`h` instead of its real size.
fn jpeg_declaring(w: u16, h: u16) -> Vec<u8> {
    let mut out = Vec::new();
    jpeg_encoder::Encoder::new(&mut out, 80)
        .encode(&[128; 16 * 16 * 3], 16, 16, jpeg_encoder::ColorType::Rgb)
        .unwrap();
    let sof = out
        .windows(2)
        .position(|m| m[0] == 0xFF && matches!(m[1], 0xC0 | 0xC2))
        .expect("a SOF marker");
    out[sof + 5..sof + 7].copy_from_slice(&h.to_be_bytes());
    out[sof + 7..sof + 9].copy_from_slice(&w.to_be_bytes());
    out
}

#[tokio::test]
async fn oversize_image_headers_are_resource_exhausted() {
    let server = TestServer::start(config(write_model(false))).await;
    let mut png = png_frame(8, 8);
    png[16..20].copy_from_slice(&0x7FFF_FFFFu32.to_be_bytes());
    png[20..24].copy_from_slice(&0x7FFF_FFFFu32.to_be_bytes());
    for bytes in [
        jpeg_declaring(65_535, 8),
        jpeg_declaring(65_535, 65_535),
        png,
    ] {
        expect_code(
            &server,
            EstimateRequest {
                camera_id: "c".into(),
                image: Some(Image::Encoded(encoded(bytes))),
                detections: vec![detection("d", 1.0, 1.0, 4.0, 4.0)],
                ..Default::default()
            },
            Code::ResourceExhausted,
            &["frame"],
        )
        .await;
    }
    still_answers(&server).await;
    server.stop().await.unwrap();
}

/// Sends `body` as the request message of Estimate, unparsed.
#[derive(Debug, Clone, Default)]
struct RawBytes;

impl tonic::codec::Codec for RawBytes {
    type Encode = Vec<u8>;
    type Decode = EstimateResponse;
    type Encoder = RawBytes;
    type Decoder = tonic_prost::ProstDecoder<EstimateResponse>;
    fn encoder(&mut self) -> Self::Encoder {
        RawBytes
    }
    fn decoder(&mut self) -> Self::Decoder {
        tonic_prost::ProstDecoder::default()
    }
}

impl tonic::codec::Encoder for RawBytes {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(
        &mut self,
        item: Vec<u8>,
        buf: &mut tonic::codec::EncodeBuf<'_>,
    ) -> Result<(), tonic::Status> {
        use prost::bytes::BufMut;
        buf.put_slice(&item);
        Ok(())
    }
}

#[tokio::test]
async fn malformed_protobuf_is_invalid_argument() {
    let server = TestServer::start(config(write_model(false))).await;
    let mut grpc = tonic::client::Grpc::new(server.channel().await);
    grpc.ready().await.unwrap();
    // Field 1 (camera_id) as a length-delimited value that runs past the end.
    let err = grpc
        .unary(
            tonic::Request::new(vec![0x0A, 0x7F, b'x']),
            "/dronedar.v1.Ranging/Estimate".parse().unwrap(),
            RawBytes,
        )
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument, "{err:?}");
    assert!(err.message().contains("protobuf"), "{err:?}");
    still_answers(&server).await;
    server.stop().await.unwrap();
}

/// The grpc-status the server itself answers Estimate with under
/// `grpc-timeout`, over bare HTTP/2: a tonic client would give up on its own
/// timer first and report its local CANCELLED.
async fn status_with_timeout(server: &TestServer, timeout: &str) -> String {
    let (mut client, _conn) = h2_connect(server.addr).await;
    let (resp, mut send) = h2_call(
        &mut client,
        server.addr,
        "Estimate",
        &[("grpc-timeout", timeout)],
    );
    send.send_data(grpc_frame(&normal()), true).unwrap();
    let resp = resp.await.unwrap();
    if let Some(s) = resp.headers().get("grpc-status") {
        return s.to_str().unwrap().to_owned();
    }
    let mut body = resp.into_body();
    while let Some(d) = body.data().await {
        d.unwrap();
    }
    let trailers = body.trailers().await.unwrap().expect("trailers");
    trailers["grpc-status"].to_str().unwrap().to_owned()
}

#[tokio::test]
async fn an_expired_grpc_timeout_is_deadline_exceeded() {
    let server = TestServer::start(config(write_model(false))).await;
    let deadline_exceeded = (Code::DeadlineExceeded as i32).to_string();
    for timeout in ["1n", "1u", "1m", "5m"] {
        for _ in 0..10 {
            assert_eq!(
                status_with_timeout(&server, timeout).await,
                deadline_exceeded,
                "{timeout}"
            );
        }
    }
    // A deadline the server can meet is answered.
    assert_eq!(status_with_timeout(&server, "10S").await, "0");
    still_answers(&server).await;
    server.stop().await.unwrap();
}

#[tokio::test]
async fn a_jpeg_truncated_below_its_boxes_is_answered_and_above_them_refused() {
    let server = TestServer::start(config(write_model(false))).await;
    // No restart markers: the server reads the rows down to the lowest box.
    let full = jpeg_with_restarts(64, 64, 0);
    let mut cut = full.clone();
    cut.truncate(full.len() * 6 / 10);
    let req = |bytes: Vec<u8>, y: f32| EstimateRequest {
        camera_id: "c".into(),
        image: Some(Image::Encoded(encoded(bytes))),
        detections: vec![detection("d", 2.0, y, 8.0, 8.0)],
        ..Default::default()
    };
    let r = server
        .client()
        .await
        .estimate(req(cut.clone(), 2.0))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(status_of(&r.estimates[0]), DetectionStatus::Ok);
    expect_code(&server, req(cut, 54.0), Code::InvalidArgument, &["frame"]).await;
    still_answers(&server).await;
    server.stop().await.unwrap();
}

// (1) A progressive JPEG's scans are a CPU cost its header does not show.

fn bomb_request(bomb: Vec<u8>, side: f32) -> EstimateRequest {
    EstimateRequest {
        camera_id: "c".into(),
        image: Some(Image::Encoded(encoded(bomb))),
        detections: vec![detection("d", 0.0, side - 16.0, 16.0, 16.0)],
        ..Default::default()
    }
}

#[tokio::test]
async fn a_jpeg_with_more_scans_than_the_limit_is_refused_before_decoding() {
    use dronedar_core::decode::MAX_JPEG_SCANS;
    use dronedar_core::fixtures::progressive_scan_bomb;
    let mut c = config(write_model(false));
    // The server's default: two 4K frames, so 4072² is allowed.
    c.limits.max_pixels = dronedar_server::Limits::default().max_pixels;
    let server = TestServer::start(c).await;
    // Issue 18's shape: 64 KB, 1000 refinement scans, 15 CPU-s to decode.
    let bomb = progressive_scan_bomb(4072, 1000);
    let limit = MAX_JPEG_SCANS.to_string();
    expect_code(
        &server,
        bomb_request(bomb.clone(), 4072.0),
        Code::ResourceExhausted,
        &["frame", "1002 scans", &limit],
    )
    .await;
    // As a crop it spoils only its own detection.
    let mut req = frame_request(vec![detection("bomb", 1.0, 1.0, 8.0, 8.0)]);
    req.detections[0].crop = Some(proto::Image {
        kind: Some(proto::image::Kind::Encoded(encoded(bomb))),
    });
    req.detections.push(detection("ok", 4.0, 4.0, 16.0, 12.0));
    let r = server
        .client()
        .await
        .estimate(req)
        .await
        .unwrap()
        .into_inner();
    assert_eq!(status_of(&r.estimates[0]), DetectionStatus::InvalidCrop);
    assert!(
        r.estimates[0].status_message.contains("scans"),
        "{:?}",
        r.estimates[0]
    );
    assert_eq!(status_of(&r.estimates[1]), DetectionStatus::Ok);
    still_answers(&server).await;
    server.stop().await.unwrap();
}

/// A decode under the scan limit that still costs seconds: 8192² (a
/// million blocks) with the most refinement scans allowed.
fn long_decode_server_toml() -> String {
    format!(
        "[server]\nmetrics_listen = \"\"\n\n[model]\npath = {:?}\nintra_threads = 1\n\n\
         [limits]\nmax_pixels = {}\nmax_decoded_bytes_per_request = {}\n\
         max_decoded_bytes_in_flight = {}\n",
        write_model(false).display().to_string(),
        1u64 << 26,
        1u64 << 30,
        1u64 << 30,
    )
}

#[tokio::test]
async fn a_long_decode_stops_when_the_deadline_passes_or_the_caller_leaves() {
    use dronedar_core::decode::MAX_JPEG_SCANS;
    use dronedar_core::fixtures::progressive_scan_bomb;
    let server = ChildServer::start(&long_decode_server_toml()).await;
    let mut client = server.client(normal()).await;
    let bomb = bomb_request(progressive_scan_bomb(8192, MAX_JPEG_SCANS - 2), 8192.0);

    // Uninterrupted, the decode costs more than the 1 CPU-s bound below
    // (CPU time, so a loaded machine makes it no smaller).
    let before = server.cpu_time();
    let r = client.estimate(bomb.clone()).await.unwrap().into_inner();
    assert_eq!(r.estimates[0].status, DetectionStatus::Ok as i32);
    let uninterrupted = server.cpu_time() - before;
    assert!(
        uninterrupted >= Duration::from_millis(1500),
        "the decode took only {uninterrupted:?} of CPU: not long enough to show a stop"
    );
    eprintln!("uninterrupted decode: {uninterrupted:?} of server CPU");

    // A 300 ms deadline: DEADLINE_EXCEEDED, then no more decoding.
    let mut timed = tonic::Request::new(bomb.clone());
    timed.set_timeout(Duration::from_millis(300));
    let e = client.estimate(timed).await.unwrap_err();
    // The server answers DEADLINE_EXCEEDED 5 ms early; on a loaded machine
    // the client's own timer can still fire first (tonic: CANCELLED).
    assert!(
        matches!(e.code(), Code::DeadlineExceeded | Code::Cancelled),
        "{e:?}"
    );
    let at_cancel = server.cpu_time();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let after = server.cpu_time() - at_cancel;
    eprintln!("after a 300 ms deadline: {after:?} of server CPU in the next 1.5 s");
    assert!(
        after < Duration::from_secs(1),
        "{after:?} of CPU after the deadline"
    );

    // A caller that leaves without a deadline (its call dropped at 200 ms).
    let gone = tokio::time::timeout(Duration::from_millis(200), client.estimate(bomb)).await;
    assert!(gone.is_err(), "the bomb was answered within 200 ms");
    let at_cancel = server.cpu_time();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let after = server.cpu_time() - at_cancel;
    eprintln!("after the caller left at 200 ms: {after:?} of server CPU in the next 1.5 s");
    assert!(
        after < Duration::from_secs(1),
        "{after:?} of CPU after the caller left"
    );

    let r = client.estimate(normal()).await.unwrap().into_inner();
    assert_eq!(r.estimates[0].status, DetectionStatus::Ok as i32);
}

// (3) Decoded memory is admitted per request and server-wide.

/// A PNG declaring `side`² grey pixels in a few KB (every row zero).
fn inflating_png(side: u32) -> Vec<u8> {
    let mut out = Vec::new();
    image::GrayImage::new(side, side)
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

#[tokio::test]
async fn crops_that_decode_past_the_memory_budget_are_refused_before_decoding() {
    let mut c = config(write_model(false));
    // The server's default: two 4K frames, so 4072² is allowed.
    c.limits.max_pixels = dronedar_server::Limits::default().max_pixels;
    c.limits.max_detections = 64;
    c.batching.max_in_flight_crops = 128;
    c.limits.max_message_bytes = 16 << 20;
    let server = TestServer::start(c).await;
    // Issue 18's shape: 64 crops, each a small PNG declaring 4072².
    let crop = inflating_png(4072);
    assert!(crop.len() < 100_000, "{} bytes", crop.len());
    let mut req = frame_request(Vec::new());
    req.image = None;
    req.frame_width = W;
    req.frame_height = H;
    for i in 0..64 {
        let mut d = detection(&format!("d{i}"), 1.0, 1.0, 8.0, 8.0);
        d.crop = Some(proto::Image {
            kind: Some(proto::image::Kind::Encoded(encoded(crop.clone()))),
        });
        req.detections.push(d);
    }
    tokio::join!(
        expect_code(
            &server,
            req.clone(),
            Code::ResourceExhausted,
            &["limits.max_decoded_bytes_per_request"]
        ),
        expect_code(
            &server,
            req.clone(),
            Code::ResourceExhausted,
            &["limits.max_decoded_bytes_per_request"]
        ),
    );
    // Within the per-request budget (4 × 50 MB) the same crops are decoded.
    req.detections.truncate(4);
    let r = server
        .client()
        .await
        .estimate(req)
        .await
        .unwrap()
        .into_inner();
    assert!(
        r.estimates
            .iter()
            .all(|e| status_of(e) == DetectionStatus::Ok),
        "{r:?}"
    );
    still_answers(&server).await;
    server.stop().await.unwrap();
}

// (5) A fast producer on one stream gets backpressure, not GOAWAY.

/// The smallest valid request: a 1×1 raw crop.
fn tiny_request(i: u64) -> EstimateRequest {
    let mut d = detection("", 4.0, 4.0, 8.0, 8.0);
    d.track_id.clear();
    d.crop = Some(proto::Image {
        kind: Some(proto::image::Kind::Raw(RawImage {
            width: 1,
            height: 1,
            format: PixelFormat::Rgb8 as i32,
            row_stride: 0,
            data: vec![1, 2, 3],
        })),
    });
    EstimateRequest {
        frame_id: i,
        frame_width: W,
        frame_height: H,
        detections: vec![d],
        ..Default::default()
    }
}

/// Sends `n` tiny requests on one EstimateStream as fast as flow control
/// lets a bare HTTP/2 client, one DATA frame each (tonic's client would
/// coalesce them), and counts the answers; the error that ended the
/// stream, if any.
async fn flood_one_stream(server: &TestServer, n: u64) -> (u64, Option<String>) {
    let (mut client, _conn) = h2_connect(server.addr).await;
    let (resp, mut send) = h2_call(&mut client, server.addr, "EstimateStream", &[]);
    let sender = tokio::spawn(async move {
        for i in 0..n {
            let frame = grpc_frame(&tiny_request(i));
            send.reserve_capacity(frame.len());
            loop {
                match std::future::poll_fn(|cx| send.poll_capacity(cx)).await {
                    Some(Ok(c)) if c >= frame.len() => break,
                    Some(Ok(_)) => continue,
                    Some(Err(e)) => return Err(e.to_string()),
                    None => return Err("stream closed".into()),
                }
            }
            send.send_data(frame, i + 1 == n)
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    });
    let resp = match resp.await {
        Ok(r) => r,
        Err(e) => return (0, Some(e.to_string())),
    };
    let mut body = resp.into_body();
    let (mut buf, mut answers) = (Vec::new(), 0u64);
    let mut error = None;
    while let Some(d) = body.data().await {
        match d {
            Ok(d) => {
                let _ = body.flow_control().release_capacity(d.len());
                buf.extend_from_slice(&d);
                while buf.len() >= 5 {
                    let len = u32::from_be_bytes([buf[1], buf[2], buf[3], buf[4]]) as usize;
                    if buf.len() < 5 + len {
                        break;
                    }
                    let r: EstimateResponse = prost::Message::decode(&buf[5..5 + len]).unwrap();
                    assert_eq!(r.frame_id, answers, "answers out of order");
                    assert!(r.error.is_none(), "{r:?}");
                    answers += 1;
                    buf.drain(..5 + len);
                }
            }
            Err(e) => {
                error = Some(e.to_string());
                break;
            }
        }
    }
    if let Ok(Err(e)) = sender.await {
        error.get_or_insert(e);
    }
    (answers, error)
}

#[tokio::test]
async fn ten_thousand_small_requests_back_to_back_on_one_stream_are_all_answered() {
    let server = TestServer::start(config(write_model(false))).await;
    // Before the connection window was raised, h2's small-DATA-frame budget
    // (half that window) ran out after ≈ 2,500 of these: GOAWAY.
    let n = 10_000;
    let (answers, error) = flood_one_stream(&server, n).await;
    assert_eq!(error, None, "after {answers} answers");
    assert_eq!(answers, n);
    still_answers(&server).await;
    server.stop().await.unwrap();
}

// (10) A message that stalls half-sent is not held forever, and one
// connection's half-sent messages are bounded.

/// Opens `method` on `client`, sends a prefix declaring `declared` bytes and
/// `sent` of them, then stalls; returns the grpc-status the server ends the
/// call with and how long that took.
async fn stall_after(
    client: &mut h2::client::SendRequest<prost::bytes::Bytes>,
    addr: std::net::SocketAddr,
    method: &str,
    declared: u32,
    sent: usize,
) -> tokio::task::JoinHandle<(String, Duration)> {
    let (resp, mut send) = h2_call(client, addr, method, &[]);
    let started = Instant::now();
    let mut data = vec![0u8];
    data.extend(declared.to_be_bytes());
    data.extend(std::iter::repeat_n(0x0A, sent));
    send.send_data(data.into(), false).unwrap();
    tokio::spawn(async move {
        let (status, _) = h2_status(resp).await;
        drop(send);
        (status, started.elapsed())
    })
}

#[tokio::test]
async fn a_stalled_message_times_out_and_a_connections_partial_bytes_are_bounded() {
    let mut c = config(write_model(false));
    c.server.message_timeout_s = 1.0;
    c.server.max_connection_partial_bytes = c.limits.max_message_bytes as u64;
    let server = TestServer::start(c.clone()).await;
    let (mut client, _conn) = h2_connect(server.addr).await;
    let declared = c.limits.max_message_bytes as u32;
    let half = (declared / 2) as usize;

    // Half a message on a stream, then stall: DEADLINE_EXCEEDED after ≈ 1 s.
    let first = stall_after(&mut client, server.addr, "EstimateStream", declared, half).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    // A second half message on the same connection passes its bound.
    let second = stall_after(&mut client, server.addr, "Estimate", declared, half + 1024).await;
    let (status, took) = second.await.unwrap();
    assert_eq!(
        status,
        (Code::ResourceExhausted as i32).to_string(),
        "{took:?}"
    );
    let (status, took) = first.await.unwrap();
    assert_eq!(status, (Code::DeadlineExceeded as i32).to_string());
    assert!(
        took >= Duration::from_millis(900) && took < Duration::from_secs(5),
        "{took:?}"
    );
    still_answers(&server).await;
    server.stop().await.unwrap();
}

// (2) A PNG's ancillary chunks never reach the decoder.

#[tokio::test]
async fn a_png_frame_with_an_inflating_iccp_chunk_is_answered_as_without_it() {
    let mut c = config(write_model(false));
    c.limits.max_message_bytes = 4 << 20;
    let server = TestServer::start(c).await;
    let plain = png_frame(W, H);
    // 1 MiB of iCCP that inflates to 166 MB: the png crate used to inflate
    // it (twice: header, then decode) on every request.
    let hostile = dronedar_core::fixtures::png_with_inflating_iccp(&plain, 645_000);
    let answer = |png: Vec<u8>| {
        let server = &server;
        async move {
            let mut req = frame_request(vec![detection("d", 4.0, 4.0, 16.0, 12.0)]);
            req.image = Some(Image::Encoded(encoded(png)));
            server
                .client()
                .await
                .estimate(req)
                .await
                .unwrap()
                .into_inner()
        }
    };
    let (with, without) = (answer(hostile).await, answer(plain).await);
    assert_eq!(status_of(&with.estimates[0]), DetectionStatus::Ok);
    assert_eq!(with.estimates[0].range_m, without.estimates[0].range_m);
    still_answers(&server).await;
    server.stop().await.unwrap();
}

// Idle connections are closed; quiet open streams and their connections
// are not.

#[tokio::test]
async fn a_connection_with_no_call_open_is_closed_after_the_idle_timeout() {
    let mut c = config(write_model(false));
    c.server.idle_timeout_s = 1;
    let server = TestServer::start(c).await;

    // One call answered, then nothing: the server ends the connection.
    let (mut client, conn) = h2_connect(server.addr).await;
    let (resp, mut send) = h2_call(&mut client, server.addr, "Estimate", &[]);
    send.send_data(grpc_frame(&normal()), true).unwrap();
    let mut body = resp.await.unwrap().into_body();
    while let Some(d) = body.data().await {
        d.unwrap();
    }
    let answered = Instant::now();
    let ended = tokio::time::timeout(Duration::from_secs(5), conn).await;
    let idle_for = answered.elapsed();
    assert!(ended.is_ok(), "an idle connection still open after 5 s");
    assert!(
        idle_for >= Duration::from_millis(900) && idle_for < Duration::from_secs(3),
        "closed after {idle_for:?} idle, with idle_timeout_s = 1"
    );
    println!("an idle connection was closed {idle_for:?} after its last answer");

    // A stream open but quiet for three timeouts keeps its connection, and
    // still carries requests; once it ends, the connection goes in turn.
    let (mut client, conn) = h2_connect(server.addr).await;
    let (resp, mut send) = h2_call(&mut client, server.addr, "EstimateStream", &[]);
    tokio::time::sleep(Duration::from_secs(3)).await;
    assert!(
        !conn.is_finished(),
        "a connection with an open stream was closed"
    );
    send.send_data(grpc_frame(&normal()), false).unwrap();
    let mut body = resp.await.unwrap().into_body();
    let answer = body.data().await.expect("an answer").unwrap();
    let answer: EstimateResponse = prost::Message::decode(&answer[5..]).unwrap();
    assert_eq!(answer.estimates[0].status, DetectionStatus::Ok as i32);
    send.send_data(prost::bytes::Bytes::new(), true).unwrap();
    while let Some(d) = body.data().await {
        d.unwrap();
    }
    let ended = tokio::time::timeout(Duration::from_secs(5), conn).await;
    assert!(ended.is_ok(), "still open 5 s after its only stream ended");

    // A tonic channel whose connection was closed for idleness reconnects
    // on its next call.
    let mut tonic_client = server.client().await;
    tonic_client.estimate(normal()).await.unwrap();
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let r = tonic_client.estimate(normal()).await.unwrap().into_inner();
    assert_eq!(r.estimates[0].status, DetectionStatus::Ok as i32);
    server.stop().await.unwrap();
}
