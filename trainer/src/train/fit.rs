//! The training loop: Adam on Huber or MSE loss (plus a Gaussian NLL for
//! the `log_var` output of uncertainty models), per-epoch validation,
//! best-by-validation-MAE and last checkpoints, a JSON-lines metrics log and
//! resumption from a run directory.
//!
//! A run directory holds `config.toml` (with the git revision),
//! `cache.json` (the cache it trains on, [`super::provenance`]),
//! `metrics.jsonl` (one line per epoch), `best.safetensors`,
//! `last.safetensors`, `summary.json` and `resume/` (exact state). Every
//! file is replaced atomically ([`super::atomic`]), `resume/state.json`
//! last in an epoch. The resume state is first written before epoch 1
//! (the initial weights and an untouched Adam as "0 epochs done"), so a
//! run stopped inside its first epoch resumes too, running epoch 1 again
//! from the same start. A stop requested by Ctrl-C ([`super::interrupt`])
//! is taken between batches and after an epoch's files, and ends the run
//! with [`Error::Interrupted`], which names the command that resumes it.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::nn::loss::{HuberLossConfig, MseLoss, Reduction};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use super::config::{CONFIG_FILE, LOG_HUBER_DELTA, Loss, TrainConfig};
use super::data::{Batch, SampleSource, make_batch};
use super::predict::{mae_rmse, predict_all, targets};
use super::range_scale::RangeScale;
use super::{atomic, checkpoint, interrupt};
use crate::calibration::{self, LOG_VAR_MAX, LOG_VAR_MIN};
use crate::error::{Error, Result};
use crate::model::{RangeModel, device, init, train_device};

/// One epoch's line in `metrics.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    pub epoch: usize,
    pub train_loss: f64,
    pub train_mae: f64,
    pub val_mae: Option<f64>,
    pub val_rmse: Option<f64>,
    /// Mean Gaussian NLL on validation (uncertainty models), unscaled.
    #[serde(default)]
    pub val_nll: Option<f64>,
    pub best: bool,
    pub seconds: f64,
}

/// What a run ends with (also written as `summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub run_dir: PathBuf,
    pub architecture: String,
    pub train_samples: usize,
    pub val_samples: usize,
    pub epochs: Vec<EpochMetrics>,
    pub best_epoch: Option<usize>,
    pub best_val_mae: Option<f64>,
    pub best_val_rmse: Option<f64>,
    /// The validation variance multiplier of the best epoch
    /// ([`crate::calibration::variance_scale`]); uncertainty models only.
    #[serde(default)]
    pub best_val_var_scale: Option<f64>,
    /// The box feature set the model was trained on (metadata name).
    #[serde(default = "default_feature_set")]
    pub box_features: String,
    /// Smallest and largest finite training range (ft): exported so the
    /// server can refuse answers far outside what the model was fitted on.
    #[serde(default)]
    pub train_range_ft: Option<(f64, f64)>,
}

impl RunSummary {
    /// Reads `summary.json` of a finished run directory.
    pub fn load(run_dir: &Path) -> Result<Self> {
        let path = run_dir.join("summary.json");
        if !path.is_file() {
            return Err(Error::Config(unfinished(run_dir)));
        }
        let text = std::fs::read_to_string(&path).map_err(Error::io_at(&path))?;
        serde_json::from_str(&text).map_err(|e| Error::Checkpoint {
            path,
            reason: e.to_string(),
        })
    }
}

