//! EfficientNet-Lite0 backbone (Tan & Le 2019, the "Lite" variant for
//! mobile CPUs): a 3×3 stride-2 stem, 16 MBConv blocks, a 1×1 head conv to
//! 1280 channels, global average pooling. Lite differs from B0 in having no
//! squeeze-excitation, ReLU6 instead of swish, and a fixed stem/head width.
//!
//! Layers are named after the PyTorch port's state dict with the leading
//! underscores dropped (`conv_stem`, `bn0`, `blocks.N.expand_conv`/`bn0`,
//! `depthwise_conv`/`bn1`, `project_conv`/`bn2`, `conv_head`, `bn1`), so
//! ImageNet weights converted by `scripts/efficientnet-lite0.sh` load by
//! name (`init::load_pretrained`). The ImageNet classifier `fc` is not part of
//! the backbone: the range head replaces it.
//!
//! Padding is TensorFlow's "same", which the weights were trained with:
//! output side `ceil(S / stride)`, and where the total padding is odd the
//! extra row and column go at the bottom and right. It depends on the input
//! side, so the network is built for one crop size (for even sides, as at
//! the checkpoint's 224, every stride-2 conv pads 0 before / 1 after for
//! k = 3 and 1 / 2 for k = 5). Stride-1 convs pad `k / 2` on every side.
//!
//! Training differences from the TensorFlow recipe, on purpose: no
//! drop-connect (stochastic depth) and no classifier dropout, and burn's
//! default BatchNorm momentum (0.1, as for the ResNets) rather than TF's
//! 0.99 (PyTorch 0.01). BatchNorm ε is the checkpoint's 1e-3.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::relu6;
use burn::tensor::{Device, Tensor};

/// Channels of the pooled feature vector (the head conv's output).
pub const FEATURE_DIM: usize = 1280;

/// BatchNorm ε of the TensorFlow checkpoint.
pub const BN_EPSILON: f64 = 1e-3;

/// Stem output channels (not width-scaled in the Lite family).
pub const STEM_CHANNELS: usize = 32;

/// One stage of the block table: `repeats` MBConv blocks, the first with
/// `stride` and the rest with stride 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stage {
    pub expand_ratio: usize,
    pub kernel: usize,
    pub stride: usize,
    pub out_channels: usize,
    pub repeats: usize,
}

const fn stage(
    expand_ratio: usize,
    kernel: usize,
    stride: usize,
    out_channels: usize,
    repeats: usize,
) -> Stage {
    Stage {
        expand_ratio,
        kernel,
        stride,
        out_channels,
        repeats,
    }
}

/// EfficientNet-Lite0's stages (`efficientnet_lite_builder.py`:
/// `r1_k3_s11_e1_i32_o16`, …, `r1_k3_s11_e6_i192_o320`).
pub const LITE0: [Stage; 7] = [
    stage(1, 3, 1, 16, 1),
    stage(6, 3, 2, 24, 2),
    stage(6, 5, 2, 40, 2),
    stage(6, 3, 2, 80, 3),
    stage(6, 5, 1, 112, 3),
    stage(6, 5, 2, 192, 4),
    stage(6, 3, 1, 320, 1),
];

/// TensorFlow "same" padding along one axis of side `input`:
/// `(before, after, output side)`.
pub fn same_padding(input: usize, kernel: usize, stride: usize) -> (usize, usize, usize) {
    let out = input.div_ceil(stride);
    let total = ((out - 1) * stride + kernel).saturating_sub(input);
    (total / 2, total - total / 2, out)
}

/// A square conv without bias, "same"-padded for an input of side `side`;
/// returns the config and the output side.
fn conv(
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    groups: usize,
    side: usize,
) -> (Conv2dConfig, usize) {
    let (before, after, out) = same_padding(side, k, stride);
    let config = Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(before, before, after, after))
        .with_groups(groups)
        .with_bias(false);
    (config, out)
}

fn bn(c: usize, device: &Device) -> BatchNorm {
    BatchNormConfig::new(c)
        .with_epsilon(BN_EPSILON)
        .init(device)
}

/// Mobile inverted bottleneck: 1×1 expansion (absent at ratio 1), k×k
/// depthwise conv (carrying the stride), 1×1 linear projection, and an
/// identity shortcut when stride is 1 and the channels match.
#[derive(Module, Debug)]
pub struct MbConv {
    pub expand_conv: Option<Conv2d>,
    pub bn0: Option<BatchNorm>,
    pub depthwise_conv: Conv2d,
    pub bn1: BatchNorm,
    pub project_conv: Conv2d,
    pub bn2: BatchNorm,
}

