//! The benchmark report: the model's raw onnxruntime ceiling, the server end
//! to end against that ceiling (a grid, one crop stage by stage, then the
//! two taking turns for the saturation ratio), full 4K JPEG frames split by
//! stage, overload at about 10× the admission limit, faults, hostile
//! clients beside normal ones, and the Python peer (pre-cut crops and 4K
//! frames). Everything is measured in one
//! run on this machine and printed as Markdown (and written to `--out`).
//!
//! ```sh
//! make bench        # = cargo run --release --example benchmark -- --out docs/BENCHMARKS.md
//! ```
//!
//! The server runs in this process on 127.0.0.1:0, driven by this process's
//! own tonic clients (closed loop: each client sends its next request when
//! the last is answered), so server and load share the same cores, as they
//! would with any loopback load generator.

use std::fmt::Write as _;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
use dronedar_server::proto::{
    self, Detection, EncodedImage, EstimateRequest, RawImage, estimate_request,
};
use dronedar_server::{Config, model};

#[path = "common/inproc.rs"]
mod inproc;

use inproc::{BoxError, Running, connect};

#[path = "common/hostile_load.rs"]
mod hostile_load;

#[derive(Parser)]
struct Args {
    /// The model served. Default: the paper-head ResNet-18 at 220², which
    /// docs/BENCHMARKS.md was measured with and whose frame-normalised box
    /// features the Python peer computes (the anchored default needs a
    /// focal length the benchmark's requests do not carry).
    #[arg(long, default_value = "models/dronedar-paper-r18-220.onnx")]
    model: PathBuf,
    /// Also write the report here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Seconds per measured cell.
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    #[arg(long, value_delimiter = ',', default_value = "1,4,8,16,32")]
    batches: Vec<usize>,
    #[arg(long, value_delimiter = ',', default_value = "1,4,8,16,64")]
    concurrency: Vec<usize>,
    /// 4K frames sent per box count.
    #[arg(long, default_value_t = 6)]
    frames: usize,
    /// Skip the Python peer (it needs python3 and PyPI).
    #[arg(long)]
    no_peer: bool,
    /// Max batch sizes of the side-by-side saturation rounds.
    #[arg(long, value_delimiter = ',', default_value = "4,16")]
    saturation_batches: Vec<usize>,
    /// Server runs per saturation batch size, each between two raw runs.
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// Run only these sections (a partial report, for iterating on one);
    /// `server` includes the ceiling it is a ratio to.
    #[arg(long, value_delimiter = ',', value_parser = ["ceiling", "server", "stages", "saturation", "spinning", "4k", "overload", "faults", "hostile", "peer"])]
    only: Vec<String>,
}

impl Args {
    fn runs(&self, section: &str) -> bool {
        self.only.is_empty()
            || self.only.iter().any(|s| s == section)
            || (section == "ceiling" && self.only.iter().any(|s| s == "server"))
    }
}

#[tokio::main]
async fn main() -> Result<(), BoxError> {
    let a = Args::parse();
    let mut md = String::new();
    header(&mut md, &a)?;
    if a.runs("ceiling") {
        eprintln!("benchmark: model ceiling");
        let ceiling = model_ceiling(&mut md, &a)?;
        if a.runs("server") {
            eprintln!("benchmark: server end to end");
            end_to_end(&mut md, &a, &ceiling).await?;
        }
    }
    if a.runs("stages") {
        eprintln!("benchmark: one crop, stage by stage");
        single_crop_stages(&mut md, &a).await?;
    }
    if a.runs("saturation") {
        eprintln!("benchmark: saturation, side by side");
        saturation(&mut md, &a).await?;
    }
    if a.runs("spinning") {
        eprintln!("benchmark: onnxruntime spinning");
        spinning(&mut md, &a).await?;
    }
    if a.runs("4k") {
        eprintln!("benchmark: 4K frames");
        frames_4k(&mut md, &a).await?;
    }
    if a.runs("overload") {
        eprintln!("benchmark: overload");
        overload(&mut md, &a).await?;
    }
    if a.runs("faults") {
        eprintln!("benchmark: faults under load");
        faults(&mut md, &a).await?;
    }
    if a.runs("hostile") {
        eprintln!("benchmark: hostile clients");
        let size = model::check(&a.model)?.contract.input_size;
        hostile_load::hostile(&mut md, &a.model, &crop_request(size), a.seconds * 2.0).await?;
    }
    if a.no_peer {
        writeln!(md, "## Python peer\n\nSkipped (`--no-peer`).\n")?;
    } else if a.runs("peer") {
        eprintln!("benchmark: Python peer");
        peer(&mut md, &a).await?;
    }
    println!("{md}");
    if let Some(out) = &a.out {
        std::fs::write(out, &md)?;
        eprintln!("wrote {}", out.display());
    }
    Ok(())
}

fn header(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let mem_gib = proc_kib("/proc/meminfo", "MemTotal:").map_or(0.0, |k| k as f64 / 1048576.0);
    let rev = std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        .unwrap_or_else(|| "unknown".into());
    // The report being rewritten does not make the tree dirty.
    let mut status = std::process::Command::new("git");
    status.args(["status", "--porcelain", "--untracked-files=no", "--", "."]);
    if let Some(out) = &a.out {
        status.arg(format!(":(exclude){}", out.display()));
    }
    let dirty = status.output().ok().is_some_and(|o| !o.stdout.is_empty());
    let rev = if dirty {
        format!("{rev} with uncommitted changes")
    } else {
        rev
    };
    let checked = model::check(&a.model)?;
    let c = &checked.contract;
    writeln!(md, "# DroneDAR benchmarks\n")?;
    writeln!(
        md,
        "Produced by `{}` at revision `{rev}`.\n",
        std::env::args().collect::<Vec<_>>().join(" ")
    )?;
    writeln!(
        md,
        "Machine: {cpu}, {cores} cores visible, {mem_gib:.0} GiB RAM; onnxruntime from `{}`, \
         CPU execution provider. Model: `{}` ({} {} {}, {}² crops).\n",
        std::env::var("ORT_DYLIB_PATH").unwrap_or_default(),
        a.model.display(),
        c.name,
        c.version,
        c.architecture,
        c.input_size
    )?;
    Ok(())
}

