//! A DroneDAR server inside the example's process, on loopback ports, for
//! the examples that measure it (benchmark, tracking evaluation): one copy of
//! start-up, readiness and shutdown.

// Each example that includes this uses a different part of it.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use dronedar_server::proto::{self, ranging_client::RangingClient};
use dronedar_server::{Config, Listeners};
use tonic::transport::Channel;

pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// A server in this process on loopback ports.
pub struct Running {
    pub addr: SocketAddr,
    pub metrics: SocketAddr,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<(), dronedar_server::ServerError>>,
}

impl Running {
    pub async fn start(
        model: &std::path::Path,
        edit: impl FnOnce(&mut Config),
    ) -> Result<Self, BoxError> {
        let mut cfg = Config::default();
        cfg.model.path = model.to_owned();
        cfg.server.listen = "127.0.0.1:0".into();
        cfg.server.metrics_listen = "127.0.0.1:0".into();
        cfg.log.filter = "warn".into();
        edit(&mut cfg);
        let listeners = Listeners::bind(&cfg).await?;
        let addr = listeners.grpc.local_addr()?;
        let metrics = listeners
            .metrics
            .as_ref()
            .ok_or("metrics listener missing")?
            .local_addr()?;
        let (stop, rx) = tokio::sync::oneshot::channel();
        let task = tokio::spawn(dronedar_server::run(cfg, listeners, async {
            let _ = rx.await;
        }));
        let r = Self {
            addr,
            metrics,
            stop,
            task,
        };
        // Ready when the model answers (health flips after warm-up); a
        // server that failed to start says why.
        let t = Instant::now();
        loop {
            if r.task.is_finished() {
                let why = match r.task.await {
                    Ok(Ok(())) => "it exited".to_owned(),
                    Ok(Err(e)) => e.to_string(),
                    Err(e) => e.to_string(),
                };
                return Err(format!("server did not start: {why}").into());
            }
            if let Ok(mut c) = r.client().await
                && c.get_model_info(proto::GetModelInfoRequest {})
                    .await
                    .is_ok()
            {
                break;
            }
            if t.elapsed() > Duration::from_secs(60) {
                return Err("server not ready after 60 s".into());
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        Ok(r)
    }

    pub async fn client(&self) -> Result<RangingClient<Channel>, BoxError> {
        connect(self.addr).await
    }

    /// Sum of the samples of `name` in the Prometheus text.
    pub async fn metric(&self, name: &str) -> Result<f64, BoxError> {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut s = tokio::net::TcpStream::connect(self.metrics).await?;
        s.write_all(b"GET /metrics HTTP/1.0\r\nHost: x\r\n\r\n")
            .await?;
        let mut text = String::new();
        s.read_to_string(&mut text).await?;
        Ok(text
            .lines()
            .filter(|l| l.starts_with(name))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .sum())
    }

    pub async fn stop(self) -> Result<(), BoxError> {
        let _ = self.stop.send(());
        self.task.await??;
        Ok(())
    }
}

pub async fn connect(addr: SocketAddr) -> Result<RangingClient<Channel>, BoxError> {
    let ch = Channel::from_shared(format!("http://{addr}"))?
        .connect()
        .await?;
    Ok(RangingClient::new(ch)
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20))
}
