//! EfficientNet-Lite0 backbone (Tan & Le 2019, the "Lite" variant for
//! mobile CPUs): a 3×3 stride-2 stem, 16 MBConv blocks, a 1×1 head conv to
//! 1280 channels, global average pooling. Lite differs from B0 in having no
//! squeeze-excitation, ReLU6 instead of swish, and a fixed stem/head width.
//!
//! Layers are named after the PyTorch port's state dict with the leading
//! underscores dropped (`conv_stem`, `bn0`, `blocks.N.expand_conv`/`bn0`,
//! `depthwise_conv`/`bn1`, `project_conv`/`bn2`, `conv_head`, `bn1`), so
//! ImageNet weights converted by `scripts/efficientnet-lite0.sh` load by
//! name ([`load_pretrained`]). The ImageNet classifier `fc` is not part of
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

use std::path::Path;

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::store::{ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};
use burn::tensor::activation::relu6;
use burn::tensor::{Device, Tensor};

use super::init::InitReport;
use crate::error::{Error, Result};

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

/// Rewrites the stem so that the pretrained network, fed input normalised
/// with the ImageNet mean and standard deviation (`(x/255 − m_c)/s_c`, the
/// `dronedar-core` crop contract), computes what it computes on TensorFlow
/// EfficientNet-Lite's `(x − 127)/128`, which the checkpoint was trained on.
///
/// Per input channel `t_c = a_c·u_c + b_c` with `a_c = 255·s_c/128` and
/// `b_c = (255·m_c − 127)/128`, so the stem weights are scaled by `a_c` and
/// the constant `Σ W·b_c` is moved into the stem BatchNorm's running mean.
/// Exact at every output position whose window lies inside the image; only
/// where "same" padding adds zeros (the stem's last row and column for even
/// sides) does the padded value differ (0 in `u` is the mean colour, 0 in
/// `t` is grey 127).
pub fn adopt_imagenet_normalisation(net: &mut EfficientNet) {
    use dronedar_core::crop::{IMAGENET_MEAN, IMAGENET_STD};
    let dev = net.conv_stem.weight.device();
    let a: [f32; 3] = std::array::from_fn(|c| 255.0 * IMAGENET_STD[c] / 128.0);
    let b: [f32; 3] = std::array::from_fn(|c| (255.0 * IMAGENET_MEAN[c] - 127.0) / 128.0);
    let a = Tensor::<1>::from_floats(a, &dev).reshape([1, 3, 1, 1]);
    let b = Tensor::<1>::from_floats(b, &dev).reshape([1, 3, 1, 1]);
    let w = net.conv_stem.weight.val();
    let cout = w.dims()[0];
    let shift: Tensor<1> = (w * b).sum_dim(3).sum_dim(2).sum_dim(1).reshape([cout]);
    // Detached: on an autodiff device these would otherwise be graph nodes
    // whose tape the first backward pass consumes, failing the second.
    net.conv_stem.weight =
        burn::module::Param::from_tensor((net.conv_stem.weight.val() * a).detach());
    let mean = net.bn0.running_mean.value();
    net.bn0.running_mean = burn::module::RunningState::new((mean - shift.detach()).detach());
}

