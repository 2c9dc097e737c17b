//! Every bad input a client can send gets a documented status, never a
//! panic or a hung stream; one bad detection never spoils the others.

mod common;

use common::*;
use dronedar_server::proto::{
    self, DetectionStatus, EstimateRequest, PixelFormat, RawImage, estimate_request::Image,
};
use tonic::Code;

fn with_frame(image: Image, dets: Vec<proto::Detection>) -> EstimateRequest {
    EstimateRequest {
        camera_id: "c".into(),
        image: Some(image),
        detections: dets,
        ..Default::default()
    }
}

fn raw(width: u32, height: u32, format: PixelFormat, stride: u32, len: usize) -> Image {
    Image::Raw(RawImage {
        width,
        height,
        format: format as i32,
        row_stride: stride,
        data: vec![100; len],
    })
}

fn one_box() -> Vec<proto::Detection> {
    vec![detection("d", 1.0, 1.0, 4.0, 4.0)]
}

async fn expect_code(server: &TestServer, req: EstimateRequest, code: Code, needle: &str) {
    let err = server.client().await.estimate(req).await.unwrap_err();
    assert_eq!(err.code(), code, "{err:?}");
    assert!(
        err.message().contains(needle),
        "message {:?} should contain {needle:?}",
        err.message()
    );
}

