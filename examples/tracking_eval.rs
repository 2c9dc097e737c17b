//! Filtered vs raw range on synthetic flights, through the real server.
//!
//! Every flight of one split of a `dronedar-train synth` dataset is streamed
//! in capture order on its own `EstimateStream` (camera = flight, one track,
//! `capture_time` = frame index / fps, the frame's JPEG, box and
//! intrinsics), exactly as a tracker would send it. The server answers each
//! detection with the raw range and the per-track Kalman-filtered one; this
//! scores both against the generator's true range per regime. The same raw
//! answers are then re-filtered offline with the server's own
//! [`Tracker`] without the model's variance (the fixed `relative_sigma`
//! fallback), to show what the variance adds. Writes a Markdown report.
//!
//!     cargo run --release --example tracking_eval -- \
//!         --model M.onnx --data /tmp/dd_camA [--data /tmp/dd_camA_jitter] \
//!         --split test --out docs/tracking/filtered-vs-raw.md

#[path = "common/inproc.rs"]
mod inproc;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clap::Parser;
use dronedar_core::units::m_to_ft;
use dronedar_dataset::metrics::{self, RegimeMetrics};
use dronedar_dataset::{ReadOptions, Sample, Split, read_dataset};
use dronedar_server::proto::{
    self, CameraIntrinsics, Detection, EncodedImage, EstimateRequest, EstimateResponse,
    estimate_request,
};
use dronedar_server::tracking::{Tracker, TrackingConfig};
use inproc::{BoxError, Running};

#[derive(Parser)]
struct Args {
    /// ONNX model to serve.
    #[arg(long)]
    model: PathBuf,
    /// Root of a synthetic dataset (`dronedar-train synth --out`); repeat
    /// for one section per dataset (e.g. exact and jittered boxes).
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// train, val or test.
    #[arg(long, default_value = "test")]
    split: String,
    /// Frame rate of the flights; default: `fps` from each dataset's
    /// synth.json.
    #[arg(long)]
    fps: Option<f64>,
    /// Markdown report to write.
    #[arg(long)]
    out: PathBuf,
}

/// One scored detection.
struct Row {
    truth_ft: f32,
    raw_ft: f32,
    raw_sigma_ft: Option<f32>,
    filtered_ft: f32,
    filtered_sigma_ft: f32,
    fixed_ft: f32,
    fixed_sigma_ft: f32,
}

fn frame_index(img_name: &str) -> Result<u64, BoxError> {
    let digits: String = img_name.chars().filter(char::is_ascii_digit).collect();
    digits
        .parse()
        .map_err(|_| format!("no frame number in {img_name:?}").into())
}

/// The generator's settings of a synthetic set (`synth.json`).
fn synth_config(root: &Path) -> Result<serde_json::Value, BoxError> {
    let path = root.join("synth.json");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)?;
    Ok(v["config"].clone())
}

fn request(camera: &str, s: &Sample, fps: f64) -> Result<EstimateRequest, BoxError> {
    let frame = frame_index(&s.provenance.img_name)?;
    let t = frame as f64 / fps;
    let bytes = std::fs::read(&s.image).map_err(|e| format!("{}: {e}", s.image.display()))?;
    Ok(EstimateRequest {
        camera_id: camera.to_owned(),
        frame_id: frame,
        capture_time: Some(prost_types::Timestamp {
            seconds: t.floor() as i64,
            nanos: ((t - t.floor()) * 1e9) as i32,
        }),
        image: Some(estimate_request::Image::Encoded(EncodedImage {
            data: bytes,
        })),
        frame_width: s.frame.width,
        frame_height: s.frame.height,
        detections: vec![Detection {
            detection_id: s.provenance.img_name.clone(),
            track_id: "drone".into(),
            x_min: s.bbox.x_min,
            y_min: s.bbox.y_min,
            width: s.bbox.width,
            height: s.bbox.height,
            ..Default::default()
        }],
        intrinsics: s.focal_px.map(|f| CameraIntrinsics {
            fx: f,
            fy: f,
            cx: f64::from(s.frame.width) / 2.0,
            cy: f64::from(s.frame.height) / 2.0,
        }),
    })
}

/// The raw answers with everything the filter wrote, and the model's
/// variance, taken out: what a model without uncertainty would have sent.
fn without_variance(mut r: EstimateResponse) -> EstimateResponse {
    for e in &mut r.estimates {
        e.range_variance_m2 = None;
        e.filtered_range_m = None;
        e.filtered_range_variance_m2 = None;
        e.filtered_range_rate_mps = None;
    }
    r
}

