//! `dronedar-train`: the command-line layer over the `dronedar_trainer`
//! library. Every subcommand parses its arguments, calls one library
//! function and prints what it returns.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use dronedar_core::features::BoxFeatureSet;
use dronedar_trainer::dataset::Split;
use dronedar_trainer::dataset::{self, ReadOptions, stats};
use dronedar_trainer::pinhole::{self, Pinhole};
use dronedar_trainer::synth::{self, SynthConfig};
use dronedar_trainer::{Error, Result};
use dronedar_trainer::{contact_sheet, metrics, prepare};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Parser)]
#[command(
    name = "dronedar-train",
    version,
    about = "Datasets, training, evaluation and export of DroneDAR range models"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate a synthetic long-range drone dataset in the LRDDv3 layout.
    Synth(SynthArgs),
    /// Look at a dataset.
    #[command(subcommand)]
    Data(DataCommand),
    /// Decode every frame once and write the memory-mapped crop cache(s).
    Prepare(PrepareArgs),
    /// The pinhole baseline (f_px × mean span / box width) per range regime.
    Pinhole(PinholeArgs),
    /// Train a model on a prepared crop cache, then evaluate it on the test split.
    Train(TrainArgs),
    /// Export a finished run's best checkpoint as ONNX for the server.
    Export(ExportArgs),
    /// Evaluate runs and the pinhole baseline side by side on one split:
    /// table, CSV, error-by-range plot.
    Compare(CompareArgs),
    /// Train and test every cell of a backbone × loss × size × gate grid
    /// and write one combined table (resumable: finished cells are reused).
    Ablate(AblateArgs),
}

