//! Filtered vs raw range on synthetic flights, through the real server.
//!
//! Every flight of one split of a `dronedar-train synth` dataset is streamed
//! in capture order on its own `EstimateStream` (camera = flight, one track,
//! `capture_time` = frame index / fps, the frame's JPEG, box and
//! intrinsics), exactly as a tracker would send it. The server answers each
//! detection with the raw range and the per-track Kalman-filtered one; this
//! scores both against the generator's true range per regime, with the
//! coverage of their σ. The same raw answers are re-filtered offline with
//! the server's own [`Tracker`]: without the model's variance (the fixed
//! `relative_sigma` fallback), and with `persistent_error_fraction` set to
//! the share of the raw error that persists along a track, measured on the
//! *validation* flights of the same dataset. Writes a Markdown report.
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
use dronedar_dataset::scoring::{self, RegimeMetrics};
use dronedar_dataset::{LabelledBox, ReadOptions, Split, read_dataset};
use dronedar_server::proto::{
    self, CameraIntrinsics, Detection, EncodedImage, EstimateRequest, EstimateResponse,
    RangeEstimate, estimate_request,
};
use dronedar_server::{Tracker, TrackingConfig};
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
    /// The server's `limits.range_margin` (default: the server's). A frame
    /// whose answer falls outside the model's training range widened by it
    /// is refused, and a refused frame stops the evaluation, since every
    /// series must hold every frame; a wider margin lets such a model be
    /// scored without changing any answer the default lets through.
    #[arg(long)]
    range_margin: Option<f64>,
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

fn request(camera: &str, s: &LabelledBox, fps: f64) -> Result<EstimateRequest, BoxError> {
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
        truths: Vec::new(),
    })
}

/// One flight as the server answered it, with the truths.
struct Flight {
    truth_ft: Vec<f32>,
    answers: Vec<EstimateResponse>,
}

/// A value and its σ per frame (σ `None` when there is none).
type Series = Vec<(f32, Option<f32>)>;

fn estimate(r: &EstimateResponse) -> &RangeEstimate {
    // stream_flight checked that every answer has exactly one estimate.
    &r.estimates[0]
}

fn sigma_ft(var_m2: f32) -> f32 {
    m_to_ft(var_m2.max(0.0).sqrt())
}

async fn stream_flight(
    server: &Running,
    camera: &str,
    samples: &[&LabelledBox],
    fps: f64,
) -> Result<Flight, BoxError> {
    let requests = samples
        .iter()
        .map(|s| request(camera, s, fps))
        .collect::<Result<Vec<_>, _>>()?;
    let mut client = server.client().await?;
    let mut stream = client
        .estimate_stream(tokio_stream::iter(requests))
        .await?
        .into_inner();
    let mut answers = Vec::with_capacity(samples.len());
    for _ in samples {
        let resp = stream
            .message()
            .await?
            .ok_or("stream ended before every frame was answered")?;
        if let Some(err) = &resp.error {
            return Err(format!("{camera}: frame {}: {}", resp.frame_id, err.message).into());
        }
        match &resp.estimates[..] {
            [e] if e.status == proto::DetectionStatus::Ok as i32 => {}
            [e] => {
                return Err(format!("{camera}: {}: {}", e.detection_id, e.status_message).into());
            }
            other => return Err(format!("{camera}: {} estimates for one box", other.len()).into()),
        }
        answers.push(resp);
    }
    Ok(Flight {
        truth_ft: samples.iter().map(|s| s.range_ft).collect(),
        answers,
    })
}

fn raw(f: &Flight) -> Series {
    f.answers
        .iter()
        .map(|r| {
            let e = estimate(r);
            (e.range_ft, e.range_variance_m2.map(sigma_ft))
        })
        .collect()
}

fn server_filtered(f: &Flight) -> Result<Series, BoxError> {
    f.answers
        .iter()
        .map(|r| {
            let e = estimate(r);
            let m = e.filtered_range_m.ok_or("tracking is off in the server")?;
            Ok((m_to_ft(m), e.filtered_range_variance_m2.map(sigma_ft)))
        })
        .collect()
}

