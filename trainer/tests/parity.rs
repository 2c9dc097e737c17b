//! The required export parity test: onnxruntime (CPU) running the exported
//! eval graph vs burn's own eval forward, on random inputs and on real
//! synthetic crops, for DroneDAR
//! ResNet-18, its no-gate variant and DroneRanger. BatchNorm running
//! statistics and affine parameters are randomised so that the folding of
//! BN into the convolutions is really exercised.
//!
//! Needs `ORT_DYLIB_PATH` (set by `make test`, or
//! `ORT_DYLIB_PATH=$(bash scripts/setup-onnxruntime.sh cpu | tail -1)`).

mod common;

use std::sync::OnceLock;

use burn::module::{Module, Param, RunningState};
use burn::tensor::{Distribution, Tensor, TensorData};
use dronedar_core::contract::ModelContract;
use dronedar_core::features::BoxFeatureSet;
use dronedar_core::units::RangeUnit;
use dronedar_trainer::cache::{CropCache, cache_file_name};
use dronedar_trainer::dataset::{ReadOptions, read_dataset};
use dronedar_trainer::export::export_onnx;
use dronedar_trainer::model::{Arch, ModelSpec, RangeModel, device};
use dronedar_trainer::prepare::prepare;
use dronedar_trainer::train::CacheSource;
use dronedar_trainer::train::data::{SampleSource, make_batch};
use ort::environment::Environment;
use ort::session::Session;
use ort::value::Tensor as OrtTensor;

static ENV: OnceLock<Environment> = OnceLock::new();

fn ort_env() -> &'static Environment {
    ENV.get_or_init(|| {
        let path = std::env::var("ORT_DYLIB_PATH").expect(
            "ORT_DYLIB_PATH must name libonnxruntime (run `make test` or scripts/setup-onnxruntime.sh)",
        );
        ort::init_from(path).unwrap().build().unwrap()
    })
}

fn uniform<const D: usize>(shape: [usize; D], lo: f64, hi: f64) -> Tensor<D> {
    Tensor::random(shape, Distribution::Uniform(lo, hi), &device())
}

/// A model as after training: random BN statistics and affine, and an
/// output layer scaled so that outputs are ranges of real size that vary
/// by tens of feet between inputs: then the relative error is dominated
/// neither by outputs near zero nor by a constant bias. `calib` is the batch
/// the output layer is scaled on; the parity tests pass their own inputs,
/// because real crops are much alike and a layer scaled on noise spread
/// them over only a few feet (once 238–245 ft, which failed the spread check).
fn trained_like(spec: ModelSpec, seed: u64, calib: Option<(Tensor<4>, Tensor<2>)>) -> RangeModel {
    let dev = device();
    dev.seed(seed);
    let mut m = RangeModel::new(spec, &dev).unwrap();
    if spec.box_norm {
        // Statistics of a spread of box sizes, so mean and scale are far
        // from the identity.
        let feats: Vec<f32> = (0..64 * spec.box_features)
            .map(|i| 0.005 + 0.4 * ((i * 37 % 101) as f32 / 101.0).powi(2))
            .collect();
        m.head = m.head.with_box_stats(&feats, spec.box_features, &dev);
    }
    for bn in m.batch_norms_mut() {
        let [c] = bn.gamma.dims();
        bn.gamma = Param::from_tensor(uniform([c], 0.5, 1.5));
        bn.beta = Param::from_tensor(uniform([c], -0.5, 0.5));
        bn.running_mean = RunningState::new(uniform([c], -0.5, 0.5));
        bn.running_var = RunningState::new(uniform([c], 0.5, 2.0));
    }
    if spec.anchored {
        // A prior of 40 ft per unit box (67–4000 ft over the test boxes),
        // width-weighted, and a correction with real say: fc2 back at its
        // initial scale and a bound of ×e³.
        m.head = m.head.with_prior(0.3, 40f64.ln(), &dev);
        m.head.fc2.weight = Param::from_tensor(m.head.fc2.weight.val() * 30.0);
        if let Some(a) = &mut m.head.anchor {
            a.bound = RunningState::new(Tensor::from_data(TensorData::new(vec![3.0], [1]), &dev));
        }
        return m.valid();
    }
    // Scale the output layer so that the calibration batch spreads over
    // 50 ft around 250 ft.
    let s = spec.input_size as usize;
    let (calib_crop, calib_box) = calib.unwrap_or_else(|| {
        (
            Tensor::random([8, 3, s, s], Distribution::Normal(0.0, 1.0), &dev),
            uniform([8, spec.box_features], 0.01, 0.6),
        )
    });
    let y = m
        .valid()
        .forward(calib_crop, calib_box)
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let lo = y.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = y.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    assert!(hi > lo, "constant outputs {y:?}");
    let scale = 50.0 / f64::from(hi - lo);
    let mean = f64::from(y.iter().sum::<f32>()) / y.len() as f64;
    let b0 = m
        .head
        .fc2
        .bias
        .as_ref()
        .unwrap()
        .val()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap()[0];
    // Centre the calibration outputs on 250 ft: y' = scale·(y − b0) + b'.
    let bias = 250.0 - scale * (mean - f64::from(b0));
    m.head.fc2.weight = Param::from_tensor(m.head.fc2.weight.val() * scale);
    m.head.fc2.bias = Some(Param::from_tensor(Tensor::from_data(
        TensorData::new(vec![bias as f32], [1]),
        &dev,
    )));
    m.valid()
}

