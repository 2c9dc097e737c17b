//! CI-sized training runs on generated samples: the loss decreases, the run
//! directory has what it promises, checkpoints round-trip exactly, and a
//! run resumes where it stopped.

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Tensor, TensorData};
use dronedar_core::features::BoxFeatureSet;
use dronedar_trainer::export::export_run;
use dronedar_trainer::model::{Arch, device};
use dronedar_trainer::train::checkpoint::{load_weights, save_weights};
use dronedar_trainer::train::config::CONFIG_FILE;
use dronedar_trainer::train::data::make_batch;
use dronedar_trainer::train::predict::predict;
use dronedar_trainer::train::{EpochMetrics, TrainConfig, TrainingSample, VecSource, resume, run};

/// `n` samples whose range (50–400 ft) sets both the box size (w ∝ 1/r, as
/// a pinhole camera would) and the crop's brightness (haze), so there is
/// something to learn from each input.
fn generated(n: usize, size: u32, offset: usize) -> VecSource {
    let samples = (0..n)
        .map(|i| {
            let k = (i * 37 + offset * 11) % n;
            let r = 50.0 + 350.0 * k as f32 / n as f32;
            let w = 8.0 / r;
            let h = 0.6 * w;
            let s = size as usize;
            let mut crop = vec![0u8; s * s * 3];
            for y in 0..s {
                for x in 0..s {
                    let dx = x as f32 - s as f32 / 2.0;
                    let dy = y as f32 - s as f32 / 2.0;
                    let inside = dx * dx + 2.0 * dy * dy < (s * s / 8) as f32;
                    let sky = (120.0 + r * 0.3) as u8;
                    let v = if inside { sky / 3 } else { sky };
                    crop[(y * s + x) * 3..][..3].copy_from_slice(&[v, v, v.saturating_add(20)]);
                }
            }
            TrainingSample {
                crop,
                features: vec![w, h, w * h, w / (h + 1e-6)],
                range_ft: r,
            }
        })
        .collect();
    VecSource {
        input_size: size,
        box_features: BoxFeatureSet::WhAreaAspect,
        samples,
    }
}

fn config(arch: Arch, epochs: usize) -> TrainConfig {
    TrainConfig {
        arch,
        input_size: 64,
        batch_size: 16,
        epochs,
        seed: 7,
        progress: false,
        ..TrainConfig::default()
    }
}

