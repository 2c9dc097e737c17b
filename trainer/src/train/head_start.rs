//! Where a fresh model's head starts before epoch 1: box-feature
//! statistics for a normalising head, then the anchored pinhole prior, or
//! else the median training range with its spread as the variance.

use burn::tensor::{Device, Tensor};

use super::config::TrainConfig;
use super::data::SampleSource;
use super::predict::targets;
use super::span::{log_span_ft, span_m_of_log};
use crate::error::{Error, Result};
use crate::model::ModelSpec;
use crate::model::head::{Head, fit_prior};

/// The head of a fresh model of `spec` set up from the training set.
pub(super) fn start_head(
    config: &TrainConfig,
    spec: ModelSpec,
    mut head: Head,
    train: &dyn SampleSource,
    dev: &Device,
) -> Result<Head> {
    if spec.box_norm {
        let mut all = Vec::with_capacity(train.len() * spec.box_features);
        for i in 0..train.len() {
            all.extend(train.features(i)?);
        }
        head = head.with_box_stats(&all, spec.box_features, dev);
    }
    let train_truth = targets(train)?;
    if spec.anchored {
        head = anchor_head(config, head, train, &train_truth, dev)?;
    } else if let Some(median) = median(&train_truth) {
        head = head.with_output_bias(median, dev);
        // The spread about the starting output, as the starting variance.
        let finite = train_truth.iter().filter(|t| t.is_finite());
        let (n, sq) = finite.fold((0usize, 0f64), |(n, s), &t| {
            (n + 1, s + (f64::from(t) - f64::from(median)).powi(2))
        });
        let var = (sq / n.max(1) as f64).max(1.0);
        head = head.with_log_var_bias(var.ln() as f32, dev);
    }
    Ok(head)
}

/// Starts an anchored head at the training set's least-squares pinhole
/// (so epoch 1 begins where geometry is) with the configured bound, and its
/// relative variance at the prior's residual spread.
///
/// With a span prior each sample's anchor takes its own span `S_i`, so the
/// fit is of `ln r − ln S_i` (`p` and an offset, how far the boxes' size is
/// from the spans' on the whole, which the correction starts at). The
/// learned `ln S` is then unused in training; it is set to the span the
/// export will declare (the configured prior, else the training spans'
/// mean), so that a plain evaluation of a checkpoint (`compare`) answers
/// as the served model does for a target of that span.
fn anchor_head(
    config: &TrainConfig,
    mut head: Head,
    train: &dyn SampleSource,
    truth: &[f32],
    dev: &Device,
) -> Result<Head> {
    let mut rows = Vec::with_capacity(train.len());
    let mut spans_m = Vec::new();
    for (i, &t) in truth.iter().enumerate() {
        let f = train.features(i)?;
        let (t, span) = match train.log_span(i) {
            Some(ls) => (t / ls.exp(), Some(span_m_of_log(ls))),
            None => (t, None),
        };
        spans_m.extend(span);
        if let [w, h, ..] = f[..] {
            rows.push((w, h, t));
        }
    }
    let (p, fitted, var) = fit_prior(&rows).ok_or_else(|| {
        Error::Data("no training sample with a positive box and range to fit the prior".into())
    })?;
    if let Some(a) = &mut head.anchor {
        a.bound = burn::module::RunningState::new(Tensor::from_data(
            burn::tensor::TensorData::new(vec![config.anchor_bound], [1]),
            dev,
        ));
    }
    let lv = var.max(1e-4).ln() as f32;
    if spans_m.is_empty() {
        // Said once per run: the prior is half the model, and what it was
        // fitted to (`S` is a span in feet for angular features) is worth a
        // line.
        eprintln!(
            "anchored prior: p = {p:.3} (width's share), S = {:.4} per unit box feature, \
             σ(ln r) about it {:.3}, correction bound ×{:.2}",
            fitted.exp(),
            var.sqrt(),
            config.anchor_bound.exp()
        );
        return Ok(head.with_prior(p, fitted, dev).with_log_var_bias(lv, dev));
    }
    let mean_m = spans_m.iter().sum::<f64>() / spans_m.len() as f64;
    let prior_m = config.prior_span_m.unwrap_or(mean_m);
    let head = head
        .with_prior(p, f64::from(log_span_ft(prior_m)), dev)
        .with_log_var_bias(lv, dev);
    let (head, offset) = head.with_correction_offset(fitted, dev);
    eprintln!(
        "anchored prior: p = {p:.3} (width's share), each sample's {} span (mean {mean_m:.4} m), \
         ranges ×{:.3} of its pinhole's on the whole (the correction starts at ×{:.3}), σ(ln r) about it \
         {:.3}, correction bound ×{:.2}; the checkpoint's S is {prior_m:.4} m",
        config.span_prior.name(),
        fitted.exp(),
        offset.exp(),
        var.sqrt(),
        config.anchor_bound.exp()
    );
    Ok(head)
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

#[cfg(test)]
mod tests {
    use super::median;

    #[test]
    fn median_skips_non_finite_and_averages_even_counts() {
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[f32::NAN]), None);
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, f32::INFINITY, 1.0, 2.0, 3.0]), Some(2.5));
    }
}
