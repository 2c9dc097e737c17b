//! The server under soak: the release binary as a child process (so that
//! its RSS, descriptors and threads are its own, not the load generator's),
//! on free loopback ports, and what it looks like from /proc and /metrics.

use std::net::SocketAddr;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use dronedar_server::proto::{self, ranging_client::RangingClient};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tonic::transport::Channel;

use crate::BoxError;

/// One look at the server process.
#[derive(Clone, Debug, Default)]
pub struct Sample {
    /// Seconds since the soak's start.
    pub t_s: f64,
    pub rss_kib: u64,
    pub threads: u64,
    pub fds: u64,
    /// Series in /metrics: lines that are not comments.
    pub series: u64,
    /// CPU seconds the process has used (user + system).
    pub cpu_s: f64,
    /// The server's own count of open connections (`dronedar_connections_open`).
    pub connections: u64,
    /// Bytes of kept answers awaiting truth (`dronedar_calibration_window_bytes`).
    pub window_bytes: u64,
}

/// `calibration.window_s` of the server under soak (default 600). The
/// window of answers kept for truth reports fills for `window_s` before
/// old answers leave it, so at the default a 600 s soak measures it
/// filling (RSS +17.7 %, the window gauge at 19.1 MiB and rising:
/// docs/soak/soak-600s-window-600s.md). At 60 s it turns over inside the
/// warm-up and every later minute exercises its expiry and byte bounds.
pub const WINDOW_S: u32 = 60;

pub struct Server {
    proc: tokio::process::Child,
    pub pid: u32,
    pub addr: SocketAddr,
    pub metrics: SocketAddr,
}

fn free_port() -> Result<u16, BoxError> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

pub async fn connect(addr: SocketAddr) -> Result<RangingClient<Channel>, BoxError> {
    let ch = Channel::from_shared(format!("http://{addr}"))?
        .connect()
        .await?;
    Ok(RangingClient::new(ch)
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20))
}

impl Server {
    /// Starts `binary` on `model` and waits until it answers. The child
    /// gets no `DRONEDAR_*` variable from this environment (each is config),
    /// only `log.filter = warn` and [`WINDOW_S`]; its output goes to `log`.
    pub async fn start(binary: &Path, model: &Path, log: &Path) -> Result<Self, BoxError> {
        let (grpc, metrics) = (free_port()?, free_port()?);
        let addr: SocketAddr = ([127, 0, 0, 1], grpc).into();
        let metrics: SocketAddr = ([127, 0, 0, 1], metrics).into();
        let out = std::fs::File::create(log)?;
        let mut cmd = tokio::process::Command::new(binary);
        for (k, _) in std::env::vars_os() {
            if k.to_string_lossy().starts_with("DRONEDAR_") {
                cmd.env_remove(k);
            }
        }
        let proc = cmd
            .args(["--model".as_ref(), model.as_os_str()])
            .args(["--listen", &addr.to_string()])
            .args(["--metrics-listen", &metrics.to_string()])
            .env("DRONEDAR_LOG__FILTER", "warn")
            .env("DRONEDAR_CALIBRATION__WINDOW_S", WINDOW_S.to_string())
            .stdin(Stdio::null())
            .stdout(out.try_clone()?)
            .stderr(out)
            .kill_on_drop(true)
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", binary.display()))?;
        let pid = proc.id().ok_or("the server exited at once")?;
        let mut s = Self {
            proc,
            pid,
            addr,
            metrics,
        };
        let t = Instant::now();
        loop {
            if let Some(status) = s.proc.try_wait()? {
                return Err(format!("the server exited ({status}); see {}", log.display()).into());
            }
            if let Ok(mut c) = connect(addr).await
                && c.get_model_info(proto::GetModelInfoRequest {})
                    .await
                    .is_ok()
            {
                return Ok(s);
            }
            if t.elapsed() > Duration::from_secs(120) {
                return Err(
                    format!("the server did not answer in 120 s; see {}", log.display()).into(),
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// `Some(status)` once the process has exited.
    pub fn exited(&mut self) -> Option<String> {
        match self.proc.try_wait() {
            Ok(Some(status)) => Some(status.to_string()),
            Ok(None) => None,
            Err(e) => Some(e.to_string()),
        }
    }

    /// The Prometheus text of /metrics.
    pub async fn metrics_text(&self) -> Result<String, BoxError> {
        tokio::time::timeout(Duration::from_secs(5), self.scrape()).await?
    }

    async fn scrape(&self) -> Result<String, BoxError> {
        let mut s = tokio::net::TcpStream::connect(self.metrics).await?;
        s.write_all(b"GET /metrics HTTP/1.0\r\nHost: soak\r\n\r\n")
            .await?;
        let mut text = String::new();
        s.read_to_string(&mut text).await?;
        Ok(text
            .split_once("\r\n\r\n")
            .map_or(text.clone(), |(_, b)| b.to_owned()))
    }

    pub async fn sample(&self, t_s: f64) -> Result<Sample, BoxError> {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.pid))?;
        let field = |name: &str| {
            status
                .lines()
                .find_map(|l| l.strip_prefix(name))
                .and_then(|v| v.split_whitespace().next()?.parse::<u64>().ok())
                .unwrap_or(0)
        };
        let fds = std::fs::read_dir(format!("/proc/{}/fd", self.pid))?.count() as u64;
        let text = self.metrics_text().await?;
        let series = text
            .lines()
            .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
            .count() as u64;
        let gauge = |name: &str| {
            text.lines()
                .filter(|l| l.split([' ', '{']).next() == Some(name))
                .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
                .sum::<f64>() as u64
        };
        Ok(Sample {
            t_s,
            rss_kib: field("VmRSS:"),
            threads: field("Threads:"),
            fds,
            series,
            cpu_s: cpu_seconds(self.pid),
            connections: gauge("dronedar_connections_open"),
            window_bytes: gauge("dronedar_calibration_window_bytes"),
        })
    }

    /// SIGTERM (what Kubernetes sends), then the exit status within
    /// `grace`; SIGKILL after it.
    pub async fn stop(mut self, grace: Duration) -> Result<String, BoxError> {
        // tokio's Child only sends SIGKILL; `kill` is in every base image.
        std::process::Command::new("kill")
            .args(["-TERM", &self.pid.to_string()])
            .status()?;
        match tokio::time::timeout(grace, self.proc.wait()).await {
            Ok(status) => Ok(status?.to_string()),
            Err(_) => {
                self.proc.kill().await?;
                Err(format!("the server did not exit within {grace:?} of SIGTERM").into())
            }
        }
    }
}

/// utime + stime from /proc/PID/stat, in seconds. The fields count clock
/// ticks of USER_HZ, which Linux fixes at 100 for user space.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // The command name (field 2) may hold spaces; fields after its ')' are plain.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // After ')' the state is index 0, so utime (field 14) is 11, stime 12.
    (ticks(11) + ticks(12)) / 100.0
}
