//! `--init FILE`: ImageNet (or any) backbone weights from a
//! torchvision-named safetensors state dict (`conv1.weight`,
//! `bn1.running_var`, `layer2.0.downsample.0.weight`, …), as written by
//! `safetensors.torch.save_file(torchvision.models.resnet18(weights=…).state_dict(), …)`.
//!
//! Every backbone tensor must be in the file with the right shape; `fc.*`
//! (the ImageNet classifier) and `num_batches_tracked` are ignored, and the
//! range head keeps its fresh initialisation.

use std::path::Path;

use burn::store::{ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};

use super::RangeModel;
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
            let report = super::efficientnet::load_pretrained(net, path)?;
            super::efficientnet::adopt_imagenet_normalisation(net);
            Ok(report)
        }
        None => load_torchvision(model, path),
    }
}

/// Loads torchvision-named weights into the model's ResNet backbone.
pub fn load_torchvision(model: &mut RangeModel, path: &Path) -> Result<InitReport> {
    let fail = |reason: String| Error::Checkpoint {
        path: path.to_owned(),
        reason,
    };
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
    if !result.errors.is_empty() {
        let msgs: Vec<String> = result.errors.iter().map(|e| format!("{e:?}")).collect();
        return Err(fail(msgs.join("; ")));
    }
    if !result.missing.is_empty() {
        let names: Vec<&str> = result.missing.iter().map(|(p, _)| p.as_str()).collect();
        return Err(fail(format!(
            "not a torchvision ResNet of this depth: {} backbone tensors missing (first: {})",
            names.len(),
            names.iter().take(5).copied().collect::<Vec<_>>().join(", ")
        )));
    }
    // Extra tensors beyond the classifier mean a deeper ResNet (a ResNet-34
    // file holds every ResNet-18 tensor and more); loading part of it would
    // silently give a different network.
    let foreign: Vec<&String> = result
        .unused
        .iter()
        .filter(|n| !n.starts_with("fc.") && !n.ends_with("num_batches_tracked"))
        .collect();
    if !foreign.is_empty() {
        return Err(fail(format!(
            "{} tensors have no place in a {} backbone (first: {})",
            foreign.len(),
            model.spec.arch.name(),
            foreign[0]
        )));
    }
    Ok(InitReport {
        applied: result.applied.len(),
        ignored: result.unused,
    })
}
