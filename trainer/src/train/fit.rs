//! The training loop: Adam on the configured loss ([`super::loss`], one
//! step in [`super::step`]), per-epoch validation, best-by-validation-MAE
//! and last checkpoints, a JSON-lines metrics log and resumption from a
//! run directory ([`super::run_dir`]).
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

use std::path::Path;
use std::time::Instant;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;

use super::config::{CONFIG_FILE, TrainConfig};
use super::data::{SampleSource, log_span_tensor, make_batch};
use super::head_start::start_head;
use super::predict::{mae_rmse, predict_all, targets};
use super::range_scale::RangeScale;
use super::run_dir::{
    EpochMetrics, ResumeState, RunSummary, has_resume_state, interrupted,
    interrupted_before_first_epoch, save_state, write_json, write_metrics,
};
use super::span::Spanned;
use super::step::{optimizer, train_step};
use super::{checkpoint, interrupt};
use crate::calibration;
use crate::error::{Error, Result};
use crate::model::{RangeModel, device, init, train_device};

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
    // Before any file is written: a sample without its span refuses the run.
    let (train, val) = (
        Spanned::new(&config.span_setting()?, train, "training")?,
        Spanned::new(&config.span_setting()?, val, "validation")?,
    );
    let (train, val): (&dyn SampleSource, &dyn SampleSource) = (&train, &val);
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
    model.head = start_head(config, spec, model.head, train, &dev)?;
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
    let (train, val) = (
        Spanned::new(&config.span_setting()?, train, "training")?,
        Spanned::new(&config.span_setting()?, val, "validation")?,
    );
    let (train, val): (&dyn SampleSource, &dyn SampleSource) = (&train, &val);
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
            let mut batch = make_batch(&samples, spec.input_size, spec.box_features, &dev)?;
            batch.log_span = log_span_tensor(train, chunk.iter().copied(), &dev)?;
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

#[cfg(test)]
mod tests {
    use super::finite_span;

    #[test]
    fn training_span_skips_non_finite_values() {
        assert_eq!(finite_span(&[]), None);
        assert_eq!(finite_span(&[f32::NAN]), None);
        assert_eq!(
            finite_span(&[30.0, f32::INFINITY, 15.0, 660.0]),
            Some((15.0, 660.0))
        );
    }
}