struct Parity {
    max_rel: f64,
    max_abs: f64,
    /// Largest `log_var` difference, scaled by max(1, |value|).
    max_log_var: f64,
}

/// Test inputs from `seed` alone: burn's random source is shared by the
/// tests running in parallel, so inputs drawn from it changed with test
/// order (and once gave two ResNet-50 outputs 1.4 ft apart).
fn parity(spec: ModelSpec, n: usize, seed: u64) -> Parity {
    parity_adjusted(spec, n, seed, &|m| m)
}

/// [`parity`] on the model `adjust` makes of the trained-like one (as an
/// export changes it before writing the graph).
fn parity_adjusted(
    spec: ModelSpec,
    n: usize,
    seed: u64,
    adjust: &dyn Fn(RangeModel) -> RangeModel,
) -> Parity {
    let s = spec.input_size as usize;
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    // Roughly normal crops (Irwin–Hall of 4), boxes uniform in [0.01, 0.6].
    let crop: Vec<f32> = (0..n * 3 * s * s)
        .map(|_| (next() + next() + next() + next() - 2.0) * 1.73)
        .collect();
    let bbox: Vec<f32> = (0..n * spec.box_features)
        .map(|_| 0.01 + 0.59 * next())
        .collect();
    let crop = Tensor::from_data(TensorData::new(crop, [n, 3, s, s]), &device());
    let bbox = Tensor::from_data(TensorData::new(bbox, [n, spec.box_features]), &device());
    parity_on(spec, seed, crop, bbox, adjust)
}