impl MbConv {
    /// The block and its output side for an input of side `side`.
    fn new(
        cin: usize,
        cout: usize,
        expand_ratio: usize,
        kernel: usize,
        stride: usize,
        side: usize,
        device: &Device,
    ) -> (Self, usize) {
        let mid = cin * expand_ratio;
        let (expand_conv, bn0) = if expand_ratio == 1 {
            (None, None)
        } else {
            let (c, _) = conv(cin, mid, 1, 1, 1, side);
            (Some(c.init(device)), Some(bn(mid, device)))
        };
        let (dw, out) = conv(mid, mid, kernel, stride, mid, side);
        let (project, _) = conv(mid, cout, 1, 1, 1, out);
        let block = Self {
            expand_conv,
            bn0,
            depthwise_conv: dw.init(device),
            bn1: bn(mid, device),
            project_conv: project.init(device),
            bn2: bn(cout, device),
        };
        (block, out)
    }

    /// Input channels of the block.
    pub fn in_channels(&self) -> usize {
        match &self.expand_conv {
            Some(c) => c.weight.dims()[1],
            None => self.depthwise_conv.weight.dims()[0],
        }
    }

    /// Whether the block adds its input to its output.
    pub fn has_shortcut(&self) -> bool {
        self.depthwise_conv.stride == [1, 1]
            && self.project_conv.weight.dims()[0] == self.in_channels()
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut y = x.clone();
        if let (Some(c), Some(b)) = (&self.expand_conv, &self.bn0) {
            y = relu6(b.forward(c.forward(y)));
        }
        y = relu6(self.bn1.forward(self.depthwise_conv.forward(y)));
        y = self.bn2.forward(self.project_conv.forward(y));
        if self.has_shortcut() { y + x } else { y }
    }
}

/// The backbone up to and including global average pooling.
#[derive(Module, Debug)]
pub struct EfficientNet {
    pub conv_stem: Conv2d,
    pub bn0: BatchNorm,
    pub blocks: Vec<MbConv>,
    pub conv_head: Conv2d,
    pub bn1: BatchNorm,
}

impl EfficientNet {
    /// EfficientNet-Lite0 for square crops of side `input_size` (the
    /// padding of the stride-2 convs depends on it; see the module docs).
    pub fn lite0(input_size: usize, device: &Device) -> Self {
        let (stem, mut side) = conv(3, STEM_CHANNELS, 3, 2, 1, input_size);
        let mut cin = STEM_CHANNELS;
        let mut blocks = Vec::new();
        for s in LITE0 {
            for r in 0..s.repeats {
                let stride = if r == 0 { s.stride } else { 1 };
                let (block, out) = MbConv::new(
                    cin,
                    s.out_channels,
                    s.expand_ratio,
                    s.kernel,
                    stride,
                    side,
                    device,
                );
                blocks.push(block);
                side = out;
                cin = s.out_channels;
            }
        }
        let (head, _) = conv(cin, FEATURE_DIM, 1, 1, 1, side);
        Self {
            conv_stem: stem.init(device),
            bn0: bn(STEM_CHANNELS, device),
            blocks,
            conv_head: head.init(device),
            bn1: bn(FEATURE_DIM, device),
        }
    }

    /// `[N, 3, S, S]` → the head's activations `[N, 1280, S', S']`
    /// (S' = S/32 rounded up), before pooling.
    pub fn feature_map(&self, x: Tensor<4>) -> Tensor<4> {
        let mut x = relu6(self.bn0.forward(self.conv_stem.forward(x)));
        for block in &self.blocks {
            x = block.forward(x);
        }
        relu6(self.bn1.forward(self.conv_head.forward(x)))
    }

