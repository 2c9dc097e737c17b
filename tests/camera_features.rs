//! A model on the camera-aware `angular_size` box features, served: the
//! server computes them from the request's intrinsics, so the same drone
//! seen by two cameras (other resolution, other focal length) gets the same
//! range, and a request without intrinsics is refused with the reason.

mod common;

use common::{TestServer, config, detection, png_frame, temp_dir};
use dronedar_core::contract::ModelContract;
use dronedar_core::features::BoxFeatureSet;
use dronedar_server::proto::{
    self, CameraIntrinsics, EstimateRequest, GetModelInfoRequest, estimate_request,
};
use tonic::Code;

/// `range_ft = 1e5 · α` with α = box width / fx: linear in the first
/// angular feature alone, so the expected answer is exact.
fn angular_model() -> std::path::PathBuf {
    let contract = ModelContract {
        box_features: BoxFeatureSet::AngularSize,
        ..common::contract()
    };
    let bytes = dronedar_core::onnx::tiny_range_model(
        &contract,
        &[0.0, 0.0, 0.0, 1e5, 0.0, 0.0, 0.0],
        0.0,
        None,
    )
    .unwrap();
    let p = temp_dir("angular").join("model.onnx");
    std::fs::write(&p, bytes).unwrap();
    p
}

fn request(w: u32, h: u32, box_w: f32, fx: Option<f64>) -> EstimateRequest {
    EstimateRequest {
        camera_id: "cam".into(),
        image: Some(estimate_request::Image::Encoded(common::encoded(
            png_frame(w, h),
        ))),
        frame_width: w,
        frame_height: h,
        detections: vec![detection("d", 10.0, 10.0, box_w, box_w / 2.0)],
        intrinsics: fx.map(|fx| CameraIntrinsics {
            fx,
            fy: fx,
            cx: f64::from(w) / 2.0,
            cy: f64::from(h) / 2.0,
        }),
        ..Default::default()
    }
}

#[tokio::test]
async fn angular_features_come_from_the_request_intrinsics() {
    let server = TestServer::start(config(angular_model())).await;
    let mut client = server.client().await;
    let info = client
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(info.box_features, "angular_size");

    // 40 px at fx = 800 on 320×240, and the same angle (80 px at fx = 1600)
    // on a 640×480 sensor: both 0.05 rad, so 5000 ft.
    for (w, h, box_w, fx) in [(320, 240, 40.0, 800.0), (640, 480, 80.0, 1600.0)] {
        let r = client
            .estimate(request(w, h, box_w, Some(fx)))
            .await
            .unwrap()
            .into_inner();
        let e = &r.estimates[0];
        assert_eq!(e.status, proto::DetectionStatus::Ok as i32, "{e:?}");
        assert!((e.range_ft - 5000.0).abs() < 0.5, "{w}×{h}: {}", e.range_ft);
    }

    let err = client
        .estimate(request(320, 240, 40.0, None))
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(
        err.message().contains("angular_size") && err.message().contains("intrinsics"),
        "{}",
        err.message()
    );
    server.stop().await.unwrap();
}