/// Batches of `b` ready tensors through `backend` for `seconds` (after
/// one warm-up run for the shape): crops/s and sorted batch latencies.
fn raw_run(
    backend: &mut dyn dronedar_server::backend::Backend,
    b: usize,
    size: usize,
    features: usize,
    seconds: f64,
) -> Result<(f64, Vec<Duration>), BoxError> {
    let crops: Vec<f32> = (0..b * 3 * size * size)
        .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    let feats: Vec<f32> = (0..b * features)
        .map(|i| 0.01 + (i % 7) as f32 * 0.003)
        .collect();
    backend.infer(b, &crops, &feats)?;
    let mut lat = Vec::new();
    let t = Instant::now();
    while lat.len() < 3 || t.elapsed().as_secs_f64() < seconds {
        let r = Instant::now();
        backend.infer(b, &crops, &feats)?;
        lat.push(r.elapsed());
    }
    let crops_per_s = (b * lat.len()) as f64 / t.elapsed().as_secs_f64();
    lat.sort();
    Ok((crops_per_s, lat))
}

/// The model in a session of its own with the server's settings
/// (`Config::default().model`), to run beside or between server runs.
fn raw_session(a: &Args) -> Result<(model::CheckedModel, model::LoadedModel), BoxError> {
    let checked = model::check(&a.model)?;
    let mut cfg = Config::default().model;
    cfg.path = a.model.clone();
    let loaded = model::load(&cfg, &checked)?;
    Ok((checked, loaded))
}

/// Per batch size: raw session crops/s.
struct Ceiling {
    batch: usize,
    crops_per_s: f64,
}

fn model_ceiling(md: &mut String, a: &Args) -> Result<Vec<Ceiling>, BoxError> {
    let checked = model::check(&a.model)?;
    let mut cfg = Config::default().model;
    cfg.path = a.model.clone();
    let mut loaded = model::load(&cfg, &checked)?;
    let backend = loaded
        .backends
        .first_mut()
        .ok_or("the model loaded no session")?;
    let s = checked.contract.input_size as usize;
    let f = checked.contract.box_features.dim();
    writeln!(
        md,
        "## Model ceiling (raw onnxruntime session, no server)\n"
    )?;
    writeln!(
        md,
        "One session with the server's settings (`Config::default().model`: {} intra-op threads = onnxruntime's default), \
         fed ready tensors.\n",
        cfg.intra_threads
    )?;
    writeln!(
        md,
        "Each batch size is measured twice, in two passes over all sizes, {:.1} s each; the ceiling is the \
         better pass (this machine's cores are shared with other tenants, and a ceiling must not be \
         understated). Latencies are from the better pass.\n",
        a.seconds
    )?;
    writeln!(
        md,
        "| batch | crops/s pass 1 | crops/s pass 2 | ceiling crops/s | batch latency p50 (ms) | p95 (ms) |"
    )?;
    writeln!(md, "| ---: | ---: | ---: | ---: | ---: | ---: |")?;
    let mut passes: Vec<Vec<(f64, Vec<Duration>)>> = Vec::new();
    for _ in 0..2 {
        let mut pass = Vec::new();
        for &b in &a.batches {
            pass.push(raw_run(backend.as_mut(), b, s, f, a.seconds)?);
        }
        passes.push(pass);
    }
    let mut out = Vec::new();
    for (k, &b) in a.batches.iter().enumerate() {
        let (p1, p2) = (&passes[0][k], &passes[1][k]);
        let best = if p1.0 >= p2.0 { p1 } else { p2 };
        writeln!(
            md,
            "| {b} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
            p1.0,
            p2.0,
            best.0,
            ms(pct(&best.1, 0.5)),
            ms(pct(&best.1, 0.95))
        )?;
        out.push(Ceiling {
            batch: b,
            crops_per_s: best.0,
        });
    }
    writeln!(md)?;
    Ok(out)
}

/// What a closed-loop run saw.
#[derive(Default)]
struct Load {
    ok: Vec<Duration>,
    shed: usize,
    other_errors: usize,
    wall: Duration,
}

impl Load {
    /// Answered requests per second.
    fn rate(&self) -> f64 {
        self.ok.len() as f64 / self.wall.as_secs_f64()
    }
}