fn metrics(dir: &Path) -> Vec<EpochMetrics> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn resnet18_loss_decreases_and_checkpoints_round_trip() {
    let train = generated(64, 64, 0);
    let val = generated(16, 64, 3);
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(Arch::Resnet18, 3);
    // Large errors at the start: MSE shows progress in few steps better
    // than Huber's constant-slope regime.
    cfg.loss = dronedar_trainer::train::Loss::Mse;
    cfg.lr = 3e-3;
    let summary = run(&cfg, &train, &val, dir.path()).unwrap();

    let lines = metrics(dir.path());
    assert_eq!(lines.len(), 3);
    // The summary and the log agree (JSON may round the last digit).
    assert_eq!(summary.epochs.len(), lines.len());
    for (a, b) in summary.epochs.iter().zip(&lines) {
        assert_eq!((a.epoch, a.best), (b.epoch, b.best));
        assert!((a.train_loss - b.train_loss).abs() <= 1e-9 * a.train_loss.abs());
    }
    let (first, last) = (&lines[0], &lines[2]);
    assert!(
        last.train_loss < first.train_loss,
        "loss did not decrease: {lines:?}"
    );
    assert!(last.train_mae < first.train_mae, "{lines:?}");
    // The best epoch is the one with the lowest validation MAE.
    let best = lines
        .iter()
        .min_by(|a, b| a.val_mae.unwrap().total_cmp(&b.val_mae.unwrap()))
        .unwrap();
    assert_eq!(summary.best_epoch, Some(best.epoch));
    assert_eq!(summary.best_val_mae, best.val_mae);
    for f in [
        CONFIG_FILE,
        "best.safetensors",
        "last.safetensors",
        "summary.json",
    ] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }
    let saved = std::fs::read_to_string(dir.path().join(CONFIG_FILE)).unwrap();
    assert!(saved.starts_with("# git revision: "), "{saved}");

    // The best checkpoint reproduces the recorded validation MAE, so it
    // holds the weights *and* the BN running statistics of that epoch.
    let spec = cfg.model_spec(4);
    let best_model = load_weights(spec, &dir.path().join("best.safetensors"), &device()).unwrap();
    let pred = predict(&best_model.valid(), &val, 16, &device()).unwrap();
    let truth: Vec<f32> = val.samples.iter().map(|s| s.range_ft).collect();
    let (mae, _) = dronedar_trainer::train::predict::mae_rmse(&pred, &truth).unwrap();
    assert!(
        (mae - best.val_mae.unwrap()).abs() < 1e-3 * mae.max(1.0),
        "{mae} vs {:?}",
        best.val_mae
    );
    let bn = &best_model.backbone.as_ref().unwrap().layer1[0].bn1;
    let var = bn
        .running_var
        .value()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    assert!(
        var.iter().any(|&v| (v - 1.0).abs() > 1e-3),
        "running stats not saved"
    );

    // Save → load is exact.
    let again = dir.path().join("again.safetensors");
    save_weights(&best_model, &again).unwrap();
    let reloaded = load_weights(spec, &again, &device()).unwrap().valid();
    let crop: Tensor<4> = Tensor::ones([2, 3, 64, 64], &device());
    let bbox = Tensor::from_data(
        TensorData::new(
            vec![0.1f32, 0.06, 0.006, 1.6, 0.02, 0.01, 2e-4, 2.0],
            [2, 4],
        ),
        &device(),
    );
    let a = best_model
        .valid()
        .forward(crop.clone(), bbox.clone())
        .into_data();
    let b = reloaded.forward(crop, bbox).into_data();
    assert_eq!(
        a.try_to_vec::<f32>().unwrap(),
        b.try_to_vec::<f32>().unwrap()
    );

    // A checkpoint of another architecture is refused, not half-loaded.
    let mut other = spec;
    other.gate = false;
    let err = load_weights(other, &again, &device())
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("dronedar-resnet18-nogate"), "{err}");
    // A second run into the same directory is refused.
    assert!(run(&cfg, &train, &val, dir.path()).is_err());

    // Export the run and check it on the validation crops with
    // onnxruntime: parity on trained weights and image-like inputs.
    let onnx = dir.path().join("model.onnx");
    let contract =
        export_run(dir.path(), "ci", "0.0.1", "generated-64", None, None, &onnx).unwrap();
    let bytes = std::fs::read(&onnx).unwrap();
    let (read, _) = dronedar_core::onnx::inspect(&bytes)
        .unwrap()
        .contract()
        .unwrap();
    assert_eq!(read, contract);
    let training: serde_json::Value =
        serde_json::from_str(read.training.as_deref().unwrap()).unwrap();
    assert_eq!(training["train_samples"], 64);
    assert_eq!(training["dataset"], "generated-64");
    // The training range goes out for the server's plausibility check.
    let truth: Vec<f64> = train
        .samples
        .iter()
        .map(|s| f64::from(s.range_ft))
        .collect();
    let (lo, hi) = truth
        .iter()
        .fold((f64::INFINITY, 0f64), |(lo, hi), &t| (lo.min(t), hi.max(t)));
    assert_eq!(read.training_range_ft(), Some((lo, hi)));
    assert_eq!(training["best_epoch"], best.epoch);
    assert!(
        training["config_hash"]
            .as_str()
            .unwrap()
            .starts_with("fnv1a64:")
    );

    let samples = val.samples.clone();
    let batch = make_batch(&samples, 64, 4, &device()).unwrap();
    let crop = batch.crop.into_data().try_to_vec::<f32>().unwrap();
    let bbox = batch.bbox.into_data().try_to_vec::<f32>().unwrap();
    let n = samples.len();
    let env = ort::init_from(std::env::var("ORT_DYLIB_PATH").expect("ORT_DYLIB_PATH"))
        .unwrap()
        .build()
        .unwrap();
    let mut session = ort::session::Session::builder(&env)
        .unwrap()
        .commit_from_memory(&bytes)
        .unwrap();
    let out = session
        .run(ort::inputs![
            "crop" => ort::value::Tensor::<f32>::from_array(([n, 3, 64, 64], crop)).unwrap(),
            "bbox" => ort::value::Tensor::<f32>::from_array(([n, 4], bbox)).unwrap(),
        ])
        .unwrap();
    let (_, got) = out["range_ft"].try_extract_tensor::<f32>().unwrap();
    let max_rel = got
        .iter()
        .zip(&pred)
        .map(|(g, w)| f64::from((g - w).abs() / w.abs().max(1.0)))
        .fold(0.0, f64::max);
    println!("parity trained dronedar-resnet18 on generated crops: max_rel={max_rel:.3e}");
    assert!(max_rel <= 1e-4, "{max_rel}");
}

