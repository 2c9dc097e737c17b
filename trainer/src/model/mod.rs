//! The paper's models: DroneDAR (a ResNet or EfficientNet-Lite0 backbone
//! with the gated range head) and the DroneRanger baseline (a small flattened CNN with the same
//! head), built from a [`ModelSpec`].
//!
//! Every tensor here lives on a [`burn::tensor::Device`]; [`device`] and
//! [`train_device`] are the one place that picks the backend.

pub mod efficientnet;
pub mod head;
pub mod init;
pub mod ranger;
pub mod resnet;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use efficientnet::EfficientNet;
use head::Head;
use ranger::Ranger;
use resnet::{ResNet, ResNetShape};

/// The smallest crop side the trainer supports.
pub const MIN_INPUT_SIZE: u32 = 64;

/// The backend choice point: flex (pure-Rust CPU) unless the `cuda`
/// feature is on and `DRONEDAR_DEVICE=cuda` asks for it.
pub fn device() -> Device {
    #[cfg(feature = "cuda")]
    if std::env::var("DRONEDAR_DEVICE").is_ok_and(|v| v == "cuda") {
        return Device::cuda(0);
    }
    Device::flex()
}

/// [`device`] with gradients.
pub fn train_device() -> Device {
    device().autodiff()
}

/// Backbone architectures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Arch {
    Resnet18,
    Resnet34,
    Resnet50,
    /// EfficientNet-Lite0 ([`efficientnet`]), ImageNet weights via `--init`.
    EfficientnetLite0,
    /// The DroneRanger baseline.
    Ranger,
}

impl Arch {
    pub fn name(self) -> &'static str {
        match self {
            Self::Resnet18 => "resnet18",
            Self::Resnet34 => "resnet34",
            Self::Resnet50 => "resnet50",
            Self::EfficientnetLite0 => "efficientnet-lite0",
            Self::Ranger => "ranger",
        }
    }

    pub fn from_name(name: &str) -> Result<Self> {
        [
            Self::Resnet18,
            Self::Resnet34,
            Self::Resnet50,
            Self::EfficientnetLite0,
            Self::Ranger,
        ]
        .into_iter()
        .find(|a| a.name() == name)
        .ok_or_else(|| {
            Error::Config(format!(
                "unknown architecture {name:?}; expected resnet18, resnet34, resnet50, \
                 efficientnet-lite0 or ranger"
            ))
        })
    }

    fn resnet_shape(self) -> Option<ResNetShape> {
        match self {
            Self::Resnet18 => Some(ResNetShape::RESNET18),
            Self::Resnet34 => Some(ResNetShape::RESNET34),
            Self::Resnet50 => Some(ResNetShape::RESNET50),
            Self::EfficientnetLite0 | Self::Ranger => None,
        }
    }
}

/// What to build.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelSpec {
    pub arch: Arch,
    /// Crop side S (≥ [`MIN_INPUT_SIZE`]).
    pub input_size: u32,
    /// Number of box features F.
    pub box_features: usize,
    /// The box gate; `false` is the paper's `--no-gate` ablation.
    pub gate: bool,
    /// A second output, `log_var` (log of the range variance in ft²).
    #[serde(default)]
    pub uncertainty: bool,
    /// Log-standardise the box features inside the model ([`head::BoxNorm`]).
    #[serde(default)]
    pub box_norm: bool,
    /// The MLP corrects a pinhole prior within a bound ([`head::Anchor`])
    /// instead of being the range.
    #[serde(default)]
    pub anchored: bool,
    /// The anchored head's correction sees the box's aspect ratio but not
    /// its size ([`head::Head::blind_to`]).
    #[serde(default)]
    pub size_blind: bool,
    /// The anchored head's correction sees the box's size (its area) but
    /// not its shape ([`head::Head::blind_to`]); with `size_blind`, no box
    /// feature at all.
    #[serde(default)]
    pub aspect_blind: bool,
}

impl ModelSpec {
    /// The contract's `dronedar.architecture` value, e.g.
    /// `dronedar-resnet18`, `dronedar-resnet18-nogate`, `droneranger`.
    pub fn architecture(&self) -> String {
        let base = match self.arch {
            Arch::Ranger => "droneranger".to_owned(),
            a => format!("dronedar-{}", a.name()),
        };
        let base = if self.gate {
            base
        } else {
            format!("{base}-nogate")
        };
        match (self.anchored, self.size_blind, self.aspect_blind) {
            (false, _, _) => base,
            (true, false, false) => format!("{base}-anchored"),
            (true, true, false) => format!("{base}-anchored-sizeblind"),
            (true, false, true) => format!("{base}-anchored-aspectblind"),
            (true, true, true) => format!("{base}-anchored-boxblind"),
        }
    }

