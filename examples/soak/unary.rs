//! Unary callers: the closed loop that measures the mix's capacity, and the
//! open loop that then sends it at a fixed rate for the whole soak.

use std::sync::Arc;
use std::time::{Duration, Instant};

use dronedar_server::proto::{DetectionStatus, EstimateResponse, ranging_client::RangingClient};
use rand::SeedableRng;
use tokio::sync::Semaphore;
use tonic::transport::Channel;

use crate::mix::Mix;
use crate::record::Recorder;

/// A well-behaved answer: every detection OK. `None` when it is, else why not.
pub fn wrong_answer(r: &EstimateResponse, asked: usize) -> Option<String> {
    if let Some(e) = &r.error {
        return Some(format!("error {}: {}", e.code, e.message));
    }
    if r.estimates.len() != asked {
        return Some(format!(
            "{} estimates for {asked} detections",
            r.estimates.len()
        ));
    }
    r.estimates
        .iter()
        .find(|e| e.status != DetectionStatus::Ok as i32 || !e.range_m.is_finite())
        .map(|e| {
            format!(
                "detection {}: status {} {}",
                e.detection_id, e.status, e.status_message
            )
        })
}

/// Requests per second the server answers with `clients` closed-loop
/// callers on `channels` sending the mix, over `seconds`.
pub async fn capacity(
    channels: &[RangingClient<Channel>],
    mix: &Arc<Mix>,
    clients: usize,
    seconds: f64,
) -> Result<f64, crate::BoxError> {
    let until = Instant::now() + Duration::from_secs_f64(seconds);
    let mut tasks = Vec::new();
    for i in 0..clients {
        let mut c = channels[i % channels.len()].clone();
        let mix = mix.clone();
        tasks.push(tokio::spawn(async move {
            let mut rng = rand::rngs::StdRng::seed_from_u64(i as u64);
            let mut done = 0u64;
            while Instant::now() < until {
                let kind = Mix::draw(&mut rng);
                let req = mix.request(kind, "soak-capacity", done, &Mix::targets(kind, &mut rng));
                c.estimate(req).await?;
                done += 1;
            }
            Ok::<_, tonic::Status>(done)
        }));
    }
    let mut done = 0;
    for t in tasks {
        done += t.await??;
    }
    Ok(done as f64 / seconds)
}

/// Calls one of the mix every 1/`rate` s until `until`, at most `in_flight`
/// outstanding: a call that finds none free is a failure (the server has
/// fallen behind its load), not a call quietly skipped.
pub async fn open_loop(
    channels: Vec<RangingClient<Channel>>,
    mix: Arc<Mix>,
    rec: Arc<Recorder>,
    rate: f64,
    until: Instant,
    in_flight: usize,
) {
    let gate = Arc::new(Semaphore::new(in_flight));
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / rate));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let mut rng = rand::rngs::StdRng::seed_from_u64(0x50a4);
    let mut frame_id = 0u64;
    loop {
        let due = tick.tick().await.into_std();
        if due >= until {
            break;
        }
        frame_id += 1;
        let kind = Mix::draw(&mut rng);
        let targets = Mix::targets(kind, &mut rng);
        let req = mix.request(kind, "soak-unary", frame_id, &targets);
        let Ok(permit) = gate.clone().try_acquire_owned() else {
            rec.failed(due, format!("{in_flight} unary calls still outstanding"));
            continue;
        };
        let mut c = channels[frame_id as usize % channels.len()].clone();
        let rec = rec.clone();
        tokio::spawn(async move {
            let mut r = tonic::Request::new(req);
            r.set_timeout(Duration::from_secs(10));
            match c.estimate(r).await {
                Ok(resp) => match wrong_answer(resp.get_ref(), targets.len()) {
                    None => rec.ok(due),
                    Some(why) => rec.failed(due, format!("unary {kind:?}: {why}")),
                },
                Err(s) => rec.failed(
                    due,
                    format!("unary {kind:?}: {:?} {}", s.code(), s.message()),
                ),
            }
            drop(permit);
        });
    }
    // The last calls finish (or time out) before the soak counts them.
    let _ = gate.acquire_many(in_flight as u32).await;
}