#[test]
fn ranger_run_resumes_from_its_last_epoch() {
    let train = generated(32, 64, 1);
    let val = generated(8, 64, 5);
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(Arch::Ranger, 1);
    cfg.box_jitter = Some(dronedar_trainer::train::BoxJitter {
        center_sigma: 0.05,
        size_sigma: 0.05,
    });
    run(&cfg, &train, &val, dir.path()).unwrap();
    assert_eq!(metrics(dir.path()).len(), 1);
    // Ask for two more epochs and resume.
    cfg.epochs = 3;
    cfg.save(dir.path()).unwrap();
    let summary = resume(dir.path(), &train, &val).unwrap();
    let lines = metrics(dir.path());
    assert_eq!(
        lines.iter().map(|l| l.epoch).collect::<Vec<_>>(),
        vec![1, 2, 3]
    );
    assert_eq!(summary.epochs.len(), 3);
    // Nothing left to do: resuming again changes nothing.
    resume(dir.path(), &train, &val).unwrap();
    assert_eq!(metrics(dir.path()).len(), 3);
}

#[test]
fn uncertainty_run_records_val_nll_and_a_variance_scale_and_exports_log_var() {
    let train = generated(48, 64, 2);
    let val = generated(16, 64, 6);
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(Arch::Ranger, 3);
    cfg.uncertainty = true;
    cfg.box_norm = true;
    let summary = run(&cfg, &train, &val, dir.path()).unwrap();
    let lines = metrics(dir.path());
    assert!(
        lines.iter().all(|l| l.val_nll.is_some_and(f64::is_finite)),
        "{lines:?}"
    );
    let scale = summary.best_val_var_scale.unwrap();
    assert!(scale.is_finite() && scale > 0.0, "{scale}");
    assert_eq!(summary.box_features, "wh_area_aspect");
    // The exported log_var carries the validation scale: it equals the
    // checkpoint's log_var plus ln(scale).
    let onnx = dir.path().join("m.onnx");
    export_run(dir.path(), "u", "1", "generated", None, None, &onnx).unwrap();
    let bytes = std::fs::read(&onnx).unwrap();
    let (_, sig) = dronedar_core::onnx::inspect(&bytes)
        .unwrap()
        .contract()
        .unwrap();
    assert!(sig.has_log_var);
    let model = load_weights(
        cfg.model_spec(4),
        &dir.path().join("best.safetensors"),
        &device(),
    )
    .unwrap();
    let before = model
        .head
        .log_var
        .as_ref()
        .unwrap()
        .bias
        .as_ref()
        .unwrap()
        .val();
    let before = before.into_data().try_to_vec::<f32>().unwrap()[0];
    let proto = <dronedar_core::onnx::ModelProto as prost::Message>::decode(&bytes[..]).unwrap();
    let init = proto.graph.unwrap().initializer;
    let exported = init.iter().find(|t| t.name == "head.log_var.bias").unwrap();
    let after = f32::from_le_bytes(exported.raw_data[..4].try_into().unwrap());
    assert!(
        (f64::from(after - before) - scale.ln()).abs() < 1e-5,
        "{before} → {after}, scale {scale}"
    );
}

