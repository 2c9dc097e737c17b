//! The benchmark's hostile-client section: other clients' latency while four
//! hostile clients run, and the server's extra peak memory. Each hostile
//! shape is issue 18's, from `dronedar_core::fixtures`.

use std::fmt::Write as _;
use std::time::{Duration, Instant};

use dronedar_core::decode::MAX_JPEG_SCANS;
use dronedar_core::fixtures::{png_with_inflating_iccp, progressive_scan_bomb};
use dronedar_server::proto::{
    CameraIntrinsics, Detection, EncodedImage, EstimateRequest, estimate_request,
};

/// Every request of this section carries a focal length, so that it runs
/// on a model that needs one (the pinhole model: the setting, where
/// the model costs next to nothing and what is left is the request path).
const INTRINSICS: CameraIntrinsics = CameraIntrinsics {
    fx: 1000.0,
    fy: 1000.0,
    cx: 0.0,
    cy: 0.0,
};

use super::inproc::{BoxError, Running};

/// One hostile client's request and the deadline it sends it with.
struct Shape {
    name: &'static str,
    request: EstimateRequest,
    deadline: Option<Duration>,
}

fn frame_request(data: Vec<u8>, side: f32) -> EstimateRequest {
    EstimateRequest {
        camera_id: "hostile".into(),
        image: Some(estimate_request::Image::Encoded(EncodedImage { data })),
        detections: vec![Detection {
            detection_id: "0".into(),
            x_min: 0.0,
            y_min: (side - 8.0).max(0.0),
            width: 8.0,
            height: 8.0,
            ..Default::default()
        }],
        intrinsics: Some(INTRINSICS),
        ..Default::default()
    }
}

fn shapes() -> Vec<Shape> {
    let small_png = {
        let mut out = Vec::new();
        image::RgbImage::new(8, 8)
            .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap_or_default();
        out
    };
    vec![
        Shape {
            name: "the same 8×8 PNG without the chunk (control)",
            request: frame_request(small_png.clone(), 8.0),
            deadline: None,
        },
        Shape {
            name: "8×8 PNG with a 1 MiB iCCP chunk inflating to 166 MB",
            request: frame_request(png_with_inflating_iccp(&small_png, 645_000), 8.0),
            deadline: None,
        },
        Shape {
            name: "4072² progressive JPEG, 1000 refinement scans (64 KB)",
            request: frame_request(progressive_scan_bomb(4072, 1000), 4072.0),
            deadline: None,
        },
        Shape {
            name: "4072² progressive JPEG at the scan limit, 300 ms deadline",
            request: frame_request(progressive_scan_bomb(4072, MAX_JPEG_SCANS - 2), 4072.0),
            deadline: Some(Duration::from_millis(300)),
        },
    ]
}

/// Resident and peak-resident memory of this process, MiB (Linux).
fn memory_mib() -> (f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

/// Resets the peak (VmHWM) to the current RSS (Linux ≥ 4.0).
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The normal clients whose latency a row reports.
const NORMAL_CLIENTS: usize = 1;

fn pct(sorted: &[Duration], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 * p).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i].as_secs_f64() * 1e3
}

/// One normal closed-loop client (issue 18 measured "another client's
/// latency") for `seconds`, with four copies of `hostile` running beside
/// it: its latencies, the hostile calls' outcomes, and the peak RSS above
/// the RSS at the start.
async fn run_cell(
    server: &Running,
    normal: &EstimateRequest,
    hostile: Option<&Shape>,
    seconds: f64,
) -> Result<(Vec<Duration>, String, f64), BoxError> {
    let until = Instant::now() + Duration::from_secs_f64(seconds);
    reset_peak();
    let (rss_before, _) = memory_mib();
    let mut bombs = Vec::new();
    if let Some(shape) = hostile {
        for _ in 0..4 {
            let mut c = server.client().await?;
            let (req, deadline) = (shape.request.clone(), shape.deadline);
            bombs.push(tokio::spawn(async move {
                let mut outcomes = std::collections::BTreeMap::<String, usize>::new();
                while Instant::now() < until {
                    let mut r = tonic::Request::new(req.clone());
                    if let Some(d) = deadline {
                        r.set_timeout(d);
                    }
                    let code = match c.estimate(r).await {
                        Ok(_) => "OK".to_owned(),
                        Err(s) => format!("{:?}", s.code()),
                    };
                    *outcomes.entry(code).or_default() += 1;
                }
                outcomes
            }));
        }
    }
    let mut clients = Vec::new();
    for _ in 0..NORMAL_CLIENTS {
        let mut c = server.client().await?;
        let req = normal.clone();
        clients.push(tokio::spawn(async move {
            let mut lat = Vec::new();
            while Instant::now() < until {
                let t = Instant::now();
                if c.estimate(req.clone()).await.is_ok() {
                    lat.push(t.elapsed());
                }
            }
            lat
        }));
    }
    let mut lat = Vec::new();
    for c in clients {
        lat.extend(c.await?);
    }
    lat.sort();
    let mut outcomes = std::collections::BTreeMap::<String, usize>::new();
    for b in bombs {
        for (k, v) in b.await? {
            *outcomes.entry(k).or_default() += v;
        }
    }
    let (_, peak) = memory_mib();
    let outcomes = outcomes
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(", ");
    Ok((lat, outcomes, peak - rss_before))
}

/// The section: a row without hostile clients, then one per shape.
pub async fn hostile(
    md: &mut String,
    model: &std::path::Path,
    normal: &EstimateRequest,
    seconds: f64,
) -> Result<(), BoxError> {
    let server = Running::start(model, |_| {}).await?;
    let mut normal = normal.clone();
    normal.intrinsics = Some(INTRINSICS);
    let normal = &normal;
    writeln!(md, "## Hostile clients beside normal ones\n")?;
    writeln!(
        md,
        "Default limits. For {seconds:.0} s per row, {NORMAL_CLIENTS} closed-loop client sends the 1-crop \
         request of the sections above while 4 hostile clients each send one shape over and over \
         (issue 18's shapes, built by `dronedar_core::fixtures`). Peak RSS is this process's \
         (server and all clients) above its RSS at the row's start (VmHWM after \
         /proc/self/clear_refs).\n"
    )?;
    writeln!(
        md,
        "| hostile clients (4×) | their outcomes | others' answers | others' p50 (ms) | others' p99 (ms) | extra peak RSS (MiB) |"
    )?;
    writeln!(md, "| --- | --- | ---: | ---: | ---: | ---: |")?;
    let none = run_cell(&server, normal, None, seconds).await?;
    writeln!(
        md,
        "| none | | {} | {:.1} | {:.1} | {:.0} |",
        none.0.len(),
        pct(&none.0, 0.5),
        pct(&none.0, 0.99),
        none.2
    )?;
    for shape in shapes() {
        let (lat, outcomes, extra) = run_cell(&server, normal, Some(&shape), seconds).await?;
        writeln!(
            md,
            "| {} | {outcomes} | {} | {:.1} | {:.1} | {extra:.0} |",
            shape.name,
            lat.len(),
            pct(&lat, 0.5),
            pct(&lat, 0.99),
        )?;
    }
    writeln!(md)?;
    server.stop().await?;
    Ok(())
}
