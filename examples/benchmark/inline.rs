//! Section "Inline preparation": the costliest requests that
//! `server.inline_prepare_bytes` still lets run on a runtime worker, timed
//! as the server prepares them, and another client's health checks while
//! four clients send the costliest one, and issue 35's request (which the
//! work count now sends to the blocking pool).

use std::fmt::Write as _;
use std::path::Path;
use std::time::{Duration, Instant};

use dronedar_core::cancel::Cancel;
use dronedar_core::sample::InputSpec;
use dronedar_server::proto::{
    self, CameraIntrinsics, Detection, EstimateRequest, PixelFormat, RawImage,
    estimate_request::Image,
};
use dronedar_server::{
    CameraTable, Config, Limits, Spans, inline_work_bytes, model, prepare_offline,
};

use crate::inproc::{BoxError, Running};
use crate::stats::{ms, pct};

const INTRINSICS: CameraIntrinsics = CameraIntrinsics {
    fx: 1000.0,
    fy: 1000.0,
    cx: 0.0,
    cy: 0.0,
};

fn raw(width: u32, height: u32, format: PixelFormat) -> RawImage {
    let px = if format == PixelFormat::Gray8 { 1 } else { 3 };
    RawImage {
        width,
        height,
        format: format as i32,
        row_stride: 0,
        data: (0..width as usize * height as usize * px)
            .map(|i| (i * 31 % 251) as u8)
            .collect(),
    }
}

fn boxed(w: f32, h: f32) -> Detection {
    Detection {
        width: w,
        height: h,
        ..Default::default()
    }
}

fn framed(frame: RawImage, detections: Vec<Detection>) -> EstimateRequest {
    EstimateRequest {
        camera_id: "inline".into(),
        image: Some(Image::Raw(frame)),
        detections,
        intrinsics: Some(INTRINSICS),
        ..Default::default()
    }
}

/// Issue 35's request: 66 KB that used to count as 520,191 bytes.
fn issue_35_request() -> EstimateRequest {
    framed(
        raw(65535, 1, PixelFormat::Gray8),
        vec![boxed(65535.0, 1.0); 37],
    )
}

/// The largest request of each shape whose work fits `limit` at `s`².
fn shapes(s: u32, limit: u64, max_detections: usize) -> Vec<(String, EstimateRequest)> {
    let s64 = u64::from(s);
    let per_box = 6 * s64 * s64;
    let boxes = ((limit / per_box) as usize).clamp(1, max_detections);
    let crops = ((limit / (9 * s64 * s64)) as usize).clamp(1, max_detections);
    let long = ((limit / 3).saturating_sub(s64 * s64) / s64) as u32;
    let side = (((limit / 3).saturating_sub(s64 * s64)) as f64).sqrt() as u32;
    let crop = |_| Detection {
        crop: Some(proto::Image {
            kind: Some(proto::image::Kind::Raw(raw(s, s, PixelFormat::Rgb8))),
        }),
        ..boxed(48.0, 30.0)
    };
    vec![
        (
            format!("{boxes} box(es) of {s}×{s} in a 1920×1080 RGB frame"),
            framed(
                raw(1920, 1080, PixelFormat::Rgb8),
                vec![boxed(s as f32, s as f32); boxes],
            ),
        ),
        (
            format!("one {long}×1 box, a {long}×1 GRAY8 frame"),
            framed(
                raw(long, 1, PixelFormat::Gray8),
                vec![boxed(long as f32, 1.0)],
            ),
        ),
        (
            format!("one 1×{long} box, a 1×{long} GRAY8 frame"),
            framed(
                raw(1, long, PixelFormat::Gray8),
                vec![boxed(1.0, long as f32)],
            ),
        ),
        (
            format!("one {side}×{side} box, a BGR frame of its size"),
            framed(
                raw(side, side, PixelFormat::Bgr8),
                vec![boxed(side as f32, side as f32)],
            ),
        ),
        (
            format!("{crops} pre-cut RGB crop(s) of {s}×{s}"),
            EstimateRequest {
                camera_id: "inline".into(),
                frame_width: 1920,
                frame_height: 1080,
                detections: (0..crops).map(crop).collect(),
                intrinsics: Some(INTRINSICS),
                ..Default::default()
            },
        ),
    ]
}

/// Times `req` prepared as the server prepares it: p50, p99 and max over
/// about half a second of repeats, milliseconds.
fn time_prepare(
    req: &EstimateRequest,
    spec: &InputSpec,
    limits: &Limits,
) -> Result<(f64, f64, f64), BoxError> {
    let cameras = CameraTable::default();
    let cancel = Cancel::default();
    let mut took = Vec::new();
    let until = Instant::now() + Duration::from_millis(500);
    while Instant::now() < until || took.len() < 20 {
        let r = req.clone();
        let t = Instant::now();
        prepare_offline(r, limits, &cameras, &Spans::default(), spec, &cancel)?;
        took.push(t.elapsed());
    }
    took.sort();
    Ok((
        ms(pct(&took, 0.5)),
        ms(pct(&took, 0.99)),
        ms(*took.last().unwrap_or(&Duration::ZERO)),
    ))
}