#[derive(Args)]
struct TrainArgs {
    /// A cache written by `prepare` (DIR/crops_<size>.ddc).
    #[arg(long)]
    cache: PathBuf,
    /// Run directory (created); with --resume, an existing run.
    #[arg(long)]
    run: PathBuf,
    /// TOML training config; flags below override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Continue the run in --run from its last epoch.
    #[arg(long)]
    resume: bool,
    /// resnet18, resnet34, resnet50 or ranger.
    #[arg(long)]
    arch: Option<String>,
    #[arg(long)]
    epochs: Option<usize>,
    #[arg(long)]
    batch_size: Option<usize>,
    #[arg(long)]
    lr: Option<f64>,
    /// huber or mse.
    #[arg(long)]
    loss: Option<String>,
    /// The paper's ungated ablation.
    #[arg(long)]
    no_gate: bool,
    /// Also train a `log_var` output (range variance) with a Gaussian NLL.
    #[arg(long)]
    uncertainty: bool,
    /// Log-standardise the box features inside the model (not in the paper).
    #[arg(long)]
    box_norm: bool,
    #[arg(long)]
    seed: Option<u64>,
    /// torchvision-named safetensors backbone weights.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Hide the progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Args)]
struct ExportArgs {
    /// A finished run directory.
    #[arg(long)]
    run: PathBuf,
    /// Output ONNX file.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value = "dronedar")]
    name: String,
    #[arg(long, default_value = "0.1.0")]
    version: String,
    /// Dataset description stored in the model's training summary.
    #[arg(long, default_value = "synthetic")]
    dataset: String,
    /// The run's crop cache: evaluate on its test split and record the
    /// test MAE/RMSE in the model's training summary.
    #[arg(long)]
    cache: Option<PathBuf>,
}

/// Full-split test figures of a run's best checkpoint, for the metadata.
fn test_metrics(
    run: &std::path::Path,
    cache: &std::path::Path,
) -> Result<dronedar_trainer::export::TestMetrics> {
    use dronedar_trainer::cache::CropCache;
    use dronedar_trainer::train::{CacheSource, Subset, TrainConfig, checkpoint};
    let config = TrainConfig::load(&run.join("config.toml"))?;
    let cache = CropCache::open(cache)?;
    if cache.input_size() != config.input_size {
        return Err(Error::Argument(format!(
            "--cache holds {}² crops but the run was trained at {}²",
            cache.input_size(),
            config.input_size
        )));
    }
    let all = CacheSource { cache: &cache };
    let test = Subset {
        source: &all,
        indices: cache.indices(Split::Test),
    };
    let spec = config.model_spec(cache.feature_dim());
    let model = checkpoint::load_weights(
        spec,
        &run.join("best.safetensors"),
        &dronedar_trainer::model::device(),
    )?;
    let p = dronedar_trainer::eval::predict_split("test", &model, &test, config.batch_size)?;
    let full = p.regimes()?.into_iter().next();
    match full {
        Some(metrics::RegimeMetrics {
            count,
            mae_ft: Some(mae_ft),
            rmse_ft: Some(rmse_ft),
            ..
        }) => Ok(dronedar_trainer::export::TestMetrics {
            samples: count,
            mae_ft,
            rmse_ft,
        }),
        _ => Err(Error::Argument("the cache has no test samples".into())),
    }
}

fn train_config(a: &TrainArgs, cache_size: u32) -> Result<dronedar_trainer::train::TrainConfig> {
    use dronedar_trainer::model::Arch;
    use dronedar_trainer::train::TrainConfig;
    let mut c = match &a.config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    c.input_size = cache_size;
    if let Some(arch) = &a.arch {
        c.arch = match arch.as_str() {
            "resnet18" => Arch::Resnet18,
            "resnet34" => Arch::Resnet34,
            "resnet50" => Arch::Resnet50,
            "ranger" => Arch::Ranger,
            other => {
                return Err(Error::Argument(format!(
                    "--arch {other:?}: expected resnet18, resnet34, resnet50 or ranger"
                )));
            }
        };
    }
    if let Some(l) = &a.loss {
        c.loss = parse_loss(l)?;
    }
    if a.no_gate {
        c.gate = false;
    }
    if a.uncertainty {
        c.uncertainty = true;
    }
    if a.box_norm {
        c.box_norm = true;
    }
    if let Some(v) = a.epochs {
        c.epochs = v;
    }
    if let Some(v) = a.batch_size {
        c.batch_size = v;
    }
    if let Some(v) = a.lr {
        c.lr = v;
    }
    if let Some(v) = a.seed {
        c.seed = v;
    }
    if a.init.is_some() {
        c.init.clone_from(&a.init);
    }
    if a.quiet {
        c.progress = false;
    }
    Ok(c)
}

fn train(a: &TrainArgs) -> Result<()> {
    use dronedar_trainer::cache::CropCache;
    use dronedar_trainer::train::{CacheSource, Subset};
    let cache = CropCache::open(&a.cache)?;
    let all = CacheSource { cache: &cache };
    let split = |s: Split| Subset {
        source: &all,
        indices: cache.indices(s),
    };
    let (tr, va, te) = (split(Split::Train), split(Split::Val), split(Split::Test));
    println!(
        "cache {}: {} train, {} val, {} test samples at {}²",
        a.cache.display(),
        tr.indices.len(),
        va.indices.len(),
        te.indices.len(),
        cache.input_size()
    );
    let summary = if a.resume {
        dronedar_trainer::train::resume(&a.run, &tr, &va)?
    } else {
        let config = train_config(a, cache.input_size())?;
        dronedar_trainer::train::run(&config, &tr, &va, &a.run)?
    };
    println!(
        "best epoch {:?}: validation MAE {:?} ft, RMSE {:?} ft",
        summary.best_epoch, summary.best_val_mae, summary.best_val_rmse
    );
    let config = dronedar_trainer::train::TrainConfig::load(&a.run.join("config.toml"))?;
    let spec = config.model_spec(cache.feature_dim());
    let model = dronedar_trainer::train::checkpoint::load_weights(
        spec,
        &a.run.join("best.safetensors"),
        &dronedar_trainer::model::device(),
    )?;
    let rows =
        dronedar_trainer::eval::evaluate(&model, &te, config.batch_size, &a.run.join("test"))?;
    println!("{}", metrics::markdown(&[(spec.architecture(), rows)]));
    Ok(())
}

#[derive(Args)]
struct AblateArgs {
    /// Directories holding the `prepare` caches for the grid's sizes.
    #[arg(long = "caches", required = true)]
    caches: Vec<PathBuf>,
    /// Output directory: one run directory per cell plus ablation.md/.csv.
    #[arg(long)]
    out: PathBuf,
    /// Backbones (resnet18, resnet34, resnet50, ranger), comma-separated.
    #[arg(long, default_value = "resnet18", value_delimiter = ',')]
    arch: Vec<String>,
    /// Losses (huber, mse), comma-separated.
    #[arg(long, default_value = "huber", value_delimiter = ',')]
    loss: Vec<String>,
    /// Input sizes, comma-separated.
    #[arg(long, default_value = "220", value_delimiter = ',')]
    size: Vec<u32>,
    /// Gate settings (gate, nogate), comma-separated.
    #[arg(long, default_value = "gate,nogate", value_delimiter = ',')]
    gate: Vec<String>,
    /// TOML training config for everything the grid does not vary.
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long)]
    epochs: Option<usize>,
    #[arg(long)]
    batch_size: Option<usize>,
    #[arg(long)]
    lr: Option<f64>,
    #[arg(long)]
    seed: Option<u64>,
    /// Hide the progress bars.
    #[arg(long)]
    quiet: bool,
}

