//! A model on the camera-aware `angular_size` box features, served: the
//! server computes them from the request's intrinsics, so the same drone
//! seen by two cameras (other resolution, other focal length) gets the same
//! range, and a request without intrinsics is refused with the reason.
//!
//! The camera table (`[cameras.<camera_id>]`): a configured camera needs no
//! intrinsics in the request and answers what explicit intrinsics would,
//! an unknown one is refused naming the camera and the key, a bad entry
//! fails start-up naming the key, and GetModelInfo says whether the model
//! needs a focal length.

mod common;

use common::{TestServer, config, detection, png_frame, temp_dir};
use dronedar_core::contract::ModelContract;
use dronedar_core::features::BoxFeatureSet;
use dronedar_server::CameraConfig;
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
    request_from("cam", w, h, box_w, fx)
}

fn request_from(camera: &str, w: u32, h: u32, box_w: f32, fx: Option<f64>) -> EstimateRequest {
    EstimateRequest {
        camera_id: camera.into(),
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

/// The field of view that makes fx = 800 px across a 320 px wide frame.
fn hfov_for_fx_800() -> f64 {
    2.0 * (160.0f64 / 800.0).atan().to_degrees()
}

/// `cam`: 320×240 at `hfov_for_fx_800`; `mast-2`: fx = 1600 px at any size.
fn config_with_cameras() -> dronedar_server::Config {
    let mut c = config(angular_model());
    c.cameras.insert(
        "cam".into(),
        CameraConfig {
            hfov_deg: Some(hfov_for_fx_800()),
            width: Some(320),
            height: Some(240),
            ..CameraConfig::default()
        },
    );
    c.cameras.insert(
        "mast-2".into(),
        CameraConfig {
            fx: Some(1600.0),
            ..CameraConfig::default()
        },
    );
    c
}

async fn range_ft(
    client: &mut proto::ranging_client::RangingClient<tonic::transport::Channel>,
    req: EstimateRequest,
) -> f32 {
    let r = client.estimate(req).await.unwrap().into_inner();
    let e = &r.estimates[0];
    assert_eq!(e.status, proto::DetectionStatus::Ok as i32, "{e:?}");
    e.range_ft
}

#[tokio::test]
async fn a_configured_camera_needs_no_intrinsics_in_the_request() {
    let server = TestServer::start(config_with_cameras()).await;
    let mut client = server.client().await;

    // The table's focal length answers exactly what explicit intrinsics do.
    let explicit = range_ft(&mut client, request(320, 240, 40.0, Some(800.0))).await;
    let configured = range_ft(&mut client, request(320, 240, 40.0, None)).await;
    assert!((explicit - 5000.0).abs() < 0.5, "{explicit}");
    assert!(
        (configured - explicit).abs() < 1e-2,
        "{configured} vs {explicit}"
    );
    let fixed = range_ft(&mut client, request_from("mast-2", 320, 240, 80.0, None)).await;
    let fixed_explicit = range_ft(
        &mut client,
        request_from("mast-2", 320, 240, 80.0, Some(1600.0)),
    )
    .await;
    assert!(
        (fixed - fixed_explicit).abs() < 1e-2,
        "{fixed} vs {fixed_explicit}"
    );

    // A uniformly resized frame (640×480 for 320×240) scales the focal
    // length with it: fx = 1600, so 80 px is again 0.05 rad.
    let scaled = range_ft(&mut client, request(640, 480, 80.0, None)).await;
    assert!((scaled - 5000.0).abs() < 0.5, "{scaled}");
    // An `fx` entry without a size applies unchanged at any size.
    let any = range_ft(&mut client, request_from("mast-2", 640, 480, 80.0, None)).await;
    assert!((any - fixed).abs() < 1e-2, "{any} vs {fixed}");

    // The request's intrinsics win over the table: fx 1600 halves the angle.
    let own = range_ft(&mut client, request(320, 240, 40.0, Some(1600.0))).await;
    assert!((own - 2500.0).abs() < 0.5, "{own}");

    // Another aspect ratio is not a resize of the configured size: refused.
    let err = client
        .estimate(request(320, 320, 40.0, None))
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(
        err.message().contains("camera \"cam\"")
            && err.message().contains("320×240")
            && err.message().contains("[cameras.cam] width, height"),
        "{}",
        err.message()
    );

    // Streams (one per camera) look the camera up the same way.
    let reqs = vec![request(320, 240, 40.0, None), request(320, 240, 40.0, None)];
    let mut out = client
        .estimate_stream(tokio_stream::iter(reqs))
        .await
        .unwrap()
        .into_inner();
    let mut n = 0;
    while let Some(r) = out.message().await.unwrap() {
        assert!(r.error.is_none(), "{:?}", r.error);
        assert!((r.estimates[0].range_ft - configured).abs() < 1e-2);
        n += 1;
    }
    assert_eq!(n, 2);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn an_unknown_camera_is_refused_naming_the_camera_and_the_key() {
    let server = TestServer::start(config_with_cameras()).await;
    let mut client = server.client().await;
    let want = "camera \"cam-7\" has no intrinsics in the request and no [cameras.cam-7] entry \
                in the server config (fx/fy or hfov_deg)";
    let err = client
        .estimate(request_from("cam-7", 320, 240, 40.0, None))
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(err.message().contains(want), "{}", err.message());
    // Ids are matched exactly: `Cam` is not `cam`.
    let err = client
        .estimate(request_from("Cam", 320, 240, 40.0, None))
        .await
        .unwrap_err();
    assert!(err.message().contains("[cameras.Cam]"), "{}", err.message());

    // On a stream the request fails alone, with the same message.
    let reqs = vec![
        request_from("cam-7", 320, 240, 40.0, None),
        request(320, 240, 40.0, None),
    ];
    let mut out = client
        .estimate_stream(tokio_stream::iter(reqs))
        .await
        .unwrap()
        .into_inner();
    let first = out.message().await.unwrap().unwrap();
    let e = first.error.expect("the unknown camera's request fails");
    assert_eq!(e.code, Code::InvalidArgument as i32);
    assert!(e.message.contains(want), "{}", e.message);
    let second = out.message().await.unwrap().unwrap();
    assert!(second.error.is_none() && second.estimates.len() == 1);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn a_bad_camera_entry_fails_start_up_naming_the_key() {
    let mut cfg = config_with_cameras();
    cfg.cameras.insert(
        "north-mast".into(),
        CameraConfig {
            hfov_deg: Some(180.0),
            width: Some(1920),
            height: Some(1080),
            ..CameraConfig::default()
        },
    );
    let listeners = dronedar_server::Listeners::bind(&cfg).await.unwrap();
    let e = dronedar_server::run(cfg, listeners, std::future::pending())
        .await
        .expect_err("start-up must fail")
        .to_string();
    assert!(
        e.contains("cameras.north-mast.hfov_deg: must be in (0, 180)"),
        "{e}"
    );
}

#[test]
fn the_binary_exits_non_zero_naming_a_bad_camera_key() {
    let dir = temp_dir("bad-camera");
    let file = dir.join("server.toml");
    std::fs::write(
        &file,
        "[cameras.north-mast]\nhfov_deg = 50\nfx = 800\nwidth = 1920\nheight = 1080\n",
    )
    .unwrap();
    let run = |args: &[&str], env: &[(&str, &str)]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_dronedar-server"))
            .args(["--listen", "127.0.0.1:0", "--metrics-listen", ""])
            .args(args)
            .envs(env.iter().copied())
            .output()
            .unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let file_arg = file.to_str().unwrap();
    let err = run(&["--config", file_arg], &[]);
    assert!(
        err.contains("cameras.north-mast.hfov_deg: given together with fx"),
        "{err}"
    );
    // The same table from the environment only.
    let err = run(
        &[],
        &[
            ("DRONEDAR_CAMERAS__CAM7__HFOV_DEG", "0"),
            ("DRONEDAR_CAMERAS__CAM7__WIDTH", "1920"),
            ("DRONEDAR_CAMERAS__CAM7__HEIGHT", "1080"),
        ],
    );
    assert!(
        err.contains("cameras.cam7.hfov_deg: must be in (0, 180)"),
        "{err}"
    );
}

#[tokio::test]
async fn model_info_says_whether_the_model_needs_a_focal_length() {
    let server = TestServer::start(config_with_cameras()).await;
    let info = server
        .client()
        .await
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert!(info.needs_focal_length);
    assert_eq!(info.camera_ids, ["cam", "mast-2"]);
    server.stop().await.unwrap();

    let server = TestServer::start(config(common::write_model(false))).await;
    let info = server
        .client()
        .await
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert!(!info.needs_focal_length);
    assert!(info.camera_ids.is_empty());
    server.stop().await.unwrap();
}
