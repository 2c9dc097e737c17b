//! `train`: fit a model on a crop cache, then test its best checkpoint.

use std::path::PathBuf;

use clap::Args;
use dronedar_core::span::check_span;
use dronedar_trainer::cache::CropCache;
use dronedar_trainer::dataset::Split;
use dronedar_trainer::model::Arch;
use dronedar_trainer::scoring;
use dronedar_trainer::train::provenance;
use dronedar_trainer::train::span::load_class_table;
use dronedar_trainer::train::{
    BoxJitter, CacheSource, Loss, Photometric, RangeScale, SpanMode, Spanned, Subset, TrainConfig,
};
use dronedar_trainer::{Error, Result};

#[derive(Args)]
pub(crate) struct TrainArgs {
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
    /// Train on a cache whose validation split is empty, keeping the last
    /// epoch (nothing to choose the best one on); without it such a cache
    /// is refused.
    #[arg(long)]
    no_validation: bool,
    /// Start over in a --run directory whose run was interrupted before
    /// its first epoch finished (its files are deleted; such a run with a
    /// resume state can also be continued with --resume); refused for a
    /// run with finished epochs.
    #[arg(long, conflicts_with = "resume")]
    restart: bool,
    /// resnet18, resnet34, resnet50, efficientnet-lite0 or ranger.
    #[arg(long)]
    arch: Option<String>,
    #[arg(long)]
    epochs: Option<usize>,
    #[arg(long)]
    batch_size: Option<usize>,
    #[arg(long)]
    lr: Option<f64>,
    /// huber (δ in feet, the paper's), mse, or log (Huber on log range).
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
    /// The anchored head: the MLP corrects a fitted pinhole prior within
    /// ±--anchor-bound in log range (not in the paper).
    #[arg(long)]
    anchored: bool,
    /// Bound of the anchored head's correction, in log units (default ln 3).
    #[arg(long)]
    anchor_bound: Option<f32>,
    /// With --anchored: the correction sees the box's aspect ratio but not
    /// its size, so it cannot learn the training set's range distribution.
    #[arg(long)]
    size_blind: bool,
    /// With --anchored: the correction sees the box's size but not its
    /// shape (aspect), which on the families set is an airframe cue that
    /// does not carry over to new airframes; with --size-blind, no box
    /// feature at all.
    #[arg(long)]
    aspect_blind: bool,
    /// Detector-like box jitter in training, CENTER,SIZE: σ of the box
    /// centre shift and of each edge's size change, as fractions of the box.
    #[arg(long, value_parser = parse_jitter)]
    box_jitter: Option<BoxJitter>,
    /// Photometric augmentation of the training crops (gain, contrast,
    /// blur, noise, JPEG re-encode) at the default strengths; a config
    /// file's `[augment]` table sets others.
    #[arg(long)]
    augment: bool,
    /// With --augment: the probability P that a training crop's colour
    /// channels are permuted, so paint stops naming an airframe.
    #[arg(long, requires = "augment", value_parser = parse_probability)]
    colour_swap: Option<f32>,
    /// Range-scale augmentation, P,MAX: each training sample is moved, with
    /// probability P, to up to MAX times its range (its box shrunk, its
    /// crop coarsened to match), within the training split's longest range.
    #[arg(long, value_parser = parse_range_scale)]
    range_scale: Option<RangeScale>,
    #[arg(long)]
    seed: Option<u64>,
    /// Backbone weights: torchvision-named safetensors for a ResNet, the
    /// file `scripts/efficientnet-lite0.sh` prints for efficientnet-lite0.
    #[arg(long)]
    init: Option<PathBuf>,
    /// With --anchored, where each training sample's anchor span comes
    /// from: none (one learned span, the default), class (its class's span
    /// from --class-table, by its airframe_class) or sample (its own true
    /// span_m). The span is fixed per sample; the export declares
    /// --prior-span-m and the server rescales from it.
    #[arg(long)]
    span_prior: Option<String>,
    /// The class table for --span-prior class: a TOML file whose
    /// [classes.<id>] entries have name, span_m and optionally span_spread
    /// (a server config will do; its other sections are ignored).
    #[arg(long)]
    class_table: Option<PathBuf>,
    /// With --span-prior class or sample: the span in metres the exported
    /// model assumes for every target and declares (a documented figure for
    /// the targets it will see); may be given to export instead.
    #[arg(long)]
    prior_span_m: Option<f64>,
    /// Hide the progress bar.
    #[arg(long)]
    quiet: bool,
}

