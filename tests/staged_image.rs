//! The container image's runtime filesystem, assembled by
//! `deploy/stage-rootfs.sh` exactly as the Dockerfile's final stage copies
//! it, serves a request when run under `chroot` as the image's non-root user
//! with nothing but the Dockerfile's `ENV` lines in its environment. This
//! tests the image's contents on machines without a Docker engine.

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;
use dronedar_server::proto::{DetectionStatus, EstimateRequest, estimate_request::Image};

fn dockerfile_env() -> Vec<(String, String)> {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/docker/Dockerfile"
    ))
    .unwrap();
    text.lines()
        .filter_map(|l| l.strip_prefix("ENV "))
        .filter_map(|kv| kv.split_once('='))
        .map(|(k, v)| (k.trim().to_owned(), v.trim().to_owned()))
        .collect()
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false)
}

#[tokio::test]
async fn staged_image_serves_with_only_the_image_environment() {
    assert!(
        is_root(),
        "this test needs root (chroot); CI and the dev machines run as root"
    );
    let env = dockerfile_env();
    assert!(env.iter().any(|(k, _)| k == "ORT_DYLIB_PATH"), "{env:?}");
    let rootfs = temp_dir("rootfs");
    let staged = Command::new("bash")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/deploy/stage-rootfs.sh"
        ))
        .arg(&rootfs)
        .args([
            "--binary",
            env!("CARGO_BIN_EXE_dronedar-server"),
            "--system-libs",
        ])
        .status()
        .unwrap();
    assert!(staged.success());

    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut child = tokio::process::Command::new(chroot())
        .args(["--userspec=10001:10001"])
        .arg(&rootfs)
        .arg("/usr/local/bin/dronedar-server")
        .args([
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--metrics-listen",
            "",
        ])
        .env_clear()
        .envs(env)
        .stderr(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();

    let url = format!("http://127.0.0.1:{port}");
    let req = || EstimateRequest {
        camera_id: "staged".into(),
        image: Some(Image::Encoded(encoded(png_frame(64, 48)))),
        detections: vec![detection("d", 10.0, 10.0, 16.0, 8.0)],
        // The shipped model's box features are angular: it needs a focal
        // length, which a request without a camera table entry must carry.
        intrinsics: Some(dronedar_server::proto::CameraIntrinsics {
            fx: 1000.0,
            fy: 1000.0,
            cx: 32.0,
            cy: 24.0,
        }),
        ..Default::default()
    };
    let mut answer = None;
    for _ in 0..400 {
        if let Ok(mut c) =
            dronedar_server::proto::ranging_client::RangingClient::connect(url.clone()).await
            && let Ok(r) = c.estimate(req()).await
        {
            answer = Some(r.into_inner());
            break;
        }
        if let Ok(Some(status)) = child.try_wait() {
            let mut err = String::new();
            if let Some(mut e) = child.stderr.take() {
                use tokio::io::AsyncReadExt;
                let _ = e.read_to_string(&mut err).await;
            }
            panic!("staged server exited with {status}: {err}");
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    let r = answer.expect("the staged server answered");
    assert_eq!(r.estimates[0].status, DetectionStatus::Ok as i32);
    assert!(r.estimates[0].range_ft > 0.0);
    assert!(!r.model_name.is_empty());

    let pid = child.id().unwrap().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success()
    );
    let status = tokio::time::timeout(Duration::from_secs(20), child.wait())
        .await
        .unwrap()
        .unwrap();
    assert!(status.success(), "{status:?}");
    // The staged tree is ~300 MB (onnxruntime, the model, system libraries).
    std::fs::remove_dir_all(&rootfs).unwrap();
}

/// chroot's absolute path: the child's environment is cleared, PATH included.
fn chroot() -> &'static str {
    ["/usr/sbin/chroot", "/usr/bin/chroot", "/sbin/chroot"]
        .into_iter()
        .find(|p| std::path::Path::new(p).exists())
        .expect("chroot (coreutils) is installed")
}
