//! Start-up refuses bad models and configs with a message naming the file
//! or key, and reports NOT_SERVING / UNAVAILABLE until the model is ready.

mod common;

use common::*;
use dronedar_core::contract::keys;
use dronedar_server::{Listeners, ServerError};

async fn start_err(cfg: dronedar_server::Config) -> ServerError {
    let listeners = Listeners::bind(&cfg).await.unwrap();
    dronedar_server::run(cfg, listeners, std::future::pending())
        .await
        .expect_err("start-up must fail")
}

#[tokio::test]
async fn missing_corrupt_and_contract_violating_models_are_refused() {
    let dir = temp_dir("bad-models");
    let missing = dir.join("nope.onnx");
    let e = start_err(config(missing.clone())).await.to_string();
    assert!(e.contains("nope.onnx") && e.contains("cannot read"), "{e}");

    let corrupt = dir.join("corrupt.onnx");
    std::fs::write(&corrupt, b"\x08\x07garbage that is not protobuf \xff\xff").unwrap();
    let e = start_err(config(corrupt)).await.to_string();
    assert!(e.contains("corrupt.onnx") && e.contains("ONNX"), "{e}");

    // A valid ONNX file without the dronedar.input_size key.
    let mut meta = contract().to_metadata();
    meta.remove(keys::INPUT_SIZE);
    let mut b = dronedar_core::onnx::GraphBuilder::new("g");
    b.input("crop", &[]);
    b.output("range_ft", &[]);
    b.node("Identity", &["crop"], &["range_ft"], vec![]);
    let no_key = dir.join("no-key.onnx");
    std::fs::write(
        &no_key,
        dronedar_core::onnx::to_bytes(&b.finish("t", &meta)),
    )
    .unwrap();
    let e = start_err(config(no_key)).await.to_string();
    assert!(
        e.contains("no-key.onnx") && e.contains(keys::INPUT_SIZE),
        "{e}"
    );
}

#[tokio::test]
async fn strict_cuda_without_a_cuda_build_refuses_to_start() {
    // The CPU onnxruntime wheel has no CUDA provider: `cuda` (strict) must
    // fail start-up saying so, where `auto` (every other test) serves on CPU.
    let mut cfg = config(write_model(false));
    cfg.model.execution_provider = dronedar_server::ExecutionProvider::Cuda;
    let e = start_err(cfg).await;
    let msg = e.to_string();
    assert!(
        msg.contains("cuda") && msg.contains("CUDA provider"),
        "{msg}"
    );
}

#[tokio::test]
async fn invalid_config_names_the_key() {
    let mut cfg = config(write_model(false));
    cfg.batching.max_batch_size = 0;
    let e = start_err(cfg).await.to_string();
    assert!(e.contains("batching.max_batch_size"), "{e}");
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn binary_exits_non_zero_naming_a_bad_model() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dronedar-server"))
        .args([
            "--model",
            "/nonexistent/model.onnx",
            "--listen",
            "127.0.0.1:0",
            "--metrics-listen",
            "",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/model.onnx"), "{err}");
}

#[tokio::test]
async fn binary_drains_on_sigterm_and_exits_zero() {
    let model = write_model(false);
    let port = free_port();
    let mut child = tokio::process::Command::new(env!("CARGO_BIN_EXE_dronedar-server"))
        .arg("--model")
        .arg(&model)
        .args([
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--metrics-listen",
            "",
        ])
        .env("DRONEDAR_BATCHING__MAX_QUEUE_DELAY_US", "300000")
        .env("DRONEDAR_MODEL__INTRA_THREADS", "1")
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let url = format!("http://127.0.0.1:{port}");
    let mut client = None;
    for _ in 0..200 {
        if let Ok(c) =
            dronedar_server::proto::ranging_client::RangingClient::connect(url.clone()).await
        {
            client = Some(c);
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(25)).await;
    }
    let mut client = client.expect("server came up");
    // Wait for the model (UNAVAILABLE until ready).
    let req = || dronedar_server::proto::EstimateRequest {
        image: Some(dronedar_server::proto::estimate_request::Image::Encoded(
            encoded(png_frame(16, 16)),
        )),
        detections: vec![detection("d", 1.0, 1.0, 8.0, 8.0)],
        ..Default::default()
    };
    for _ in 0..200 {
        match client.estimate(req()).await {
            Ok(_) => break,
            Err(s) if s.code() == tonic::Code::Unavailable => {
                tokio::time::sleep(std::time::Duration::from_millis(25)).await
            }
            Err(s) => panic!("{s:?}"),
        }
    }
    // Requests held in the 300 ms batch window when SIGTERM arrives.
    let calls: Vec<_> = (0..4)
        .map(|_| {
            let mut c = client.clone();
            let r = req();
            tokio::spawn(async move { c.estimate(r).await })
        })
        .collect();
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    let pid = child.id().unwrap().to_string();
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap();
    assert!(killed.success());
    for c in calls {
        let r = c
            .await
            .unwrap()
            .expect("admitted request answered after SIGTERM");
        assert_eq!(r.get_ref().estimates.len(), 1);
    }
    let status = tokio::time::timeout(std::time::Duration::from_secs(20), child.wait())
        .await
        .unwrap()
        .unwrap();
    assert!(status.success(), "exit status {status:?}");
}
