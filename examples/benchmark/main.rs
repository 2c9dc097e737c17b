//! The benchmark report: the model's raw onnxruntime ceiling, the server end
//! to end against that ceiling (a grid, one crop stage by stage, then the
//! two taking turns for the saturation ratio), full 4K JPEG frames split by
//! stage, overload at about 10× the admission limit, faults, hostile
//! clients beside normal ones, and the Python peer (pre-cut crops and 4K
//! frames). Everything is measured in one
//! run on this machine and printed as Markdown (and written to `--out`).
//!
//! ```sh
//! make bench   # = cargo run --release --example benchmark -- --out docs/BENCHMARKS.md --operations docs/OPERATIONS.md
//! ```
//!
//! The server runs in this process on 127.0.0.1:0, driven by this process's
//! own tonic clients (closed loop: each client sends its next request when
//! the last is answered), so server and load share the same cores, as they
//! would with any loopback load generator.
//!
//! Each report section is a module named for it (`ceiling`, `end_to_end`,
//! `stages`, `saturation`, `spinning`, `frames_4k`, `overload`, `faults`,
//! `peer`; the hostile clients' section is `../common/hostile_load.rs`).
//! Sections import the shared helpers (`raw`, `load`, `requests`, `stats`,
//! `host`); the helpers import no section, and no section another.

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Parser;
use dronedar_server::model;

#[path = "../common/inproc.rs"]
mod inproc;

use inproc::BoxError;

#[path = "../common/hostile_load.rs"]
mod hostile_load;

mod host;
mod load;
mod raw;
mod requests;
mod sizing;
mod stats;

mod ceiling;
mod end_to_end;
mod faults;
mod frames_4k;
mod header;
mod inline;
mod overload;
mod peer;
mod saturation;
mod spinning;
mod stages;

use requests::crop_request;
use sizing::Sizing;

#[derive(Parser, Clone)]
struct Args {
    /// The models measured, each through every per-model section, in this
    /// order: the shipped default (what `make run` serves) first, then the
    /// paper-head ResNet-18 at 220² that the report was first measured on.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "models/dronedar-default.onnx,models/dronedar-paper-r18-220.onnx"
    )]
    models: Vec<PathBuf>,
    /// The model the current section serves (one of `models`).
    #[arg(skip)]
    model: PathBuf,
    /// Also write the report here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace the sizing block (between its markers) of this file with
    /// the run's sizing summary: docs/OPERATIONS.md.
    #[arg(long)]
    operations: Option<PathBuf>,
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
    #[arg(long, value_delimiter = ',', value_parser = ["ceiling", "server", "stages", "saturation", "spinning", "4k", "overload", "faults", "hostile", "inline", "peer"])]
    only: Vec<String>,
}

impl Args {
    fn runs(&self, section: &str) -> bool {
        self.only.is_empty()
            || self.only.iter().any(|s| s == section)
            || (section == "ceiling" && self.only.iter().any(|s| s == "server"))
    }
}

/// The sections whose figures depend on the model served.
async fn per_model(md: &mut String, a: &Args) -> Result<Sizing, BoxError> {
    let name = a.model.display();
    let mut sizing = Sizing {
        model: name.to_string(),
        input_size: model::check(&a.model)?.contract.input_size,
        ..Default::default()
    };
    if a.runs("ceiling") {
        eprintln!("benchmark: {name}: model ceiling");
        let ceiling = ceiling::model_ceiling(md, a)?;
        sizing.ceiling_b1 = ceiling.iter().find(|c| c.batch == 1).map(|c| c.crops_per_s);
        sizing.ceiling_best = ceiling
            .iter()
            .max_by(|x, y| x.crops_per_s.total_cmp(&y.crops_per_s))
            .map(|c| (c.batch, c.crops_per_s));
        if a.runs("server") {
            eprintln!("benchmark: {name}: server end to end");
            sizing.grid = end_to_end::end_to_end(md, a, &ceiling).await?;
        }
    }
    if a.runs("stages") {
        eprintln!("benchmark: {name}: one crop, stage by stage");
        sizing.one_client = Some(stages::single_crop_stages(md, a).await?);
    }
    if a.runs("saturation") {
        eprintln!("benchmark: {name}: saturation, side by side");
        sizing.saturation = saturation::saturation(md, a).await?;
    }
    if a.runs("spinning") {
        eprintln!("benchmark: {name}: onnxruntime spinning");
        spinning::spinning(md, a).await?;
    }
    if a.runs("4k") {
        eprintln!("benchmark: {name}: 4K frames");
        frames_4k::frames_4k(md, a).await?;
    }
    if a.runs("overload") {
        eprintln!("benchmark: {name}: overload");
        overload::overload(md, a).await?;
    }
    if a.no_peer {
        writeln!(md, "## Python peer\n\nSkipped (`--no-peer`).\n")?;
    } else if a.runs("peer") {
        eprintln!("benchmark: {name}: Python peer");
        peer::peer(md, a).await?;
    }
    Ok(sizing)
}

/// The sections about the server's limits, measured on one model.
async fn once(md: &mut String, a: &Args) -> Result<(), BoxError> {
    if a.runs("faults") {
        eprintln!("benchmark: faults under load");
        faults::faults(md, a).await?;
    }
    if a.runs("hostile") {
        eprintln!("benchmark: hostile clients");
        let size = model::check(&a.model)?.contract.input_size;
        hostile_load::hostile(md, &a.model, &crop_request(size), a.seconds * 2.0).await?;
    }
    if a.runs("inline") {
        eprintln!("benchmark: inline preparation");
        inline::inline(md, &a.model, a.seconds).await?;
    }
    Ok(())
}

#[tokio::main]
async fn main() -> Result<(), BoxError> {
    let args = Args::parse();
    let mut md = String::new();
    header::header(&mut md, &args)?;
    let mut sizings = Vec::new();
    for (i, path) in args.models.iter().enumerate() {
        let a = Args {
            model: path.clone(),
            ..args.clone()
        };
        header::model_heading(&mut md, &a, i + 1)?;
        sizings.push(per_model(&mut md, &a).await?);
        // Faults, hostile clients and inline preparation measure the
        // server's own limits, not the model: once, on the first model.
        if i == 0 {
            once(&mut md, &a).await?;
        }
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let summary = sizing::summary(&sizings, cores)?;
    writeln!(md, "# Sizing summary\n\n{summary}")?;
    if let Some(ops) = &args.operations {
        sizing::splice(ops, &summary)?;
        eprintln!("wrote the sizing block of {}", ops.display());
    }
    println!("{md}");
    if let Some(out) = &args.out {
        std::fs::write(out, &md)?;
        eprintln!("wrote {}", out.display());
    }
    Ok(())
}
