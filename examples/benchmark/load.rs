//! The clients that load the server: closed-loop clients (each sends its
//! next request when the last is answered, backing off after a shed) and
//! what they saw, and one client's sequential calls with the server's
//! `timings` summed by stage.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use dronedar_server::proto::{self, EstimateRequest};

use crate::inproc::{BoxError, connect};
use crate::stats::ms;

/// What a closed-loop run saw.
#[derive(Default)]
pub(crate) struct Load {
    pub(crate) ok: Vec<Duration>,
    pub(crate) shed: usize,
    pub(crate) other_errors: usize,
    pub(crate) wall: Duration,
}

impl Load {
    /// Answered requests per second.
    pub(crate) fn rate(&self) -> f64 {
        self.ok.len() as f64 / self.wall.as_secs_f64()
    }
}

/// `clients` closed-loop clients send `req` for `seconds`. After a shed
/// (RESOURCE_EXHAUSTED) a client backs off exponentially from `backoff`
/// (doubling to at most 64×, reset by a success), as gRPC clients do.
pub(crate) async fn closed_loop(
    addr: SocketAddr,
    clients: usize,
    req: &EstimateRequest,
    seconds: f64,
    backoff: Duration,
) -> Result<Load, BoxError> {
    // A handful of connections, as a real fleet of callers would open;
    // every client on one HTTP/2 connection would measure h2 flow control.
    let mut channels = Vec::new();
    for _ in 0..clients.clamp(1, 8) {
        channels.push(connect(addr).await?);
    }
    let until = Instant::now() + Duration::from_secs_f64(seconds);
    let started = Instant::now();
    let mut tasks = Vec::new();
    for i in 0..clients {
        let mut client = channels[i % channels.len()].clone();
        let req = req.clone();
        tasks.push(tokio::spawn(async move {
            let mut l = Load::default();
            let mut wait = backoff;
            while Instant::now() < until {
                let t = Instant::now();
                match client.estimate(req.clone()).await {
                    Ok(_) => {
                        l.ok.push(t.elapsed());
                        wait = backoff;
                    }
                    Err(s) if s.code() == tonic::Code::ResourceExhausted => {
                        l.shed += 1;
                        tokio::time::sleep(wait).await;
                        wait = (wait * 2).min(backoff * 64);
                    }
                    Err(_) => l.other_errors += 1,
                }
            }
            l
        }));
    }
    let mut all = Load::default();
    for t in tasks {
        let l = t.await?;
        all.ok.extend(l.ok);
        all.shed += l.shed;
        all.other_errors += l.other_errors;
    }
    all.wall = started.elapsed();
    all.ok.sort();
    Ok(all)
}

/// One client's sequential calls for `seconds`: per-call round trips and
/// the server's `timings`, summed by stage.
#[derive(Default)]
pub(crate) struct Stages {
    pub(crate) calls: usize,
    pub(crate) wall_s: f64,
    pub(crate) rtts: Vec<Duration>,
    pub(crate) rtt_ms: f64,
    pub(crate) decode_ms: f64,
    pub(crate) preprocess_ms: f64,
    pub(crate) queue_ms: f64,
    pub(crate) inference_ms: f64,
    pub(crate) total_ms: f64,
}

impl Stages {
    /// Calls for `seconds` and at least `min_calls` times, after one
    /// warm-up; every detection must be ranged.
    pub(crate) async fn measure(
        addr: SocketAddr,
        req: &EstimateRequest,
        seconds: f64,
        min_calls: usize,
    ) -> Result<Self, BoxError> {
        let mut client = connect(addr).await?;
        client.estimate(req.clone()).await?; // warm-up
        let mut s = Self::default();
        let started = Instant::now();
        let until = started + Duration::from_secs_f64(seconds);
        while s.calls < min_calls || Instant::now() < until {
            let t = Instant::now();
            let r = client.estimate(req.clone()).await?.into_inner();
            if r.estimates
                .iter()
                .any(|e| e.status != proto::DetectionStatus::Ok as i32)
            {
                return Err("a detection was not ranged".into());
            }
            s.rtts.push(t.elapsed());
            s.rtt_ms += ms(t.elapsed());
            let t = r.timings.unwrap_or_default();
            s.decode_ms += t.decode_us as f64 / 1e3;
            s.preprocess_ms += t.preprocess_us as f64 / 1e3;
            s.queue_ms += t.queue_us as f64 / 1e3;
            s.inference_ms += t.inference_us as f64 / 1e3;
            s.total_ms += t.total_us as f64 / 1e3;
            s.calls += 1;
        }
        s.wall_s = started.elapsed().as_secs_f64();
        Ok(s)
    }

    pub(crate) fn add(&mut self, o: &Self) {
        self.calls += o.calls;
        self.wall_s += o.wall_s;
        self.rtts.extend_from_slice(&o.rtts);
        self.rtt_ms += o.rtt_ms;
        self.decode_ms += o.decode_ms;
        self.preprocess_ms += o.preprocess_ms;
        self.queue_ms += o.queue_ms;
        self.inference_ms += o.inference_ms;
        self.total_ms += o.total_ms;
    }
}