/// `clients` closed-loop clients send `req` for `seconds`. After a shed
/// (RESOURCE_EXHAUSTED) a client backs off exponentially from `backoff`
/// (doubling to at most 64×, reset by a success), as gRPC clients do.
async fn closed_loop(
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

/// One detection with its own pre-cut crop (raw RGB at the model's size,
/// so no decoding: what a detector pipeline that cuts crops sends).
fn crop_request(size: u32) -> EstimateRequest {
    let data: Vec<u8> = (0..size * size * 3).map(|i| (i * 31 % 251) as u8).collect();
    EstimateRequest {
        camera_id: "bench".into(),
        frame_width: 3840,
        frame_height: 2160,
        detections: vec![Detection {
            detection_id: "0".into(),
            x_min: 1900.0,
            y_min: 1000.0,
            width: 48.0,
            height: 30.0,
            crop: Some(proto::Image {
                kind: Some(proto::image::Kind::Raw(RawImage {
                    width: size,
                    height: size,
                    format: proto::PixelFormat::Rgb8 as i32,
                    row_stride: 0,
                    data,
                })),
            }),
            ..Default::default()
        }],
        ..Default::default()
    }
}

async fn end_to_end(md: &mut String, a: &Args, ceiling: &[Ceiling]) -> Result<(), BoxError> {
    let size = model::check(&a.model)?.contract.input_size;
    let req = crop_request(size);
    writeln!(md, "## Server end to end, pre-cut crops\n")?;
    writeln!(
        md,
        "One detection per request with its own raw {size}×{size} RGB crop; `max_batch_size` = the batch column, \
         other settings default (`max_queue_delay_us` = {}). Ratio = server crops/s ÷ the raw session's crops/s at that batch size; \
         mean batch = what the batcher formed (from `dronedar_batch_size`).\n",
        Config::default().batching.max_queue_delay_us
    )?;
    writeln!(
        md,
        "| max batch | clients | crops/s | ratio to ceiling | mean batch | p50 (ms) | p95 (ms) | p99 (ms) | errors |"
    )?;
    writeln!(
        md,
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    let mut best = (0.0f64, 0.0f64);
    for c in ceiling {
        let server = Running::start(&a.model, |cfg| cfg.batching.max_batch_size = c.batch).await?;
        for &clients in &a.concurrency {
            let (s0, n0) = (
                server.metric("dronedar_batch_size_sum").await?,
                server.metric("dronedar_batch_size_count").await?,
            );
            let l = closed_loop(
                server.addr,
                clients,
                &req,
                a.seconds,
                Duration::from_millis(1),
            )
            .await?;
            let (s1, n1) = (
                server.metric("dronedar_batch_size_sum").await?,
                server.metric("dronedar_batch_size_count").await?,
            );
            let rate = l.rate();
            let ratio = rate / c.crops_per_s;
            if rate > best.0 {
                best.0 = rate;
            }
            writeln!(
                md,
                "| {} | {clients} | {rate:.1} | {ratio:.2} | {:.1} | {:.1} | {:.1} | {:.1} | {} |",
                c.batch,
                (s1 - s0) / (n1 - n0).max(1.0),
                ms(pct(&l.ok, 0.5)),
                ms(pct(&l.ok, 0.95)),
                ms(pct(&l.ok, 0.99)),
                l.shed + l.other_errors
            )?;
        }
        server.stop().await?;
    }
    best.1 = ceiling.iter().map(|c| c.crops_per_s).fold(0.0, f64::max);
    writeln!(
        md,
        "\nIn this grid: best server throughput {:.1} crops/s against the best raw ceiling {:.1} crops/s = {:.2} of the \
         ceiling, the two measured minutes apart; the next section measures the ratio with them taking turns.\n",
        best.0,
        best.1,
        best.0 / best.1
    )?;
    Ok(())
}

/// One client's sequential calls for `seconds`: per-call round trips and
/// the server's `timings`, summed by stage.
#[derive(Default)]
struct Stages {
    calls: usize,
    wall_s: f64,
    rtts: Vec<Duration>,
    rtt_ms: f64,
    decode_ms: f64,
    preprocess_ms: f64,
    queue_ms: f64,
    inference_ms: f64,
    total_ms: f64,
}

impl Stages {
    /// Calls for `seconds` and at least `min_calls` times, after one
    /// warm-up; every detection must be ranged.
    async fn measure(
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

    fn add(&mut self, o: &Self) {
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

/// Where one lone crop's time goes, stage by stage, for the default
/// config and the old one (a 2 ms queue delay), taking turns with the raw
/// session at batch 1 so all three see the same machine.
async fn single_crop_stages(md: &mut String, a: &Args) -> Result<(), BoxError> {
    const ROUNDS: usize = 3;
    const OLD_DELAY_US: u64 = 2000;
    let (checked, mut loaded) = raw_session(a)?;
    let backend = loaded
        .backends
        .first_mut()
        .ok_or("the model loaded no session")?;
    let (s, f) = (
        checked.contract.input_size as usize,
        checked.contract.box_features.dim(),
    );
    let req = crop_request(checked.contract.input_size);
    let default_delay = Config::default().batching.max_queue_delay_us;
    let servers = [
        Running::start(&a.model, |_| {}).await?,
        Running::start(&a.model, |c| c.server.inline_prepare_bytes = 0).await?,
        Running::start(&a.model, |c| c.batching.max_queue_delay_us = OLD_DELAY_US).await?,
    ];
    let mut raw_lat = Vec::new();
    let mut raw_rates = Vec::new();
    let mut sums = [Stages::default(), Stages::default(), Stages::default()];
    for _ in 0..ROUNDS {
        let (rate, lat) =
            tokio::task::block_in_place(|| raw_run(backend.as_mut(), 1, s, f, a.seconds))?;
        raw_rates.push(rate);
        raw_lat.extend(lat);
        for (sum, server) in sums.iter_mut().zip(&servers) {
            sum.add(&Stages::measure(server.addr, &req, a.seconds, 0).await?);
        }
    }
    for server in servers {
        server.stop().await?;
    }
    let raw = raw_lat.iter().map(|d| ms(*d)).sum::<f64>() / raw_lat.len().max(1) as f64;
    raw_lat.sort();
    let raw_p50 = ms(pct(&raw_lat, 0.5));
    let raw_rate = raw_rates.iter().sum::<f64>() / raw_rates.len() as f64;
    writeln!(
        md,
        "### One crop, stage by stage
"
    )?;
    writeln!(
        md,
        "One client, one pre-cut crop per call, calls back to back; {ROUNDS} rounds of {:.1} s in which the raw \
         session at batch 1 and the three configs take turns. Mean ms per call: round trip at the client; the \
         stages from the response's `timings` (decode = validating and copying the raw crop, preprocess = \
         resize and normalise into the tensor, queue = enqueued to its batch starting, inference = the \
         backend call); gRPC + transport = round trip − server total (protobuf, HTTP/2 and loopback, both \
         ends); handoffs = server total − the four stages (the batcher task, the model thread, the answer's \
         channel; by default a lone raw crop is prepared on the runtime, without the blocking pool: \
         `server.inline_prepare_bytes`). Raw = the raw session's mean batch-1 call in the same rounds. \
         crops/s ÷ raw: the client's calls per second against the raw session's batch-1 crops/s (mean of \
         its rounds); p50 against the raw session's batch-1 p50.\n",
        a.seconds
    )?;
    writeln!(
        md,
        "| config | calls | round trip | gRPC + transport | decode | preprocess | queue | inference | handoffs | server total | raw session | round trip − raw | crops/s, server / raw | ÷ raw | p50, server / raw |"
    )?;
    writeln!(
        md,
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    for (name, st) in [
        format!("default (`max_queue_delay_us` = {default_delay})"),
        "`inline_prepare_bytes` = 0 (the crop through the blocking pool, as before)".to_owned(),
        format!("`max_queue_delay_us` = {OLD_DELAY_US} (the old default)"),
    ]
    .iter()
    .zip(&mut sums)
    {
        st.rtts.sort();
        let n = st.calls.max(1) as f64;
        let rate = st.calls as f64 / st.wall_s.max(1e-9);
        let (rtt, total) = (st.rtt_ms / n, st.total_ms / n);
        let (dec, pre, q, inf) = (
            st.decode_ms / n,
            st.preprocess_ms / n,
            st.queue_ms / n,
            st.inference_ms / n,
        );
        writeln!(
            md,
            "| {name} | {} | {rtt:.2} | {:.2} | {dec:.2} | {pre:.2} | {q:.2} | {inf:.2} | {:.2} | {total:.2} | {raw:.2} | {:.2} | {rate:.1} / {raw_rate:.1} | **{:.3}** | {:.1} / {raw_p50:.1} |",
            st.calls,
            rtt - total,
            total - dec - pre - q - inf,
            rtt - raw,
            rate / raw_rate,
            ms(pct(&st.rtts, 0.5)),
        )?;
    }
    writeln!(md)?;
    Ok(())
}

/// Batch-size sum and count and inference seconds, as the server counts them.
async fn batch_metrics(server: &Running) -> Result<[f64; 3], BoxError> {
    let mut v = [0f64; 3];
    for (slot, name) in v.iter_mut().zip([
        "dronedar_batch_size_sum",
        "dronedar_batch_size_count",
        "dronedar_inference_seconds_sum",
    ]) {
        *slot = server.metric(name).await?;
    }
    Ok(v)
}

/// The saturation ratio with the raw session and the server taking turns
/// on the machine: raw, server, raw, server, …, raw. Each server run is
/// compared with the mean of the raw runs just before and after it, so a
/// neighbour's load that comes and goes (this host's cores are shared)
/// lands on both sides of the ratio instead of on one.
async fn saturation(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let (checked, mut loaded) = raw_session(a)?;
    let backend = loaded
        .backends
        .first_mut()
        .ok_or("the model loaded no session")?;
    let (s, f) = (
        checked.contract.input_size as usize,
        checked.contract.box_features.dim(),
    );
    let req = crop_request(checked.contract.input_size);
    let clients = a.concurrency.iter().copied().max().unwrap_or(64);
    writeln!(md, "## Saturation, side by side\n")?;
    writeln!(
        md,
        "The raw session (as in the ceiling table) and the server (max batch B, {clients} clients, pre-cut \
         crops, other settings default) take turns, {:.1} s each: raw, server, raw, …, raw, {} server runs \
         per B. Ratio = server crops/s ÷ the mean of the raw runs just before and after it, so both sides of \
         a ratio see the same machine. Model busy = the server's inference seconds ÷ the run's wall time \
         (`dronedar_inference_seconds`); ms per batch compares the server's mean inference call with the raw \
         run's median (raw batches are always full).\n",
        a.seconds, a.rounds
    )?;
    writeln!(
        md,
        "| max batch B | round | raw before (crops/s) | server (crops/s) | raw after (crops/s) | ratio | mean batch | model busy | ms per batch, server / raw | server p99 (ms) |"
    )?;
    writeln!(
        md,
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    let mut medians = Vec::new();
    for &b in &a.saturation_batches {
        let server = Running::start(&a.model, |cfg| cfg.batching.max_batch_size = b).await?;
        // Warm the server's session for this batch shape.
        closed_loop(server.addr, clients, &req, 1.0, Duration::from_millis(1)).await?;
        let raw = |backend: &mut Box<dyn dronedar_server::backend::Backend>| {
            tokio::task::block_in_place(|| raw_run(backend.as_mut(), b, s, f, a.seconds))
        };
        let (mut before, _) = raw(backend)?;
        let mut ratios = Vec::new();
        for round in 1..=a.rounds {
            let m0 = batch_metrics(&server).await?;
            let l = closed_loop(
                server.addr,
                clients,
                &req,
                a.seconds,
                Duration::from_millis(1),
            )
            .await?;
            let m1 = batch_metrics(&server).await?;
            let batches = (m1[1] - m0[1]).max(1.0);
            let infer_s = m1[2] - m0[2];
            if l.shed + l.other_errors > 0 {
                return Err(format!(
                    "{} requests failed in a saturation run",
                    l.shed + l.other_errors
                )
                .into());
            }
            let (after, raw_lat) = raw(backend)?;
            let ratio = l.rate() / ((before + after) / 2.0);
            ratios.push(ratio);
            writeln!(
                md,
                "| {b} | {round} | {before:.1} | {:.1} | {after:.1} | {ratio:.3} | {:.1} | {:.0} % | {:.1} / {:.1} | {:.1} |",
                l.rate(),
                (m1[0] - m0[0]) / batches,
                100.0 * infer_s / l.wall.as_secs_f64(),
                1e3 * infer_s / batches,
                ms(pct(&raw_lat, 0.5)),
                ms(pct(&l.ok, 0.99)),
            )?;
            before = after;
        }
        server.stop().await?;
        ratios.sort_by(f64::total_cmp);
        medians.push((b, ratios[ratios.len() / 2], ratios[0]));
    }
    writeln!(md)?;
    for (b, median, min) in &medians {
        writeln!(
            md,
            "Max batch {b}: median ratio **{median:.2}** (lowest round {min:.2})."
        )?;
    }
    writeln!(md)?;
    Ok(())
}

async fn spinning(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let size = model::check(&a.model)?.contract.input_size;
    let req = crop_request(size);
    writeln!(md, "## onnxruntime intra-op spinning\n")?;
    writeln!(
        md,
        "`model.intra_op_spinning` on and off, otherwise default settings (the default is `{}`), \
         one pre-cut crop per request.\n",
        Config::default().model.intra_op_spinning
    )?;
    writeln!(
        md,
        "| spinning | clients | crops/s | p50 (ms) | p95 (ms) | p99 (ms) |"
    )?;
    writeln!(md, "| --- | ---: | ---: | ---: | ---: | ---: |")?;
    for spin in [true, false] {
        let server = Running::start(&a.model, |cfg| cfg.model.intra_op_spinning = spin).await?;
        for &clients in &a.concurrency {
            let l = closed_loop(
                server.addr,
                clients,
                &req,
                a.seconds,
                Duration::from_millis(1),
            )
            .await?;
            writeln!(
                md,
                "| {} | {clients} | {:.1} | {:.1} | {:.1} | {:.1} |",
                if spin { "on" } else { "off" },
                l.rate(),
                ms(pct(&l.ok, 0.5)),
                ms(pct(&l.ok, 0.95)),
                ms(pct(&l.ok, 0.99))
            )?;
        }
        server.stop().await?;
    }
    writeln!(md)?;
    Ok(())
}

/// A textured 3840×2160 frame as JPEGs (quality 90): edges and noise so
/// the entropy decoder has real work, as with a camera frame. One is
/// written by the image crate (no restart markers, like most files), one by
/// jpeg-encoder with a restart marker after every MCU row (as cameras and
/// MJPEG streams write them), which the server decodes by bands; the first
/// by skipping rows.
fn jpegs_4k() -> Result<[(&'static str, Vec<u8>); 2], BoxError> {
    let (w, h) = (3840u32, 2160u32);
    let mut state = 0x2545_f491_u32;
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        let n = (state & 31) as u8;
        let sky = (140 + y * 80 / h) as u8;
        let ridge = if (x / 7 + y / 5) % 97 < 3 { 60 } else { 0 };
        image::Rgb([
            sky.saturating_sub(ridge) + n,
            sky - 20 + n / 2,
            200u8.saturating_sub(ridge) + n / 3,
        ])
    });
    let mut plain = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut plain, 90).encode_image(&img)?;
    let mut banded = Vec::new();
    let mut enc = jpeg_encoder::Encoder::new(&mut banded, 90);
    // Quality 90 keeps 4:4:4, so MCUs are 8 px: 480 of them a row.
    enc.set_restart_interval(480);
    enc.encode(
        img.as_raw(),
        w as u16,
        h as u16,
        jpeg_encoder::ColorType::Rgb,
    )?;
    Ok([
        ("no restart markers", plain),
        ("restart marker every MCU row", banded),
    ])
}

/// Where the 4K section puts its 1–4 boxes of 48×30 px: across the middle
/// of the frame, or with the last box on the bottom edge. Without restart
/// markers every row above the lowest box must be entropy-decoded, so the
/// second is the worst case.
const PLACEMENTS: [(&str, [(f32, f32); 4]); 2] = [
    (
        "mid-frame",
        [
            (500.0, 900.0),
            (1200.0, 1000.0),
            (1900.0, 1100.0),
            (2600.0, 1200.0),
        ],
    ),
    (
        "bottom edge",
        [
            (500.0, 2130.0),
            (1200.0, 2030.0),
            (1900.0, 1930.0),
            (2600.0, 1830.0),
        ],
    ),
];

/// Crop-rect rows of `boxes` boxes at `placement`, as the server computes them.
fn box_rows(placement: &[(f32, f32); 4], boxes: usize) -> Result<Vec<(u32, u32)>, BoxError> {
    let frame = dronedar_core::geometry::FrameSize::new(3840, 2160)?;
    placement[..boxes]
        .iter()
        .map(|&(x, y)| {
            let r = dronedar_core::geometry::BoxPx {
                x_min: x,
                y_min: y,
                width: 48.0,
                height: 30.0,
            }
            .crop_rect(frame)?;
            Ok((r.y, r.y + r.height))
        })
        .collect()
}

/// Median milliseconds of `reps` calls of `f`.
fn median_ms(reps: usize, mut f: impl FnMut() -> Result<(), BoxError>) -> Result<f64, BoxError> {
    let mut took = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        f()?;
        took.push(t.elapsed());
    }
    took.sort();
    Ok(ms(pct(&took, 0.5)))
}

/// The decoders alone, on the same frames: whole (the image crate, which
/// the server used before, and libjpeg-turbo, what it uses now) against the
/// rows four boxes need.
fn decode_4k(md: &mut String, jpegs: &[(&str, Vec<u8>)], reps: usize) -> Result<(), BoxError> {
    use dronedar_core::{jpeg_bands::RestartIndex, jpeg_rows};
    const MAX: u64 = 1 << 26;
    writeln!(
        md,
        "Decoding alone (median of {reps} calls each, one thread, 4 boxes). Whole: the image crate \
         (zune-jpeg, SIMD; what the server ran before) and libjpeg-turbo built from source, {simd} \
         (what trainer and server decode JPEGs with now, so crops are the same pixels in both). Rows: \
         libjpeg-turbo skipping the rows between the boxes (`jpeg_rows`, every row above the lowest box is \
         still entropy-decoded), and for the restart-marker file the bands cut at its markers \
         (`jpeg_bands`, nothing else read).\n",
        simd = if jpeg_rows::SIMD {
            "with its SIMD (nasm found at build time)"
        } else {
            "without SIMD (no nasm at build time)"
        }
    )?;
    writeln!(
        md,
        "| JPEG | whole, image crate (ms) | whole, libjpeg-turbo (ms) | rows, mid-frame boxes (ms) | rows, bottom-edge boxes (ms) | gain vs whole image crate (mid / bottom) |"
    )?;
    writeln!(md, "| --- | ---: | ---: | ---: | ---: | ---: |")?;
    for (name, jpeg) in jpegs {
        let zune = median_ms(reps, || {
            std::hint::black_box(image::load_from_memory_with_format(
                jpeg,
                image::ImageFormat::Jpeg,
            )?);
            Ok(())
        })?;
        let turbo = median_ms(reps, || {
            std::hint::black_box(jpeg_rows::decode_whole(jpeg, MAX, &Default::default())?);
            Ok(())
        })?;
        let mut rows = [0f64; 2];
        for (slot, (_, placement)) in rows.iter_mut().zip(&PLACEMENTS) {
            let spans = box_rows(placement, 4)?;
            *slot = match RestartIndex::parse(jpeg) {
                Some(index) => median_ms(reps, || {
                    for (lo, hi) in index.covering_bands(spans.iter().copied()) {
                        std::hint::black_box(index.decode_band(lo, hi, MAX)?);
                    }
                    Ok(())
                })?,
                None => median_ms(reps, || {
                    std::hint::black_box(jpeg_rows::decode_spans(
                        jpeg,
                        &spans,
                        MAX,
                        &Default::default(),
                    )?);
                    Ok(())
                })?,
            };
        }
        writeln!(
            md,
            "| {name} | {zune:.1} | {turbo:.1} | {:.1} | {:.1} | {:.1}× / {:.1}× |",
            rows[0],
            rows[1],
            zune / rows[0],
            zune / rows[1]
        )?;
    }
    writeln!(md)?;
    Ok(())
}

/// One encoded frame with the first `boxes` boxes of `placement`.
fn frame_request(jpeg: &[u8], placement: &[(f32, f32); 4], boxes: usize) -> EstimateRequest {
    EstimateRequest {
        camera_id: "bench-4k".into(),
        image: Some(estimate_request::Image::Encoded(EncodedImage {
            data: jpeg.to_vec(),
        })),
        detections: placement[..boxes]
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| Detection {
                detection_id: i.to_string(),
                x_min: x,
                y_min: y,
                width: 48.0,
                height: 30.0,
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    }
}

async fn frames_4k(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let jpegs = jpegs_4k()?;
    writeln!(md, "## Full 4K JPEG frames\n")?;
    writeln!(
        md,
        "The same 3840×2160 frame as two quality-90 JPEGs: {}. 1–4 boxes of 48×30 px, spread across the \
         middle of the frame or reaching its bottom edge (the worst case without restart markers).\n",
        jpegs
            .iter()
            .map(|(name, j)| format!("{name} ({:.1} MB)", j.len() as f64 / 1e6))
            .collect::<Vec<_>>()
            .join(", "),
    )?;
    decode_4k(md, &jpegs, a.frames.max(5))?;
    let server = Running::start(&a.model, |_| {}).await?;
    let mut client = server.client().await?;
    writeln!(
        md,
        "Through the server: {} frames per row, one client, default settings. Mean server-side milliseconds \
         per frame from the response's `timings`; decode + preprocess is what the frame costs before the \
         model.\n",
        a.frames
    )?;
    writeln!(
        md,
        "| JPEG | boxes at | boxes | decode | preprocess | decode + preprocess | queue | inference | server total | client round trip |"
    )?;
    writeln!(
        md,
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    let cells = jpegs.iter().flat_map(|j| {
        PLACEMENTS
            .iter()
            .flat_map(move |p| (1..=4usize).map(move |b| (j, p, b)))
    });
    for ((name, jpeg), (at, placement), boxes) in cells {
        let req = frame_request(jpeg, placement, boxes);
        client.estimate(req.clone()).await?; // warm-up
        let mut sums = [0f64; 5];
        let mut rtt = 0f64;
        for _ in 0..a.frames {
            let t = Instant::now();
            let r = client.estimate(req.clone()).await?.into_inner();
            rtt += t.elapsed().as_secs_f64() * 1e3;
            if r.estimates
                .iter()
                .any(|e| e.status != proto::DetectionStatus::Ok as i32)
            {
                return Err("a 4K detection was not ranged".into());
            }
            let t = r.timings.unwrap_or_default();
            for (s, v) in sums.iter_mut().zip([
                t.decode_us,
                t.preprocess_us,
                t.queue_us,
                t.inference_us,
                t.total_us,
            ]) {
                *s += v as f64 / 1e3;
            }
        }
        let n = a.frames as f64;
        writeln!(
            md,
            "| {name} | {at} | {boxes} | {:.1} | {:.2} | **{:.1}** | {:.1} | {:.1} | {:.1} | {:.1} |",
            sums[0] / n,
            sums[1] / n,
            (sums[0] + sums[1]) / n,
            sums[2] / n,
            sums[3] / n,
            sums[4] / n,
            rtt / n
        )?;
    }
    writeln!(md)?;
    server.stop().await?;
    Ok(())
}

async fn overload(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let size = model::check(&a.model)?.contract.input_size;
    let req = crop_request(size);
    let limit = 16usize;
    let clients = 10 * limit;
    let server = Running::start(&a.model, |cfg| {
        cfg.batching.max_in_flight_crops = limit;
        cfg.batching.max_batch_size = 16;
        cfg.limits.max_detections = limit;
    })
    .await?;
    let rss_before = rss_mib();
    // Peak RSS while the overload runs, sampled every 100 ms.
    let peak = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let seconds = (a.seconds * 3.0).max(6.0);
    let sampler = {
        let peak = peak.clone();
        tokio::spawn(async move {
            let t = Instant::now();
            let mut thirds = Vec::new();
            loop {
                let r = rss_mib();
                peak.fetch_max(r as u64, std::sync::atomic::Ordering::Relaxed);
                if thirds.len() < 3
                    && t.elapsed().as_secs_f64() >= seconds * (thirds.len() + 1) as f64 / 3.0
                {
                    thirds.push(r);
                }
                if thirds.len() == 3 {
                    return thirds;
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
    };
    let l = closed_loop(
        server.addr,
        clients,
        &req,
        seconds,
        Duration::from_millis(5),
    )
    .await?;
    let thirds = sampler.await?;
    let rss_peak = peak.load(std::sync::atomic::Ordering::Relaxed);
    let in_flight_after = server.metric("dronedar_in_flight_crops").await?;
    server.stop().await?;
    writeln!(md, "## Overload\n")?;
    writeln!(
        md,
        "{clients} closed-loop clients (1 crop each) against `max_in_flight_crops` = {limit}, i.e. 10× the admission limit, \
         for {seconds:.0} s; a shed client backs off exponentially (5 ms doubling to 320 ms, reset on success) and retries. \
         RSS is this process's (server and clients), sampled every 100 ms; \"at thirds\" is the RSS after each third of the run.\n"
    )?;
    writeln!(
        md,
        "| answered | shed (RESOURCE_EXHAUSTED) | other errors | answered crops/s | p50 (ms) | p99 (ms) | max (ms) | RSS before / at thirds / peak (MiB) | in-flight after |"
    )?;
    writeln!(
        md,
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    writeln!(
        md,
        "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {rss_before:.0} / {:.0}, {:.0}, {:.0} / {rss_peak} | {in_flight_after} |\n",
        l.ok.len(),
        l.shed,
        l.other_errors,
        l.rate(),
        ms(pct(&l.ok, 0.5)),
        ms(pct(&l.ok, 0.99)),
        ms(l.ok.last().copied().unwrap_or_default()),
        thirds[0],
        thirds[1],
        thirds[2],
    )?;
    Ok(())
}

/// Tally of call outcomes by gRPC code.
#[derive(Default)]
struct Outcomes(std::collections::BTreeMap<String, usize>);

impl Outcomes {
    fn add(&mut self, r: &Result<(), tonic::Status>) {
        let k = match r {
            Ok(()) => "OK".to_owned(),
            Err(s) => format!("{:?}", s.code()),
        };
        *self.0.entry(k).or_default() += 1;
    }

    fn merge(&mut self, o: Outcomes) {
        for (k, v) in o.0 {
            *self.0.entry(k).or_default() += v;
        }
    }

    fn get(&self, k: &str) -> usize {
        self.0.get(k).copied().unwrap_or(0)
    }

    fn render(&self) -> String {
        self.0
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// The long form of the fault tests: deadlines that expire in the queue
/// and stream clients that vanish, both under load, then shutdown (the
/// path SIGTERM takes) with load still running.
async fn faults(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let size = model::check(&a.model)?.contract.input_size;
    let req = crop_request(size);
    let server = Running::start(&a.model, |_| {}).await?;
    let seconds = (a.seconds * 3.0).max(6.0);
    let until = Instant::now() + Duration::from_secs_f64(seconds);
    let dropped0 = server.metric("dronedar_dropped_total").await?;
    let mut tasks = Vec::new();
    // 8 clients with a 60 ms deadline (under this load the queue wait is
    // longer, so many expire in the queue), 8 without.
    for i in 0..16 {
        let mut c = server.client().await?;
        let req = req.clone();
        tasks.push(tokio::spawn(async move {
            let mut o = Outcomes::default();
            while Instant::now() < until {
                let mut r = tonic::Request::new(req.clone());
                if i % 2 == 0 {
                    r.set_timeout(Duration::from_millis(60));
                }
                o.add(&c.estimate(r).await.map(|_| ()));
            }
            o
        }));
    }
    // 4 stream clients that send 3 frames, read one answer and vanish.
    let mut vanished = Vec::new();
    for _ in 0..4 {
        let mut c = server.client().await?;
        let req = req.clone();
        vanished.push(tokio::spawn(async move {
            let mut n = 0usize;
            while Instant::now() < until {
                let (tx, rx) = tokio::sync::mpsc::channel(4);
                for _ in 0..3 {
                    let _ = tx.send(req.clone()).await;
                }
                if let Ok(r) = c
                    .estimate_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
                    .await
                {
                    let mut s = r.into_inner();
                    let _ = s.message().await;
                }
                n += 1;
            }
            n
        }));
    }
    let mut unary = Outcomes::default();
    for t in tasks {
        unary.merge(t.await?);
    }
    let mut streams = 0;
    for t in vanished {
        streams += t.await?;
    }
    // Give the batcher one window to see the last dead entries.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let in_flight = server.metric("dronedar_in_flight_crops").await?;
    let dropped = server.metric("dronedar_dropped_total").await? - dropped0;

    // Shutdown under load: 32 clients keep sending; stop after 2 s.
    let stop_at = Instant::now() + Duration::from_secs(2);
    let mut load = Vec::new();
    for _ in 0..32 {
        let mut c = server.client().await?;
        let req = req.clone();
        load.push(tokio::spawn(async move {
            let (mut before, mut after) = (Outcomes::default(), Outcomes::default());
            loop {
                let sent = Instant::now();
                let r = c.estimate(req.clone()).await.map(|_| ());
                let refused = r.is_err();
                if sent < stop_at {
                    before.add(&r);
                } else {
                    after.add(&r);
                }
                if refused && Instant::now() > stop_at {
                    return (before, after);
                }
            }
        }));
    }
    tokio::time::sleep_until(stop_at.into()).await;
    let t = Instant::now();
    server.stop().await?;
    let drained = t.elapsed();
    let (mut before, mut after) = (Outcomes::default(), Outcomes::default());
    for l in load {
        let (b, f) = l.await?;
        before.merge(b);
        after.merge(f);
    }
    writeln!(md, "## Faults under load\n")?;
    writeln!(
        md,
        "Default settings. For {seconds:.0} s: 16 unary clients (8 with a 60 ms deadline) and 4 stream \
         clients that send 3 frames, read one answer and drop the stream, over and over. Then 32 unary \
         clients, and after 2 s the server's shutdown (what SIGTERM triggers) with them still sending. \
         tonic reports a deadline that fires in the client as CANCELLED, one the server enforces as \
         DEADLINE_EXCEEDED; during the drain new calls are refused with UNAVAILABLE.\n"
    )?;
    writeln!(md, "| what | result |")?;
    writeln!(md, "| --- | --- |")?;
    writeln!(md, "| unary outcomes | {} |", unary.render())?;
    writeln!(md, "| streams abandoned mid-way | {streams} |")?;
    writeln!(
        md,
        "| crops dropped before inference (deadline or caller gone) | {dropped} |"
    )?;
    writeln!(md, "| in-flight crops afterwards | {in_flight} |")?;
    writeln!(md, "| calls sent before shutdown | {} |", before.render())?;
    writeln!(md, "| calls sent during the drain | {} |", after.render())?;
    writeln!(
        md,
        "| shutdown to `run` returning Ok | {:.0} ms |\n",
        drained.as_secs_f64() * 1e3
    )?;
    if before.get("OK") == 0 || in_flight != 0.0 {
        return Err("faults under load: nothing answered, or crops leaked".into());
    }
    Ok(())
}

/// The Python peer as a child process; killed on drop.
struct Peer {
    child: std::process::Child,
    addr: SocketAddr,
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Peer {
    async fn start(model: &std::path::Path) -> Result<Self, BoxError> {
        let setup = std::process::Command::new("bash")
            .arg("bench/peers/python/setup.sh")
            .stderr(std::process::Stdio::inherit())
            .output()?;
        if !setup.status.success() {
            return Err("bench/peers/python/setup.sh failed".into());
        }
        let python = String::from_utf8_lossy(&setup.stdout)
            .lines()
            .last()
            .ok_or("setup.sh printed no python")?
            .to_owned();
        // A free port: bind, read, release (the peer binds it right after).
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let child = std::process::Command::new(python)
            .args(["bench/peers/python/server.py", "--port", &port.to_string()])
            .arg("--model")
            .arg(model)
            .args(["--gen", ".cache/peer-gen"])
            .stdout(std::process::Stdio::null())
            .spawn()?;
        let peer = Self {
            child,
            addr: SocketAddr::from(([127, 0, 0, 1], port)),
        };
        let t = Instant::now();
        loop {
            if let Ok(mut c) = connect(peer.addr).await
                && c.estimate(crop_request(32)).await.is_ok()
            {
                break;
            }
            if t.elapsed() > Duration::from_secs(60) {
                return Err("the Python peer did not answer within 60 s".into());
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        Ok(peer)
    }
}

/// Pre-cut-crop rounds per client count, DroneDAR and the peer taking
/// turns; the median round is reported, so a neighbour's burst that lands
/// on one side of one round does not decide the ratio.
const PEER_ROUNDS: usize = 3;

/// `PEER_ROUNDS` rounds in which DroneDAR (`ours`) and the peer take
/// turns under the same load; sorted by ratio (ours ÷ peer), with every
/// round's ratio in run order as text.
async fn turns(
    ours: SocketAddr,
    theirs: SocketAddr,
    clients: usize,
    req: &EstimateRequest,
    seconds: f64,
) -> Result<(Vec<(f64, Load, Load)>, String), BoxError> {
    let mut rounds = Vec::new();
    for _ in 0..PEER_ROUNDS {
        let o = closed_loop(ours, clients, req, seconds, Duration::from_millis(1)).await?;
        let t = closed_loop(theirs, clients, req, seconds, Duration::from_millis(1)).await?;
        if o.other_errors + o.shed + t.other_errors + t.shed > 0 {
            return Err(format!(
                "{clients} clients: DroneDAR {} errors and {} shed, the peer {} errors and {} shed",
                o.other_errors, o.shed, t.other_errors, t.shed
            )
            .into());
        }
        rounds.push((o.rate() / t.rate().max(1e-9), o, t));
    }
    let each = rounds
        .iter()
        .map(|(r, _, _)| format!("{r:.2}"))
        .collect::<Vec<_>>()
        .join(" / ");
    rounds.sort_by(|x, y| x.0.total_cmp(&y.0));
    Ok((rounds, each))
}

async fn peer(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let size = model::check(&a.model)?.contract.input_size;
    let peer = Peer::start(&a.model).await?;
    let server = Running::start(&a.model, |_| {}).await?;
    // Same answers first: one frame with four boxes through both.
    let frame: Vec<u8> = (0..640u32 * 480 * 3)
        .map(|i| (i * 17 % 253) as u8)
        .collect();
    let probe = EstimateRequest {
        camera_id: "agree".into(),
        image: Some(estimate_request::Image::Raw(RawImage {
            width: 640,
            height: 480,
            format: proto::PixelFormat::Rgb8 as i32,
            row_stride: 0,
            data: frame,
        })),
        detections: (0..4)
            .map(|i| Detection {
                detection_id: i.to_string(),
                x_min: 37.3 + 120.0 * i as f32,
                y_min: 51.6 + 80.0 * i as f32,
                width: 20.5 + 9.0 * i as f32,
                height: 12.25 + 5.0 * i as f32,
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    };
    let ours = server
        .client()
        .await?
        .estimate(probe.clone())
        .await?
        .into_inner();
    let theirs = connect(peer.addr)
        .await?
        .estimate(probe)
        .await?
        .into_inner();
    let max_rel = ours
        .estimates
        .iter()
        .zip(&theirs.estimates)
        .map(|(o, t)| ((o.range_ft - t.range_ft) / o.range_ft).abs())
        .fold(0.0f32, f32::max);
    writeln!(md, "## Python peer\n")?;
    writeln!(
        md,
        "`bench/peers/python/server.py`: grpcio thread-pool server (8 workers), one onnxruntime 1.31.1 session, \
         NumPy + Pillow preprocessing with the same semantics; each request's crops run as one batch. \
         Same model, same load generator, same cores; at each client count the two take turns, \
         {PEER_ROUNDS} rounds of {:.1} s each, and the row shows the round with the median ratio. Agreement check: one 640×480 frame \
         with 4 fractional boxes through both gives a largest relative range difference of {max_rel:.1e}.\n",
        a.seconds
    )?;
    writeln!(
        md,
        "| clients | DroneDAR crops/s | p50 / p99 (ms) | Python peer crops/s | p50 / p99 (ms) | DroneDAR ÷ peer, each round | median |"
    )?;
    writeln!(md, "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")?;
    let req = crop_request(size);
    for &clients in &a.concurrency {
        let (rounds, each) = turns(server.addr, peer.addr, clients, &req, a.seconds).await?;
        let (ratio, o, t) = &rounds[rounds.len() / 2];
        writeln!(
            md,
            "| {clients} | {:.1} | {:.1} / {:.1} | {:.1} | {:.1} / {:.1} | {each} | **{ratio:.2}** |",
            o.rate(),
            ms(pct(&o.ok, 0.5)),
            ms(pct(&o.ok, 0.99)),
            t.rate(),
            ms(pct(&t.ok, 0.5)),
            ms(pct(&t.ok, 0.99)),
        )?;
    }
    writeln!(md)?;
    peer_frames(md, a, server.addr, peer.addr).await?;
    server.stop().await?;
    drop(peer);
    Ok(())
}

/// Mean server-side milliseconds per frame from `timings` over `n`
/// sequential calls: decode + preprocess, inference, total.
async fn frame_stages(
    addr: SocketAddr,
    req: &EstimateRequest,
    n: usize,
) -> Result<[f64; 3], BoxError> {
    let st = Stages::measure(addr, req, 0.0, n).await?;
    let per = st.calls.max(1) as f64;
    Ok([
        (st.decode_ms + st.preprocess_ms) / per,
        st.inference_ms / per,
        st.total_ms / per,
    ])
}

/// 4K frames through both servers: what a detector pipeline that sends
/// whole frames gets, where decoding is most of the work that is not the
/// model's.
async fn peer_frames(
    md: &mut String,
    a: &Args,
    ours: SocketAddr,
    theirs: SocketAddr,
) -> Result<(), BoxError> {
    const CLIENTS: [usize; 3] = [1, 4, 16];
    const BOXES: [usize; 2] = [1, 4];
    let jpegs = jpegs_4k()?;
    let (_, mid) = PLACEMENTS[0];
    writeln!(
        md,
        "### 4K frames

The 3840×2160 JPEGs of the 4K section, boxes mid-frame, one frame per request: the \
         peer decodes the whole frame with Pillow and crops it (what a user would write), DroneDAR decodes the \
         rows its boxes need. Closed-loop clients; per cell the two servers take turns, {PEER_ROUNDS} rounds \
         of {:.0} s each, and the row shows the round with the median ratio.\n",
        a.seconds
    )?;
    writeln!(
        md,
        "| JPEG | boxes | clients | DroneDAR frames/s | p50 / p99 (ms) | Python peer frames/s | p50 / p99 (ms) | DroneDAR ÷ peer |"
    )?;
    writeln!(
        md,
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    let mut stages = Vec::new();
    for (name, jpeg) in &jpegs {
        for boxes in BOXES {
            let req = frame_request(jpeg, &mid, boxes);
            for clients in CLIENTS {
                let (rounds, each) = turns(ours, theirs, clients, &req, a.seconds)
                    .await
                    .map_err(|e| format!("4K frames, {name}, {boxes} box(es): {e}"))?;
                let (ratio, o, t) = &rounds[rounds.len() / 2];
                writeln!(
                    md,
                    "| {name} | {boxes} | {clients} | {:.1} | {:.1} / {:.1} | {:.1} | {:.1} / {:.1} | {each} | **{ratio:.2}** |",
                    o.rate(),
                    ms(pct(&o.ok, 0.5)),
                    ms(pct(&o.ok, 0.99)),
                    t.rate(),
                    ms(pct(&t.ok, 0.5)),
                    ms(pct(&t.ok, 0.99)),
                )?;
            }
            let n = a.frames.max(3);
            stages.push((
                *name,
                boxes,
                frame_stages(ours, &req, n).await?,
                frame_stages(theirs, &req, n).await?,
            ));
        }
    }
    writeln!(
        md,
        "\nWhere a frame's server time goes, one client ({} sequential frames each, mean ms from each \
         server's `timings`; the peer's decode + preprocess is Pillow's decode, crop and resize and NumPy's \
         normalisation). Model share = inference ÷ server total.\n",
        a.frames.max(3)
    )?;
    writeln!(
        md,
        "| JPEG | boxes | DroneDAR decode + preprocess | inference | total | model share | peer decode + preprocess | inference | total | model share |"
    )?;
    writeln!(
        md,
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    for (name, boxes, o, t) in stages {
        writeln!(
            md,
            "| {name} | {boxes} | {:.1} | {:.1} | {:.1} | {:.0} % | {:.1} | {:.1} | {:.1} | {:.0} % |",
            o[0],
            o[1],
            o[2],
            100.0 * o[1] / o[2].max(1e-9),
            t[0],
            t[1],
            t[2],
            100.0 * t[1] / t[2].max(1e-9),
        )?;
    }
    writeln!(md)?;
    Ok(())
}

fn proc_kib(file: &str, key: &str) -> Option<u64> {
    std::fs::read_to_string(file)
        .ok()?
        .lines()
        .find(|l| l.starts_with(key))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn rss_mib() -> f64 {
    proc_kib("/proc/self/status", "VmRSS:").map_or(0.0, |k| k as f64 / 1024.0)
}

fn pct(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}