/// burn eval forward vs onnxruntime on the exported graph, for given inputs.
fn parity_on(
    spec: ModelSpec,
    seed: u64,
    crop: Tensor<4>,
    bbox: Tensor<2>,
    adjust: &dyn Fn(RangeModel) -> RangeModel,
) -> Parity {
    let model = adjust(trained_like(spec, seed, Some((crop.clone(), bbox.clone()))));
    let s = spec.input_size as usize;
    let f = spec.box_features;
    let n = crop.dims()[0];
    let crop_v = crop.clone().into_data().try_to_vec::<f32>().unwrap();
    let bbox_v = bbox.clone().into_data().try_to_vec::<f32>().unwrap();
    let (want, want_lv) = model.forward_all(crop, bbox);
    let want = want.into_data().try_to_vec::<f32>().unwrap();
    let want_lv = want_lv.map(|t| t.into_data().try_to_vec::<f32>().unwrap());

    let contract = ModelContract {
        name: "parity".into(),
        version: "0".into(),
        architecture: spec.architecture(),
        input_size: spec.input_size,
        box_features: BoxFeatureSet::WhAreaAspect,
        output_unit: RangeUnit::Feet,
        training: None,
        span: None,
        class_ratios: Default::default(),
    };
    let bytes = export_onnx(&model, &contract).unwrap();
    let summary = dronedar_core::onnx::inspect(&bytes).unwrap();
    let (c, sig) = summary.contract().unwrap();
    assert_eq!(c, contract);
    assert_eq!(sig.has_log_var, spec.uncertainty);

    let mut session = Session::builder(ort_env())
        .unwrap()
        .commit_from_memory(&bytes)
        .unwrap();
    let outputs = session
        .run(ort::inputs![
            "crop" => OrtTensor::<f32>::from_array(([n, 3, s, s], crop_v)).unwrap(),
            "bbox" => OrtTensor::<f32>::from_array(([n, f], bbox_v)).unwrap(),
        ])
        .unwrap();
    let (shape, got) = outputs["range_ft"].try_extract_tensor::<f32>().unwrap();
    assert_eq!(&shape[..], &[n as i64, 1]);
    assert_eq!(got.len(), want.len());
    let mut p = Parity {
        max_rel: 0.0,
        max_abs: 0.0,
        max_log_var: 0.0,
    };
    if let Some(want_lv) = &want_lv {
        let (shape, got_lv) = outputs["log_var"].try_extract_tensor::<f32>().unwrap();
        assert_eq!(&shape[..], &[n as i64, 1]);
        for (&g, &w) in got_lv.iter().zip(want_lv) {
            assert!(g.is_finite() && w.is_finite(), "{g} vs {w}");
            p.max_log_var = p
                .max_log_var
                .max(f64::from((g - w).abs()) / f64::from(w.abs().max(1.0)));
        }
        let spread = want_lv
            .iter()
            .fold(0f32, |m, &v| m.max((v - want_lv[0]).abs()));
        assert!(spread > 1e-3, "log_var barely varies: {want_lv:?}");
    }
    for (&g, &w) in got.iter().zip(&want) {
        assert!(g.is_finite() && w.is_finite(), "{g} vs {w}");
        let abs = f64::from((g - w).abs());
        p.max_abs = p.max_abs.max(abs);
        assert!(
            w.abs() > 1.0,
            "output {w} too close to zero for a relative error"
        );
        p.max_rel = p.max_rel.max(abs / f64::from(w.abs()));
    }
    // Different inputs must give clearly different outputs, or the test
    // proves little about the image path.
    let spread = want.iter().fold(0f32, |m, &v| m.max((v - want[0]).abs()));
    assert!(spread > 5.0, "outputs barely vary: {want:?}");
    println!(
        "parity {}: S={} N={n} max_rel={:.3e} max_abs={:.3e} ft log_var {:.3e} (outputs {:?})",
        spec.architecture(),
        spec.input_size,
        p.max_rel,
        p.max_abs,
        p.max_log_var,
        &want
    );
    p
}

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

/// Real synthetic crops through the training input path (synth → prepare →
/// cache → batch: the core's crop, resize and normalisation), not noise.
#[test]
fn real_synthetic_crops_match_onnxruntime() {
    let data = tempfile::tempdir().unwrap();
    let prep = tempfile::tempdir().unwrap();
    common::generate(data.path(), &common::tiny_config(31, 4));
    let ds = read_dataset(data.path(), &ReadOptions::default()).unwrap();
    prepare(&ds, prep.path(), &[64], BoxFeatureSet::WhAreaAspect, None).unwrap();
    let cache = CropCache::open(&prep.path().join(cache_file_name(64))).unwrap();
    let source = CacheSource { cache: &cache };
    let samples: Vec<_> = (0..cache.len()).map(|i| source.get(i).unwrap()).collect();
    assert!(samples.len() >= 6, "{} samples", samples.len());
    for (arch, gate, seed) in [
        (Arch::Resnet18, true, 41),
        (Arch::Resnet18, false, 42),
        (Arch::Ranger, true, 43),
    ] {
        let sp = spec(arch, gate);
        let b = make_batch(&samples, 64, 4, &device()).unwrap();
        let p = parity_on(sp, seed, b.crop, b.bbox, &|m| m);
        assert!(p.max_rel <= 1e-4, "{}: {}", sp.architecture(), p.max_rel);
    }
}

#[test]
fn dronedar_resnet18_matches_onnxruntime() {
    let p = parity(spec(Arch::Resnet18, true), 5, 1);
    assert!(p.max_rel <= 1e-4, "max relative difference {}", p.max_rel);
}