/// `--loss` of `train` and `ablate`.
pub(crate) fn parse_loss(l: &str) -> Result<Loss> {
    match l {
        "huber" => Ok(Loss::Huber),
        "mse" => Ok(Loss::Mse),
        "log" => Ok(Loss::Log),
        other => Err(Error::Argument(format!(
            "--loss {other:?}: expected huber, mse or log"
        ))),
    }
}

/// `A,B`: two numbers, for the flags that take a pair; `what` names them
/// in the message.
fn parse_pair(s: &str, what: &str) -> std::result::Result<(f32, f32), String> {
    let parts: Vec<&str> = s.split(',').collect();
    let [a, b] = parts[..] else {
        return Err(format!("expected {what}, got {s:?}"));
    };
    let num = |v: &str| {
        v.trim()
            .parse::<f32>()
            .map_err(|e| format!("{v:?} is not a number: {e}"))
    };
    Ok((num(a)?, num(b)?))
}

fn parse_jitter(s: &str) -> std::result::Result<BoxJitter, String> {
    let (center_sigma, size_sigma) = parse_pair(s, "CENTER,SIZE (two fractions)")?;
    Ok(BoxJitter {
        center_sigma,
        size_sigma,
    })
}

fn parse_range_scale(s: &str) -> std::result::Result<RangeScale, String> {
    let (p, max_factor) = parse_pair(s, "P,MAX (a probability and a factor)")?;
    let rs = RangeScale { p, max_factor };
    rs.validate()?;
    Ok(rs)
}

/// The run's config from --config and the flags; the input size is the
/// cache's, set once it is open.
fn train_config(a: &TrainArgs) -> Result<TrainConfig> {
    let mut c = match &a.config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    if let Some(arch) = &a.arch {
        c.arch = Arch::from_name(arch).map_err(|e| Error::Argument(format!("--arch: {e}")))?;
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
    if a.anchored {
        c.anchored = true;
    }
    if let Some(b) = a.anchor_bound {
        c.anchor_bound = b;
    }
    if a.size_blind {
        c.size_blind = true;
    }
    if a.aspect_blind {
        c.aspect_blind = true;
    }
    if a.augment && c.augment.is_none() {
        c.augment = Some(Photometric::default());
    }
    if let (Some(p), Some(aug)) = (a.colour_swap, c.augment.as_mut()) {
        aug.colour_swap_p = p;
    }
    if a.box_jitter.is_some() {
        c.box_jitter = a.box_jitter;
    }
    if a.range_scale.is_some() {
        c.range_scale = a.range_scale;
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
    span_flags(a, &mut c)?;
    if c.epochs == 0 {
        return Err(Error::Argument(
            "--epochs 0: train at least one epoch (best.safetensors is written after each)".into(),
        ));
    }
    Ok(c)
}

/// `--span-prior`, `--class-table` and `--prior-span-m` into `c`, refused
/// by flag where they do not fit together (the configuration's own check
/// says the rest in its terms).
fn span_flags(a: &TrainArgs, c: &mut TrainConfig) -> Result<()> {
    if let Some(m) = &a.span_prior {
        c.span_prior = SpanMode::from_name(m, "--span-prior")?;
    }
    if let Some(path) = &a.class_table {
        if c.span_prior != SpanMode::Class {
            return Err(Error::Argument(format!(
                "--class-table {}: read only with --span-prior class",
                path.display()
            )));
        }
        c.classes = load_class_table(path, "--class-table")?.0;
    }
    if let Some(m) = a.prior_span_m {
        if c.span_prior.is_none() {
            return Err(Error::Argument(format!(
                "--prior-span-m {m}: only with --span-prior class or sample (without, the \
                 model learns its own span and declares it)"
            )));
        }
        check_span(m).map_err(|e| Error::Argument(format!("--prior-span-m {m}: {e}")))?;
        c.prior_span_m = Some(m);
    }
    if !c.span_prior.is_none() && !c.anchored {
        return Err(Error::Argument(format!(
            "--span-prior {}: needs --anchored (only the anchored head's answer is \
             proportional to a span)",
            c.span_prior.name()
        )));
    }
    if c.span_prior == SpanMode::Class && c.classes.is_empty() {
        return Err(Error::Argument(
            "--span-prior class: needs --class-table FILE ([classes.<id>] with name and span_m)"
                .into(),
        ));
    }
    Ok(())
}

fn parse_probability(s: &str) -> std::result::Result<f32, String> {
    match s.parse::<f32>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(format!("{s:?}: a probability in [0, 1]")),
    }
}

/// `Some(x)` as `x` to 2 decimals, `None` as `absent`.
fn or_absent(v: Option<f64>, absent: &str) -> String {
    v.map_or_else(|| absent.to_owned(), |x| format!("{x:.2}"))
}

/// The flags that shape a fresh run, which `--resume` (reading the run's
/// own config.toml) would otherwise ignore without a word.
fn given_config_flags(a: &TrainArgs) -> Vec<&'static str> {
    [
        ("--config", a.config.is_some()),
        ("--arch", a.arch.is_some()),
        ("--batch-size", a.batch_size.is_some()),
        ("--lr", a.lr.is_some()),
        ("--loss", a.loss.is_some()),
        ("--no-gate", a.no_gate),
        ("--uncertainty", a.uncertainty),
        ("--box-norm", a.box_norm),
        ("--anchored", a.anchored),
        ("--anchor-bound", a.anchor_bound.is_some()),
        ("--size-blind", a.size_blind),
        ("--aspect-blind", a.aspect_blind),
        ("--box-jitter", a.box_jitter.is_some()),
        ("--augment", a.augment),
        ("--colour-swap", a.colour_swap.is_some()),
        ("--range-scale", a.range_scale.is_some()),
        ("--seed", a.seed.is_some()),
        ("--init", a.init.is_some()),
        ("--span-prior", a.span_prior.is_some()),
        ("--class-table", a.class_table.is_some()),
        ("--prior-span-m", a.prior_span_m.is_some()),
    ]
    .into_iter()
    .filter_map(|(name, given)| given.then_some(name))
    .collect()
}

