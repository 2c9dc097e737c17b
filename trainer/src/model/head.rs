//! The range head shared by DroneDAR and DroneRanger: an optional box gate
//! on the image features, concatenation with the box features, and a
//! two-layer MLP to the range in feet, and optionally a second output from
//! the same hidden layer: the log of the range variance (ft²).

use burn::module::{Module, Param, RunningState};
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig};
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor, TensorData};

/// Hidden width of the MLP (paper).
pub const HIDDEN: usize = 256;
/// Dropout before the first linear layer (paper); removed in the export.
pub const DROPOUT: f64 = 0.2;

/// `ln(b)` standardised with the training set's mean and spread, per
/// feature. Box features are a few hundredths beside image features of
/// order one, and range goes as 1/size: raw, the head barely uses them and
/// must build 1/x from ReLU pieces; logged, a pinhole's `ln r = ln span −
/// ln α` is linear. Fixed at the start of training, saved with the weights.
#[derive(Module, Debug)]
pub struct BoxNorm {
    pub mean: RunningState<Tensor<1>>,
    pub inv_std: RunningState<Tensor<1>>,
}

impl BoxNorm {
    /// Every box feature is a positive size, area or ratio (boxes are
    /// validated > 0), so the log is defined; the floor only keeps a zero
    /// that slipped through finite.
    pub const FLOOR: f32 = 1e-12;

    pub fn forward(&self, bbox: Tensor<2>) -> Tensor<2> {
        let mean = self.mean.value().unsqueeze::<2>();
        let inv_std = self.inv_std.value().unsqueeze::<2>();
        (bbox.clamp_min(Self::FLOOR).log() - mean) * inv_std
    }
}

#[derive(Module, Debug)]
pub struct Head {
    /// Log-standardisation of the box features; `None` feeds them raw, as
    /// the paper does.
    pub box_norm: Option<BoxNorm>,
    /// `g = sigmoid(Linear(F → C))`; `None` is the ungated ablation.
    pub gate: Option<Linear>,
    pub dropout: Dropout,
    pub fc1: Linear,
    pub fc2: Linear,
    /// `log σ²` (ft²) from the hidden layer; `None` for range-only models.
    pub log_var: Option<Linear>,
}

impl Head {
    pub fn new(
        features: usize,
        box_features: usize,
        gate: bool,
        uncertainty: bool,
        box_norm: bool,
        device: &Device,
    ) -> Self {
        Self {
            box_norm: box_norm.then(|| BoxNorm {
                mean: RunningState::new(Tensor::zeros([box_features], device)),
                inv_std: RunningState::new(Tensor::ones([box_features], device)),
            }),
            gate: gate.then(|| LinearConfig::new(box_features, features).init(device)),
            dropout: DropoutConfig::new(DROPOUT).init(),
            fc1: LinearConfig::new(features + box_features, HIDDEN).init(device),
            fc2: LinearConfig::new(HIDDEN, 1).init(device),
            log_var: uncertainty.then(|| LinearConfig::new(HIDDEN, 1).init(device)),
        }
    }

    /// Starts the log-variance bias at `log_var` (the log of the spread of
    /// the training ranges), so the first NLL steps see a plausible σ rather
    /// than σ = 1 ft, whose huge residual terms would jolt the shared layers.
    pub fn with_log_var_bias(mut self, log_var: f32, device: &Device) -> Self {
        if let Some(l) = &mut self.log_var {
            l.bias = Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![log_var], [1]),
                device,
            )));
        }
        self
    }

    /// Starts the output bias at `range_ft`. With Huber δ = 1 ft the
    /// gradient on the output offset is at most 1, so from a zero bias Adam
    /// spends hundreds of steps just climbing to the typical range; starting
    /// at the training median lets the first epochs learn the shape instead.
    pub fn with_output_bias(mut self, range_ft: f32, device: &Device) -> Self {
        self.fc2.bias = Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(vec![range_ft], [1]),
            device,
        )));
        self
    }

    /// Sets the box standardisation from the training set's features
    /// (`features` row-major, `dim` per sample); a no-op without one.
    pub fn with_box_stats(mut self, features: &[f32], dim: usize, device: &Device) -> Self {
        let Some(norm) = &mut self.box_norm else {
            return self;
        };
        let n = features.len() / dim.max(1);
        if n == 0 {
            return self;
        }
        let logs: Vec<f64> = features
            .iter()
            .map(|&v| f64::from(v.max(BoxNorm::FLOOR)).ln())
            .collect();
        let mut mean = vec![0f64; dim];
        let mut var = vec![0f64; dim];
        for row in logs.chunks_exact(dim) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += v / n as f64;
            }
        }
        for row in logs.chunks_exact(dim) {
            for ((s, v), m) in var.iter_mut().zip(row).zip(&mean) {
                *s += (v - m).powi(2) / n as f64;
            }
        }
        // A constant feature (the aspect of a fixed-shape box) gets unit
        // scale rather than a division by zero.
        let inv: Vec<f32> = var
            .iter()
            .map(|v| (1.0 / v.sqrt().max(1e-3)) as f32)
            .collect();
        let mean: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
        norm.mean = RunningState::new(Tensor::from_data(TensorData::new(mean, [dim]), device));
        norm.inv_std = RunningState::new(Tensor::from_data(TensorData::new(inv, [dim]), device));
        self
    }

    /// Adds `offset` to the log-variance bias: multiplying every variance by
    /// `exp(offset)`, which is how a validation-fitted calibration scale
    /// becomes part of the exported model.
    pub fn shift_log_var(mut self, offset: f32) -> Self {
        if let Some(l) = &mut self.log_var
            && let Some(b) = l.bias.take()
        {
            l.bias = Some(Param::from_tensor(b.val().add_scalar(offset)));
        }
        self
    }

    /// `features` `[N, C]`, `bbox` `[N, F]` → range `[N, 1]` and, when the
    /// head has one, `log σ²` `[N, 1]`.
    pub fn forward(&self, features: Tensor<2>, bbox: Tensor<2>) -> (Tensor<2>, Option<Tensor<2>>) {
        let bbox = match &self.box_norm {
            Some(n) => n.forward(bbox),
            None => bbox,
        };
        let c = match &self.gate {
            Some(g) => features * sigmoid(g.forward(bbox.clone())),
            None => features,
        };
        let x = self.dropout.forward(Tensor::cat(vec![c, bbox], 1));
        let hidden = relu(self.fc1.forward(x));
        let log_var = self.log_var.as_ref().map(|l| l.forward(hidden.clone()));
        (self.fc2.forward(hidden), log_var)
    }
}