fn parse_loss(l: &str) -> Result<dronedar_trainer::train::Loss> {
    use dronedar_trainer::train::Loss;
    match l {
        "huber" => Ok(Loss::Huber),
        "mse" => Ok(Loss::Mse),
        other => Err(Error::Argument(format!(
            "--loss {other:?}: expected huber or mse"
        ))),
    }
}

fn ablate(a: &AblateArgs) -> Result<()> {
    use dronedar_trainer::ablate::{self, Grid};
    use dronedar_trainer::model::Arch;
    let mut base = match &a.config {
        Some(p) => dronedar_trainer::train::TrainConfig::load(p)?,
        None => dronedar_trainer::train::TrainConfig::default(),
    };
    if let Some(v) = a.epochs {
        base.epochs = v;
    }
    if let Some(v) = a.batch_size {
        base.batch_size = v;
    }
    if let Some(v) = a.lr {
        base.lr = v;
    }
    if let Some(v) = a.seed {
        base.seed = v;
    }
    if a.quiet {
        base.progress = false;
    }
    let grid = Grid {
        archs: a
            .arch
            .iter()
            .map(|n| Arch::from_name(n))
            .collect::<Result<_>>()?,
        losses: a
            .loss
            .iter()
            .map(|l| parse_loss(l))
            .collect::<Result<_>>()?,
        sizes: a.size.clone(),
        gates: a
            .gate
            .iter()
            .map(|g| match g.as_str() {
                "gate" => Ok(true),
                "nogate" => Ok(false),
                other => Err(Error::Argument(format!(
                    "--gate {other:?}: expected gate or nogate"
                ))),
            })
            .collect::<Result<_>>()?,
    };
    let rows = ablate::run(&base, &grid, &a.caches, &a.out)?;
    println!("{}", metrics::markdown(&rows));
    println!("wrote {}", a.out.join("ablation.md").display());
    Ok(())
}

#[derive(Args)]
struct CompareArgs {
    /// A finished run directory, optionally labelled and optionally on its
    /// own cache directory: `[LABEL=]DIR[@CACHE_DIR]`; repeat.
    #[arg(long = "run")]
    runs: Vec<String>,
    /// Directory holding the `prepare` caches (`crops_<size>.ddc`); repeat
    /// when runs of different input sizes live in different ones.
    #[arg(long = "caches")]
    caches: Vec<PathBuf>,
    /// Also evaluate the pinhole baseline on this dataset root.
    #[arg(long)]
    pinhole: Option<PathBuf>,
    /// train, val or test.
    #[arg(long, default_value = "test")]
    split: String,
    /// Width of the range bins in the error-by-range plot.
    #[arg(long, default_value_t = 50.0)]
    bin_ft: f32,
    /// TrueType font for the plot (default: DejaVu Sans from the system).
    #[arg(long)]
    font: Option<PathBuf>,
    /// Title of the table and plot.
    #[arg(long, default_value = "Model comparison")]
    title: String,
    /// Output directory (results.md/.csv, error-by-range.png/.csv, predictions).
    #[arg(long)]
    out: PathBuf,
}