/// The `input_size` a `--config` file sets itself, if it does (it is
/// otherwise the cache's).
fn config_input_size(path: &std::path::Path) -> Result<Option<i64>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let value: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        Error::Config(format!("{}: {}", path.display(), e.message()))
    })?;
    Ok(value.get("input_size").and_then(toml::Value::as_integer))
}

/// What `--resume` is to do with `--epochs`, applied once the cache is
/// known to be the run's: the run's new epoch target, and what to say.
#[derive(Default)]
struct ResumePlan {
    epochs: Option<usize>,
    note: Option<String>,
}

/// Plans `--resume` with `--epochs`: extend the run's config to more
/// epochs, refuse fewer than it has finished, or say that a finished run
/// has nothing left to train.
fn resume_epochs(a: &TrainArgs) -> Result<ResumePlan> {
    let given = given_config_flags(a);
    if !given.is_empty() {
        return Err(Error::Argument(format!(
            "--resume continues {} with its own config.toml, so {} would be ignored; leave \
             {} out (only --epochs may be given, to train more epochs)",
            a.run.display(),
            given.join(", "),
            if given.len() == 1 { "it" } else { "them" }
        )));
    }
    let config_path = a.run.join(dronedar_trainer::train::config::CONFIG_FILE);
    let (Some(done), true) = (
        dronedar_trainer::train::epochs_done(&a.run),
        config_path.is_file(),
    ) else {
        // train::resume explains a folder without a run or a run without
        // a finished epoch.
        return Ok(ResumePlan::default());
    };
    let config = TrainConfig::load(&config_path)?;
    match a.epochs {
        Some(n) if n < done => Err(Error::Argument(format!(
            "--epochs {n}: run {} has already finished {done} epochs; give at least {done}",
            a.run.display()
        ))),
        Some(0) => Err(Error::Argument(format!(
            "--epochs 0: run {} has no finished epoch yet; give at least 1",
            a.run.display()
        ))),
        Some(n) if n != config.epochs => Ok(ResumePlan {
            epochs: Some(n),
            note: Some(format!(
                "--epochs {n}: run {} goes on to {n} epochs (it was set to {}, {done} done)",
                a.run.display(),
                config.epochs
            )),
        }),
        _ if done >= config.epochs => Ok(ResumePlan {
            epochs: None,
            note: Some(format!(
                "run {} has already finished its {done} epochs: nothing to train (give \
                 --epochs N with N > {done} to train more); testing its best checkpoint",
                a.run.display()
            )),
        }),
        _ => Ok(ResumePlan::default()),
    }
}