/// The flight's raw answers through a fresh [`Tracker`] with `cfg`; with
/// `keep_variance` false the model's variance is hidden from it.
fn refiltered(f: &Flight, cfg: &TrackingConfig, keep_variance: bool) -> Result<Series, BoxError> {
    let mut tracker = Tracker::new(cfg.clone());
    f.answers
        .iter()
        .map(|r| {
            let mut r = r.clone();
            for e in &mut r.estimates {
                e.filtered_range_m = None;
                e.filtered_range_variance_m2 = None;
                e.filtered_range_rate_mps = None;
                if !keep_variance {
                    e.range_variance_m2 = None;
                }
            }
            // Every flight's answers were plausible ranges already: the
            // bound only has to exclude what no range is.
            tracker.apply(&mut r, (f64::MIN_POSITIVE, f64::MAX));
            let e = estimate(&r);
            let m = e
                .filtered_range_m
                .ok_or("the offline filter gave nothing")?;
            Ok((m_to_ft(m), e.filtered_range_variance_m2.map(sigma_ft)))
        })
        .collect()
}

/// The share ρ of the raw error energy that persists along a track: with
/// z = error/σ per frame (the model's σ, or the fixed fallback), the mean
/// over frames of (flight mean of z)² over the mean of z².
fn persistent_fraction(flights: &[Flight], relative_sigma: f64) -> Option<f64> {
    let (mut between, mut total) = (0.0, 0.0);
    for f in flights {
        let z: Vec<f64> = raw(f)
            .iter()
            .zip(&f.truth_ft)
            .map(|(&(p, s), &t)| {
                let sigma = s.map_or(relative_sigma * f64::from(p.abs()), f64::from);
                f64::from(p - t) / sigma.max(1e-6)
            })
            .collect();
        if z.is_empty() {
            continue;
        }
        let mean = z.iter().sum::<f64>() / z.len() as f64;
        between += mean * mean * z.len() as f64;
        total += z.iter().map(|v| v * v).sum::<f64>();
    }
    (total > 0.0).then(|| (between / total).min(0.99))
}

/// The `relative_sigma` that fits the flights: RMS of error / predicted
/// range (what the fallback σ should be for this model).
fn fitted_relative_sigma(flights: &[Flight]) -> Option<f64> {
    let r: Vec<f64> = flights
        .iter()
        .flat_map(|f| raw(f).into_iter().zip(f.truth_ft.clone()))
        .map(|((p, _), t)| (f64::from(p - t) / f64::from(p.abs()).max(1e-3)).powi(2))
        .collect();
    (!r.is_empty()).then(|| (r.iter().sum::<f64>() / r.len() as f64).sqrt())
}

/// Fraction of frames whose truth lies within k·σ; `None` without σ.
fn coverage(truth: &[f32], series: &Series, k: f32) -> Option<f64> {
    let hits: Vec<bool> = series
        .iter()
        .zip(truth)
        .filter_map(|(&(p, s), &t)| s.map(|s| (p - t).abs() <= k * s))
        .collect();
    (!hits.is_empty()).then(|| hits.iter().filter(|h| **h).count() as f64 / hits.len() as f64)
}

fn pct(v: Option<f64>) -> String {
    v.map_or_else(|| "–".into(), |x| format!("{:.1} %", 100.0 * x))
}

/// Streams every flight of `split` of the dataset at `root`.
async fn stream_split(
    server: &Running,
    root: &Path,
    split: Split,
    fps: Option<f64>,
) -> Result<(Vec<Flight>, f64), BoxError> {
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
    let mut groups: BTreeMap<String, Vec<&LabelledBox>> = BTreeMap::new();
    for s in &data.samples {
        let key = format!("{}/{}", s.provenance.date, s.provenance.flight);
        groups.entry(key).or_default().push(s);
    }
    let mut flights = Vec::new();
    for (camera, samples) in &mut groups {
        samples.sort_by_key(|s| frame_index(&s.provenance.img_name).unwrap_or(u64::MAX));
        flights.push(stream_flight(server, camera, samples, fps).await?);
    }
    if flights.iter().all(|f| f.answers.is_empty()) {
        return Err(format!(
            "{}: no samples in the {} split",
            root.display(),
            split.name()
        )
        .into());
    }
    Ok((flights, fps))
}

/// Concatenates one series per flight.
fn all(
    flights: &[Flight],
    f: impl Fn(&Flight) -> Result<Series, BoxError>,
) -> Result<Series, BoxError> {
    let mut out = Vec::new();
    for fl in flights {
        out.extend(f(fl)?);
    }
    Ok(out)
}