fn compare(a: &CompareArgs) -> Result<()> {
    use dronedar_trainer::eval::{self, Predictions};
    use dronedar_trainer::train::{CacheSource, RunSummary, Subset, TrainConfig, checkpoint};
    let split = Split::from_name(&a.split).ok_or_else(|| {
        Error::Argument(format!(
            "--split {:?}: expected train, val or test",
            a.split
        ))
    })?;
    if a.runs.is_empty() && a.pinhole.is_none() {
        return Err(Error::Argument(
            "give at least one --run or --pinhole".into(),
        ));
    }
    let font = eval::find_font(a.font.as_deref())?;
    let mut models = Vec::new();
    if let Some(root) = &a.pinhole {
        let ds = dataset::read_dataset(root, &ReadOptions::default())?;
        let train = ds
            .split(Split::Train)
            .map(|s| &s.samples[..])
            .unwrap_or_default();
        let span = Pinhole::mean_span_of(train).ok_or_else(|| {
            Error::Argument(format!(
                "{}: no span_m in the train metadata",
                root.display()
            ))
        })?;
        let data = ds.split(split).ok_or_else(|| {
            Error::Argument(format!("{}: no {} split", root.display(), split.name()))
        })?;
        let model = Pinhole {
            mean_span_m: span,
            focal_px: None,
        };
        models.push(Predictions {
            label: "pinhole".into(),
            truth_ft: data.samples.iter().map(|s| s.range_ft).collect(),
            pred_ft: data
                .samples
                .iter()
                .map(|s| model.predict_ft(s))
                .collect::<Result<_>>()?,
            log_var: None,
            var_scale: None,
        });
    }
    for r in &a.runs {
        let (label, rest) = match r.split_once('=') {
            Some((l, d)) => (Some(l.to_owned()), d),
            None => (None, r.as_str()),
        };
        // `DIR@CACHES` evaluates this run on another dataset's caches (a
        // model trained on one camera, tested on another).
        let (dir, caches) = match rest.rsplit_once('@') {
            Some((d, c)) => (PathBuf::from(d), vec![PathBuf::from(c)]),
            None => (PathBuf::from(rest), a.caches.clone()),
        };
        if caches.is_empty() {
            return Err(Error::Argument(format!(
                "--run {r}: no cache directory; give --caches DIR or {rest}@CACHE_DIR"
            )));
        }
        let config = TrainConfig::load(&dir.join("config.toml"))?;
        let summary = RunSummary::load(&dir)?;
        let set = BoxFeatureSet::from_name(&summary.box_features)
            .map_err(|e| Error::Argument(format!("{}: {e}", dir.display())))?;
        let (cache_path, cache) =
            dronedar_trainer::cache::find_matching(&caches, config.input_size, set)?;
        let all = CacheSource { cache: &cache };
        let part = Subset {
            source: &all,
            indices: cache.indices(split),
        };
        let spec = config.model_spec(cache.feature_dim());
        let model = checkpoint::load_weights(
            spec,
            &dir.join("best.safetensors"),
            &dronedar_trainer::model::device(),
        )?;
        let label = label.unwrap_or_else(|| spec.architecture());
        println!(
            "{label}: {} {} samples from {}",
            part.indices.len(),
            split.name(),
            cache_path.display()
        );
        let mut p = eval::predict_split(&label, &model, &part, config.batch_size)?;
        p.var_scale = summary.best_val_var_scale;
        models.push(p);
    }
    let report = eval::write_report(&a.title, &models, a.bin_ft, &font, &a.out)?;
    println!("{}", report.markdown);
    for f in &report.files {
        println!("wrote {}", f.display());
    }
    Ok(())
}

#[derive(Args)]
struct PinholeArgs {
    #[command(flatten)]
    read: ReadArgs,
    /// Prior drone span in metres (default: mean `span_m` of the train split).
    #[arg(long)]
    span_m: Option<f64>,
    /// Focal length in pixels for rows without `focal_px`.
    #[arg(long, conflicts_with = "hfov_deg")]
    focal_px: Option<f64>,
    /// Horizontal field of view, for rows without `focal_px`.
    #[arg(long)]
    hfov_deg: Option<f64>,
}

#[derive(Args)]
struct PrepareArgs {
    #[command(flatten)]
    read: ReadArgs,
    /// Run directory: crops_<size>.ddc per size, plus the read summary.
    #[arg(long)]
    out: PathBuf,
    /// Crop side(s) in pixels; repeat or comma-separate for several.
    #[arg(long = "size", default_value = "220", value_delimiter = ',')]
    sizes: Vec<u32>,
    /// Box feature set to compute (as named in model metadata).
    #[arg(long, default_value = "wh_area_aspect")]
    box_features: String,
}

