//! `compare`: runs and the pinhole baseline side by side on one split.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use clap::Args;
use dronedar_core::features::BoxFeatureSet;
use dronedar_trainer::dataset::{Provenance, ReadOptions, Split};
use dronedar_trainer::eval::{self, Predictions};
use dronedar_trainer::train::provenance::{self, OtherCache};
use dronedar_trainer::train::{CacheSource, RunSummary, Subset, TrainConfig, checkpoint};
use dronedar_trainer::{Error, Result};

use super::pinhole::PinholePriorArgs;

#[derive(Args)]
pub(crate) struct CompareArgs {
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
    #[command(flatten)]
    prior: PinholePriorArgs,
    /// YOLO class that is a drone, for the pinhole's read of its root (as
    /// given to `prepare`).
    #[arg(long, default_value_t = 0)]
    drone_class: u32,
    /// Skip and count malformed label/CSV lines in the pinhole's root
    /// instead of failing (as `prepare --lenient` did).
    #[arg(long)]
    lenient: bool,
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
    /// Evaluate a run on the cache --caches finds even when it is not the
    /// one the run was trained on (said loudly); `DIR@CACHE_DIR` asks for
    /// another cache for one run.
    #[arg(long)]
    other_cache: bool,
}

/// A `--run` value: its label, run directory and cache directories.
struct RunArg {
    label: Option<String>,
    dir: PathBuf,
    caches: Vec<PathBuf>,
    /// Given as `DIR@CACHE_DIR`: another cache on purpose.
    explicit_cache: bool,
}

fn parse_run(r: &str, caches: &[PathBuf]) -> Result<RunArg> {
    let (label, rest) = match r.split_once('=') {
        Some((l, d)) => (Some(l.to_owned()), d),
        None => (None, r),
    };
    // `DIR@CACHES` evaluates this run on another dataset's caches (a
    // model trained on one camera, tested on another).
    let (dir, caches, explicit_cache) = match rest.rsplit_once('@') {
        Some((d, c)) => (PathBuf::from(d), vec![PathBuf::from(c)], true),
        None => (PathBuf::from(rest), caches.to_vec(), false),
    };
    if caches.is_empty() {
        return Err(Error::Argument(format!(
            "--run {r}: no cache directory; give --caches DIR or {rest}@CACHE_DIR"
        )));
    }
    Ok(RunArg {
        label,
        dir,
        caches,
        explicit_cache,
    })
}

/// Labels for the rows: the given ones must differ; a default (the
/// architecture) shared with another row gets the run directory's name,
/// then a number, so that no two rows (nor their predictions files) share
/// one.
fn unique_labels(
    given: &[Option<String>],
    defaults: &[String],
    dirs: &[PathBuf],
) -> Result<Vec<String>> {
    let mut seen = HashSet::new();
    for l in given.iter().flatten() {
        if l == "pinhole" || !seen.insert(l.clone()) {
            return Err(Error::Argument(format!(
                "--run label {l:?} is given twice (or is the pinhole row's); labels must be unique"
            )));
        }
    }
    let mut out = Vec::with_capacity(given.len());
    for (i, g) in given.iter().enumerate() {
        let label = match g {
            Some(l) => l.clone(),
            None => {
                let base = &defaults[i];
                let clash = |l: &str| {
                    seen.contains(l)
                        || given
                            .iter()
                            .zip(defaults)
                            .enumerate()
                            .any(|(j, (g, d))| j != i && g.is_none() && d == l)
                };
                if !clash(base) {
                    base.clone()
                } else {
                    let dir = dirs[i]
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default();
                    let named = format!("{base} {dir}");
                    let mut label = named.clone();
                    let mut k = 2;
                    while seen.contains(&label) {
                        label = format!("{named} #{k}");
                        k += 1;
                    }
                    label
                }
            }
        };
        seen.insert(label.clone());
        out.push(label);
    }
    Ok(out)
}