/// One dataset's section of the report.
async fn section(
    server: &Running,
    root: &Path,
    split: Split,
    a: &Args,
    md: &mut String,
) -> Result<(), BoxError> {
    let defaults = TrackingConfig::default();
    let (val, _) = stream_split(server, root, Split::Val, a.fps).await?;
    let rho = persistent_fraction(&val, defaults.relative_sigma).ok_or("no validation flights")?;
    let (flights, fps) = stream_split(server, root, split, a.fps).await?;
    let truth: Vec<f32> = flights
        .iter()
        .flat_map(|f| f.truth_ft.iter().copied())
        .collect();

    let with_rho = TrackingConfig {
        persistent_error_fraction: rho,
        ..defaults.clone()
    };
    let series: Vec<(String, Series)> = vec![
        ("raw (per frame)".into(), all(&flights, |f| Ok(raw(f)))?),
        (
            "filtered, model σ, ρ = 0 (server default)".into(),
            all(&flights, server_filtered)?,
        ),
        (
            format!("filtered, model σ, ρ = {rho:.2} from val (offline, same filter)"),
            all(&flights, |f| refiltered(f, &with_rho, true))?,
        ),
        (
            format!(
                "filtered, fixed σ = {:.0} % of range, ρ = 0 (offline)",
                100.0 * defaults.relative_sigma
            ),
            all(&flights, |f| refiltered(f, &defaults, false))?,
        ),
    ];
    // The offline filter is the server's: on the same answers it must
    // reproduce what the server sent.
    let offline = all(&flights, |f| refiltered(f, &defaults, true))?;
    let worst = offline
        .iter()
        .zip(&series[1].1)
        .map(|(a, b)| (a.0 - b.0).abs())
        .fold(0f32, f32::max);
    if worst > 0.01 {
        return Err(format!("offline filter differs from the server's by {worst} ft").into());
    }

    let noise = synth_config(root)?["box_noise"].as_f64().unwrap_or(0.0);
    writeln!(
        md,
        "## {} ({} split): {} flights, {} frames at {fps} frames/s, label-box jitter σ = {:.0} % of box size\n",
        root.display(),
        split.name(),
        flights.len(),
        truth.len(),
        100.0 * noise
    )?;
    let mut table: Vec<(String, Vec<RegimeMetrics>)> = Vec::new();
    for (name, s) in &series {
        let values: Vec<f32> = s.iter().map(|v| v.0).collect();
        table.push((name.clone(), scoring::evaluate(&truth, &values)?));
    }
    md.push_str(&scoring::markdown(&table));
    writeln!(
        md,
        "\nρ = {rho:.3}: share of the raw error energy that persists along a track, measured on \
         the {} validation flights (where the RMS of error / range, the `relative_sigma` that \
         would fit this model, is {:.2}).\n\nFraction of frames whose true range lies within ±kσ:\n",
        val.len(),
        fitted_relative_sigma(&val).unwrap_or(f64::NAN)
    )?;
    writeln!(md, "| σ of | within ±1σ | within ±2σ |\n|---|---:|---:|")?;
    for (name, s) in &series {
        writeln!(
            md,
            "| {name} | {} | {} |",
            pct(coverage(&truth, s, 1.0)),
            pct(coverage(&truth, s, 2.0))
        )?;
    }
    md.push('\n');
    Ok(())
}

#[tokio::main]
async fn main() -> Result<(), BoxError> {
    let a = Args::parse();
    let split = Split::from_name(&a.split)
        .ok_or_else(|| format!("--split {:?}: expected train, val or test", a.split))?;
    let server = Running::start(&a.model, |c| {
        if let Some(m) = a.range_margin {
            c.limits.range_margin = m;
        }
    })
    .await?;
    let info = server
        .client()
        .await?
        .get_model_info(proto::GetModelInfoRequest {})
        .await?
        .into_inner();
    let cfg = TrackingConfig::default();
    let mut md = String::new();
    writeln!(md, "# Filtered vs raw range on synthetic flights\n")?;
    let data_args: String = a
        .data
        .iter()
        .map(|d| format!(" --data {}", d.display()))
        .collect();
    let margin_arg = a
        .range_margin
        .map(|m| format!(" --range-margin {m}"))
        .unwrap_or_default();
    writeln!(
        md,
        "Command: `cargo run --release --example tracking_eval -- --model {}{data_args} --split {}{margin_arg} --out {}`\n",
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
    for root in &a.data {
        section(&server, root, split, &a, &mut md).await?;
    }
    server.stop().await?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&a.out, &md)?;
    println!("{md}");
    println!("wrote {}", a.out.display());
    Ok(())
}
