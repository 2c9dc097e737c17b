//! The range head shared by DroneDAR and DroneRanger: an optional box gate
//! on the image features, concatenation with the box features, and a
//! two-layer MLP to the range in feet.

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
}

impl Head {
    pub fn new(features: usize, box_features: usize, gate: bool, device: &Device) -> Self {
        Self {
            gate: gate.then(|| LinearConfig::new(box_features, features).init(device)),
            dropout: DropoutConfig::new(DROPOUT).init(),
            fc1: LinearConfig::new(features + box_features, HIDDEN).init(device),
            fc2: LinearConfig::new(HIDDEN, 1).init(device),
        }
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

    /// `features` `[N, C]`, `bbox` `[N, F]` → range `[N, 1]`.
    pub fn forward(&self, features: Tensor<2>, bbox: Tensor<2>) -> Tensor<2> {
        let c = match &self.gate {
            Some(g) => features * sigmoid(g.forward(bbox.clone())),
            None => features,
        };
        let x = self.dropout.forward(Tensor::cat(vec![c, bbox], 1));
        self.fc2.forward(relu(self.fc1.forward(x)))
    }
}