/// Loads ImageNet weights written by `scripts/efficientnet-lite0.sh` (or any
/// safetensors file with these parameter paths and PyTorch's BatchNorm
/// names `weight`/`bias`/`running_mean`/`running_var`) into `net`.
///
/// Every backbone tensor must be present with the right shape; the
/// classifier `fc.*` and `num_batches_tracked` are ignored, anything else
/// is refused.
pub fn load_pretrained(net: &mut EfficientNet, path: &Path) -> Result<InitReport> {
    let fail = |reason: String| Error::Checkpoint {
        path: path.to_owned(),
        reason,
    };
    if !path.is_file() {
        return Err(fail("no such file".into()));
    }
    let mut store = SafetensorsStore::from_file(path)
        .with_from_adapter(PyTorchToBurnAdapter)
        .allow_partial(true);
    let result = net.load_from(&mut store).map_err(|e| fail(e.to_string()))?;
    if !result.errors.is_empty() {
        let msgs: Vec<String> = result.errors.iter().map(|e| format!("{e:?}")).collect();
        return Err(fail(msgs.join("; ")));
    }
    if !result.missing.is_empty() {
        let names: Vec<&str> = result.missing.iter().map(|(p, _)| p.as_str()).collect();
        return Err(fail(format!(
            "not EfficientNet-Lite0 weights: {} backbone tensors missing (first: {})",
            names.len(),
            names.iter().take(5).copied().collect::<Vec<_>>().join(", ")
        )));
    }
    let foreign: Vec<&String> = result
        .unused
        .iter()
        .filter(|n| !n.starts_with("fc.") && !n.ends_with("num_batches_tracked"))
        .collect();
    if !foreign.is_empty() {
        return Err(fail(format!(
            "{} tensors have no place in an EfficientNet-Lite0 backbone (first: {})",
            foreign.len(),
            foreign[0]
        )));
    }
    Ok(InitReport {
        applied: result.applied.len(),
        ignored: result.unused,
    })
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use burn::module::Module;
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::TensorData;

    use super::*;
    use crate::model::device;

    #[test]
    fn an_adopted_stem_keeps_training_after_the_first_step() {
        // adopt_imagenet_normalisation runs on the autodiff device before
        // training; parameters built from graph nodes there made the
        // second backward pass fail ("graph tape has already been consumed").
        use crate::model::{Arch, ModelSpec, RangeModel, train_device};
        use crate::train::data::{Sample, make_batch};
        use crate::train::fit::{optimizer, train_step};
        let dev = train_device();
        let spec = ModelSpec {
            arch: Arch::EfficientnetLite0,
            input_size: 64,
            box_features: 4,
            gate: true,
            uncertainty: false,
            box_norm: false,
            anchored: true,
            size_blind: false,
            aspect_blind: false,
        };
        let mut m = RangeModel::new(spec, &dev).unwrap();
        adopt_imagenet_normalisation(m.backbone_effnet.as_mut().unwrap());
        let stem = |m: &RangeModel| {
            let w = m.backbone_effnet.as_ref().unwrap().conv_stem.weight.val();
            w.into_data().try_to_vec::<f32>().unwrap()
        };
        let before = stem(&m);
        let config = crate::train::TrainConfig {
            arch: spec.arch,
            input_size: 64,
            anchored: true,
            size_blind: false,
            aspect_blind: false,
            progress: false,
            ..Default::default()
        };
        let samples: Vec<Sample> = (0..2)
            .map(|i| Sample {
                crop: vec![40 + 60 * i as u8; 64 * 64 * 3],
                features: vec![0.01, 0.005, 5e-5, 2.0],
                range_ft: 150.0 + 50.0 * i as f32,
            })
            .collect();
        let mut optim = optimizer();
        for _ in 0..3 {
            let batch = make_batch(&samples, 64, 4, &dev).unwrap();
            m = train_step(&config, m, &mut optim, batch).unwrap().0;
        }
        assert_ne!(stem(&m), before, "the stem must be trained, not frozen");
    }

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

    #[test]
    fn imagenet_fold_is_exact_where_no_padding_is_read() {
        use burn::module::{Param, RunningState};
        use burn::tensor::Distribution;
        use dronedar_core::crop::{IMAGENET_MEAN, IMAGENET_STD};

        let dev = device();
        let s = 64;
        let mut net = EfficientNet::lite0(s, &dev);
        let uniform = |lo, hi| Tensor::<1>::random([32], Distribution::Uniform(lo, hi), &dev);
        net.bn0.gamma = Param::from_tensor(uniform(0.5, 1.5));
        net.bn0.beta = Param::from_tensor(uniform(-0.5, 0.5));
        net.bn0.running_mean = RunningState::new(uniform(-0.5, 0.5));
        net.bn0.running_var = RunningState::new(uniform(0.5, 2.0));
        let pixels: Vec<f32> =
            Tensor::<1>::random([3 * s * s], Distribution::Uniform(0.0, 255.0), &dev)
                .into_data()
                .try_to_vec()
                .unwrap();
        let input = |f: &dyn Fn(f32, usize) -> f32| {
            let v: Vec<f32> = pixels
                .iter()
                .enumerate()
                .map(|(i, &p)| f(p, i / (s * s)))
                .collect();
            Tensor::<4>::from_data(TensorData::new(v, [1, 3, s, s]), &dev)
        };
        let t = input(&|p, _| (p - 127.0) / 128.0);
        let u = input(&|p, c| (p / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c]);
        let stem = |n: &EfficientNet, x| n.bn0.forward(n.conv_stem.forward(x));
        let want = stem(&net.clone().valid(), t);
        adopt_imagenet_normalisation(&mut net);
        let got = stem(&net.valid(), u);
        // Side 64 pads 0 before and 1 after: the last output row and column
        // read padding.
        let o = s / 2 - 1;
        let diff: Vec<f32> = (got - want)
            .slice([0..1, 0..32, 0..o, 0..o])
            .abs()
            .into_data()
            .try_to_vec()
            .unwrap();
        let max = diff.iter().copied().fold(0f32, f32::max);
        assert!(max < 1e-4, "fold off by {max} inside the padding");
    }

    #[test]
    fn load_pretrained_refuses_files_without_the_backbone() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fc-only.safetensors");
        let raw = vec![0u8; 4 * 1000];
        let views = vec![(
            "fc.bias".to_owned(),
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![1000], &raw)
                .unwrap(),
        )];
        safetensors::serialize_to_file(views, None, &path).unwrap();
        let mut net = EfficientNet::lite0(64, &device());
        let err = load_pretrained(&mut net, &path).unwrap_err().to_string();
        assert!(err.contains("backbone tensors missing"), "{err}");
        let err = load_pretrained(&mut net, &dir.path().join("none")).unwrap_err();
        assert!(err.to_string().contains("no such file"), "{err}");
    }

    /// The ImageNet classifier of the checkpoint, for the photo test only.
    #[derive(Module, Debug)]
    struct Classifier {
        fc: Linear,
    }

    fn cache_file(name: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../.cache/efficientnet-lite0")
            .join(name)
    }

    /// The photo's centre square (224/256 of the short side, TensorFlow's
    /// eval crop), bicubic-resized to 224², RGB `[3, 224, 224]` in 0..255.
    fn photo(name: &str) -> Vec<f32> {
        let img = image::open(cache_file(name)).unwrap().to_rgb8();
        let (w, h) = img.dimensions();
        let side = w.min(h) * 224 / 256;
        let crop =
            image::imageops::crop_imm(&img, (w - side) / 2, (h - side) / 2, side, side).to_image();
        let img = image::imageops::resize(&crop, 224, 224, image::imageops::FilterType::CatmullRom);
        let mut out = vec![0f32; 3 * 224 * 224];
        for (x, y, p) in img.enumerate_pixels() {
            for c in 0..3 {
                out[c * 224 * 224 + (y * 224 + x) as usize] = f32::from(p[c]);
            }
        }
        out
    }

    /// ImageNet logits of one `[3, 224, 224]` input.
    fn logits(net: &EfficientNet, fc: &Classifier, x: Vec<f32>) -> Vec<f32> {
        let x = Tensor::from_data(TensorData::new(x, [1, 3, 224, 224]), &device());
        fc.fc
            .forward(net.forward(x))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    }

    /// A pixel value in 0..255 of channel `c` to the network's input.
    type Normalise = fn(f32, usize) -> f32;

    /// TensorFlow EfficientNet-Lite's `(x − 127) / 128`.
    fn tf_lite(v: f32, _c: usize) -> f32 {
        (v - 127.0) / 128.0
    }

    /// The ImageNet mean/std of the ResNets (and of `dronedar-core`).
    fn imagenet(v: f32, c: usize) -> f32 {
        (v / 255.0 - dronedar_core::crop::IMAGENET_MEAN[c]) / dronedar_core::crop::IMAGENET_STD[c]
    }

    /// ImageNet classes: 281 tabby, 282 tiger cat, 285 Egyptian cat, 967 espresso.
    #[test]
    fn imagenet_weights_classify_the_cat_and_the_coffee() {
        let weights = std::env::var_os("EFFNET_LITE0_WEIGHTS")
            .map(PathBuf::from)
            .unwrap_or_else(|| cache_file("efficientnet-lite0.safetensors"));
        let have = weights.is_file()
            && cache_file("chelsea.png").is_file()
            && cache_file("coffee.png").is_file();
        if !have {
            let why = format!(
                "{} or the test photos beside it are missing; run scripts/efficientnet-lite0.sh",
                weights.display()
            );
            assert!(
                std::env::var_os("EFFNET_LITE0_REQUIRED").is_none(),
                "EFFNET_LITE0_REQUIRED is set but {why}"
            );
            println!("skipping the EfficientNet-Lite0 ImageNet test: {why}");
            return;
        }
        let dev = device();
        let mut net = EfficientNet::lite0(224, &dev);
        let report = load_pretrained(&mut net, &weights).unwrap();
        // 49 BatchNorms × 4 + 49 convs; `fc.weight`/`fc.bias` left over.
        assert_eq!(report.applied, 49 * 5);
        assert_eq!(report.ignored.len(), 2, "{:?}", report.ignored);
        let mut fc = Classifier {
            fc: LinearConfig::new(FEATURE_DIM, 1000).init(&dev),
        };
        let mut store = SafetensorsStore::from_file(&weights)
            .with_from_adapter(PyTorchToBurnAdapter)
            .allow_partial(true);
        let r = fc.load_from(&mut store).unwrap();
        assert_eq!((r.applied.len(), r.missing.len()), (2, 0));
        let net = net.valid();

        let norms: [(&str, Normalise); 2] =
            [("(x-127)/128", tf_lite), ("imagenet mean/std", imagenet)];
        let mut folded = EfficientNet::lite0(224, &dev);
        load_pretrained(&mut folded, &weights).unwrap();
        adopt_imagenet_normalisation(&mut folded);
        let folded = folded.valid();
        let mut hits = [0usize; 2];
        let (mut folded_diff, mut folded_same) = (0f32, true);
        for (photo_name, want) in [
            ("chelsea.png", &[281, 282, 285][..]),
            ("coffee.png", &[967]),
        ] {
            let raw = photo(photo_name);
            for (k, (norm_name, norm)) in norms.iter().enumerate() {
                let x: Vec<f32> = raw
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| norm(v, i / (224 * 224)))
                    .collect();
                let logits = logits(&net, &fc, x);
                if k == 0 {
                    // The same photo through the folded stem on ImageNet input.
                    let u: Vec<f32> = raw
                        .iter()
                        .enumerate()
                        .map(|(i, &v)| imagenet(v, i / (224 * 224)))
                        .collect();
                    let f = self::logits(&folded, &fc, u);
                    let diff = f
                        .iter()
                        .zip(&logits)
                        .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
                    let top_f = (0..f.len()).max_by(|&a, &b| f[a].total_cmp(&f[b])).unwrap();
                    println!(
                        "{photo_name} under imagenet mean/std with the stem folded \
                         (adopt_imagenet_normalisation): top-1 {top_f}, max |logit − \
                         (x-127)/128 logit| {diff:.3}"
                    );
                    folded_diff = folded_diff.max(diff);
                    folded_same &= want.contains(&top_f);
                }
                let mut order: Vec<usize> = (0..logits.len()).collect();
                order.sort_by(|&a, &b| logits[b].total_cmp(&logits[a]));
                let top1 = order[0];
                let ok = want.contains(&top1);
                hits[k] += usize::from(ok);
                let z: f32 = logits.iter().map(|&l| (l - logits[top1]).exp()).sum();
                let right = order.iter().find(|c| want.contains(c)).unwrap();
                let wrong = order.iter().find(|c| !want.contains(c)).unwrap();
                let top5: Vec<(usize, f32)> = order[..5].iter().map(|&c| (c, logits[c])).collect();
                println!(
                    "{photo_name} under {norm_name}: top-1 {top1} (p {:.3}){}; logit margin of \
                     the best right class {right} over the best wrong one {wrong}: {:.2}; \
                     top-5 {top5:?}",
                    1.0 / z,
                    if ok { "" } else { " WRONG" },
                    logits[*right] - logits[*wrong],
                );
            }
        }
        // Both normalisations get both photos (the margins, printed, are
        // what tells them apart).
        assert_eq!(hits, [2, 2], "photos classified per normalisation");
        assert!(folded_same, "the folded stem misclassified a photo");
        assert!(folded_diff < 0.2, "folded stem: logits {folded_diff} off");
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