/// Why `run_dir` has no `summary.json`, and what to do: no run there, one
/// interrupted before its first epoch, or one stopped after some epochs.
fn unfinished(run_dir: &Path) -> String {
    let run = run_dir.display();
    if !run_dir.join(CONFIG_FILE).is_file() {
        return format!("{run} holds no run (no {CONFIG_FILE}); train one with `train --run`");
    }
    let state = run_dir.join("resume").join("state.json");
    let done = std::fs::read_to_string(&state)
        .ok()
        .and_then(|t| serde_json::from_str::<ResumeState>(&t).ok());
    let planned = TrainConfig::load(&run_dir.join(CONFIG_FILE)).map(|c| c.epochs);
    let of = planned.map_or_else(|_| String::new(), |n| format!(" of {n}"));
    match done {
        Some(st) if st.epochs_done == 0 => format!(
            "run {run} is not finished: it was stopped in epoch 1{of}, before any epoch \
             finished, so it has no best checkpoint yet (no summary.json); finish it with \
             `dronedar-train train --cache CACHE --run {run} --resume`"
        ),
        Some(st) => format!(
            "run {run} is not finished: it stopped after epoch {}{of} (no summary.json); \
             finish it with `dronedar-train train --cache CACHE --run {run} --resume` \
             (--epochs {} to end it there)",
            st.epochs_done, st.epochs_done
        ),
        None => format!(
            "run {run} was interrupted before its first epoch finished (no summary.json, no \
             resume state: it stopped before training began, or was written by a version \
             that saved none before epoch 1); start it over with `train --restart`"
        ),
    }
}

fn default_feature_set() -> String {
    dronedar_core::features::BoxFeatureSet::WhAreaAspect
        .name()
        .to_owned()
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct ResumeState {
    epochs_done: usize,
    best_epoch: Option<usize>,
    best_val_mae: Option<f64>,
    best_val_rmse: Option<f64>,
    #[serde(default)]
    best_val_var_scale: Option<f64>,
    history: Vec<EpochMetrics>,
}

/// The optimiser the paper uses, at its default settings.
pub fn optimizer() -> ModuleOptimizer {
    AdamConfig::new().init()
}

/// The configured loss of a batch's predictions.
pub fn loss(config: &TrainConfig, pred: Tensor<2>, target: Tensor<2>) -> Tensor<1> {
    match config.loss {
        Loss::Huber => {
            HuberLossConfig::new(config.huber_delta)
                .init()
                .forward(pred, target, Reduction::Mean)
        }
        Loss::Mse => MseLoss::new().forward(pred, target, Reduction::Mean),
        Loss::Log => HuberLossConfig::new(LOG_HUBER_DELTA).init().forward(
            pred.clamp_min(1e-3).log(),
            target.clamp_min(1e-3).log(),
            Reduction::Mean,
        ),
    }
}

/// Mean Gaussian negative log-likelihood (without the constant ½·ln 2π) of
/// `target` under N(`mean`, exp(`log_var`)). Callers pass a detached mean:
/// the variance head learns how wrong the range is without pulling the
/// range itself towards where errors are cheap to excuse.
pub fn gaussian_nll(mean: Tensor<2>, log_var: Tensor<2>, target: Tensor<2>) -> Tensor<1> {
    let lv = log_var.clamp(LOG_VAR_MIN, LOG_VAR_MAX);
    let r2 = (target - mean).powi_scalar(2);
    (lv.clone() + r2 * lv.neg().exp()).mul_scalar(0.5).mean()
}

/// One optimisation step (forward, backward, Adam). Returns the updated
/// model, the loss and the predictions.
pub fn train_step(
    config: &TrainConfig,
    model: RangeModel,
    optim: &mut ModuleOptimizer,
    batch: Batch,
) -> Result<(RangeModel, f64, Vec<f32>)> {
    let (pred, log_var) = model.forward_all(batch.crop, batch.bbox);
    let mut l = loss(config, pred.clone(), batch.range_ft.clone());
    if let Some(lv) = log_var {
        l = l + gaussian_nll(pred.clone().detach(), lv, batch.range_ft);
    }
    let grads = GradientsParams::from_grads(l.backward(), &model);
    let model = optim.step(config.lr, model, grads);
    let loss_value = scalar(l)?;
    let pred = pred
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| Error::Tensor(format!("{e:?}")))?;
    Ok((model, loss_value, pred))
}

fn scalar(t: Tensor<1>) -> Result<f64> {
    let v = t
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| Error::Tensor(format!("{e:?}")))?;
    v.first()
        .map(|&x| f64::from(x))
        .ok_or_else(|| Error::Tensor("empty loss".into()))
}

