//! ResNet-18/34/50 backbones with torchvision's layer structure and
//! parameter names (`conv1`, `bn1`, `layer1.0.conv1`, …), so that a
//! torchvision state dict maps onto them by name (see `model::init`).
//! The classifier `fc` is left out: the range head replaces it.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

/// Which residual block a depth uses and how many per stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResNetShape {
    pub bottleneck: bool,
    pub blocks: [usize; 4],
}

impl ResNetShape {
    pub const RESNET18: Self = Self {
        bottleneck: false,
        blocks: [2, 2, 2, 2],
    };
    pub const RESNET34: Self = Self {
        bottleneck: false,
        blocks: [3, 4, 6, 3],
    };
    pub const RESNET50: Self = Self {
        bottleneck: true,
        blocks: [3, 4, 6, 3],
    };

    /// Channels of the pooled feature vector (torchvision's `fc.in_features`).
    pub fn feature_dim(&self) -> usize {
        if self.bottleneck { 2048 } else { 512 }
    }
}

fn conv(cin: usize, cout: usize, k: usize, stride: usize) -> Conv2dConfig {
    let p = k / 2;
    Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        .with_bias(false)
}

/// torchvision's `downsample` Sequential (1×1 conv, BN); its `0`/`1`
/// indices become `conv`/`bn` here because field names cannot be numbers.
#[derive(Module, Debug)]
pub struct Downsample {
    pub conv: Conv2d,
    pub bn: BatchNorm,
}

/// BasicBlock (two 3×3 convs) or, with `conv3`, Bottleneck (1×1, 3×3, 1×1,
/// stride on the 3×3 as in torchvision ≥ 0.5). One type for both keeps the
/// stage a plain `Vec`, whose indices are torchvision's.
#[derive(Module, Debug)]
pub struct Block {
    pub conv1: Conv2d,
    pub bn1: BatchNorm,
    pub conv2: Conv2d,
    pub bn2: BatchNorm,
    pub conv3: Option<Conv2d>,
    pub bn3: Option<BatchNorm>,
    pub downsample: Option<Downsample>,
}

impl Block {
    fn new(bottleneck: bool, cin: usize, width: usize, stride: usize, device: &Device) -> Self {
        let bn = |c: usize| BatchNormConfig::new(c).init(device);
        let cout = if bottleneck { width * 4 } else { width };
        let downsample = (stride != 1 || cin != cout).then(|| Downsample {
            conv: conv(cin, cout, 1, stride).init(device),
            bn: bn(cout),
        });
        if bottleneck {
            Self {
                conv1: conv(cin, width, 1, 1).init(device),
                bn1: bn(width),
                conv2: conv(width, width, 3, stride).init(device),
                bn2: bn(width),
                conv3: Some(conv(width, cout, 1, 1).init(device)),
                bn3: Some(bn(cout)),
                downsample,
            }
        } else {
            Self {
                conv1: conv(cin, width, 3, stride).init(device),
                bn1: bn(width),
                conv2: conv(width, width, 3, 1).init(device),
                bn2: bn(width),
                conv3: None,
                bn3: None,
                downsample,
            }
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let identity = match &self.downsample {
            Some(d) => d.bn.forward(d.conv.forward(x.clone())),
            None => x.clone(),
        };
        let mut y = relu(self.bn1.forward(self.conv1.forward(x)));
        y = self.bn2.forward(self.conv2.forward(y));
        if let (Some(c3), Some(b3)) = (&self.conv3, &self.bn3) {
            y = b3.forward(c3.forward(relu(y)));
        }
        relu(y + identity)
    }
}

/// The backbone up to and including global average pooling.
#[derive(Module, Debug)]
pub struct ResNet {
    pub conv1: Conv2d,
    pub bn1: BatchNorm,
    #[module(skip)]
    pub maxpool: MaxPool2d,
    pub layer1: Vec<Block>,
    pub layer2: Vec<Block>,
    pub layer3: Vec<Block>,
    pub layer4: Vec<Block>,
}

impl ResNet {
    pub fn new(shape: ResNetShape, device: &Device) -> Self {
        let mut cin = 64;
        let mut stage = |i: usize| -> Vec<Block> {
            let width = 64 << i;
            (0..shape.blocks[i])
                .map(|b| {
                    let stride = if b == 0 && i > 0 { 2 } else { 1 };
                    let block = Block::new(shape.bottleneck, cin, width, stride, device);
                    cin = if shape.bottleneck { width * 4 } else { width };
                    block
                })
                .collect()
        };
        let (layer1, layer2, layer3, layer4) = (stage(0), stage(1), stage(2), stage(3));
        Self {
            conv1: conv(3, 64, 7, 2).init(device),
            bn1: BatchNormConfig::new(64).init(device),
            maxpool: MaxPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(),
            layer1,
            layer2,
            layer3,
            layer4,
        }
    }

    /// `[N, 3, S, S]` → `[N, C]` pooled features.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = relu(self.bn1.forward(self.conv1.forward(x)));
        x = self.maxpool.forward(x);
        for block in self.stages().into_iter().flatten() {
            x = block.forward(x);
        }
        // Global average pool as a mean: same value as AdaptiveAvgPool2d(1),
        // and the export writes GlobalAveragePool for it.
        let x: Tensor<4> = x.mean_dim(3).mean_dim(2);
        x.flatten(1, 3)
    }

    pub fn stages(&self) -> [&[Block]; 4] {
        [&self.layer1, &self.layer2, &self.layer3, &self.layer4]
    }
}