#[tokio::test]
async fn whole_request_errors_have_their_status() {
    let server = TestServer::start(config(write_model(false))).await;
    let enc = |b: Vec<u8>| Image::Encoded(encoded(b));
    let cases: Vec<(EstimateRequest, Code, &str)> = vec![
        (
            with_frame(enc(vec![]), one_box()),
            Code::InvalidArgument,
            "empty",
        ),
        (
            with_frame(enc(b"GIF89a....".to_vec()), one_box()),
            Code::InvalidArgument,
            "JPEG or PNG",
        ),
        (
            with_frame(
                enc({
                    let mut p = png_frame(20, 20);
                    p.truncate(60);
                    p
                }),
                one_box(),
            ),
            Code::InvalidArgument,
            "frame",
        ),
        (
            with_frame(enc(vec![0xFF, 0xD8, 0xFF, 0xE0, 1, 2]), one_box()),
            Code::InvalidArgument,
            "frame",
        ),
        (
            with_frame(raw(10, 10, PixelFormat::Rgb8, 0, 299), one_box()),
            Code::InvalidArgument,
            "buffer holds 299",
        ),
        (
            with_frame(raw(10, 10, PixelFormat::Rgb8, 20, 3000), one_box()),
            Code::InvalidArgument,
            "stride 20",
        ),
        (
            with_frame(raw(0, 10, PixelFormat::Rgb8, 0, 0), one_box()),
            Code::InvalidArgument,
            "outside 1..=65535",
        ),
        (
            with_frame(raw(10, 10, PixelFormat::Unspecified, 0, 300), one_box()),
            Code::InvalidArgument,
            "format",
        ),
        // 2000×2000 declared: beyond max_pixels (2^20), refused before allocating.
        (
            with_frame(raw(2000, 2000, PixelFormat::Gray8, 0, 10), one_box()),
            Code::ResourceExhausted,
            "limit",
        ),
        (
            with_frame(enc(png_frame(1100, 1000)), one_box()),
            Code::ResourceExhausted,
            "limit",
        ),
        (
            EstimateRequest {
                detections: one_box(),
                frame_width: 10,
                frame_height: 10,
                ..Default::default()
            },
            Code::InvalidArgument,
            "no frame was sent",
        ),
        (
            with_frame(
                raw(10, 10, PixelFormat::Rgb8, 0, 300),
                (0..17)
                    .map(|i| detection(&i.to_string(), 1.0, 1.0, 2.0, 2.0))
                    .collect(),
            ),
            Code::ResourceExhausted,
            "17 detections",
        ),
        (
            EstimateRequest {
                frame_width: 12,
                ..with_frame(raw(10, 10, PixelFormat::Rgb8, 0, 300), one_box())
            },
            Code::InvalidArgument,
            "does not match",
        ),
        (
            EstimateRequest {
                intrinsics: Some(proto::CameraIntrinsics {
                    fx: f64::NAN,
                    fy: 1.0,
                    cx: 0.0,
                    cy: 0.0,
                }),
                ..with_frame(raw(10, 10, PixelFormat::Rgb8, 0, 300), one_box())
            },
            Code::InvalidArgument,
            "intrinsics",
        ),
    ];
    for (req, code, needle) in cases {
        expect_code(&server, req, code, needle).await;
    }
    // The server is still fine afterwards.
    let ok = server
        .client()
        .await
        .estimate(with_frame(
            raw(10, 10, PixelFormat::Bgr8, 0, 300),
            one_box(),
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(ok.estimates[0].status, DetectionStatus::Ok as i32);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn bad_boxes_and_crops_fail_only_their_detection() {
    let server = TestServer::start(config(write_model(false))).await;
    let mut bad_crop = detection("bad-crop", 2.0, 2.0, 5.0, 5.0);
    bad_crop.crop = Some(proto::Image {
        kind: Some(proto::image::Kind::Encoded(encoded(b"nope".to_vec()))),
    });
    let dets = vec![
        detection("ok", 10.0, 10.0, 20.0, 20.0),
        detection("nan", f32::NAN, 1.0, 5.0, 5.0),
        detection("inf", 1.0, 1.0, f32::INFINITY, 5.0),
        detection("neg", 1.0, 1.0, -5.0, 5.0),
        detection("zero", 1.0, 1.0, 5.0, 0.0),
        detection("outside", 500.0, 1.0, 5.0, 5.0),
        detection("partly-outside", -10.0, -10.0, 30.0, 30.0),
        bad_crop,
        detection("ok2", 40.0, 40.0, 8.0, 8.0),
    ];
    let resp = server
        .client()
        .await
        .estimate(with_frame(Image::Encoded(encoded(png_frame(64, 64))), dets))
        .await
        .unwrap()
        .into_inner();
    let got: Vec<(String, i32)> = resp
        .estimates
        .iter()
        .map(|e| (e.detection_id.clone(), e.status))
        .collect();
    use DetectionStatus as S;
    let want = [
        ("ok", S::Ok),
        ("nan", S::InvalidBox),
        ("inf", S::InvalidBox),
        ("neg", S::DegenerateBox),
        ("zero", S::DegenerateBox),
        ("outside", S::BoxOutsideFrame),
        ("partly-outside", S::Ok),
        ("bad-crop", S::InvalidCrop),
        ("ok2", S::Ok),
    ];
    let want: Vec<(String, i32)> = want
        .iter()
        .map(|(d, s)| (d.to_string(), *s as i32))
        .collect();
    assert_eq!(got, want);
    for e in &resp.estimates {
        if e.status == S::Ok as i32 {
            assert!(e.range_ft.is_finite() && e.status_message.is_empty());
        } else {
            assert!(
                !e.status_message.is_empty(),
                "{} has no reason",
                e.detection_id
            );
            assert_eq!(e.range_ft, 0.0);
        }
    }
    server.stop().await.unwrap();
}

#[tokio::test]
async fn oversize_message_is_refused() {
    let server = TestServer::start(config(write_model(false))).await;
    // 5 MiB of raw pixels against the 4 MiB message limit.
    let req = with_frame(raw(1024, 1024, PixelFormat::Rgb8, 0, 5 << 20), one_box());
    let err = server.client().await.estimate(req).await.unwrap_err();
    assert_eq!(err.code(), Code::OutOfRange, "{err:?}");
    assert!(err.message().contains("too large"), "{err:?}");
    // And the server keeps answering.
    assert_eq!(server.health("").await, 1);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn a_bad_message_mid_stream_gets_an_error_response_and_the_stream_goes_on() {
    let server = TestServer::start(config(write_model(false))).await;
    let good = |i: u64| EstimateRequest {
        frame_id: i,
        ..with_frame(raw(16, 16, PixelFormat::Gray8, 0, 256), one_box())
    };
    let bad = EstimateRequest {
        frame_id: 1,
        ..with_frame(Image::Encoded(encoded(vec![1, 2, 3])), one_box())
    };
    let got = server.stream(vec![good(0), bad, good(2)]).await;
    assert_eq!(got.len(), 3);
    assert!(got[0].error.is_none() && got[2].error.is_none());
    assert_eq!(got[2].estimates[0].status, DetectionStatus::Ok as i32);
    let e = got[1].error.as_ref().expect("error response");
    assert_eq!(e.code, Code::InvalidArgument as i32);
    assert!(e.message.contains("JPEG or PNG"), "{}", e.message);
    assert_eq!(got[1].frame_id, 1);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn empty_detection_list_is_an_empty_answer() {
    let server = TestServer::start(config(write_model(false))).await;
    let resp = server
        .client()
        .await
        .estimate(with_frame(Image::Encoded(encoded(png_frame(8, 8))), vec![]))
        .await
        .unwrap()
        .into_inner();
    assert!(resp.estimates.is_empty());
    server.stop().await.unwrap();
}