fn check_sources(
    config: &TrainConfig,
    train: &dyn SampleSource,
    val: &dyn SampleSource,
) -> Result<()> {
    for (name, s) in [("training", train), ("validation", val)] {
        if s.input_size() != config.input_size {
            return Err(Error::Config(format!(
                "the {name} set has {}² crops, the configuration asks for {}²",
                s.input_size(),
                config.input_size
            )));
        }
    }
    if train.is_empty() {
        return Err(Error::Data("the training set is empty".into()));
    }
    if train.box_features() != val.box_features() {
        return Err(Error::Data(
            "training and validation box feature sets differ".into(),
        ));
    }
    if config.range_scale.is_some() && train.box_px(0).is_none() {
        return Err(Error::Config(
            "range_scale needs each training box's size in pixels, which only a crop cache \
             (--cache) records"
                .into(),
        ));
    }
    Ok(())
}

/// Epochs a run has finished, from its resume state (`None` without one).
pub fn epochs_done(run_dir: &Path) -> Option<usize> {
    let text = std::fs::read_to_string(run_dir.join("resume").join("state.json")).ok()?;
    serde_json::from_str::<ResumeState>(&text)
        .ok()
        .map(|s| s.epochs_done)
}

/// Whether `run_dir` holds a run that never finished an epoch: its config
/// was written and either no resume state (it stopped before training
/// began, or was written by a version that saved no state before epoch 1)
/// or one of 0 epochs done (stopped inside epoch 1). A state file that
/// cannot be read is not taken for either.
pub fn interrupted_before_first_epoch(run_dir: &Path) -> bool {
    run_dir.join(CONFIG_FILE).is_file()
        && (!has_resume_state(run_dir) || epochs_done(run_dir) == Some(0))
}

/// Whether `run_dir` has a resume state (`resume/state.json`).
pub fn has_resume_state(run_dir: &Path) -> bool {
    run_dir.join("resume").join("state.json").is_file()
}

/// Trains a fresh model per `config` into `run_dir` (created; must not hold
/// a previous run).
pub fn run(
    config: &TrainConfig,
    train: &dyn SampleSource,
    val: &dyn SampleSource,
    run_dir: &Path,
) -> Result<RunSummary> {
    config.validate()?;
    check_sources(config, train, val)?;
    if interrupted_before_first_epoch(run_dir) {
        return Err(Error::Config(if has_resume_state(run_dir) {
            format!(
                "{} holds a run interrupted in its first epoch; continue it with --resume \
                 (epoch 1 runs again from its saved start), or train with --restart to \
                 start it over",
                run_dir.display()
            )
        } else {
            format!(
                "{} holds a run interrupted before its first epoch finished, with no resume \
                 state; delete it, or train with --restart to start it over",
                run_dir.display()
            )
        }));
    }
    if run_dir.join(CONFIG_FILE).exists() {
        return Err(Error::Config(format!(
            "{} already holds a run; resume it or choose another directory",
            run_dir.display()
        )));
    }
    std::fs::create_dir_all(run_dir).map_err(Error::io_at(run_dir))?;
    // The cache first: a run with a config always records its cache.
    if let Some(id) = train.cache_identity() {
        super::provenance::record_cache(run_dir, &id)?;
    }
    config.save(run_dir)?;
    let dev = train_device();
    dev.seed(config.seed);
    let spec = config.model_spec(train.box_features().dim());
    let mut model = RangeModel::new(spec, &dev)?;
    if let Some(path) = &config.init {
        init::load_init(&mut model, path)?;
    }
    if spec.box_norm {
        let mut all = Vec::with_capacity(train.len() * spec.box_features);
        for i in 0..train.len() {
            all.extend(train.features(i)?);
        }
        model.head = model.head.with_box_stats(&all, spec.box_features, &dev);
    }
    let train_truth = targets(train)?;
    if spec.anchored {
        model.head = anchor_head(config, model.head, train, &train_truth, &dev)?;
    } else if let Some(median) = median(&train_truth) {
        model.head = model.head.with_output_bias(median, &dev);
        // The spread about the starting output, as the starting variance.
        let finite = train_truth.iter().filter(|t| t.is_finite());
        let (n, sq) = finite.fold((0usize, 0f64), |(n, s), &t| {
            (n + 1, s + (f64::from(t) - f64::from(median)).powi(2))
        });
        let var = (sq / n.max(1) as f64).max(1.0);
        model.head = model.head.with_log_var_bias(var.ln() as f32, &dev);
    }
    let state = ResumeState {
        epochs_done: 0,
        best_epoch: None,
        best_val_mae: None,
        best_val_rmse: None,
        best_val_var_scale: None,
        history: Vec::new(),
    };
    // "0 epochs done", saved as each epoch's state is: the initial weights
    // (with BN statistics and head biases) and the untouched optimiser, so
    // that a stop inside epoch 1 leaves a run that resumes. The seeds of
    // epoch 1 (shuffle, jitter, augmentation) follow from the config and
    // the epoch number, and a resume reseeds the device as `dev.seed` did
    // above, so epoch 1 runs again from the same start.
    let optim = optimizer();
    save_state(run_dir, &model, &optim, &state)?;
    fit(config, train, val, run_dir, model, optim, state)
}

