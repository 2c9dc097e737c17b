//! The DroneRanger baseline's feature extractor: four stages of
//! Conv 3×3 (no bias, no padding) → BatchNorm → ReLU → AvgPool 2, with
//! 8/16/32/32 channels, flattened (not pooled), so the feature length
//! depends on the input size.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{AvgPool2d, AvgPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

pub const CHANNELS: [usize; 4] = [8, 16, 32, 32];

#[derive(Module, Debug)]
pub struct Stage {
    pub conv: Conv2d,
    pub bn: BatchNorm,
}

#[derive(Module, Debug)]
pub struct Ranger {
    pub stages: Vec<Stage>,
    #[module(skip)]
    pub pool: AvgPool2d,
}

/// Spatial side after the four stages (valid 3×3 conv, then floor-halving).
pub fn output_side(input_size: usize) -> usize {
    (0..4).fold(input_size, |s, _| s.saturating_sub(2) / 2)
}

/// Length of the flattened features: 28,800 at 512.
pub fn feature_dim(input_size: usize) -> usize {
    let s = output_side(input_size);
    CHANNELS[3] * s * s
}

impl Ranger {
    pub fn new(device: &Device) -> Self {
        let mut cin = 3;
        let stages = CHANNELS
            .iter()
            .map(|&c| {
                let stage = Stage {
                    conv: Conv2dConfig::new([cin, c], [3, 3])
                        .with_bias(false)
                        .init(device),
                    bn: BatchNormConfig::new(c).init(device),
                };
                cin = c;
                stage
            })
            .collect();
        Self {
            stages,
            pool: AvgPool2dConfig::new([2, 2]).init(),
        }
    }

    /// `[N, 3, S, S]` → `[N, feature_dim(S)]`, flattened in NCHW order.
    pub fn forward(&self, mut x: Tensor<4>) -> Tensor<2> {
        for s in &self.stages {
            x = self.pool.forward(relu(s.bn.forward(s.conv.forward(x))));
        }
        x.flatten(1, 3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flatten_size_matches_the_paper() {
        assert_eq!(feature_dim(512), 28_800);
        assert_eq!(output_side(64), 2);
        assert_eq!(feature_dim(220), 32 * 11 * 11);
    }
}
