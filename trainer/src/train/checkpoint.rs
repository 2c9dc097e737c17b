//! Model checkpoints. Weights go to safetensors (burn parameter paths,
//! e.g. `backbone.layer1.0.bn1.running_var`), readable by any safetensors
//! tool. Resuming additionally needs the parameter ids that the Adam state
//! is keyed by, which only burn's own burnpack record keeps, so the resume
//! state is a burnpack model + optimizer pair beside them.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;

use super::atomic;
use crate::error::{Error, Result};
use crate::model::{ModelSpec, RangeModel};

fn fail(path: &Path, reason: impl ToString) -> Error {
    Error::Checkpoint {
        path: path.to_owned(),
        reason: reason.to_string(),
    }
}

/// Writes the model's weights (and BN running statistics) to `path`,
/// replacing any file there atomically (a temporary file renamed).
pub fn save_weights(model: &RangeModel, path: &Path) -> Result<()> {
    let spec = serde_json::to_string(&model.spec).map_err(|e| fail(path, e))?;
    atomic::replace_with(path, |tmp| {
        let mut store = SafetensorsStore::from_file(tmp)
            .overwrite(true)
            .metadata("dronedar.model_spec", spec);
        model.save_into(&mut store).map_err(|e| fail(path, e))
    })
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

/// The resume files of epoch `epoch`: model (with parameter ids) and Adam.
/// Named by epoch, so that a new epoch's files never replace the ones
/// `state.json` points at until it points at the new ones.
fn resume_files(dir: &Path, epoch: usize) -> (PathBuf, PathBuf) {
    (
        dir.join(format!("model-e{epoch}.bpk")),
        dir.join(format!("optim-e{epoch}.bpk")),
    )
}

/// Saves the exact training state after epoch `epoch`: model with
/// parameter ids, and Adam (each written atomically).
pub fn save_resume(
    model: &RangeModel,
    optim: &ModuleOptimizer,
    dir: &Path,
    epoch: usize,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(Error::io_at(dir))?;
    let (m, o) = resume_files(dir, epoch);
    atomic::replace_with(&m, |tmp| {
        model
            .clone()
            .save_file(tmp)
            .map_err(|e| fail(&m, format!("{e:?}")))
    })?;
    atomic::replace_with(&o, |tmp| {
        optim.save(tmp).map_err(|e| fail(&o, format!("{e:?}")))
    })
}

/// Removes the resume files of epochs before `epoch` (and those of runs
/// written before they were named by epoch), once `state.json` names
/// `epoch`'s; a file that cannot be removed is left.
pub fn remove_older_resume(dir: &Path, epoch: usize) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let old = match name
            .strip_suffix(".bpk")
            .and_then(|n| n.rsplit_once("-e"))
            .and_then(|(_, k)| k.parse::<usize>().ok())
        {
            Some(k) => k < epoch,
            None => name == "model.bpk" || name == "optim.bpk",
        };
        if old {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Restores what [`save_resume`] wrote after epoch `epoch` onto a fresh
/// model and optimizer (or the unnumbered files of runs written before
/// they were named by epoch).
pub fn load_resume(
    model: RangeModel,
    optim: ModuleOptimizer,
    dir: &Path,
    epoch: usize,
) -> Result<(RangeModel, ModuleOptimizer)> {
    let (mut m, mut o) = resume_files(dir, epoch);
    if !m.is_file() && dir.join("model.bpk").is_file() {
        (m, o) = (dir.join("model.bpk"), dir.join("optim.bpk"));
    }
    let model = model
        .try_load_file(&m)
        .map_err(|e| fail(&m, format!("{e:?}")))?;
    let optim = optim.load(&o).map_err(|e| fail(&o, format!("{e:?}")))?;
    Ok((model, optim))
}