    /// Length of the image feature vector C that the head sees.
    pub fn feature_dim(&self) -> usize {
        match (self.arch, self.arch.resnet_shape()) {
            (Arch::EfficientnetLite0, _) => efficientnet::FEATURE_DIM,
            (_, Some(s)) => s.feature_dim(),
            (_, None) => ranger::feature_dim(self.input_size as usize),
        }
    }

    pub fn validate(&self) -> Result<()> {
        if self.input_size < MIN_INPUT_SIZE {
            return Err(Error::Config(format!(
                "input size {} is below the supported minimum {MIN_INPUT_SIZE}",
                self.input_size
            )));
        }
        if self.box_features == 0 {
            return Err(Error::Config(
                "the model needs at least one box feature".into(),
            ));
        }
        for (key, on) in [
            ("size_blind", self.size_blind),
            ("aspect_blind", self.aspect_blind),
        ] {
            if on && !(self.anchored && self.box_features == head::BOX_ASPECT + 1) {
                return Err(Error::Config(format!(
                    "{key} needs the anchored head and the four box features \
                     [w, h, w·h, w/h] (it hides some of them from the correction)"
                )));
            }
        }
        Ok(())
    }
}

/// A range model: exactly one of `backbone` (DroneDAR, ResNet),
/// `backbone_effnet` (DroneDAR, EfficientNet-Lite0) and `ranger`
/// (DroneRanger) is present. Options rather than an enum keep the
/// parameter paths torchvision's (`backbone.layer1.0.conv1.weight`), since
/// burn puts an enum's variant name into every path.
#[derive(Module, Debug)]
pub struct RangeModel {
    pub backbone: Option<ResNet>,
    pub backbone_effnet: Option<EfficientNet>,
    pub ranger: Option<Ranger>,
    pub head: Head,
    #[module(skip)]
    pub spec: ModelSpec,
}

impl RangeModel {
    /// Builds a freshly initialised model on `device` (seed the device
    /// first for reproducible weights).
    pub fn new(spec: ModelSpec, device: &Device) -> Result<Self> {
        spec.validate()?;
        let (mut backbone, mut backbone_effnet, mut ranger) = (None, None, None);
        match (spec.arch, spec.arch.resnet_shape()) {
            (Arch::EfficientnetLite0, _) => {
                backbone_effnet = Some(EfficientNet::lite0(spec.input_size as usize, device));
            }
            (_, Some(shape)) => backbone = Some(ResNet::new(shape, device)),
            (_, None) => ranger = Some(Ranger::new(device)),
        }
        let head = Head::new(
            spec.feature_dim(),
            spec.box_features,
            spec.gate,
            spec.uncertainty,
            spec.box_norm,
            device,
        );
        let head = if spec.anchored {
            head.anchored(head::Anchor::DEFAULT_BOUND, device)
        } else {
            head
        };
        let head = if spec.size_blind || spec.aspect_blind {
            head.blind_to(
                spec.box_features,
                spec.size_blind,
                spec.aspect_blind,
                device,
            )
        } else {
            head
        };
        Ok(Self {
            backbone,
            backbone_effnet,
            ranger,
            head,
            spec,
        })
    }

    /// `crop` `[N, 3, S, S]` (normalised), `bbox` `[N, F]` → `range_ft` `[N, 1]`.
    /// Training or eval behaviour follows the device and [`Module::valid`].
    pub fn forward(&self, crop: Tensor<4>, bbox: Tensor<2>) -> Tensor<2> {
        self.forward_all(crop, bbox).0
    }

    /// [`Self::forward`] plus `log_var` `[N, 1]` when the spec asks for it.
    pub fn forward_all(&self, crop: Tensor<4>, bbox: Tensor<2>) -> (Tensor<2>, Option<Tensor<2>>) {
        self.forward_spans(crop, bbox, None)
    }

    /// [`Self::forward_all`] with each sample's anchor span `log_span`
    /// `[N, 1]` (`ln S`, S in ft per radian) in place of the learned one
    /// ([`head::Head::forward_spans`]).
    pub fn forward_spans(
        &self,
        crop: Tensor<4>,
        bbox: Tensor<2>,
        log_span: Option<Tensor<2>>,
    ) -> (Tensor<2>, Option<Tensor<2>>) {
        let features = match (&self.backbone, &self.backbone_effnet, &self.ranger) {
            (Some(b), _, _) => b.forward(crop),
            (None, Some(e), _) => e.forward(crop),
            (None, None, Some(r)) => r.forward(crop),
            // An invariant of `new`, which checkpoints are loaded onto.
            (None, None, None) => panic!("RangeModel without a backbone"),
        };
        self.head.forward_spans(features, bbox, log_span)
    }
}

