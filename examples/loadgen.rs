//! Closed-loop load generator for a DroneDAR server on this machine:
//! `--concurrency` clients each send requests back to back until
//! `--requests` in total have been sent or `--seconds` have passed, then it
//! prints throughput and latency percentiles. Loopback addresses only.
//!
//!     cargo run --release --example loadgen -- --concurrency 8 --requests 400 --detections 1

use std::time::{Duration, Instant};

use clap::Parser;
use dronedar_server::proto::{
    Detection, EncodedImage, EstimateRequest, Image, ranging_client::RangingClient,
};

#[derive(Parser)]
struct Args {
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    addr: String,
    #[arg(long, default_value_t = 8)]
    concurrency: usize,
    /// Total requests (upper bound).
    #[arg(long, default_value_t = 400)]
    requests: usize,
    /// Time limit (upper bound).
    #[arg(long, default_value_t = 60)]
    seconds: u64,
    /// Pre-cut crops per request.
    #[arg(long, default_value_t = 1)]
    detections: usize,
    /// Side of each crop sent, pixels.
    #[arg(long, default_value_t = 64)]
    crop_px: u32,
}

fn crop_png(px: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(px, px, |x, y| {
        image::Rgb([(x * 3) as u8, (y * 5) as u8, 140])
    });
    let mut out = Vec::new();
    let _ = img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png);
    out
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = Args::parse();
    let host = a
        .addr
        .trim_start_matches("http://")
        .split(':')
        .next()
        .unwrap_or("");
    if !(host == "localhost" || host.starts_with("127.") || host == "[::1]") {
        return Err("loadgen only targets loopback addresses".into());
    }
    let png = crop_png(a.crop_px);
    let request = EstimateRequest {
        camera_id: "loadgen".into(),
        frame_width: 3840,
        frame_height: 2160,
        detections: (0..a.detections)
            .map(|i| Detection {
                detection_id: i.to_string(),
                x_min: 1000.0 + 100.0 * i as f32,
                y_min: 900.0,
                width: a.crop_px as f32,
                height: a.crop_px as f32,
                crop: Some(Image {
                    kind: Some(dronedar_server::proto::image::Kind::Encoded(EncodedImage {
                        data: png.clone(),
                    })),
                }),
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    };
    let channel = tonic::transport::Channel::from_shared(a.addr.clone())?
        .connect()
        .await?;
    let deadline = Instant::now() + Duration::from_secs(a.seconds);
    let sent = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let started = Instant::now();
    let mut tasks = Vec::new();
    for _ in 0..a.concurrency {
        let mut client = RangingClient::new(channel.clone());
        let req = request.clone();
        let sent = sent.clone();
        let total = a.requests;
        tasks.push(tokio::spawn(async move {
            let (mut lat, mut errors) = (Vec::new(), 0usize);
            while Instant::now() < deadline
                && sent.fetch_add(1, std::sync::atomic::Ordering::Relaxed) < total
            {
                let t = Instant::now();
                match client.estimate(req.clone()).await {
                    Ok(_) => lat.push(t.elapsed()),
                    Err(_) => errors += 1,
                }
            }
            (lat, errors)
        }));
    }
    let (mut lat, mut errors) = (Vec::new(), 0);
    for t in tasks {
        let (l, e) = t.await?;
        lat.extend(l);
        errors += e;
    }
    let wall = started.elapsed();
    lat.sort();
    let ok = lat.len();
    println!(
        "concurrency {} detections/request {} crop {}px: {ok} ok, {errors} errors in {:.2} s",
        a.concurrency,
        a.detections,
        a.crop_px,
        wall.as_secs_f64()
    );
    println!(
        "throughput {:.1} requests/s, {:.1} crops/s; latency p50 {:.1} ms, p95 {:.1} ms, p99 {:.1} ms",
        ok as f64 / wall.as_secs_f64(),
        (ok * a.detections) as f64 / wall.as_secs_f64(),
        percentile(&lat, 0.50).as_secs_f64() * 1e3,
        percentile(&lat, 0.95).as_secs_f64() * 1e3,
        percentile(&lat, 0.99).as_secs_f64() * 1e3,
    );
    Ok(())
}
