//! Test harness: a real server on 127.0.0.1:0 serving a small model written
//! by the project's own ONNX writer, and a real tonic client.

#![allow(dead_code)]

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use dronedar_core::contract::ModelContract;
use dronedar_core::features::BoxFeatureSet;
use dronedar_core::units::RangeUnit;
use dronedar_server::proto::ranging_client::RangingClient;
use dronedar_server::{Config, Listeners, ServerError};
use tokio::sync::oneshot;
use tonic::transport::Channel;

/// Crop side of the test model.
pub const SIZE: u32 = 32;
/// range_ft = BIAS + Σ WEIGHTS · [mean_r, mean_g, mean_b, f0, f1, f2, f3].
pub const WEIGHTS: [f32; 7] = [10.0, 20.0, 30.0, 1000.0, 500.0, 100.0, 1.0];
pub const BIAS: f32 = 300.0;
pub const LOG_VAR: f32 = 2.0;

pub fn contract() -> ModelContract {
    ModelContract {
        name: "test-linear".into(),
        version: "0.0.1".into(),
        architecture: "linear-probe".into(),
        input_size: SIZE,
        box_features: BoxFeatureSet::WhAreaAspect,
        output_unit: RangeUnit::Feet,
        training: Some(r#"{"dataset":"none","note":"test model"}"#.into()),
        span: None,
        class_ratios: Default::default(),
    }
}

/// A fresh directory under this test process's own scratch directory.
///
/// Every directory of one test binary lives under `dronedar-test-<pid>`; the
/// first call removes the scratch directories of test processes that are no
/// longer running, so staged root filesystems and models written by earlier
/// runs (hundreds of MB over a day of test runs) do not pile up in /tmp.
pub fn temp_dir(tag: &str) -> PathBuf {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    static SWEEP: std::sync::Once = std::sync::Once::new();
    SWEEP.call_once(sweep_dead_scratch);
    let d = std::env::temp_dir()
        .join(format!("dronedar-test-{}", std::process::id()))
        .join(format!("{tag}-{}", N.fetch_add(1, Ordering::Relaxed)));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Removes `dronedar-test-<pid>` directories whose process has exited.
fn sweep_dead_scratch() {
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix("dronedar-test-"))
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !std::path::Path::new(&format!("/proc/{pid}")).exists() {
            // Best effort: another sweeper may be removing it at the same time.
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// Writes the test model and returns its path.
pub fn write_model(with_log_var: bool) -> PathBuf {
    let bytes = dronedar_core::onnx::tiny_range_model(
        &contract(),
        &WEIGHTS,
        BIAS,
        with_log_var.then_some(LOG_VAR),
    )
    .unwrap();
    let p = temp_dir("model").join("model.onnx");
    std::fs::write(&p, bytes).unwrap();
    p
}

/// A test configuration: loopback, small limits.
pub fn config(model: PathBuf) -> Config {
    let mut c = Config::default();
    c.model.path = model;
    c.model.intra_threads = 1;
    c.server.listen = "127.0.0.1:0".into();
    c.server.metrics_listen = "127.0.0.1:0".into();
    c.server.drain_timeout_s = 10;
    c.batching.max_queue_delay_us = 1000;
    c.limits.max_detections = 16;
    c.batching.max_in_flight_crops = 64;
    c.limits.max_pixels = 1 << 20;
    c.limits.max_message_bytes = 4 << 20;
    c
}

pub struct TestServer {
    pub addr: SocketAddr,
    pub metrics_addr: SocketAddr,
    shutdown: Option<oneshot::Sender<()>>,
    pub handle: tokio::task::JoinHandle<Result<(), ServerError>>,
}

impl TestServer {
    /// Starts the server and waits until its health says SERVING.
    pub async fn start(config: Config) -> Self {
        let server = Self::spawn(config).await;
        server.wait_serving().await;
        server
    }

    /// Starts the server without waiting for the model.
    pub async fn spawn(config: Config) -> Self {
        let listeners = Listeners::bind(&config).await.unwrap();
        let addr = listeners.grpc.local_addr().unwrap();
        let metrics_addr = listeners.metrics.as_ref().unwrap().local_addr().unwrap();
        let (tx, rx) = oneshot::channel();
        let handle = tokio::spawn(dronedar_server::run(config, listeners, async {
            let _ = rx.await;
        }));
        Self {
            addr,
            metrics_addr,
            shutdown: Some(tx),
            handle,
        }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// A connected channel. Connecting is retried briefly, as gRPC clients
    /// do: on this shared 2-core machine a loopback connect to a listening
    /// test server was occasionally reset (cause not found; the server kept
    /// serving and the next connect succeeded).
    pub async fn channel(&self) -> Channel {
        let endpoint = Channel::from_shared(self.url()).unwrap();
        let mut last = None;
        for _ in 0..20 {
            match endpoint.connect().await {
                Ok(c) => return c,
                Err(e) => last = Some(e),
            }
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
        panic!("cannot connect to {}: {last:?}", self.url());
    }

    pub async fn client(&self) -> RangingClient<Channel> {
        RangingClient::new(self.channel().await).max_decoding_message_size(64 << 20)
    }

    /// Sends `reqs` on one EstimateStream and collects every answer.
    pub async fn stream(
        &self,
        reqs: Vec<dronedar_server::proto::EstimateRequest>,
    ) -> Vec<dronedar_server::proto::EstimateResponse> {
        let mut out = self
            .client()
            .await
            .estimate_stream(tokio_stream::iter(reqs))
            .await
            .unwrap()
            .into_inner();
        let mut got = Vec::new();
        while let Some(r) = out.message().await.unwrap() {
            got.push(r);
        }
        got
    }

    pub async fn health(&self, service: &str) -> i32 {
        use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
        HealthClient::new(self.channel().await)
            .check(HealthCheckRequest {
                service: service.into(),
            })
            .await
            .map(|r| r.into_inner().status)
            .unwrap_or(-1)
    }

    pub async fn wait_serving(&self) {
        for _ in 0..400 {
            if self.health("").await == 1 {
                return;
            }
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
        panic!("server never became SERVING");
    }

    /// Sends the shutdown signal.
    pub fn signal_shutdown(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
    }

    /// Signals shutdown and waits for `run` to return.
    pub async fn stop(mut self) -> Result<(), ServerError> {
        self.signal_shutdown();
        tokio::time::timeout(Duration::from_secs(20), self.handle)
            .await
            .expect("server stops within 20 s")
            .expect("server task did not panic")
    }

    /// The Prometheus text exposition.
    pub async fn metrics(&self) -> String {
        scrape(self.metrics_addr).await
    }
}

/// The Prometheus text (with the HTTP head) served at `addr`'s `/metrics`.
pub async fn scrape(addr: impl tokio::net::ToSocketAddrs) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(b"GET /metrics HTTP/1.0\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).await.unwrap();
    out
}

/// Sum of all samples of a metric whose line starts with `prefix`.
pub fn metric_sum(text: &str, prefix: &str) -> f64 {
    text.lines()
        .filter(|l| l.starts_with(prefix))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

/// A PNG frame whose pixel (x, y) is (x, y, 128) mod 256.
pub fn png_frame(w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, 128])
    });
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

/// The raw RGB bytes of `png_frame`.
pub fn raw_frame(w: u32, h: u32) -> Vec<u8> {
    image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, 128])
    })
    .into_raw()
}