#[derive(Args)]
struct SynthArgs {
    /// Output dataset root.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 40)]
    flights: u32,
    #[arg(long, default_value_t = 50)]
    frames_per_flight: u32,
    #[arg(long, default_value_t = 1920)]
    width: u32,
    #[arg(long, default_value_t = 1080)]
    height: u32,
    /// Horizontal field of view in degrees: one value for a fixed camera, or
    /// MIN,MAX to draw one per flight.
    #[arg(long, default_value = "50", value_delimiter = ',', num_args = 1..=2)]
    hfov_deg: Vec<f64>,
    /// Frame sizes to draw one per flight from, e.g. 1920x1080,3840x2160
    /// (overrides --width/--height).
    #[arg(long, value_delimiter = ',', value_parser = parse_size)]
    sizes: Vec<(u32, u32)>,
    /// Label-edge jitter (standard deviation as a fraction of box size).
    #[arg(long, default_value_t = 0.0)]
    box_noise: f64,
    /// Fraction of metadata rows written with a NaN distance.
    #[arg(long, default_value_t = 0.01)]
    nan_rate: f64,
}

#[derive(Args)]
struct ReadArgs {
    /// Dataset root (the directory holding train/, val/, test/, metadata/).
    root: PathBuf,
    /// YOLO class that is a drone.
    #[arg(long, default_value_t = 0)]
    drone_class: u32,
    /// Skip and count malformed label/CSV lines instead of failing.
    #[arg(long)]
    lenient: bool,
}

impl ReadArgs {
    fn options(&self) -> ReadOptions {
        ReadOptions {
            drone_class: self.drone_class,
            lenient: self.lenient,
        }
    }
}

#[derive(Subcommand)]
enum DataCommand {
    /// Per split: samples, drops per reason, range histogram, box sizes.
    Inspect {
        #[command(flatten)]
        read: ReadArgs,
        /// Directory to save the summary in (summary.txt, summary.json).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// A PNG of crops across the range spectrum (context and model crop).
    ContactSheet {
        #[command(flatten)]
        read: ReadArgs,
        /// Output PNG path.
        #[arg(long)]
        out: PathBuf,
        /// Number of crops.
        #[arg(long, default_value_t = 16)]
        count: usize,
        /// Side of each panel in pixels.
        #[arg(long, default_value_t = 112)]
        tile: u32,
    },
}

fn parse_size(s: &str) -> std::result::Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("{s:?} is not WIDTHxHEIGHT"))?;
    let side = |v: &str| {
        v.parse::<u32>()
            .map_err(|_| format!("{v:?} in {s:?} is not a pixel count"))
    };
    Ok((side(w)?, side(h)?))
}

fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    if let Ok(style) = ProgressStyle::with_template(
        "{msg} [{elapsed_precise}] {wide_bar} {pos}/{len} ({per_sec}, eta {eta})",
    ) {
        bar.set_style(style);
    }
    bar.set_message(what.to_owned());
    bar
}