/// The resume state after `state.epochs_done` epochs: the model and Adam
/// files of that epoch, then `resume/state.json` naming them (each file
/// replaced atomically, the state last), then the older epochs' files go
/// and `metrics.jsonl` is rewritten from the state's history.
fn save_state(
    run_dir: &Path,
    model: &RangeModel,
    optim: &ModuleOptimizer,
    state: &ResumeState,
) -> Result<()> {
    let resume_dir = run_dir.join("resume");
    checkpoint::save_resume(model, optim, &resume_dir, state.epochs_done)?;
    write_json(&resume_dir.join("state.json"), state)?;
    checkpoint::remove_older_resume(&resume_dir, state.epochs_done);
    write_metrics(&run_dir.join("metrics.jsonl"), &state.history)
}

/// Starts an anchored head at the training set's least-squares pinhole
/// (so epoch 1 begins where geometry is) with the configured bound, and its
/// relative variance at the prior's residual spread.
fn anchor_head(
    config: &TrainConfig,
    mut head: crate::model::head::Head,
    train: &dyn SampleSource,
    truth: &[f32],
    dev: &Device,
) -> Result<crate::model::head::Head> {
    let mut rows = Vec::with_capacity(train.len());
    for (i, &t) in truth.iter().enumerate() {
        let f = train.features(i)?;
        if let [w, h, ..] = f[..] {
            rows.push((w, h, t));
        }
    }
    let (p, log_span, var) = crate::model::head::fit_prior(&rows).ok_or_else(|| {
        Error::Data("no training sample with a positive box and range to fit the prior".into())
    })?;
    if let Some(a) = &mut head.anchor {
        a.bound = burn::module::RunningState::new(Tensor::from_data(
            burn::tensor::TensorData::new(vec![config.anchor_bound], [1]),
            dev,
        ));
    }
    // Said once per run: the prior is half the model, and what it was fitted
    // to (`S` is a span in feet for angular features) is worth a line.
    eprintln!(
        "anchored prior: p = {p:.3} (width's share), S = {:.4} per unit box feature, \
         σ(ln r) about it {:.3}, correction bound ×{:.2}",
        log_span.exp(),
        var.sqrt(),
        config.anchor_bound.exp()
    );
    let lv = var.max(1e-4).ln() as f32;
    Ok(head.with_prior(p, log_span, dev).with_log_var_bias(lv, dev))
}

