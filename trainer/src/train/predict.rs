//! Eval-mode prediction over a [`SampleSource`], and the validation
//! metrics the loop selects the best checkpoint by.

use burn::tensor::Device;

use super::data::{SampleSource, log_span_tensor, make_batch};
use crate::error::{Error, Result};
use crate::model::RangeModel;

/// Predicted ranges (ft) for every sample, in order. `model` should be an
/// eval model ([`burn::module::Module::valid`]) on a plain device.
pub fn predict(
    model: &RangeModel,
    source: &dyn SampleSource,
    batch_size: usize,
    device: &Device,
) -> Result<Vec<f32>> {
    Ok(predict_all(model, source, batch_size, device)?.0)
}

/// [`predict`] plus the `log_var` output when the model has one. A source
/// that gives its samples' anchor spans ([`SampleSource::log_span`], a
/// [`super::span::Spanned`]) is predicted with them.
pub fn predict_all(
    model: &RangeModel,
    source: &dyn SampleSource,
    batch_size: usize,
    device: &Device,
) -> Result<(Vec<f32>, Option<Vec<f32>>)> {
    let spec = model.spec;
    let mut out = Vec::with_capacity(source.len());
    let mut log_vars = spec.uncertainty.then(|| Vec::with_capacity(source.len()));
    let values = |t: burn::tensor::Tensor<2>| {
        t.into_data()
            .try_to_vec::<f32>()
            .map_err(|e| Error::Tensor(format!("{e:?}")))
    };
    for start in (0..source.len()).step_by(batch_size.max(1)) {
        let end = (start + batch_size.max(1)).min(source.len());
        let samples = (start..end)
            .map(|i| source.get(i))
            .collect::<Result<Vec<_>>>()?;
        let b = make_batch(&samples, spec.input_size, spec.box_features, device)?;
        let spans = log_span_tensor(source, start..end, device)?;
        let (y, lv) = model.forward_spans(b.crop, b.bbox, spans);
        out.extend(values(y)?);
        if let (Some(all), Some(lv)) = (&mut log_vars, lv) {
            all.extend(values(lv)?);
        }
    }
    Ok((out, log_vars))
}

/// True ranges of every sample, in order.
pub fn targets(source: &dyn SampleSource) -> Result<Vec<f32>> {
    (0..source.len())
        .map(|i| source.get(i).map(|s| s.range_ft))
        .collect()
}

/// (MAE, RMSE) in feet; `None` for no samples.
pub fn mae_rmse(pred: &[f32], truth: &[f32]) -> Option<(f64, f64)> {
    if pred.is_empty() || pred.len() != truth.len() {
        return None;
    }
    let n = pred.len() as f64;
    let (abs, sq) = pred.iter().zip(truth).fold((0.0, 0.0), |(a, s), (&p, &t)| {
        let e = f64::from(p) - f64::from(t);
        (a + e.abs(), s + e * e)
    });
    Some((abs / n, (sq / n).sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mae_and_rmse_by_hand() {
        // Errors 1, −3, 0, 2: MAE 6/4, RMSE √(14/4).
        let (mae, rmse) = mae_rmse(&[11.0, 17.0, 30.0, 42.0], &[10.0, 20.0, 30.0, 40.0]).unwrap();
        assert!((mae - 1.5).abs() < 1e-12);
        assert!((rmse - 3.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(mae_rmse(&[], &[]), None);
    }
}