    /// `[N, 3, S, S]` → `[N, 1280]` pooled features.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        // Global average pool as a mean; the export writes GlobalAveragePool.
        let x: Tensor<4> = self.feature_map(x).mean_dim(3).mean_dim(2);
        x.flatten(1, 3)
    }

    /// Every BatchNorm in forward order (stem, each block's expand/
    /// depthwise/project, head).
    pub fn batch_norms_mut(&mut self) -> Vec<&mut BatchNorm> {
        let mut out = vec![&mut self.bn0];
        for b in &mut self.blocks {
            if let Some(bn0) = &mut b.bn0 {
                out.push(bn0);
            }
            out.push(&mut b.bn1);
            out.push(&mut b.bn2);
        }
        out.push(&mut self.bn1);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::device;

    #[test]
    fn lite0_has_the_checkpoints_parameter_count() {
        let mut net = EfficientNet::lite0(96, &device());
        assert_eq!(net.blocks.len(), 16);
        // The converted checkpoint holds 4 694 024 values without
        // `num_batches_tracked`: 1 281 000 in the classifier `fc` and
        // 42 016 BatchNorm running means and variances, which burn counts
        // as parameters too (PyTorch as buffers).
        assert_eq!(net.num_params(), 4_694_024 - 1_281_000);
        let bn: usize = net
            .batch_norms_mut()
            .iter()
            .map(|b| b.gamma.dims()[0])
            .sum();
        assert_eq!(2 * bn, 42_016);
        // Trainable: 3.37 M.
        assert_eq!(net.num_params() - 2 * bn, 3_371_008);
        assert!(net.blocks[0].expand_conv.is_none());
        assert!(net.blocks[1..].iter().all(|b| b.expand_conv.is_some()));
        let shortcuts = net.blocks.iter().filter(|b| b.has_shortcut()).count();
        assert_eq!(shortcuts, 16 - 7);
    }

    #[test]
    fn padding_is_tensorflows_same() {
        // Even side, stride 2: the extra row goes after.
        assert_eq!(same_padding(224, 3, 2), (0, 1, 112));
        assert_eq!(same_padding(56, 5, 2), (1, 2, 28));
        // Odd side, stride 2: symmetric.
        assert_eq!(same_padding(55, 5, 2), (2, 2, 28));
        assert_eq!(same_padding(55, 3, 2), (1, 1, 28));
        // Stride 1: k / 2 on each side; 1×1: none.
        assert_eq!(same_padding(7, 5, 1), (2, 2, 7));
        assert_eq!(same_padding(7, 1, 1), (0, 0, 7));
        let net = EfficientNet::lite0(224, &device());
        assert_eq!(net.conv_stem.padding, PaddingConfig2d::Explicit(0, 0, 1, 1));
        // Block 3 is stage 3's first (k5 s2) at side 56.
        assert_eq!(
            net.blocks[3].depthwise_conv.padding,
            PaddingConfig2d::Explicit(1, 1, 2, 2)
        );
        assert_eq!(net.blocks[3].depthwise_conv.groups, 144);
    }

    #[test]
    fn forward_gives_1280_features_at_96_and_220() {
        let dev = device();
        for (s, side) in [(96, 3), (220, 7)] {
            let net = EfficientNet::lite0(s, &dev).valid();
            let x = Tensor::<4>::zeros([2, 3, s, s], &dev);
            assert_eq!(
                net.feature_map(x.clone()).dims(),
                [2, FEATURE_DIM, side, side]
            );
            assert_eq!(net.forward(x).dims(), [2, FEATURE_DIM]);
        }
    }

    /// Forward (eval) and forward+backward time per crop, batch 16, at 96²
    /// and 220², EfficientNet-Lite0 vs ResNet-18 backbones alone. Run with
    /// `cargo test --release -p dronedar-trainer --lib efficientnet_speed
    /// -- --ignored --nocapture`.
    #[test]
    #[ignore = "a benchmark; run it in release"]
    fn efficientnet_speed_vs_resnet18() {
        use std::time::Instant;

        use burn::tensor::Distribution;

        use crate::model::resnet::{ResNet, ResNetShape};
        use crate::model::train_device;

        let reps: usize = std::env::var("BENCH_REPS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(5);
        let n = 16;
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        for s in [96, 220] {
            let dev = device();
            let tdev = train_device();
            let x = Tensor::<4>::random([n, 3, s, s], Distribution::Normal(0.0, 1.0), &dev);
            let xt = Tensor::<4>::random([n, 3, s, s], Distribution::Normal(0.0, 1.0), &tdev);
            let eff = EfficientNet::lite0(s, &dev).valid();
            let res = ResNet::new(ResNetShape::RESNET18, &dev).valid();
            let eff_t = EfficientNet::lite0(s, &tdev);
            let res_t = ResNet::new(ResNetShape::RESNET18, &tdev);
            let mut times = [[Vec::new(), Vec::new()], [Vec::new(), Vec::new()]];
            // Interleaved, one warm-up round, so that load from other jobs
            // hits both alike.
            for rep in 0..=reps {
                let t = Instant::now();
                let _ = eff.forward(x.clone()).into_data();
                let e = t.elapsed().as_secs_f64();
                let t = Instant::now();
                let _ = res.forward(x.clone()).into_data();
                let r = t.elapsed().as_secs_f64();
                let t = Instant::now();
                let _ = eff_t.forward(xt.clone()).mean().backward();
                let et = t.elapsed().as_secs_f64();
                let t = Instant::now();
                let _ = res_t.forward(xt.clone()).mean().backward();
                let rt = t.elapsed().as_secs_f64();
                if rep > 0 {
                    times[0][0].push(e);
                    times[1][0].push(r);
                    times[0][1].push(et);
                    times[1][1].push(rt);
                }
            }
            for (name, [fwd, bwd]) in ["efficientnet-lite0", "resnet18"].iter().zip(times) {
                println!(
                    "{name:>18} {s:>3}² batch {n}: forward {:7.2} ms/crop, \
                     forward+backward {:7.2} ms/crop (median of {reps})",
                    1e3 * median(fwd) / n as f64,
                    1e3 * median(bwd) / n as f64,
                );
            }
        }
    }
}
