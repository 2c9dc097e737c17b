//! The `dronedar.training` metadata: what a model was trained on and how
//! well it did, as JSON, and the export of a finished run directory.

use std::path::Path;

use dronedar_core::contract::ModelContract;
use dronedar_core::features::BoxFeatureSet;
use dronedar_core::units::RangeUnit;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::model::device;
use crate::train::RunSummary;
use crate::train::checkpoint::load_weights;
use crate::train::config::{CONFIG_FILE, TrainConfig};

/// Held-out metrics to record beside the validation ones.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TestMetrics {
    pub samples: usize,
    pub mae_ft: f64,
    pub rmse_ft: f64,
}

#[derive(Serialize)]
struct Training<'a> {
    dataset: &'a str,
    train_samples: usize,
    val_samples: usize,
    test: Option<TestMetrics>,
    best_epoch: Option<usize>,
    epochs_run: usize,
    val_mae_ft: Option<f64>,
    val_rmse_ft: Option<f64>,
    /// Already folded into the `log_var` output.
    val_variance_scale: Option<f64>,
    config_hash: String,
    git_revision: String,
    config: &'a TrainConfig,
    /// The contract's training range (`dronedar_core::contract::TRAINING_RANGE_FT`).
    #[serde(skip_serializing_if = "Option::is_none")]
    range_ft: Option<RangeFt>,
}

#[derive(Serialize)]
struct RangeFt {
    min: f64,
    max: f64,
}

/// FNV-1a (64-bit) of the configuration's TOML: a stable short id of the
/// settings, without a cryptographic hash dependency; it identifies, it
/// does not protect.
pub fn config_hash(config: &TrainConfig) -> Result<String> {
    let text = toml::to_string(config).map_err(|e| Error::Config(e.to_string()))?;
    let h = text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    Ok(format!("fnv1a64:{h:016x}"))
}

/// The training summary JSON for the contract's `training` field.
pub fn training_json(
    dataset: &str,
    config: &TrainConfig,
    run: &RunSummary,
    test: Option<TestMetrics>,
) -> Result<String> {
    let t = Training {
        dataset,
        train_samples: run.train_samples,
        val_samples: run.val_samples,
        test,
        best_epoch: run.best_epoch,
        epochs_run: run.epochs.len(),
        val_mae_ft: run.best_val_mae,
        val_rmse_ft: run.best_val_rmse,
        val_variance_scale: run.best_val_var_scale,
        config_hash: config_hash(config)?,
        git_revision: crate::train::config::git_revision(),
        config,
        range_ft: run
            .train_range_ft
            .filter(|(lo, hi)| *lo > 0.0 && lo <= hi)
            .map(|(min, max)| RangeFt { min, max }),
    };
    serde_json::to_string(&t).map_err(|e| Error::Data(e.to_string()))
}

/// Exports a finished run's best checkpoint as `out` (ONNX), with the
/// training summary from its `summary.json` in the metadata.
pub fn export_run(
    run_dir: &Path,
    name: &str,
    version: &str,
    dataset: &str,
    test: Option<TestMetrics>,
    var_scale: Option<f64>,
    out: &Path,
) -> Result<ModelContract> {
    let config = TrainConfig::load(&run_dir.join(CONFIG_FILE))?;
    let run = RunSummary::load(run_dir)?;
    let set = BoxFeatureSet::from_name(&run.box_features).map_err(|e| Error::Checkpoint {
        path: run_dir.join("summary.json"),
        reason: e.to_string(),
    })?;
    let spec = config.model_spec(set.dim());
    let mut model = load_weights(spec, &run_dir.join("best.safetensors"), &device())?;
    // The validation-fitted variance scale ships inside the model, so the
    // server's σ is the calibrated one: `var_scale` (refitted by the
    // caller) if given, else the one training recorded for the best epoch.
    if let Some(scale) = var_scale
        .or(run.best_val_var_scale)
        .filter(|s| s.is_finite() && *s > 0.0)
    {
        model.head = model.head.shift_log_var(scale.ln() as f32);
    }
    let contract = ModelContract {
        name: name.to_owned(),
        version: version.to_owned(),
        architecture: spec.architecture(),
        input_size: spec.input_size,
        box_features: set,
        output_unit: RangeUnit::Feet,
        training: Some(training_json(dataset, &config, &run, test)?),
        span: None,
    };
    super::graph::write_onnx(&burn::module::Module::valid(&model), &contract, out)?;
    Ok(contract)
}