pub(crate) fn run(a: &CompareArgs) -> Result<()> {
    // Every argument is refused here, before a dataset or cache is read.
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
    let prior = a.prior.options()?;
    if a.pinhole.is_none() && prior != Default::default() {
        return Err(Error::Argument(
            "--span-m, --focal-px and --hfov-deg set the pinhole row: give --pinhole ROOT".into(),
        ));
    }
    if a.pinhole.is_none() && (a.lenient || a.drone_class != 0) {
        return Err(Error::Argument(
            "--lenient and --drone-class read the pinhole's dataset: give --pinhole ROOT".into(),
        ));
    }
    if !(a.bin_ft.is_finite() && a.bin_ft > 0.0) {
        return Err(Error::Argument("--bin-ft must be > 0".into()));
    }
    let runs = a
        .runs
        .iter()
        .map(|r| parse_run(r, &a.caches))
        .collect::<Result<Vec<_>>>()?;
    let font = eval::find_font(a.font.as_deref())?;
    // Read (and the pinhole's flags checked against the data) before any
    // model runs; the row itself waits for the runs' caches.
    let pinhole = match &a.pinhole {
        Some(root) => {
            let read = ReadOptions {
                drone_class: a.drone_class,
                lenient: a.lenient,
            };
            let ds = super::read_root(root, &read)?;
            let train = ds
                .split(Split::Train)
                .map(|s| &s.samples[..])
                .unwrap_or_default();
            let span = prior.span_of(root, train)?;
            let data = ds.split(split).ok_or_else(|| {
                Error::Argument(format!("{}: no {} split", root.display(), split.name()))
            })?;
            let pred = prior.predict_ft(span, &data.samples)?;
            Some((root, span, data.samples.clone(), pred))
        }
        None => None,
    };
    let mut models = Vec::new();
    let mut notes: Vec<String> = Vec::new();
    // Provenance of the samples that every run's cache of the pinhole's
    // root holds on this split; `None` when no run uses such a cache.
    let mut in_caches: Option<HashSet<Provenance>> = None;
    let runs_empty = runs.is_empty();
    // Every run's files are read (and its labels settled) before any model
    // runs.
    let mut loaded = Vec::with_capacity(runs.len());
    for r in runs {
        let config = TrainConfig::load(&r.dir.join("config.toml"))?;
        let summary = RunSummary::load(&r.dir)?;
        let set = BoxFeatureSet::from_name(&summary.box_features)
            .map_err(|e| Error::Argument(format!("{}: {e}", r.dir.display())))?;
        let (cache_path, cache) =
            dronedar_trainer::cache::find_matching(&r.caches, config.input_size, set)?;
        let policy = if a.other_cache || r.explicit_cache {
            OtherCache::Allow
        } else {
            OtherCache::Refuse {
                hint: "give the run's cache directory (--caches, or DIR@CACHE_DIR for this \
                       run), or --other-cache to evaluate on this one anyway",
            }
        };
        provenance::check_run_cache(&r.dir, &cache.identity(), policy, "compare")?;
        loaded.push((r, config, summary, cache_path, cache));
    }
    let labels = unique_labels(
        &loaded
            .iter()
            .map(|(r, ..)| r.label.clone())
            .collect::<Vec<_>>(),
        &loaded
            .iter()
            .map(|(_, c, s, ..)| {
                BoxFeatureSet::from_name(&s.box_features)
                    .map(|set| c.model_spec(set.dim()).architecture())
                    .unwrap_or_else(|_| s.architecture.clone())
            })
            .collect::<Vec<_>>(),
        &loaded
            .iter()
            .map(|(r, ..)| r.dir.clone())
            .collect::<Vec<_>>(),
    )?;
    for ((run, config, summary, cache_path, cache), label) in loaded.into_iter().zip(labels) {
        let dir = run.dir;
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
        notes.push(format!(
            "{label}: {} {} samples from {}",
            part.indices.len(),
            split.name(),
            cache_path.display()
        ));
        let mut p = eval::predict_split(&label, &model, &part, config.batch_size)?;
        p.var_scale = summary.best_val_var_scale;
        models.push(p);
        if let Some(root) = &a.pinhole
            && same_root(cache.source_root(), root)
        {
            let ids: HashSet<Provenance> = part
                .indices
                .iter()
                .map(|&i| cache.get(i).provenance.clone())
                .collect();
            in_caches = Some(match in_caches {
                Some(prev) => prev.intersection(&ids).cloned().collect(),
                None => ids,
            });
        }
    }
    if let Some((root, span, samples, pred)) = pinhole {
        // The model rows score what their caches hold, which lacks the
        // frames `prepare --lenient` could not decode (and whatever else it
        // left out): the pinhole is scored on those samples only, so that
        // every row covers the same drones.
        let keep: Vec<bool> = samples
            .iter()
            .map(|s| {
                in_caches
                    .as_ref()
                    .is_none_or(|ids| ids.contains(&s.provenance))
            })
            .collect();
        let n = keep.iter().filter(|&&k| k).count();
        let whose = match &in_caches {
            Some(_) => format!(", those in the runs' caches ({} not)", samples.len() - n),
            None if !runs_empty => {
                ", every one read (no run's cache was prepared from this root)".to_owned()
            }
            None => String::new(),
        };
        notes.push(format!(
            "pinhole: {n} {} samples from {}{whose}, span {span:.4} m",
            split.name(),
            root.display()
        ));
        let kept = |v: Vec<f32>| -> Vec<f32> {
            v.into_iter()
                .zip(&keep)
                .filter_map(|(x, &k)| k.then_some(x))
                .collect()
        };
        models.insert(
            0,
            Predictions {
                label: "pinhole".into(),
                truth_ft: kept(samples.iter().map(|s| s.range_ft).collect()),
                pred_ft: kept(pred),
                log_var: None,
                var_scale: None,
            },
        );
    }
    let report = eval::write_report(&a.title, &models, a.bin_ft, &font, &a.out)?;
    // Printed once the report is written: a closed stdout ends the process
    // at its first print.
    for note in notes {
        outln!("{note}");
    }
    outln!("{}", report.markdown);
    for f in &report.files {
        outln!("wrote {}", f.display());
    }
    Ok(())
}

/// Whether a cache's recorded source root is `root` (spelled alike, or the
/// same directory once links and relative parts are resolved).
fn same_root(source: &Path, root: &Path) -> bool {
    source == root
        || matches!(
            (source.canonicalize(), root.canonicalize()),
            (Ok(a), Ok(b)) if a == b
        )
}
