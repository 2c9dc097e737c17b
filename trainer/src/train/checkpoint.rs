//! Model checkpoints. Weights go to safetensors (burn parameter paths,
//! e.g. `backbone.layer1.0.bn1.running_var`), readable by any safetensors
//! tool. Resuming additionally needs the parameter ids that the Adam state
//! is keyed by, which only burn's own burnpack record keeps, so the resume
//! state is a burnpack model + optimizer pair beside them.

use std::path::Path;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;

use crate::error::{Error, Result};
use crate::model::{ModelSpec, RangeModel};

fn fail(path: &Path, reason: impl ToString) -> Error {
    Error::Checkpoint {
        path: path.to_owned(),
        reason: reason.to_string(),
    }
}

/// Writes the model's weights (and BN running statistics) to `path`,
/// replacing any file there atomically.
pub fn save_weights(model: &RangeModel, path: &Path) -> Result<()> {
    let spec = serde_json::to_string(&model.spec).map_err(|e| fail(path, e))?;
    let mut store = SafetensorsStore::from_file(path)
        .overwrite(true)
        .metadata("dronedar.model_spec", spec);
    model.save_into(&mut store).map_err(|e| fail(path, e))
}

/// Builds a model for `spec` and loads `path` into it; every tensor must
/// be present with its shape.
pub fn load_weights(spec: ModelSpec, path: &Path, device: &Device) -> Result<RangeModel> {
    if !path.is_file() {
        return Err(fail(path, "no such file"));
    }
    let mut model = RangeModel::new(spec, device)?;
    let mut store = SafetensorsStore::from_file(path);
    let result = model.load_from(&mut store).map_err(|e| fail(path, e))?;
    // Extra tensors mean another architecture (a gated checkpoint holds
    // every tensor of the ungated model and more).
    if !result.errors.is_empty() || !result.missing.is_empty() || !result.unused.is_empty() {
        return Err(fail(
            path,
            format!(
                "does not fit {} at {}: {} errors, {} missing and {} extra tensors{}",
                spec.architecture(),
                spec.input_size,
                result.errors.len(),
                result.missing.len(),
                result.unused.len(),
                result
                    .missing
                    .first()
                    .map(|(p, _)| p)
                    .or(result.unused.first())
                    .map(|p| format!(" (first: {p})"))
                    .unwrap_or_default()
            ),
        ));
    }
    Ok(model)
}

/// Saves the exact training state: model with parameter ids, and Adam.
pub fn save_resume(model: &RangeModel, optim: &ModuleOptimizer, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(Error::io_at(dir))?;
    let m = dir.join("model.bpk");
    model
        .clone()
        .save_file(&m)
        .map_err(|e| fail(&m, format!("{e:?}")))?;
    let o = dir.join("optim.bpk");
    optim.save(&o).map_err(|e| fail(&o, format!("{e:?}")))
}

/// Restores what [`save_resume`] wrote onto a fresh model and optimizer.
pub fn load_resume(
    model: RangeModel,
    optim: ModuleOptimizer,
    dir: &Path,
) -> Result<(RangeModel, ModuleOptimizer)> {
    let m = dir.join("model.bpk");
    let model = model
        .try_load_file(&m)
        .map_err(|e| fail(&m, format!("{e:?}")))?;
    let o = dir.join("optim.bpk");
    let optim = optim.load(&o).map_err(|e| fail(&o, format!("{e:?}")))?;
    Ok((model, optim))
}
