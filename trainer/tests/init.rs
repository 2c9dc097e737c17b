//! `--init`: a torchvision-named ResNet state dict, generated here with
//! torchvision's key scheme written out independently of the loader, lands
//! in the right parameters; files of another depth are refused.

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::Tensor;
use dronedar_trainer::model::init::load_torchvision;
use dronedar_trainer::model::{Arch, ModelSpec, RangeModel, device};
use safetensors::{Dtype, tensor::TensorView};

/// torchvision `resnet18/34` state-dict keys and shapes.
fn torchvision_basic(blocks: [usize; 4]) -> Vec<(String, Vec<usize>)> {
    let mut keys = vec![("conv1.weight".to_owned(), vec![64, 3, 7, 7])];
    let bn = |keys: &mut Vec<(String, Vec<usize>)>, p: &str, c: usize| {
        for n in ["weight", "bias", "running_mean", "running_var"] {
            keys.push((format!("{p}.{n}"), vec![c]));
        }
        keys.push((format!("{p}.num_batches_tracked"), vec![]));
    };
    bn(&mut keys, "bn1", 64);
    let mut cin = 64;
    for (i, &n) in blocks.iter().enumerate() {
        let c = 64 << i;
        for j in 0..n {
            let p = format!("layer{}.{j}", i + 1);
            keys.push((format!("{p}.conv1.weight"), vec![c, cin, 3, 3]));
            bn(&mut keys, &format!("{p}.bn1"), c);
            keys.push((format!("{p}.conv2.weight"), vec![c, c, 3, 3]));
            bn(&mut keys, &format!("{p}.bn2"), c);
            if j == 0 && i > 0 {
                keys.push((format!("{p}.downsample.0.weight"), vec![c, cin, 1, 1]));
                bn(&mut keys, &format!("{p}.downsample.1"), c);
            }
            cin = c;
        }
    }
    keys.push(("fc.weight".into(), vec![1000, 512]));
    keys.push(("fc.bias".into(), vec![1000]));
    keys
}

/// Writes the keys with distinct values: element k of tensor t is
/// `t + k·1e-4` (i64 zeros for `num_batches_tracked`). Returns the values.
fn write_state_dict(path: &Path, keys: &[(String, Vec<usize>)]) -> BTreeMap<String, Vec<f32>> {
    let mut values = BTreeMap::new();
    let mut bytes: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    for (t, (name, shape)) in keys.iter().enumerate() {
        let n: usize = shape.iter().product();
        if name.ends_with("num_batches_tracked") {
            bytes.push((
                name.clone(),
                Dtype::I64,
                shape.clone(),
                0i64.to_le_bytes().to_vec(),
            ));
            continue;
        }
        let v: Vec<f32> = (0..n).map(|k| t as f32 + k as f32 * 1e-4).collect();
        let raw = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        bytes.push((name.clone(), Dtype::F32, shape.clone(), raw));
        values.insert(name.clone(), v);
    }
    let views: Vec<(String, TensorView)> = bytes
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize_to_file(views, None, path).unwrap();
    values
}

fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn model(arch: Arch) -> RangeModel {
    let spec = ModelSpec {
        arch,
        input_size: 64,
        box_features: 4,
        gate: true,
        uncertainty: false,
        box_norm: false,
        anchored: false,
        size_blind: false,
        aspect_blind: false,
    };
    RangeModel::new(spec, &device()).unwrap()
}

#[test]
fn torchvision_resnet18_weights_load_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("resnet18.safetensors");
    let want = write_state_dict(&path, &torchvision_basic([2, 2, 2, 2]));
    let mut m = model(Arch::Resnet18);
    let head_before = vals(m.head.fc1.weight.val());
    let report = load_torchvision(&mut m, &path).unwrap();
    // 1 + 4 + (per block 2 convs + 8 BN) × 8 + 3 projections × 5, all but fc.
    assert_eq!(report.applied, 1 + 4 + 8 * 10 + 3 * 5);
    assert!(report.ignored.iter().any(|n| n == "fc.weight"));

    let b = m.backbone.as_ref().unwrap();
    assert_eq!(vals(b.conv1.weight.val()), want["conv1.weight"]);
    assert_eq!(vals(b.bn1.gamma.val()), want["bn1.weight"]);
    assert_eq!(vals(b.bn1.beta.val()), want["bn1.bias"]);
    assert_eq!(vals(b.bn1.running_mean.value()), want["bn1.running_mean"]);
    let ds = b.layer3[0].downsample.as_ref().unwrap();
    assert_eq!(
        vals(ds.conv.weight.val()),
        want["layer3.0.downsample.0.weight"]
    );
    assert_eq!(
        vals(ds.bn.running_var.value()),
        want["layer3.0.downsample.1.running_var"]
    );
    assert_eq!(
        vals(b.layer4[1].conv2.weight.val()),
        want["layer4.1.conv2.weight"]
    );
    // The head is not part of a torchvision file and keeps its init.
    assert_eq!(vals(m.head.fc1.weight.val()), head_before);
}

#[test]
fn other_depths_and_backbones_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let r18 = dir.path().join("r18.safetensors");
    let r34 = dir.path().join("r34.safetensors");
    write_state_dict(&r18, &torchvision_basic([2, 2, 2, 2]));
    write_state_dict(&r34, &torchvision_basic([3, 4, 6, 3]));

    let err = load_torchvision(&mut model(Arch::Resnet18), &r34)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no place in a resnet18"), "{err}");
    let err = load_torchvision(&mut model(Arch::Resnet34), &r18)
        .unwrap_err()
        .to_string();
    assert!(err.contains("missing"), "{err}");
    let err = load_torchvision(&mut model(Arch::Resnet50), &r18)
        .unwrap_err()
        .to_string();
    assert!(err.contains("r18.safetensors"), "{err}");
    let err = load_torchvision(&mut model(Arch::Ranger), &r18)
        .unwrap_err()
        .to_string();
    assert!(err.contains("DroneRanger"), "{err}");
    let err = load_torchvision(&mut model(Arch::Resnet18), &dir.path().join("none"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("no such file"), "{err}");
}