impl RangeModel {
    /// Every BatchNorm of the backbone, in forward order (for tests that set
    /// non-trivial running statistics, and for inspection).
    pub fn batch_norms_mut(&mut self) -> Vec<&mut burn::nn::BatchNorm> {
        let mut out = Vec::new();
        if let Some(b) = &mut self.backbone {
            out.push(&mut b.bn1);
            for stage in [&mut b.layer1, &mut b.layer2, &mut b.layer3, &mut b.layer4] {
                for block in stage.iter_mut() {
                    out.push(&mut block.bn1);
                    out.push(&mut block.bn2);
                    if let Some(bn3) = &mut block.bn3 {
                        out.push(bn3);
                    }
                    if let Some(d) = &mut block.downsample {
                        out.push(&mut d.bn);
                    }
                }
            }
        }
        if let Some(e) = &mut self.backbone_effnet {
            out.extend(e.batch_norms_mut());
        }
        if let Some(r) = &mut self.ranger {
            out.extend(r.stages.iter_mut().map(|s| &mut s.bn));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(arch: Arch, gate: bool) -> ModelSpec {
        ModelSpec {
            arch,
            input_size: 64,
            box_features: 4,
            gate,
            uncertainty: false,
            box_norm: false,
            anchored: false,
            size_blind: false,
            aspect_blind: false,
        }
    }

    #[test]
    fn blind_heads_are_named_and_need_the_anchored_head() {
        let mut sp = spec(Arch::Ranger, true);
        sp.aspect_blind = true;
        let err = sp.validate().unwrap_err().to_string();
        assert!(
            err.contains("aspect_blind needs the anchored head"),
            "{err}"
        );
        sp.anchored = true;
        sp.validate().unwrap();
        assert_eq!(sp.architecture(), "droneranger-anchored-aspectblind");
        sp.size_blind = true;
        assert_eq!(sp.architecture(), "droneranger-anchored-boxblind");
        sp.aspect_blind = false;
        assert_eq!(sp.architecture(), "droneranger-anchored-sizeblind");
        sp.box_features = 3;
        let err = sp.validate().unwrap_err().to_string();
        assert!(err.contains("size_blind needs"), "{err}");
    }

    #[test]
    fn backbones_have_torchvisions_parameter_counts() {
        // torchvision's totals minus the ImageNet classifier `fc`.
        let dev = device();
        for (arch, want) in [
            (Arch::Resnet18, 11_689_512 - 513_000),
            (Arch::Resnet34, 21_797_672 - 513_000),
            (Arch::Resnet50, 25_557_032 - 2_049_000),
        ] {
            let mut m = RangeModel::new(spec(arch, true), &dev).unwrap();
            let got = m.backbone.as_ref().unwrap().num_params();
            // burn counts the BN running mean and variance too; torchvision
            // counts them as buffers.
            let bn_channels: usize = m.batch_norms_mut().iter().map(|b| b.gamma.dims()[0]).sum();
            assert_eq!(got - 2 * bn_channels, want, "{arch:?}");
        }
    }

    #[test]
    fn head_sizes_follow_gate_and_backbone() {
        let dev = device();
        let gated = RangeModel::new(spec(Arch::Resnet18, true), &dev).unwrap();
        let plain = RangeModel::new(spec(Arch::Resnet18, false), &dev).unwrap();
        // Gate Linear(4 → 512) = 4·512 + 512.
        assert_eq!(
            gated.head.num_params() - plain.head.num_params(),
            4 * 512 + 512
        );
        // fc1 (512+4 → 256) and fc2 (256 → 1).
        assert_eq!(plain.head.num_params(), 516 * 256 + 256 + 257);
        let ranger = RangeModel::new(spec(Arch::Ranger, true), &dev).unwrap();
        assert_eq!(ranger.head.fc1.weight.dims(), [128 + 4, 256]);
        let y = ranger.valid().forward(
            Tensor::zeros([3, 3, 64, 64], &dev),
            Tensor::zeros([3, 4], &dev),
        );
        assert_eq!(y.dims(), [3, 1]);
        let mut unc = spec(Arch::Resnet18, true);
        unc.uncertainty = true;
        let m = RangeModel::new(unc, &dev).unwrap();
        assert_eq!(m.head.num_params() - gated.head.num_params(), 256 + 1);
        let (r, lv) = m.valid().forward_all(
            Tensor::zeros([2, 3, 64, 64], &dev),
            Tensor::zeros([2, 4], &dev),
        );
        assert_eq!((r.dims(), lv.map(|t| t.dims())), ([2, 1], Some([2, 1])));
        assert_eq!(
            spec(Arch::Ranger, false).architecture(),
            "droneranger-nogate"
        );
        let mut small = spec(Arch::Resnet18, true);
        small.input_size = 63;
        assert!(RangeModel::new(small, &dev).is_err());
        assert!(Arch::from_name("vgg16").is_err());
    }
}
