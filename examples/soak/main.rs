//! The soak test (issue 34): the release server for `--seconds` (SOAK_S,
//! default 600) at about 60 % of the capacity measured first, under mixed
//! traffic, watched for slow leaks and creeping latency.
//!
//! ```sh
//! make soak            # SOAK_S=3600 make soak for the hour
//! ```
//!
//! Traffic (`unary`, `streams`, `abuse`) draws its requests from `mix`;
//! every task records into one `record::Recorder`; `child` runs and samples
//! the server; `verdict` judges; `report` writes docs/soak/soak-<S>s.md and
//! the CSVs that scripts/soak-plot.sh draws. Exits 1 when a criterion fails.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Parser;
use dronedar_server::proto;

mod abuse;
mod child;
mod mix;
mod record;
mod report;
mod streams;
mod unary;
mod verdict;

pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

#[derive(Parser)]
struct Args {
    /// Seconds of traffic after the capacity is measured.
    #[arg(long, env = "SOAK_S", default_value_t = 600)]
    seconds: u64,
    #[arg(long, default_value = "target/release/dronedar-server")]
    server: PathBuf,
    /// The model served: the shipped default.
    #[arg(long, default_value = "models/dronedar-default.onnx")]
    model: PathBuf,
    /// Fraction of the measured capacity offered.
    #[arg(long, default_value_t = 0.6)]
    load: f64,
    /// Seconds of warm-up (rounded up to whole minutes): the criteria start after it.
    #[arg(long, default_value_t = 60)]
    warmup_s: u64,
    /// Camera streams.
    #[arg(long, default_value_t = 4)]
    cameras: usize,
    /// Where the report and its CSVs go.
    #[arg(long, default_value = "docs/soak")]
    out: PathBuf,
}

/// `task`'s result, or `None` (and a failure recorded) when it has not
/// ended by `finish`.
async fn finish_by<T>(
    finish: Instant,
    mut task: tokio::task::JoinHandle<T>,
    rec: &record::Recorder,
    what: &str,
) -> Result<Option<T>, BoxError> {
    match tokio::time::timeout_at(finish.into(), &mut task).await {
        Ok(r) => Ok(Some(r?)),
        Err(_) => {
            task.abort();
            rec.failed(
                Instant::now(),
                format!("{what} still running a minute after the end"),
            );
            Ok(None)
        }
    }
}

/// Seconds between samples of the server process.
const SAMPLE_EVERY: Duration = Duration::from_secs(5);

