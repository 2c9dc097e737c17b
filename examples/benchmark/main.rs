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

#[tokio::main]
async fn main() -> Result<(), BoxError> {
    let a = Args::parse();
    let mut md = String::new();
    header::header(&mut md, &a)?;
    if a.runs("ceiling") {
        eprintln!("benchmark: model ceiling");
        let ceiling = ceiling::model_ceiling(&mut md, &a)?;
        if a.runs("server") {
            eprintln!("benchmark: server end to end");
            end_to_end::end_to_end(&mut md, &a, &ceiling).await?;
        }
    }
    if a.runs("stages") {
        eprintln!("benchmark: one crop, stage by stage");
        stages::single_crop_stages(&mut md, &a).await?;
    }
    if a.runs("saturation") {
        eprintln!("benchmark: saturation, side by side");
        saturation::saturation(&mut md, &a).await?;
    }
    if a.runs("spinning") {
        eprintln!("benchmark: onnxruntime spinning");
        spinning::spinning(&mut md, &a).await?;
    }
    if a.runs("4k") {
        eprintln!("benchmark: 4K frames");
        frames_4k::frames_4k(&mut md, &a).await?;
    }
    if a.runs("overload") {
        eprintln!("benchmark: overload");
        overload::overload(&mut md, &a).await?;
    }
    if a.runs("faults") {
        eprintln!("benchmark: faults under load");
        faults::faults(&mut md, &a).await?;
    }
    if a.runs("hostile") {
        eprintln!("benchmark: hostile clients");
        let size = model::check(&a.model)?.contract.input_size;
        hostile_load::hostile(&mut md, &a.model, &crop_request(size), a.seconds * 2.0).await?;
    }
    if a.runs("inline") {
        eprintln!("benchmark: inline preparation");
        inline::inline(&mut md, &a.model, a.seconds).await?;
    }
    if a.no_peer {
        writeln!(md, "## Python peer\n\nSkipped (`--no-peer`).\n")?;
    } else if a.runs("peer") {
        eprintln!("benchmark: Python peer");
        peer::peer(&mut md, &a).await?;
    }
    println!("{md}");
    if let Some(out) = &a.out {
        std::fs::write(out, &md)?;
        eprintln!("wrote {}", out.display());
    }
    Ok(())
}
