//! The training losses: the configured range loss (Huber, MSE or Huber on
//! log range) and the Gaussian NLL that trains an uncertainty model's
//! `log_var` output.

use burn::nn::loss::{HuberLossConfig, MseLoss, Reduction};
use burn::tensor::Tensor;

use super::config::{LOG_HUBER_DELTA, Loss, TrainConfig};
use crate::calibration::{LOG_VAR_MAX, LOG_VAR_MIN};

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

#[cfg(test)]
mod tests {
    use super::gaussian_nll;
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
}