fn sigma_ft(var_m2: f32) -> f32 {
    m_to_ft(var_m2.max(0.0).sqrt())
}

async fn stream_flight(
    server: &Running,
    camera: &str,
    samples: &[&Sample],
    fps: f64,
) -> Result<Vec<Row>, BoxError> {
    let requests = samples
        .iter()
        .map(|s| request(camera, s, fps))
        .collect::<Result<Vec<_>, _>>()?;
    let mut client = server.client().await?;
    let mut answers = client
        .estimate_stream(tokio_stream::iter(requests))
        .await?
        .into_inner();
    let mut offline = Tracker::new(TrackingConfig::default());
    let mut rows = Vec::with_capacity(samples.len());
    for s in samples {
        let resp = answers
            .message()
            .await?
            .ok_or("stream ended before every frame was answered")?;
        if let Some(err) = &resp.error {
            return Err(format!("{camera}: frame {}: {}", resp.frame_id, err.message).into());
        }
        let e = resp
            .estimates
            .first()
            .ok_or_else(|| format!("{camera}: frame {} has no estimate", resp.frame_id))?;
        if e.status != proto::DetectionStatus::Ok as i32 {
            return Err(format!("{camera}: {}: {}", e.detection_id, e.status_message).into());
        }
        let (raw_ft, raw_var, filtered_m, filtered_var) = (
            e.range_ft,
            e.range_variance_m2,
            e.filtered_range_m.ok_or("tracking is off in the server")?,
            e.filtered_range_variance_m2.ok_or("no filtered variance")?,
        );
        let mut fixed = without_variance(resp);
        offline.apply(&mut fixed);
        let f = &fixed.estimates[0];
        rows.push(Row {
            truth_ft: s.range_ft,
            raw_ft,
            raw_sigma_ft: raw_var.map(sigma_ft),
            filtered_ft: m_to_ft(filtered_m),
            filtered_sigma_ft: sigma_ft(filtered_var),
            fixed_ft: m_to_ft(f.filtered_range_m.ok_or("offline filter gave nothing")?),
            fixed_sigma_ft: sigma_ft(f.filtered_range_variance_m2.unwrap_or(0.0)),
        });
    }
    Ok(rows)
}

/// Fraction of rows whose truth lies within k·σ.
fn coverage(rows: &[Row], k: f32, pick: impl Fn(&Row) -> Option<(f32, f32)>) -> Option<f64> {
    let hits: Vec<bool> = rows
        .iter()
        .filter_map(|r| pick(r).map(|(p, s)| (p - r.truth_ft).abs() <= k * s))
        .collect();
    (!hits.is_empty()).then(|| hits.iter().filter(|h| **h).count() as f64 / hits.len() as f64)
}

fn pct(v: Option<f64>) -> String {
    v.map_or_else(|| "–".into(), |x| format!("{:.1} %", 100.0 * x))
}

/// One dataset's scored frames, grouped by flight and streamed.
async fn evaluate_dataset(
    server: &Running,
    root: &Path,
    split: Split,
    fps: Option<f64>,
) -> Result<(usize, f64, Vec<Row>), BoxError> {
    let synth = synth_config(root)?;
    let fps = match fps {
        Some(f) => f,
        None => synth["fps"].as_f64().filter(|f| *f > 0.0).ok_or_else(|| {
            format!(
                "{}: no config.fps in synth.json; pass --fps",
                root.display()
            )
        })?,
    };
    let ds = read_dataset(root, &ReadOptions::default())?;
    let data = ds
        .split(split)
        .ok_or_else(|| format!("{}: no {} split", root.display(), split.name()))?;
    let mut flights: BTreeMap<String, Vec<&Sample>> = BTreeMap::new();
    for s in &data.samples {
        let key = format!("{}/{}", s.provenance.date, s.provenance.flight);
        flights.entry(key).or_default().push(s);
    }
    let mut rows = Vec::new();
    for (camera, samples) in &mut flights {
        samples.sort_by_key(|s| frame_index(&s.provenance.img_name).unwrap_or(u64::MAX));
        rows.extend(stream_flight(server, camera, samples, fps).await?);
    }
    if rows.is_empty() {
        return Err(format!(
            "{}: no samples in the {} split",
            root.display(),
            split.name()
        )
        .into());
    }
    Ok((flights.len(), fps, rows))
}