pub(crate) fn run(a: &TrainArgs) -> Result<()> {
    // Flags are checked before the cache is opened and verified.
    let (fresh, plan) = if a.resume {
        (None, resume_epochs(a)?)
    } else {
        (Some(train_config(a)?), ResumePlan::default())
    };
    let cache = CropCache::open(&a.cache)?;
    // Checked before any run file is written (the resume state of a fresh
    // run included), so a refused run leaves nothing behind.
    if cache.indices(Split::Val).is_empty() && !a.no_validation {
        return Err(Error::Data(format!(
            "{}: the cache has no validation samples, so no epoch can be chosen as the best \
             (the last would be kept without a word); prepare a root whose val/ split has \
             samples, or pass --no-validation to train without one",
            a.cache.display()
        )));
    }
    if a.resume && a.run.join(provenance::CACHE_FILE).is_file() {
        provenance::check_run_cache(
            &a.run,
            &cache.identity(),
            provenance::OtherCache::Refuse {
                hint: "resume on the run's cache, or train a new --run on this one",
            },
            "train --resume",
        )?;
    }
    if let Some(note) = &plan.note {
        outln!("{note}");
    }
    if let Some(n) = plan.epochs {
        let mut config =
            TrainConfig::load(&a.run.join(dronedar_trainer::train::config::CONFIG_FILE))?;
        config.epochs = n;
        config.save(&a.run)?;
    }
    if let Some(path) = &a.config
        && let Some(size) = config_input_size(path)?
        && size != i64::from(cache.input_size())
    {
        return Err(Error::Argument(format!(
            "--config {} sets input_size = {size}, but --cache {} holds {}² crops; remove \
             input_size from the config (the cache's is used), or prepare --size {size}",
            path.display(),
            a.cache.display(),
            cache.input_size()
        )));
    }
    // Ctrl-C from here on stops at the next batch and says how to resume.
    dronedar_trainer::train::interrupt::install().map_err(|e| Error::io(&a.run, e))?;
    if a.restart {
        if !dronedar_trainer::train::interrupted_before_first_epoch(&a.run) {
            let done = dronedar_trainer::train::epochs_done(&a.run)
                .map_or_else(String::new, |k| format!(" (it has {k} finished epochs)"));
            return Err(Error::Argument(format!(
                "--restart: {} is not a run interrupted before its first epoch finished{done}; \
                 resume it with --resume, or choose another --run",
                a.run.display()
            )));
        }
        std::fs::remove_dir_all(&a.run).map_err(|e| Error::io(&a.run, e))?;
        outln!("--restart: deleted the unfinished run {}", a.run.display());
    }
    let all = CacheSource { cache: &cache };
    let split = |s: Split| Subset {
        source: &all,
        indices: cache.indices(s),
    };
    let (tr, va, te) = (split(Split::Train), split(Split::Val), split(Split::Test));
    // The test split is scored after training as validation is during it,
    // each sample on its span under the run's span prior: a test sample
    // without one is said now, not after the training.
    let run_config = match &fresh {
        Some(c) => Some(c.clone()),
        None => {
            let path = a.run.join(dronedar_trainer::train::config::CONFIG_FILE);
            path.is_file()
                .then(|| TrainConfig::load(&path))
                .transpose()?
        }
    };
    if let Some(c) = &run_config {
        Spanned::new(&c.span_setting()?, &te, "test")?;
    }
    outln!(
        "cache {}: {} train, {} val, {} test samples at {}²",
        a.cache.display(),
        tr.indices.len(),
        va.indices.len(),
        te.indices.len(),
        cache.input_size()
    );
    let summary = match fresh {
        None => dronedar_trainer::train::resume(&a.run, &tr, &va)?,
        Some(mut config) => {
            config.input_size = cache.input_size();
            dronedar_trainer::train::run(&config, &tr, &va, &a.run)?
        }
    };
    let best = match (summary.best_epoch, summary.best_val_mae) {
        (Some(epoch), Some(mae)) => format!(
            "best epoch {epoch}: validation MAE {mae:.2} ft, RMSE {} ft",
            or_absent(summary.best_val_rmse, "none")
        ),
        (epoch, _) => format!(
            "best epoch {}: no validation MAE (empty validation split; the last epoch is kept)",
            epoch.map_or_else(|| "none".to_owned(), |e| e.to_string())
        ),
    };
    let config = TrainConfig::load(&a.run.join("config.toml"))?;
    let spec = config.model_spec(cache.feature_dim());
    let model = dronedar_trainer::train::checkpoint::load_weights(
        spec,
        &a.run.join("best.safetensors"),
        &dronedar_trainer::model::device(),
    )?;
    let te = Spanned::new(&config.span_setting()?, &te, "test")?;
    let rows =
        dronedar_trainer::eval::evaluate(&model, &te, config.batch_size, &a.run.join("test"))?;
    // Printed once the test split's files are written: a closed stdout
    // ends the process at its print.
    outln!("{best}");
    outln!("{}", scoring::markdown(&[(spec.architecture(), rows)]));
    Ok(())
}
