//! One optimisation step, and the optimiser it takes.

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;

use super::config::TrainConfig;
use super::data::Batch;
use super::loss::{gaussian_nll, loss};
use crate::error::{Error, Result};
use crate::model::RangeModel;

/// The optimiser the paper uses, at its default settings.
pub fn optimizer() -> ModuleOptimizer {
    AdamConfig::new().init()
}

/// One optimisation step (forward, backward, Adam). Returns the updated
/// model, the loss and the predictions.
pub fn train_step(
    config: &TrainConfig,
    model: RangeModel,
    optim: &mut ModuleOptimizer,
    batch: Batch,
) -> Result<(RangeModel, f64, Vec<f32>)> {
    let (pred, log_var) = model.forward_spans(batch.crop, batch.bbox, batch.log_span);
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
