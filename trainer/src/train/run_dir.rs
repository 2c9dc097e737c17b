//! A run directory and its resume state: what `train` writes there
//! besides the weights (`metrics.jsonl`, `summary.json`,
//! `resume/state.json`), what a reader of the directory can tell from it
//! (finished, stopped after some epochs, interrupted before the first),
//! and the command that resumes a stopped run.

use std::io::Write;
use std::path::{Path, PathBuf};

use burn::optim::ModuleOptimizer;
use serde::{Deserialize, Serialize};

use super::config::{CONFIG_FILE, TrainConfig};
use super::data::SampleSource;
use super::{atomic, checkpoint};
use crate::error::{Error, Result};
use crate::model::RangeModel;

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

/// `resume/state.json`: how far a run got, its best epoch so far and the
/// metrics history, beside that epoch's model and Adam files.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct ResumeState {
    pub(super) epochs_done: usize,
    pub(super) best_epoch: Option<usize>,
    pub(super) best_val_mae: Option<f64>,
    pub(super) best_val_rmse: Option<f64>,
    #[serde(default)]
    pub(super) best_val_var_scale: Option<f64>,
    pub(super) history: Vec<EpochMetrics>,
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

/// The resume state after `state.epochs_done` epochs: the model and Adam
/// files of that epoch, then `resume/state.json` naming them (each file
/// replaced atomically, the state last), then the older epochs' files go
/// and `metrics.jsonl` is rewritten from the state's history.
pub(super) fn save_state(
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

/// `metrics.jsonl`, one line per finished epoch, replaced atomically.
pub(super) fn write_metrics(path: &Path, history: &[EpochMetrics]) -> Result<()> {
    let mut text = Vec::new();
    for line in history {
        serde_json::to_writer(&mut text, line).map_err(|e| Error::Data(e.to_string()))?;
        writeln!(text).map_err(Error::io_at(path))?;
    }
    atomic::write(path, &text)
}

pub(super) fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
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
pub(super) fn interrupted(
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