#[test]
fn dronedar_resnet18_with_uncertainty_matches_onnxruntime() {
    let mut sp = spec(Arch::Resnet18, true);
    sp.uncertainty = true;
    let p = parity(sp, 5, 6);
    assert!(p.max_rel <= 1e-4, "max relative difference {}", p.max_rel);
    assert!(
        p.max_log_var <= 1e-4,
        "log_var difference {}",
        p.max_log_var
    );
}

#[test]
fn box_norm_matches_onnxruntime() {
    // Log-standardised boxes with non-trivial statistics, on both the
    // gate's and the concatenation's path.
    let mut sp = spec(Arch::Resnet18, true);
    sp.box_norm = true;
    let p = parity(sp, 5, 7);
    assert!(p.max_rel <= 1e-4, "max relative difference {}", p.max_rel);
}

#[test]
fn anchored_head_matches_onnxruntime() {
    // Prior (Gemm on the logged box), bounded correction and the relative
    // log-variance plus 2·ln r, with box norm on the MLP's input.
    let mut sp = spec(Arch::Resnet18, true);
    sp.anchored = true;
    sp.uncertainty = true;
    sp.box_norm = true;
    let p = parity(sp, 6, 8);
    assert!(p.max_rel <= 1e-4, "max relative difference {}", p.max_rel);
    assert!(
        p.max_log_var <= 1e-4,
        "log_var difference {}",
        p.max_log_var
    );
}

#[test]
fn a_correction_scaled_about_a_centre_matches_onnxruntime() {
    // The export's share of the correction: a smaller bound and the rest of
    // the centre as a constant added to ln r (and so to log σ²'s 2·ln r).
    let mut sp = spec(Arch::Resnet18, true);
    sp.anchored = true;
    sp.uncertainty = true;
    sp.box_norm = true;
    let dev = device();
    let p = parity_adjusted(sp, 6, 10, &|mut m| {
        m.head = m.head.scale_correction(0.4, 0.3, &dev);
        assert!((m.head.anchor.as_ref().unwrap().shift - 0.18).abs() < 1e-6);
        m
    });
    assert!(p.max_rel <= 1e-4, "max relative difference {}", p.max_rel);
    assert!(
        p.max_log_var <= 1e-4,
        "log_var difference {}",
        p.max_log_var
    );
}

#[test]
fn box_blind_anchored_rangers_match_onnxruntime() {
    // The box mask after box norm (a Mul by a constant) on DroneRanger,
    // for each blindness: size, aspect, both.
    for (size, aspect) in [(true, false), (false, true), (true, true)] {
        let mut sp = spec(Arch::Ranger, true);
        sp.anchored = true;
        sp.size_blind = size;
        sp.aspect_blind = aspect;
        sp.uncertainty = true;
        sp.box_norm = true;
        let p = parity(sp, 5, 9);
        assert!(
            p.max_rel <= 1e-4,
            "size {size} aspect {aspect}: max relative difference {}",
            p.max_rel
        );
        assert!(
            p.max_log_var <= 1e-4,
            "size {size} aspect {aspect}: log_var difference {}",
            p.max_log_var
        );
    }
}

#[test]
fn efficientnet_lite0_anchored_matches_onnxruntime() {
    // The whole model: depthwise convs, Clip, TF-same pads at this side,
    // and the anchored head.
    let mut sp = spec(Arch::EfficientnetLite0, true);
    sp.anchored = true;
    sp.uncertainty = true;
    sp.box_norm = true;
    let p = parity(sp, 4, 12);
    assert!(p.max_rel <= 1e-4, "max relative difference {}", p.max_rel);
    assert!(
        p.max_log_var <= 1e-4,
        "log_var difference {}",
        p.max_log_var
    );
}