#[test]
fn range_scale_without_pixel_boxes_is_refused_before_training() {
    // VecSource knows no box sizes in pixels, so it cannot say how much
    // detail a crop holds.
    let train = generated(8, 64, 1);
    let val = generated(4, 64, 5);
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(Arch::Ranger, 1);
    cfg.range_scale = Some(dronedar_trainer::train::RangeScale {
        p: 0.5,
        max_factor: 4.0,
    });
    let err = run(&cfg, &train, &val, &dir.path().join("r"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("range_scale") && err.contains("crop cache"),
        "{err}"
    );
    assert!(!dir.path().join("r").exists(), "nothing written");
}

#[test]
fn mismatched_sources_are_refused() {
    let train = generated(8, 64, 0);
    let val = generated(4, 72, 0);
    let dir = tempfile::tempdir().unwrap();
    let err = run(&config(Arch::Ranger, 1), &train, &val, dir.path())
        .unwrap_err()
        .to_string();
    assert!(err.contains("72²"), "{err}");
}

/// `generated` samples as angular sizes of targets whose true spans vary
/// (0.25–0.75 m), each box the exact pinhole image of its target's span:
/// a source that knows every sample's span, as the crop cache does.
struct WithSpans {
    inner: VecSource,
    spans_m: Vec<f64>,
}

impl WithSpans {
    fn new(n: usize, offset: usize) -> Self {
        let mut inner = generated(n, 64, offset);
        inner.box_features = BoxFeatureSet::AngularSize;
        let spans_m: Vec<f64> = (0..n)
            .map(|i| 0.25 + 0.5 * ((i * 13 + offset) % n) as f64 / n as f64)
            .collect();
        for (s, span) in inner.samples.iter_mut().zip(&spans_m) {
            let w = (span / 0.3048) as f32 / s.range_ft;
            let h = 0.6 * w;
            s.features = vec![w, h, w * h, w / (h + 1e-6)];
        }
        Self { inner, spans_m }
    }
}

impl dronedar_trainer::train::SampleSource for WithSpans {
    fn len(&self) -> usize {
        self.inner.samples.len()
    }
    fn input_size(&self) -> u32 {
        self.inner.input_size
    }
    fn box_features(&self) -> BoxFeatureSet {
        self.inner.box_features
    }
    fn get(&self, index: usize) -> dronedar_trainer::Result<TrainingSample> {
        self.inner.get(index)
    }
    fn span_m(&self, index: usize) -> Option<f64> {
        self.spans_m.get(index).copied()
    }
}

#[test]
fn a_span_prior_run_anchors_each_sample_on_its_span_resumes_and_exports_its_prior() {
    use dronedar_trainer::train::{SampleSource, SpanMode, Spanned};
    let (train, val) = (WithSpans::new(32, 1), WithSpans::new(8, 5));
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(Arch::Ranger, 1);
    cfg.anchored = true;
    cfg.box_norm = true;
    cfg.loss = dronedar_trainer::train::Loss::Log;
    cfg.span_prior = SpanMode::Sample;

    // A sample without its span refuses the run before anything is written.
    let mut short = WithSpans::new(8, 2);
    short.spans_m.truncate(6);
    let err = run(&cfg, &short, &val, &dir.path().join("r"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("2 of the 8 training samples") && err.contains("no span_m"),
        "{err}"
    );
    assert!(!dir.path().join("r").exists());

    run(&cfg, &train, &val, dir.path()).unwrap();
    cfg.epochs = 2;
    cfg.save(dir.path()).unwrap();
    let summary = resume(dir.path(), &train, &val).unwrap();
    assert_eq!(summary.epochs.len(), 2);
    let saved = std::fs::read_to_string(dir.path().join(CONFIG_FILE)).unwrap();
    assert!(saved.contains("span_prior = \"sample\""), "{saved}");

    // The validation MAE is of the answers anchored on each sample's span,
    // not on the checkpoint's one S.
    let model = load_weights(
        cfg.model_spec(4),
        &dir.path().join("best.safetensors"),
        &device(),
    )
    .unwrap()
    .valid();
    let truth: Vec<f32> = val.inner.samples.iter().map(|s| s.range_ft).collect();
    let spanned = Spanned::new(&cfg.span_setting().unwrap(), &val, "validation").unwrap();
    assert!(spanned.log_span(0).is_some());
    let pred = predict(&model, &spanned, 16, &device()).unwrap();
    let (mae, _) = dronedar_trainer::train::predict::mae_rmse(&pred, &truth).unwrap();
    let best = summary.best_val_mae.unwrap();
    assert!((mae - best).abs() < 1e-3 * mae.max(1.0), "{mae} vs {best}");
    let plain = predict(&model, &val, 16, &device()).unwrap();
    assert_ne!(plain, pred);
    // Starting from the exact per-sample pinhole, two epochs stay near it.
    assert!(
        best < 0.5
            * dronedar_trainer::train::predict::mae_rmse(&plain, &truth)
                .unwrap()
                .0
    );

    // Exported with the declared prior: the graph answers for a target of
    // that span, so S′/prior rescales it to what training computed.
    let onnx = dir.path().join("m.onnx");
    let ratios = dronedar_core::span::ClassRatios::from_json(r#"{"quad": 1.05}"#).unwrap();
    let request = dronedar_trainer::export::ExportRequest {
        name: "s",
        version: "1",
        dataset: "generated",
        test: None,
        var_scale: None,
        prior_span_m: Some(0.45),
        prior_span_spread: Some(0.3),
        correction_scale: None,
        class_ratios: Some(&ratios),
    };
    let c = dronedar_trainer::export::export_run_with(dir.path(), &request, &onnx).unwrap();
    // The ratios are declared, as the server reads them from the file.
    let read = dronedar_core::contract::ModelContract::from_metadata(
        &dronedar_core::onnx::inspect(&std::fs::read(&onnx).unwrap())
            .unwrap()
            .metadata,
    )
    .unwrap();
    assert_eq!((&c.class_ratios, &read.class_ratios), (&ratios, &ratios));
    assert_eq!(
        c.span,
        Some(dronedar_core::span::SpanPrior {
            prior_m: 0.45,
            spread: 0.3
        })
    );
    let training: serde_json::Value = serde_json::from_str(c.training.as_deref().unwrap()).unwrap();
    assert_eq!(training["span_prior"]["mode"], "sample");
    assert_eq!(training["span_prior"]["prior_m"], 0.45);
    let mut at_prior = load_weights(
        cfg.model_spec(4),
        &dir.path().join("best.safetensors"),
        &device(),
    )
    .unwrap();
    at_prior
        .head
        .set_log_span((0.45f64 / 0.3048).ln(), &device());
    let served = predict(&at_prior.valid(), &val, 16, &device()).unwrap();
    for ((s, p), span) in served.iter().zip(&pred).zip(&val.spans_m) {
        let rescaled = f64::from(*s) * span / 0.45;
        assert!(
            (rescaled / f64::from(*p) - 1.0).abs() < 1e-5,
            "{rescaled} vs {p}"
        );
    }
}
