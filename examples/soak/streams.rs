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
/// Longest wait for a stream's next answer or a report's ack.
const ANSWER_WITHIN: Duration = Duration::from_secs(30);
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
    /// How many should be alive; drawn again whenever one dies.
    wanted: usize,
    next_id: u64,
}

impl Tracks {
    /// The targets of the frame due at `at`. A stream's frames are planned
    /// when it opens, so time is the frame's, not the clock's: tracks die
    /// and are born inside a stream, as a tracker's do.
    fn step(&mut self, at: Instant, rng: &mut impl Rng) -> Vec<Target> {
        let (w, _) = frame_size(self.kind);
        let before = self.alive.len();
        self.alive.retain(|t| t.dies > at);
        if self.alive.len() < before || self.wanted == 0 {
            self.wanted = rng.random_range(1..=3);
        }
        while self.alive.len() < self.wanted {
            let mut target = Mix::targets(self.kind, rng).swap_remove(0);
            self.next_id += 1;
            target.track = Some(format!("{}-t{}", self.camera, self.next_id));
            self.alive.push(Track {
                target,
                dx: rng.random_range(-2.0..2.0),
                dies: at + Duration::from_secs(rng.random_range(5..=30)),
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
        wanted: 0,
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
            for &due in &frames {
                frame_id += 1;
                reqs.push((frame_id, tracks.step(due, &mut rng)));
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
        let mut reports = tokio::task::JoinSet::new();
        loop {
            let msg = match tokio::time::timeout(ANSWER_WITHIN, answers.next()).await {
                Ok(Some(msg)) => msg,
                Ok(None) => break,
                Err(_) => {
                    rec.failed(
                        Instant::now(),
                        format!("{}: no answer for {ANSWER_WITHIN:?}", tracks.camera),
                    );
                    break;
                }
            };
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
                        reports.spawn(report_truth(c.clone(), rec.clone(), report));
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
        // A broken stream's sender would sleep through the rest of its frames.
        sender.abort();
        let _ = sender.await;
        reports.join_all().await;
        // Frames sent but never answered before the stream ended.
        for (_, (due, _)) in sent.lock().unwrap_or_else(|p| p.into_inner()).drain() {
            rec.failed(
                due,
                format!("{}: frame sent, stream ended unanswered", tracks.camera),
            );
        }
    }
}

/// A report for an answer just received must be taken: ACCEPTED, or
/// DUPLICATE. Anything else (NO_MATCH: the window lost the answer) fails
/// the soak. Its latency is not an answer's and stays out of the p99.
async fn report_truth(mut c: RangingClient<Channel>, rec: Arc<Recorder>, report: TruthReport) {
    let due = Instant::now();
    let mut r = tonic::Request::new(report);
    r.set_timeout(ANSWER_WITHIN);
    match c.report_truth(r).await {
        Ok(ack) => {
            let ack = ack.into_inner();
            let status = TruthStatus::try_from(ack.status)
                .map_or_else(|_| ack.status.to_string(), |s| s.as_str_name().to_owned());
            rec.tally(format!("truth report: {status}"));
            if ack.status != TruthStatus::Accepted as i32
                && ack.status != TruthStatus::Duplicate as i32
            {
                rec.failed(due, format!("ReportTruth: {status}: {}", ack.message));
            }
        }
        Err(s) => rec.failed(due, format!("ReportTruth: {:?} {}", s.code(), s.message())),
    }
}