pub fn detection(id: &str, x: f32, y: f32, w: f32, h: f32) -> dronedar_server::proto::Detection {
    dronedar_server::proto::Detection {
        detection_id: id.into(),
        track_id: format!("track-{id}"),
        x_min: x,
        y_min: y,
        width: w,
        height: h,
        class_id: None,
        confidence: 0.9,
        crop: None,
        span_m: None,
    }
}

pub fn encoded(bytes: Vec<u8>) -> dronedar_server::proto::EncodedImage {
    dronedar_server::proto::EncodedImage { data: bytes }
}

/// What the test model answers for `bx` on the test frame, computed with
/// the core's preprocessing and the model's linear formula.
pub fn expected_range(frame_rgb: &[u8], w: u32, h: u32, bx: dronedar_core::geometry::BoxPx) -> f32 {
    use dronedar_core::features::BoxContext;
    use dronedar_core::frame::FrameView;
    use dronedar_core::geometry::FrameSize;
    use dronedar_core::sample::{CropSource, InputSpec, Preprocessor};
    let spec = InputSpec {
        size: SIZE,
        box_features: BoxFeatureSet::WhAreaAspect,
    };
    let ctx = BoxContext {
        frame: FrameSize::new(w, h).unwrap(),
        intrinsics: None,
    };
    let mut crop = vec![0.0; spec.crop_len()];
    let mut feats = vec![0.0; 4];
    Preprocessor::new()
        .prepare(
            &spec,
            CropSource::Frame(FrameView::rgb8(frame_rgb, w, h).unwrap()),
            &bx,
            &ctx,
            &mut crop,
            &mut feats,
        )
        .unwrap();
    let plane = (SIZE * SIZE) as usize;
    let means: Vec<f32> = (0..3)
        .map(|c| crop[c * plane..(c + 1) * plane].iter().sum::<f32>() / plane as f32)
        .collect();
    let x: Vec<f32> = means.into_iter().chain(feats).collect();
    BIAS + x.iter().zip(WEIGHTS).map(|(a, b)| a * b).sum::<f32>()
}