#[tokio::main]
async fn main() -> Result<(), BoxError> {
    let a = Args::parse();
    let windows = verdict::Windows::new(a.seconds, a.warmup_s)?;
    if !(a.load > 0.0 && a.load < 1.0) {
        return Err(format!("--load {} must be within (0, 1)", a.load).into());
    }
    std::fs::create_dir_all("target/soak")?;
    let log = PathBuf::from(format!("target/soak/server-{}s.log", a.seconds));
    let mut server = child::Server::start(&a.server, &a.model, &log).await?;
    eprintln!(
        "soak: server pid {} on {}, log {}",
        server.pid,
        server.addr,
        log.display()
    );
    let info = child::connect(server.addr)
        .await?
        .get_model_info(proto::GetModelInfoRequest {})
        .await?
        .into_inner();
    let mix = Arc::new(mix::Mix::new(info.input_size)?);
    let mut channels = Vec::new();
    for _ in 0..4 {
        channels.push(child::connect(server.addr).await?);
    }

    let _ = unary::capacity(&channels, &mix, 16, 3.0).await?;
    let capacity = unary::capacity(&channels, &mix, 16, 15.0).await?;
    let offered = capacity * a.load;
    // Streams take a quarter of the offered load, at most 5 frames/s each.
    let fps = (offered * 0.25 / a.cameras as f64).min(5.0);
    let unary_rps = offered - fps * a.cameras as f64;
    eprintln!(
        "soak: capacity {capacity:.1} req/s; offering {unary_rps:.1} unary req/s and {} streams at {fps:.2} fps for {} s",
        a.cameras, a.seconds
    );

    let t0 = Instant::now();
    let until = t0 + Duration::from_secs(a.seconds);
    let rec = Arc::new(record::Recorder::new(t0));
    let in_flight = ((unary_rps * 2.0) as usize).max(64);
    let unary = tokio::spawn(unary::open_loop(
        channels.clone(),
        mix.clone(),
        rec.clone(),
        unary_rps,
        until,
        in_flight,
    ));
    let cameras: Vec<_> = (0..a.cameras)
        .map(|i| {
            tokio::spawn(streams::camera(
                channels[i % channels.len()].clone(),
                mix.clone(),
                rec.clone(),
                i,
                fps,
                until,
            ))
        })
        .collect();
    let hostile = tokio::spawn(abuse::hostile_trickle(
        child::connect(server.addr).await?,
        mix::hostile(&mix),
        rec.clone(),
        Duration::from_secs(1),
        until,
    ));
    let droppers = tokio::spawn(abuse::droppers(
        server.addr,
        mix.clone(),
        rec.clone(),
        Duration::from_secs(5),
        until,
    ));
    let idle = tokio::spawn(abuse::idle(server.addr, 8, 4, until));

    let mut samples = Vec::new();
    let mut notes = Vec::new();
    let mut tick = tokio::time::interval(SAMPLE_EVERY);
    let mut died = None;
    while Instant::now() < until {
        tick.tick().await;
        if let Some(status) = server.exited() {
            died = Some(status);
            break;
        }
        match server.sample(t0.elapsed().as_secs_f64()).await {
            Ok(s) => samples.push(s),
            Err(e) => notes.push(format!(
                "a sample failed at {:.0} s: {e}",
                t0.elapsed().as_secs_f64()
            )),
        }
        if samples.len() % 12 == 0
            && let Some(s) = samples.last()
        {
            eprintln!(
                "soak: {:>5.0} s  RSS {:.1} MiB  fds {}  threads {}  series {}  connections {}  window {:.1} MiB",
                s.t_s,
                s.rss_kib as f64 / 1024.0,
                s.fds,
                s.threads,
                s.series,
                s.connections,
                s.window_bytes as f64 / 1048576.0
            );
        }
    }
    if let Some(status) = &died {
        rec.failed(
            Instant::now(),
            format!("the server exited during the soak ({status})"),
        );
    }
    // Each task ends by itself soon after `until`; one that does not is a
    // hung call, reported as a failure rather than a soak that never ends.
    let finish = until + Duration::from_secs(60);
    finish_by(finish, unary, &rec, "unary callers").await?;
    for c in cameras {
        finish_by(finish, c, &rec, "a camera stream").await?;
    }
    let hostile_wrong = finish_by(finish, hostile, &rec, "the hostile trickle")
        .await?
        .unwrap_or(1);
    finish_by(finish, droppers, &rec, "the droppers").await?;
    if let Some(n) = finish_by(finish, idle, &rec, "the idle connections").await? {
        notes.push(n);
    }
    tokio::time::sleep(SAMPLE_EVERY).await;
    if died.is_none()
        && let Ok(q) = server.sample(t0.elapsed().as_secs_f64()).await
    {
        notes.push(format!(
            "{:.0} s after the traffic stopped: RSS {:.1} MiB, {} fds, {} threads, {} series",
            SAMPLE_EVERY.as_secs_f64(),
            q.rss_kib as f64 / 1024.0,
            q.fds,
            q.threads,
            q.series
        ));
    }
    let exit = match died {
        Some(status) => Err(format!("died during the soak: {status}")),
        None => server
            .stop(Duration::from_secs(40))
            .await
            .map_err(|e| e.to_string()),
    };
    let minutes = rec.minutes();
    let checks = verdict::checks(&samples, &minutes, windows, hostile_wrong, &exit);
    let setup = report::Setup {
        seconds: a.seconds,
        model: a.model.display().to_string(),
        capacity_rps: capacity,
        load: a.load,
        unary_rps,
        cameras: a.cameras,
        fps,
        windows,
    };
    let md = report::write(
        &a.out,
        &setup,
        &checks,
        &samples,
        &minutes,
        &rec.messages(),
        &rec.tallies(),
        &notes,
    )?;
    println!("{md}");
    let (md_path, _, _) = report::paths(&a.out, a.seconds);
    eprintln!("wrote {}", md_path.display());
    if checks.iter().any(|c| !c.pass) {
        std::process::exit(1);
    }
    Ok(())
}