/// Continues the run in `run_dir` from its last completed epoch up to the
/// configured number of epochs.
pub fn resume(
    run_dir: &Path,
    train: &dyn SampleSource,
    val: &dyn SampleSource,
) -> Result<RunSummary> {
    if !run_dir.join(CONFIG_FILE).is_file() {
        return Err(Error::Config(format!(
            "{} holds no run to resume (no {CONFIG_FILE})",
            run_dir.display()
        )));
    }
    let config = TrainConfig::load(&run_dir.join(CONFIG_FILE))?;
    check_sources(&config, train, val)?;
    if let Some(id) = train.cache_identity() {
        super::provenance::check_run_cache(
            run_dir,
            &id,
            super::provenance::OtherCache::Refuse {
                hint: "resume on the run's cache, or train a new --run on this one",
            },
            "train --resume",
        )?;
    }
    let state_path = run_dir.join("resume").join("state.json");
    if !state_path.is_file() {
        return Err(Error::Config(format!(
            "run {} was interrupted before its first epoch finished and has no resume state \
             (no {}: it stopped before training began, or was written by a version that \
             saved none before epoch 1), so there is nothing to resume; delete it, or train \
             with --restart to start it over",
            run_dir.display(),
            state_path.display()
        )));
    }
    let text = std::fs::read_to_string(&state_path).map_err(Error::io_at(&state_path))?;
    let state: ResumeState = serde_json::from_str(&text).map_err(|e| Error::Checkpoint {
        path: state_path.clone(),
        reason: e.to_string(),
    })?;
    let dev = train_device();
    dev.seed(config.seed.wrapping_add(state.epochs_done as u64));
    let spec = config.model_spec(train.box_features().dim());
    let (model, optim) = checkpoint::load_resume(
        RangeModel::new(spec, &dev)?,
        optimizer(),
        &run_dir.join("resume"),
        state.epochs_done,
    )?;
    // The log is the state's history: lines of an epoch that was cut short
    // after its line was written (a hard kill) go.
    write_metrics(&run_dir.join("metrics.jsonl"), &state.history)?;
    fit(&config, train, val, run_dir, model, optim, state)
}