#[tokio::main]
async fn main() -> Result<(), BoxError> {
    let a = Args::parse();
    let split = Split::from_name(&a.split)
        .ok_or_else(|| format!("--split {:?}: expected train, val or test", a.split))?;
    let server = Running::start(&a.model, |_| {}).await?;
    let info = server
        .client()
        .await?
        .get_model_info(proto::GetModelInfoRequest {})
        .await?
        .into_inner();
    let mut sets = Vec::new();
    for root in &a.data {
        sets.push((root, evaluate_dataset(&server, root, split, a.fps).await?));
    }
    server.stop().await?;

    let cfg = TrackingConfig::default();
    let mut md = String::new();
    writeln!(md, "# Filtered vs raw range on synthetic flights\n")?;
    let data_args: String = a
        .data
        .iter()
        .map(|d| format!(" --data {}", d.display()))
        .collect();
    writeln!(
        md,
        "Command: `cargo run --release --example tracking_eval -- --model {}{data_args} --split {} --out {}`\n",
        a.model.display(),
        split.name(),
        a.out.display()
    )?;
    writeln!(
        md,
        "Model `{}` {} ({}, box features `{}`, uncertainty output: {}). Each flight of the \
         split is one track, streamed in capture order through `EstimateStream` with its \
         frames' JPEGs, boxes and intrinsics. Filter: constant-velocity Kalman on range, \
         σ_a = {} m/s², idle timeout {} s. MAE/RMSE in ft against the generator's true range, \
         by true-range regime.\n",
        info.name,
        info.version,
        info.architecture,
        info.box_features,
        if info.has_uncertainty { "yes" } else { "no" },
        cfg.accel_sigma_mps2,
        cfg.idle_timeout_s,
    )?;
    for (root, (flights, fps, rows)) in &sets {
        let noise = synth_config(root)?["box_noise"].as_f64().unwrap_or(0.0);
        writeln!(
            md,
            "## {} ({} split): {flights} flights, {} frames at {fps} frames/s, label-box jitter σ = {:.0} % of box size\n",
            root.display(),
            split.name(),
            rows.len(),
            100.0 * noise
        )?;
        let truth: Vec<f32> = rows.iter().map(|r| r.truth_ft).collect();
        let column = |f: fn(&Row) -> f32| rows.iter().map(f).collect::<Vec<f32>>();
        let table: Vec<(String, Vec<RegimeMetrics>)> = vec![
            (
                "raw (per frame)".into(),
                metrics::evaluate(&truth, &column(|r| r.raw_ft))?,
            ),
            (
                if info.has_uncertainty {
                    "filtered, model σ (server)".into()
                } else {
                    "filtered (server)".into()
                },
                metrics::evaluate(&truth, &column(|r| r.filtered_ft))?,
            ),
            (
                format!(
                    "filtered, fixed σ = {:.0} % of range (offline, same filter)",
                    100.0 * cfg.relative_sigma
                ),
                metrics::evaluate(&truth, &column(|r| r.fixed_ft))?,
            ),
        ];
        md.push_str(&metrics::markdown(&table));
        writeln!(
            md,
            "\nFraction of frames whose true range lies within ±kσ of the value:\n"
        )?;
        writeln!(md, "| σ of | within ±1σ | within ±2σ |\n|---|---:|---:|")?;
        let raw_pick = |r: &Row| r.raw_sigma_ft.map(|s| (r.raw_ft, s));
        let filt_pick = |r: &Row| Some((r.filtered_ft, r.filtered_sigma_ft));
        let fixed_pick = |r: &Row| Some((r.fixed_ft, r.fixed_sigma_ft));
        for (name, c1, c2) in [
            (
                "raw model output",
                coverage(rows, 1.0, raw_pick),
                coverage(rows, 2.0, raw_pick),
            ),
            (
                "filtered, model σ",
                coverage(rows, 1.0, filt_pick),
                coverage(rows, 2.0, filt_pick),
            ),
            (
                "filtered, fixed σ",
                coverage(rows, 1.0, fixed_pick),
                coverage(rows, 2.0, fixed_pick),
            ),
        ] {
            writeln!(md, "| {name} | {} | {} |", pct(c1), pct(c2))?;
        }
        md.push('\n');
    }
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&a.out, &md)?;
    println!("{md}");
    println!("wrote {}", a.out.display());
    Ok(())
}
