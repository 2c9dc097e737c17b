//! The range head shared by DroneDAR and DroneRanger: an optional box gate
//! on the image features, concatenation with the box features, and a
//! two-layer MLP to the range in feet, and optionally a second output from
//! the same hidden layer: the log of the range variance (ft²).

use burn::module::{Module, Param};
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig};
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor, TensorData};

/// Hidden width of the MLP (paper).
pub const HIDDEN: usize = 256;
/// Dropout before the first linear layer (paper); removed in the export.
pub const DROPOUT: f64 = 0.2;

#[derive(Module, Debug)]
pub struct Head {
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
        device: &Device,
    ) -> Self {
        Self {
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