fn save(dir: &std::path::Path, name: &str, text: &str) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|e| Error::io(&path, e))
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Synth(a) => {
            let hfov = match a.hfov_deg[..] {
                [x] => (x, x),
                [lo, hi] => (lo, hi),
                _ => return Err(Error::Argument("--hfov-deg takes one or two values".into())),
            };
            let cfg = SynthConfig {
                seed: a.seed,
                flights: a.flights,
                frames_per_flight: a.frames_per_flight,
                width: a.width,
                height: a.height,
                hfov_deg: hfov,
                frame_sizes: a.sizes.clone(),
                box_noise: a.box_noise,
                nan_rate: a.nan_rate,
                ..SynthConfig::default()
            };
            let bar = progress(
                u64::from(a.flights) * u64::from(a.frames_per_flight),
                "synth",
            );
            let report = synth::generate(&a.out, &cfg, Some(&bar))?;
            bar.finish_and_clear();
            let sizes: Vec<String> = if a.sizes.is_empty() {
                vec![format!("{}×{}", a.width, a.height)]
            } else {
                a.sizes.iter().map(|(w, h)| format!("{w}×{h}")).collect()
            };
            println!(
                "synth: {} frames ({}, {} flights, {} NaN-distance rows) in {:.1} s = {:.2} frames/s → {}",
                report.frames,
                sizes.join(" or "),
                a.flights,
                report.nan_rows,
                report.seconds,
                report.frames_per_second(),
                a.out.display()
            );
        }
        Command::Data(DataCommand::Inspect { read, out }) => {
            let ds = dataset::read_dataset(&read.root, &read.options())?;
            let st = stats::dataset_stats(&ds);
            let text = stats::render(&st);
            print!("{text}");
            if let Some(dir) = out {
                save(&dir, "summary.txt", &text)?;
                let json = serde_json::to_string_pretty(&st)
                    .map_err(|e| Error::Argument(e.to_string()))?;
                save(&dir, "summary.json", &json)?;
            }
        }
        Command::Prepare(a) => {
            let set = BoxFeatureSet::from_name(&a.box_features)
                .map_err(|e| Error::Argument(e.to_string()))?;
            let ds = dataset::read_dataset(&a.read.root, &a.read.options())?;
            let st = stats::dataset_stats(&ds);
            let text = stats::render(&st);
            print!("{text}");
            save(&a.out, "summary.txt", &text)?;
            let json =
                serde_json::to_string_pretty(&st).map_err(|e| Error::Argument(e.to_string()))?;
            save(&a.out, "summary.json", &json)?;
            let bar = progress(prepare::frame_count(&ds) as u64, "prepare");
            let report = prepare::prepare(&ds, &a.out, &a.sizes, set, Some(&bar))?;
            bar.finish_and_clear();
            for f in &report.files {
                println!("wrote {}", f.display());
            }
            println!(
                "prepare: {} frames, {} samples, sizes {:?} in {:.1} s = {:.2} frames/s",
                report.frames,
                report.samples,
                a.sizes,
                report.seconds,
                report.frames_per_second()
            );
        }
        Command::Train(a) => train(&a)?,
        Command::Compare(a) => compare(&a)?,
        Command::Ablate(a) => ablate(&a)?,
        Command::Export(a) => {
            let test = a
                .cache
                .as_deref()
                .map(|c| test_metrics(&a.run, c))
                .transpose()?;
            if let Some(t) = test {
                println!(
                    "test split: {} samples, MAE {:.2} ft, RMSE {:.2} ft",
                    t.samples, t.mae_ft, t.rmse_ft
                );
            }
            let c = dronedar_trainer::export::export_run(
                &a.run, &a.name, &a.version, &a.dataset, test, &a.out,
            )?;
            println!(
                "wrote {} ({} {}, {}², {})",
                a.out.display(),
                c.name,
                c.version,
                c.input_size,
                c.architecture
            );
        }
        Command::Pinhole(a) => {
            let ds = dataset::read_dataset(&a.read.root, &a.read.options())?;
            let train = ds
                .split(Split::Train)
                .map(|s| &s.samples[..])
                .unwrap_or_default();
            let span = a
                .span_m
                .or_else(|| Pinhole::mean_span_of(train))
                .ok_or_else(|| {
                    Error::Argument("no span_m in the train metadata; pass --span-m".into())
                })?;
            let mut rows = Vec::new();
            for split in [Split::Train, Split::Val, Split::Test] {
                let Some(data) = ds.split(split) else {
                    continue;
                };
                let focal = a.focal_px.or_else(|| {
                    let w = data.samples.first()?.frame.width;
                    a.hfov_deg.map(|h| pinhole::focal_from_hfov(w, h))
                });
                let model = Pinhole {
                    mean_span_m: span,
                    focal_px: focal,
                };
                rows.push((
                    format!("pinhole ({})", split.name()),
                    model.evaluate(&data.samples)?,
                ));
            }
            let title = format!(
                "Pinhole baseline, mean span {span:.4} m, {}",
                a.read.root.display()
            );
            print!("{title}\n\n{}", metrics::markdown(&rows));
        }
        Command::Data(DataCommand::ContactSheet {
            read,
            out,
            count,
            tile,
        }) => {
            let ds = dataset::read_dataset(&read.root, &read.options())?;
            let all: Vec<_> = ds.samples().cloned().collect();
            let picked = contact_sheet::pick_across_ranges(&all, count);
            contact_sheet::render(&picked, tile, 4, &out)?;
            let ranges: Vec<String> = picked
                .iter()
                .map(|s| format!("{:.0}", s.range_ft))
                .collect();
            println!(
                "contact sheet of {} crops (ranges ft: {}) → {}",
                picked.len(),
                ranges.join(", "),
                out.display()
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dronedar-train: {e}");
            ExitCode::FAILURE
        }
    }
}
