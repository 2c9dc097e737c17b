//! `--init FILE`: every way pretrained backbone weights are loaded. A
//! ResNet takes a torchvision-named safetensors state dict (`conv1.weight`,
//! `bn1.running_var`, `layer2.0.downsample.0.weight`, …), as written by
//! `safetensors.torch.save_file(torchvision.models.resnet18(weights=…).state_dict(), …)`;
//! EfficientNet-Lite0 the checkpoint `scripts/efficientnet-lite0.sh`
//! converts, with its input normalisation folded into the stem.
//!
//! Every backbone tensor must be in the file with the right shape; `fc.*`
//! (the ImageNet classifier) and `num_batches_tracked` are ignored, anything
//! else is refused (one check, `check_load`, for every backbone), and the
//! range head keeps its fresh initialisation.

use std::path::Path;

use burn::store::{ApplyResult, ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};
use burn::tensor::Tensor;

use super::RangeModel;
use super::efficientnet::EfficientNet;
use crate::error::{Error, Result};

/// What an init applied.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InitReport {
    /// Backbone tensors loaded.
    pub applied: usize,
    /// Tensors in the file the backbone has no use for (`fc.*`, …).
    pub ignored: Vec<String>,
}

/// `--init`: the converted EfficientNet-Lite0 checkpoint
/// (`scripts/efficientnet-lite0.sh`) for that backbone, with its
/// `(x − 127)/128` input folded into the stem so it serves under the
/// contract's ImageNet normalisation; torchvision weights for a ResNet.
pub fn load_init(model: &mut RangeModel, path: &Path) -> Result<InitReport> {
    match model.backbone_effnet.as_mut() {
        Some(net) => {
            let report = load_pretrained(net, path)?;
            adopt_imagenet_normalisation(net);
            Ok(report)
        }
        None => load_torchvision(model, path),
    }
}

/// Loads torchvision-named weights into the model's ResNet backbone.
pub fn load_torchvision(model: &mut RangeModel, path: &Path) -> Result<InitReport> {
    let fail = failure(path);
    let Some(backbone) = model.backbone.as_mut() else {
        return Err(fail(
            "--init loads torchvision ResNet weights; DroneRanger has no ResNet backbone".into(),
        ));
    };
    if !path.is_file() {
        return Err(fail("no such file".into()));
    }
    // torchvision's `downsample` is a Sequential (0 = conv, 1 = bn); ours
    // names the two fields. BN `weight`/`bias` become `gamma`/`beta` in the
    // adapter.
    let mut store = SafetensorsStore::from_file(path)
        .with_from_adapter(PyTorchToBurnAdapter)
        .with_key_remapping(r"\.downsample\.0\.", ".downsample.conv.")
        .with_key_remapping(r"\.downsample\.1\.", ".downsample.bn.")
        .allow_partial(true);
    let result = backbone
        .load_from(&mut store)
        .map_err(|e| fail(e.to_string()))?;
    check_load(
        result,
        path,
        "not a torchvision ResNet of this depth",
        &format!("a {}", model.spec.arch.name()),
    )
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
    let fail = failure(path);
    if !path.is_file() {
        return Err(fail("no such file".into()));
    }
    let mut store = SafetensorsStore::from_file(path)
        .with_from_adapter(PyTorchToBurnAdapter)
        .allow_partial(true);
    let result = net.load_from(&mut store).map_err(|e| fail(e.to_string()))?;
    check_load(
        result,
        path,
        "not EfficientNet-Lite0 weights",
        "an EfficientNet-Lite0",
    )
}

/// A load error naming the weights file.
fn failure(path: &Path) -> impl Fn(String) -> Error + '_ {
    move |reason| Error::Checkpoint {
        path: path.to_owned(),
        reason,
    }
}

/// The one check of a load into a backbone: no tensor refused, none of
/// the backbone's missing (`not_these` says what the file then is not),
/// and nothing in the file beyond the ImageNet classifier and BatchNorm
/// counters (`backbone` names the backbone with its article).
fn check_load(
    result: ApplyResult,
    path: &Path,
    not_these: &str,
    backbone: &str,
) -> Result<InitReport> {
    let fail = failure(path);
    if !result.errors.is_empty() {
        let msgs: Vec<String> = result.errors.iter().map(|e| format!("{e:?}")).collect();
        return Err(fail(msgs.join("; ")));
    }
    if !result.missing.is_empty() {
        let names: Vec<&str> = result.missing.iter().map(|(p, _)| p.as_str()).collect();
        return Err(fail(format!(
            "{not_these}: {} backbone tensors missing (first: {})",
            names.len(),
            names.iter().take(5).copied().collect::<Vec<_>>().join(", ")
        )));
    }
    // Extra tensors beyond the classifier mean another network (a
    // ResNet-34 file holds every ResNet-18 tensor and more); loading part
    // of it would silently give a different one.
    let foreign: Vec<&String> = result
        .unused
        .iter()
        .filter(|n| !n.starts_with("fc.") && !n.ends_with("num_batches_tracked"))
        .collect();
    if !foreign.is_empty() {
        return Err(fail(format!(
            "{} tensors have no place in {backbone} backbone (first: {})",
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
    use crate::model::efficientnet::FEATURE_DIM;

    #[test]
    fn an_adopted_stem_keeps_training_after_the_first_step() {
        // adopt_imagenet_normalisation runs on the autodiff device before
        // training; parameters built from graph nodes there made the
        // second backward pass fail ("graph tape has already been consumed").
        use crate::model::{Arch, ModelSpec, RangeModel, train_device};
        use crate::train::data::{TrainingSample, make_batch};
        use crate::train::step::{optimizer, train_step};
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
        let samples: Vec<TrainingSample> = (0..2)
            .map(|i| TrainingSample {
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
}