/// Another client's health checks for `seconds` while four clients send
/// `hostile` (none: alone): answered, p50 and p99 ms.
async fn health_beside(
    server: &Running,
    hostile: Option<&EstimateRequest>,
    seconds: f64,
) -> Result<(usize, f64, f64), BoxError> {
    let until = Instant::now() + Duration::from_secs_f64(seconds);
    let mut senders = Vec::new();
    for _ in 0..hostile.map_or(0, |_| 4) {
        let mut c = server.client().await?;
        let req = hostile.cloned().unwrap_or_default();
        senders.push(tokio::spawn(async move {
            while Instant::now() < until {
                if c.estimate(req.clone()).await.is_err() {
                    return false;
                }
            }
            true
        }));
    }
    let channel = tonic::transport::Channel::from_shared(format!("http://{}", server.addr))?
        .connect()
        .await?;
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let mut lat = Vec::new();
    while Instant::now() < until {
        let t = Instant::now();
        health
            .check(tonic_health::pb::HealthCheckRequest::default())
            .await?;
        lat.push(t.elapsed());
    }
    for s in senders {
        if !s.await? {
            return Err("a hostile request failed".into());
        }
    }
    lat.sort();
    Ok((lat.len(), ms(pct(&lat, 0.5)), ms(pct(&lat, 0.99))))
}

pub(crate) async fn inline(md: &mut String, paper: &Path, seconds: f64) -> Result<(), BoxError> {
    let default_model = Path::new("models/dronedar-default.onnx");
    let cfg = Config::default();
    let limit = cfg.server.inline_prepare_bytes as u64;
    let limits = Limits {
        max_detections: 64,
        ..cfg.limits.clone()
    };
    writeln!(md, "## Inline preparation\n")?;
    writeln!(
        md,
        "`server.inline_prepare_bytes` = {limit} (the default) admits a request to the runtime's \
         worker by the work its preparation does (each detection's resampled area and crop: \
         `inline_work_bytes`). Below, the largest request of each shape that still fits, for \
         each model's input size, prepared as the server prepares it (`prepare_offline`: \
         validate, crop, resize, normalise; release build, one thread), about 0.5 s of repeats \
         each.\n"
    )?;
    writeln!(
        md,
        "| model | request | work (bytes) | p50 (ms) | p99 (ms) | max (ms) |"
    )?;
    writeln!(md, "| --- | --- | ---: | ---: | ---: | ---: |")?;
    let mut worst: Option<(f64, EstimateRequest, String)> = None;
    for (label, path) in [
        ("shipped default", default_model),
        ("paper ResNet-18", paper),
    ] {
        let contract = model::check(path)?.contract;
        let spec = InputSpec::from(&contract);
        for (name, req) in shapes(spec.size, limit, limits.max_detections) {
            let work = inline_work_bytes(&req, spec.size).ok_or("an encoded image")?;
            if work > limit {
                return Err(format!("{name}: {work} bytes is over the bound").into());
            }
            let (p50, p99, max) = time_prepare(&req, &spec, &limits)?;
            writeln!(
                md,
                "| {label} ({}²) | {name} | {work} | {p50:.3} | {p99:.3} | {max:.3} |",
                spec.size
            )?;
            if path == default_model && worst.as_ref().is_none_or(|w| p50 > w.0) {
                worst = Some((p50, req, name));
            }
        }
    }
    let issue = issue_35_request();
    let spec = InputSpec::from(&model::check(default_model)?.contract);
    let (p50, p99, max) = time_prepare(&issue, &spec, &limits)?;
    writeln!(
        md,
        "| shipped default (64²) | issue 35's 65535×1 GRAY8 frame, 37 boxes over it (over the bound: the blocking pool's) | {} | {p50:.3} | {p99:.3} | {max:.3} |\n",
        inline_work_bytes(&issue, spec.size).unwrap_or_default()
    )?;

    let (_, worst, worst_name) = worst.ok_or("no shapes")?;
    let server = Running::start(default_model, |c| c.limits.max_detections = 64).await?;
    writeln!(
        md,
        "Another client's health checks, back to back for {seconds:.0} s, while 4 clients send \
         one request over and over, on the shipped default model:\n"
    )?;
    writeln!(
        md,
        "| 4 clients send | health checks answered | p50 (ms) | p99 (ms) |"
    )?;
    writeln!(md, "| --- | ---: | ---: | ---: |")?;
    for (name, req) in [
        ("nothing", None),
        (worst_name.as_str(), Some(&worst)),
        ("issue 35's request", Some(&issue)),
    ] {
        let (n, p50, p99) = health_beside(&server, req, seconds).await?;
        writeln!(md, "| {name} | {n} | {p50:.2} | {p99:.2} |")?;
    }
    writeln!(md)?;
    server.stop().await?;
    Ok(())
}