/// A textured `w`×`h` frame as a JPEG written with a restart marker after
/// every `interval` MCUs (what cameras that allow region decoding send),
/// with its RGB source.
pub fn jpeg_with_restarts(w: u32, h: u32, interval: u16) -> Vec<u8> {
    let rgb: Vec<u8> = (0..w * h)
        .flat_map(|i| {
            let (x, y) = (i % w, i / w);
            [
                (x * 3 + y) as u8,
                (y * 5 + x / 7) as u8,
                ((x ^ y) * 3) as u8,
            ]
        })
        .collect();
    let mut out = Vec::new();
    let mut enc = jpeg_encoder::Encoder::new(&mut out, 80);
    enc.set_restart_interval(interval);
    enc.encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
        .unwrap();
    out
}

/// The server binary in a child process, for what an in-process server
/// cannot show: its exit on a signal, and its own CPU time (the test
/// binary's other tests run in the same process).
pub struct ChildServer {
    pub child: tokio::process::Child,
    pub url: String,
}

impl ChildServer {
    /// Starts `dronedar-server --config` with `toml` (which must not set
    /// `[server] listen`: a free loopback port is chosen here) and waits
    /// until it answers a connection.
    pub async fn start(toml: &str) -> Self {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let config = temp_dir("child").join("server.toml");
        std::fs::write(
            &config,
            toml.replacen(
                "[server]\n",
                &format!("[server]\nlisten = \"127.0.0.1:{port}\"\n"),
                1,
            ),
        )
        .unwrap();
        let mut command = tokio::process::Command::new(env!("CARGO_BIN_EXE_dronedar-server"));
        // The machine's OpenTelemetry settings are not the test's.
        for (k, _) in std::env::vars_os() {
            if k.to_string_lossy().starts_with("OTEL_") {
                command.env_remove(k);
            }
        }
        let child = command
            .arg("--config")
            .arg(&config)
            .stderr(std::process::Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .unwrap();
        let url = format!("http://127.0.0.1:{port}");
        for _ in 0..400 {
            if RangingClient::connect(url.clone()).await.is_ok() {
                return Self { child, url };
            }
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
        panic!("the server binary did not come up at {url}");
    }

    /// A client once the model is loaded (the first answer that is not
    /// UNAVAILABLE to `probe`).
    pub async fn client(
        &self,
        probe: dronedar_server::proto::EstimateRequest,
    ) -> RangingClient<Channel> {
        let mut client = RangingClient::connect(self.url.clone()).await.unwrap();
        for _ in 0..400 {
            match client.estimate(probe.clone()).await {
                Ok(_) => return client,
                Err(s) if s.code() == tonic::Code::Unavailable => {
                    tokio::time::sleep(Duration::from_millis(25)).await
                }
                Err(s) => panic!("{s:?}"),
            }
        }
        panic!("the model did not load");
    }

    pub fn pid(&self) -> String {
        self.child.id().expect("still running").to_string()
    }

    /// User + system CPU time the server process has used, from
    /// /proc/PID/stat (fields 14 and 15, in clock ticks of 1/100 s).
    pub fn cpu_time(&self) -> Duration {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.pid())).unwrap();
        // The command name (field 2) may hold spaces; fields after it are plain.
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        let f: Vec<u64> = rest
            .split_whitespace()
            .skip(11)
            .take(2)
            .map(|v| v.parse().unwrap())
            .collect();
        Duration::from_millis((f[0] + f[1]) * 10)
    }

