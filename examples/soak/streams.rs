//! Trackers: one stream per camera at a steady frame rate, with tracks
//! that come and go (each lives 5–30 s, so the server's track table must
//! let go of the dead ones), reopened every minute as a tracker reconnects,
//! and a truth report now and then for an answer just received (as a
//! radar would), over the same channel.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dronedar_server::proto::{
    DetectionStatus, EstimateRequest, TruthReport, TruthStatus, ranging_client::RangingClient,
};
use rand::{Rng, SeedableRng};
use tokio_stream::StreamExt;
use tonic::transport::Channel;

use crate::mix::{Kind, Mix, Target, frame_size};
use crate::record::Recorder;
use crate::unary::wrong_answer;

/// How long one stream stays open before the tracker reopens it.
const STREAM_S: u64 = 60;
/// One answer in this many gets a truth report.
const REPORT_EVERY: u64 = 25;

struct Track {
    target: Target,
    dx: f32,
    dies: Instant,
}

/// The tracks of one camera: 1–3 alive, each moving a little per frame.
struct Tracks {
    camera: String,
    kind: Kind,
    alive: Vec<Track>,
    next_id: u64,
}

impl Tracks {
    fn step(&mut self, rng: &mut impl Rng) -> Vec<Target> {
        let now = Instant::now();
        let (w, _) = frame_size(self.kind);
        self.alive.retain(|t| t.dies > now);
        while self.alive.len() < rng.random_range(1..=3) {
            let mut target = Mix::targets(self.kind, rng).swap_remove(0);
            self.next_id += 1;
            target.track = Some(format!("{}-t{}", self.camera, self.next_id));
            self.alive.push(Track {
                target,
                dx: rng.random_range(-2.0..2.0),
                dies: now + Duration::from_secs(rng.random_range(5..=30)),
            });
        }
        for t in &mut self.alive {
            t.target.x = (t.target.x + t.dx).clamp(0.0, w as f32 - t.target.w);
        }
        self.alive.iter().map(|t| t.target.clone()).collect()
    }
}

/// One camera's tracker until `until`.
pub async fn camera(
    channel: RangingClient<Channel>,
    mix: Arc<Mix>,
    rec: Arc<Recorder>,
    index: usize,
    fps: f64,
    until: Instant,
) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(0x7ac0 + index as u64);
    // Half the cameras send JPEG frames, half pre-cut crops.
    let kind = if index.is_multiple_of(2) {
        Kind::Jpeg
    } else {
        Kind::Crops
    };
    let mut tracks = Tracks {
        camera: format!("soak-cam-{index}"),
        kind,
        alive: Vec::new(),
        next_id: 0,
    };
    let mut frame_id = 0u64;
    while Instant::now() < until {
        let closes = (Instant::now() + Duration::from_secs(STREAM_S)).min(until);
        let sent: Arc<Mutex<HashMap<u64, (Instant, usize)>>> = Arc::default();
        let (tx, rx) = tokio::sync::mpsc::channel::<EstimateRequest>(8);
        let mut c = channel.clone();
        let opened = Instant::now();
        let mut answers = match c
            .estimate_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
        {
            Ok(r) => r.into_inner(),
            Err(s) => {
                rec.failed(opened, format!("{}: stream not opened: {s}", tracks.camera));
                tokio::time::sleep(Duration::from_secs(1)).await;
                continue;
            }
        };
        // The sender paces frames; this task reads answers as they come.
        let frames: Vec<_> = (0..((closes - opened).as_secs_f64() * fps) as u64)
            .map(|i| opened + Duration::from_secs_f64(i as f64 / fps))
            .collect();
        let sender = {
            let (sent, mix) = (sent.clone(), mix.clone());
            let mut reqs = Vec::with_capacity(frames.len());
            for _ in &frames {
                frame_id += 1;
                let targets = tracks.step(&mut rng);
                reqs.push((frame_id, targets));
            }
            let camera = tracks.camera.clone();
            tokio::spawn(async move {
                for (due, (id, targets)) in frames.into_iter().zip(reqs) {
                    tokio::time::sleep_until(due.into()).await;
                    let req = mix.request(kind, &camera, id, &targets);
                    sent.lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .insert(id, (due, targets.len()));
                    if tx.send(req).await.is_err() {
                        break;
                    }
                }
            })
        };
        while let Some(msg) = answers.next().await {
            let due_asked = |id| sent.lock().unwrap_or_else(|p| p.into_inner()).remove(&id);
            match msg {
                Ok(r) => {
                    let Some((due, asked)) = due_asked(r.frame_id) else {
                        rec.failed(
                            opened,
                            format!("{}: answer for unsent frame {}", tracks.camera, r.frame_id),
                        );
                        continue;
                    };
                    match wrong_answer(&r, asked) {
                        Some(why) => rec.failed(due, format!("{}: {why}", tracks.camera)),
                        None => rec.ok(due),
                    }
                    if r.frame_id % REPORT_EVERY == 0
                        && let Some(e) = r
                            .estimates
                            .first()
                            .filter(|e| e.status == DetectionStatus::Ok as i32)
                    {
                        let report = TruthReport {
                            camera_id: r.camera_id.clone(),
                            frame_id: r.frame_id,
                            detection_id: e.detection_id.clone(),
                            range_m: f64::from(e.range_m) * 1.1,
                            range_sigma_m: f64::from(e.range_m) * 0.05,
                            source: "radar".into(),
                            ..Default::default()
                        };
                        tokio::spawn(report_truth(c.clone(), rec.clone(), report));
                    }
                }
                Err(s) => {
                    rec.failed(
                        Instant::now(),
                        format!(
                            "{}: stream broke: {:?} {}",
                            tracks.camera,
                            s.code(),
                            s.message()
                        ),
                    );
                    break;
                }
            }
        }
        let _ = sender.await;
        // Frames sent but never answered before the stream ended.
        for (_, (due, _)) in sent.lock().unwrap_or_else(|p| p.into_inner()).drain() {
            rec.failed(
                due,
                format!("{}: frame sent, stream ended unanswered", tracks.camera),
            );
        }
    }
}

async fn report_truth(mut c: RangingClient<Channel>, rec: Arc<Recorder>, report: TruthReport) {
    let due = Instant::now();
    match c.report_truth(report).await {
        Ok(ack) => {
            let status = TruthStatus::try_from(ack.get_ref().status).map_or_else(
                |_| ack.get_ref().status.to_string(),
                |s| s.as_str_name().to_owned(),
            );
            rec.tally(format!("truth report: {status}"));
            rec.ok(due);
        }
        Err(s) => rec.failed(due, format!("ReportTruth: {:?} {}", s.code(), s.message())),
    }
}