fn progress(config: &TrainConfig, len: usize, epoch: usize) -> ProgressBar {
    if !config.progress {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len as u64);
    if let Ok(style) =
        ProgressStyle::with_template("epoch {prefix} [{bar:30}] {pos}/{len} {elapsed}<{eta} {msg}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix(format!("{epoch}/{}", config.epochs));
    bar
}

fn fit(
    config: &TrainConfig,
    train: &dyn SampleSource,
    val: &dyn SampleSource,
    run_dir: &Path,
    mut model: RangeModel,
    mut optim: ModuleOptimizer,
    mut state: ResumeState,
) -> Result<RunSummary> {
    let dev = train_device();
    let eval_dev: Device = device();
    let spec = model.spec;
    let val_truth = targets(val)?;
    let train_range_ft = finite_span(&targets(train)?);
    // Range-scale augmentation moves samples no farther than the training
    // split's longest range, so it teaches nothing the data does not span.
    let longest_ft = train_range_ft.map_or(0.0, |(_, hi)| hi as f32);
    for epoch in state.epochs_done + 1..=config.epochs {
        let started = Instant::now();
        // The order depends only on seed and epoch, so a resumed run sees
        // the same batches as an uninterrupted one.
        let mut order: Vec<usize> = (0..train.len()).collect();
        order.shuffle(&mut StdRng::seed_from_u64(
            config.seed ^ (epoch as u64) << 32,
        ));
        // Dropout draws from the device's generator, which model set-up
        // (lazy parameter initialisation) also draws from; seeded here per
        // epoch, so that a resumed epoch, epoch 1 included, drops what an
        // uninterrupted run's would.
        dev.seed(config.seed.wrapping_add(epoch as u64) ^ 0xD20B_0D7E);
        let mut jitter_rng = StdRng::seed_from_u64(config.seed.wrapping_add(epoch as u64));
        let mut augment_rng =
            StdRng::seed_from_u64(config.seed.wrapping_add(epoch as u64) ^ 0xA5A5_5A5A);
        let mut scale_rng =
            StdRng::seed_from_u64(config.seed.wrapping_add(epoch as u64) ^ 0x5CA1_E0FF);
        let bar = progress(config, order.len(), epoch);
        let (mut loss_sum, mut abs_sum, mut seen, mut steps) = (0.0, 0.0, 0usize, 0usize);
        for chunk in order.chunks(config.batch_size) {
            if interrupt::requested() {
                bar.finish_and_clear();
                return Err(interrupted(
                    run_dir,
                    train,
                    config,
                    epoch,
                    state.epochs_done,
                ));
            }
            let mut samples = chunk
                .iter()
                .map(|&i| match config.box_jitter {
                    Some(j) => train.get_jittered(i, j, &mut jitter_rng),
                    None => train.get(i),
                })
                .collect::<Result<Vec<_>>>()?;
            if let Some(rs) = &config.range_scale {
                for (s, &i) in samples.iter_mut().zip(chunk) {
                    let px = train.box_px(i).ok_or_else(|| {
                        Error::Data(format!("training sample {i} has no box size in pixels"))
                    })?;
                    let k = rs.draw(s.range_ft, px, longest_ft, &mut scale_rng);
                    RangeScale::apply(s, train.box_features(), px, spec.input_size, k)?;
                }
            }
            if let Some(aug) = &config.augment {
                for s in &mut samples {
                    aug.apply(&mut s.crop, spec.input_size, &mut augment_rng);
                }
            }
            let batch = make_batch(&samples, spec.input_size, spec.box_features, &dev)?;
            let truth = batch.targets.clone();
            let (m, l, pred) = train_step(config, model, &mut optim, batch)?;
            model = m;
            if !l.is_finite() {
                return Err(Error::Data(format!("loss became {l} in epoch {epoch}")));
            }
            loss_sum += l;
            steps += 1;
            abs_sum += pred
                .iter()
                .zip(&truth)
                .map(|(p, t)| f64::from((p - t).abs()))
                .sum::<f64>();
            seen += truth.len();
            bar.inc(chunk.len() as u64);
            bar.set_message(format!(
                "loss {:.3} mae {:.2} ft",
                loss_sum / steps as f64,
                abs_sum / seen as f64
            ));
        }
        bar.finish_and_clear();
        let eval_model = model.valid();
        let (val_pred, val_log_var) = predict_all(&eval_model, val, config.batch_size, &eval_dev)?;
        let val_metrics = mae_rmse(&val_pred, &val_truth);
        let (val_nll, val_scale) = match &val_log_var {
            Some(lv) => {
                let full = calibration::evaluate(&val_truth, &val_pred, lv, 1.0)?;
                let nll = full.first().and_then(|m| m.nll);
                (nll, calibration::variance_scale(&val_truth, &val_pred, lv)?)
            }
            None => (None, None),
        };
        let best = match (val_metrics, state.best_val_mae) {
            (Some((mae, _)), Some(best)) => mae < best,
            (Some(_), None) => true,
            // Without a validation set the last epoch is the best one.
            (None, _) => true,
        };
        // Each file is replaced atomically; `resume/state.json` is written
        // last and is what a resumed run starts from.
        checkpoint::save_weights(&eval_model, &run_dir.join("last.safetensors"))?;
        if best {
            checkpoint::save_weights(&eval_model, &run_dir.join("best.safetensors"))?;
            state.best_epoch = Some(epoch);
            state.best_val_mae = val_metrics.map(|m| m.0);
            state.best_val_rmse = val_metrics.map(|m| m.1);
            state.best_val_var_scale = val_scale;
        }
        let line = EpochMetrics {
            epoch,
            train_loss: loss_sum / steps.max(1) as f64,
            train_mae: abs_sum / seen.max(1) as f64,
            val_mae: val_metrics.map(|m| m.0),
            val_rmse: val_metrics.map(|m| m.1),
            val_nll,
            best,
            seconds: started.elapsed().as_secs_f64(),
        };
        if config.progress {
            eprintln!(
                "epoch {epoch}/{}: loss {:.4} train MAE {:.2} ft, val MAE {} ft{} ({:.0} s)",
                config.epochs,
                line.train_loss,
                line.train_mae,
                line.val_mae.map_or("-".into(), |v| format!("{v:.2}")),
                if best { " *" } else { "" },
                line.seconds
            );
        }
        state.history.push(line);
        state.epochs_done = epoch;
        save_state(run_dir, &model, &optim, &state)?;
        if interrupt::requested() && epoch < config.epochs {
            return Err(interrupted(run_dir, train, config, epoch + 1, epoch));
        }
    }
    let summary = RunSummary {
        run_dir: run_dir.to_owned(),
        architecture: spec.architecture(),
        train_samples: train.len(),
        val_samples: val.len(),
        epochs: state.history.clone(),
        best_epoch: state.best_epoch,
        best_val_mae: state.best_val_mae,
        best_val_rmse: state.best_val_rmse,
        best_val_var_scale: state.best_val_var_scale,
        box_features: train.box_features().name().to_owned(),
        train_range_ft,
    };
    write_json(&run_dir.join("summary.json"), &summary)?;
    Ok(summary)
}

/// (min, max) of the finite values; `None` when there are none.
fn finite_span(values: &[f32]) -> Option<(f64, f64)> {
    values
        .iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc: Option<(f64, f64)>, &v| {
            let v = f64::from(v);
            Some(acc.map_or((v, v), |(lo, hi)| (lo.min(v), hi.max(v))))
        })
}