    /// Everything the server wrote to stderr (after it exited).
    pub async fn log(&mut self) -> String {
        let mut log = String::new();
        if let Some(mut e) = self.child.stderr.take() {
            use tokio::io::AsyncReadExt;
            let _ = e.read_to_string(&mut log).await;
        }
        log
    }
}

/// A bare HTTP/2 connection to `addr`, for tests that must see what the
/// server itself sends (a tonic client retries, reconnects and answers some
/// errors on its own). Returns the ready sender and the connection's task,
/// which ends when the connection does.
pub async fn h2_connect(
    addr: SocketAddr,
) -> (
    h2::client::SendRequest<prost::bytes::Bytes>,
    tokio::task::JoinHandle<Result<(), h2::Error>>,
) {
    let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    let (client, conn) = h2::client::handshake(tcp).await.unwrap();
    let conn = tokio::spawn(conn);
    (client.ready().await.unwrap(), conn)
}

/// Opens a call of `dronedar.v1.Ranging/<method>` on `client` with the
/// gRPC headers and `extra` ones; the request body stays open.
pub fn h2_call(
    client: &mut h2::client::SendRequest<prost::bytes::Bytes>,
    addr: SocketAddr,
    method: &str,
    extra: &[(&str, &str)],
) -> (
    h2::client::ResponseFuture,
    h2::SendStream<prost::bytes::Bytes>,
) {
    let mut req =
        tonic::codegen::http::Request::post(format!("http://{addr}/dronedar.v1.Ranging/{method}"))
            .header("content-type", "application/grpc")
            .header("te", "trailers");
    for (k, v) in extra {
        req = req.header(*k, *v);
    }
    client.send_request(req.body(()).unwrap(), false).unwrap()
}

/// `msg` as one gRPC length-prefixed message.
pub fn grpc_frame(msg: &impl prost::Message) -> prost::bytes::Bytes {
    let msg = msg.encode_to_vec();
    let mut frame = vec![0u8];
    frame.extend((msg.len() as u32).to_be_bytes());
    frame.extend(msg);
    frame.into()
}

/// The grpc-status and grpc-message a bare HTTP/2 call ended with, from
/// its headers (a trailers-only answer) or its trailers; "no status" when
/// it has neither.
pub async fn h2_status(resp: h2::client::ResponseFuture) -> (String, String) {
    let resp = resp.await.expect("a response");
    let get = |m: &tonic::codegen::http::HeaderMap| {
        m.get("grpc-status").map(|s| {
            let msg = m
                .get("grpc-message")
                .map(|v| v.to_str().unwrap_or_default().to_owned())
                .unwrap_or_default();
            (s.to_str().unwrap_or_default().to_owned(), msg)
        })
    };
    if let Some(s) = get(resp.headers()) {
        return s;
    }
    let mut body = resp.into_body();
    while let Some(d) = body.data().await {
        if d.is_err() {
            break;
        }
    }
    body.trailers()
        .await
        .ok()
        .flatten()
        .and_then(|t| get(&t))
        .unwrap_or_else(|| ("no status".into(), String::new()))
}