#[test]
fn anchored_correction_is_real_and_bounded() {
    // The parity test above would pass on a graph that dropped the
    // correction if the correction were negligible: show it is not, and
    // that it never leaves exp(±bound).
    let mut sp = spec(Arch::Resnet18, true);
    sp.anchored = true;
    let model = trained_like(sp, 9, None);
    let bbox = uniform([16, 4], 0.01, 0.6);
    let crop: Tensor<4> =
        Tensor::random([16, 3, 64, 64], Distribution::Normal(0.0, 1.0), &device());
    let range = model.forward(crop, bbox.clone());
    let prior = model.head.anchor.as_ref().unwrap().prior(bbox).exp();
    let ratio = (range / prior).into_data().try_to_vec::<f32>().unwrap();
    let (lo, hi) = ratio
        .iter()
        .fold((f32::INFINITY, 0f32), |(l, h), &r| (l.min(r), h.max(r)));
    println!("range / prior over 16 inputs: {lo:.3}–{hi:.3}");
    assert!(hi / lo > 1.02, "the correction barely varies: {ratio:?}");
    let b = 3f32.exp();
    assert!(
        lo >= 1.0 / b * 0.999 && hi <= b * 1.001,
        "{lo}–{hi} outside ×e^±3"
    );
}

#[test]
fn dronedar_resnet18_without_gate_matches_onnxruntime() {
    let p = parity(spec(Arch::Resnet18, false), 4, 2);
    assert!(p.max_rel <= 1e-4, "max relative difference {}", p.max_rel);
}

#[test]
fn droneranger_matches_onnxruntime() {
    let p = parity(spec(Arch::Ranger, true), 6, 3);
    assert!(p.max_rel <= 1e-4, "max relative difference {}", p.max_rel);
}

#[test]
fn dronedar_resnet50_matches_onnxruntime() {
    // Bottleneck blocks take another export path (conv3, projection on
    // every first block).
    let p = parity(spec(Arch::Resnet50, true), 4, 4);
    assert!(p.max_rel <= 1e-4, "max relative difference {}", p.max_rel);
}

#[test]
fn droneranger_at_a_non_square_friendly_size_matches() {
    // 75 exercises floor-halving with odd sides in every stage.
    let mut s = spec(Arch::Ranger, false);
    s.input_size = 75;
    let p = parity(s, 3, 5);
    assert!(p.max_rel <= 1e-4, "max relative difference {}", p.max_rel);
}

/// The reference checker (`onnx.checker.check_model(full_check=True)`) on
/// the exported architectures and on the shipped default model. Needs
/// python3 and PyPI once (it installs onnx into .cache/venv-onnx), like the
/// onnxruntime setup that `make test` already runs. It lives in the normal
/// suite because a separate `cargo test -p` selects a different feature
/// set and rebuilds burn (≈16 min on CI).
#[test]
fn onnx_checker_accepts_the_exports() {
    let dir = tempfile::tempdir().unwrap();
    let mut paths = Vec::new();
    for (i, sp) in [
        spec(Arch::Resnet18, true),
        spec(Arch::Resnet18, false),
        spec(Arch::Ranger, true),
        spec(Arch::Resnet50, false),
        ModelSpec {
            uncertainty: true,
            ..spec(Arch::Ranger, false)
        },
        ModelSpec {
            uncertainty: true,
            anchored: true,
            size_blind: false,
            aspect_blind: false,
            box_norm: true,
            ..spec(Arch::Resnet18, true)
        },
    ]
    .into_iter()
    .enumerate()
    {
        let model = trained_like(sp, 10 + i as u64, None);
        let contract = ModelContract {
            name: "checker".into(),
            version: "0".into(),
            architecture: sp.architecture(),
            input_size: sp.input_size,
            box_features: BoxFeatureSet::WhAreaAspect,
            output_unit: RangeUnit::Feet,
            training: Some("{\"dataset\":\"test\"}".into()),
            span: None,
            class_ratios: Default::default(),
        };
        let path = dir.path().join(format!("{}.onnx", sp.architecture()));
        dronedar_trainer::export::write_onnx(&model, &contract, &path).unwrap();
        paths.push(path);
    }
    for shipped in [
        "dronedar-default.onnx",
        "dronedar-anchored-2.1.0.onnx",
        "dronedar-paper-r18-220.onnx",
    ] {
        paths.push(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../models")
                .join(shipped),
        );
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/check-onnx.sh");
    let out = std::process::Command::new("bash")
        .arg(script)
        .args(&paths)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{text}");
    assert!(out.status.success(), "{text}");
    assert_eq!(text.matches(": ok").count(), paths.len(), "{text}");
}