/// The median of finite values; `None` when there are none.
fn median(values: &[f32]) -> Option<f32> {
    let mut v: Vec<f32> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f32::total_cmp);
    let mid = v.len() / 2;
    Some(if v.len().is_multiple_of(2) {
        (v[mid - 1] + v[mid]) / 2.0
    } else {
        v[mid]
    })
}

/// `metrics.jsonl`, one line per finished epoch, replaced atomically.
fn write_metrics(path: &Path, history: &[EpochMetrics]) -> Result<()> {
    let mut text = Vec::new();
    for line in history {
        serde_json::to_writer(&mut text, line).map_err(|e| Error::Data(e.to_string()))?;
        writeln!(text).map_err(Error::io_at(path))?;
    }
    atomic::write(path, &text)
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| Error::Data(e.to_string()))?;
    atomic::write(path, text.as_bytes())
}

/// A path as one shell word (single-quoted where it needs to be).
fn shell_word(p: &Path) -> String {
    let s = p.display().to_string();
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+,:=@%".contains(c))
    {
        s
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// The stop a signal asked for, in epoch `epoch` with `epochs_done`
/// complete, with the command that continues it.
fn interrupted(
    run_dir: &Path,
    train: &dyn SampleSource,
    config: &TrainConfig,
    epoch: usize,
    epochs_done: usize,
) -> Error {
    let cache = train
        .cache_identity()
        .map_or_else(|| "CACHE".to_owned(), |id| shell_word(&id.path));
    Error::Interrupted {
        run: run_dir.to_owned(),
        epoch,
        epochs: config.epochs,
        epochs_done,
        resume: format!(
            "dronedar-train train --cache {cache} --run {} --resume",
            shell_word(run_dir)
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::{finite_span, gaussian_nll, median};
    use burn::tensor::{Tensor, TensorData};

    #[test]
    fn gaussian_nll_by_hand_and_clamped() {
        let dev = crate::model::device();
        let t = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [2, 1]), &dev);
        // r = 3 with σ² = e², and r = 0 with σ² = 1:
        // ½(2 + 9/e²) and ½(0 + 0), averaged.
        let l = gaussian_nll(t(vec![10.0, 5.0]), t(vec![2.0, 0.0]), t(vec![13.0, 5.0]));
        let got = l.into_data().try_to_vec::<f32>().unwrap()[0];
        let want = 0.5 * (2.0 + 9.0 / 2f32.exp()) / 2.0;
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        // A log-variance of −1000 is read as the clamp, not as exp(1000)·r².
        let l = gaussian_nll(
            t(vec![0.0, 0.0]),
            t(vec![-1000.0, 1000.0]),
            t(vec![1.0, 1.0]),
        );
        let got = l.into_data().try_to_vec::<f32>().unwrap()[0];
        assert!(got.is_finite(), "{got}");
    }

    #[test]
    fn training_span_skips_non_finite_values() {
        assert_eq!(finite_span(&[]), None);
        assert_eq!(finite_span(&[f32::NAN]), None);
        assert_eq!(
            finite_span(&[30.0, f32::INFINITY, 15.0, 660.0]),
            Some((15.0, 660.0))
        );
    }

    #[test]
    fn median_skips_non_finite_and_averages_even_counts() {
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[f32::NAN]), None);
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, f32::INFINITY, 1.0, 2.0, 3.0]), Some(2.5));
    }
}
