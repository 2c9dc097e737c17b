//! Spans through exported models, as the server applies them: `eval --span`
//! rescales a span-declaring model's range and variance per sample with
//! the core's `rescale` (and tells the pinhole the same span), falls back
//! to the prior and counts the samples without one, leaves a model that
//! declares no span alone; `declare-span` adds the declaration to an
//! exported anchored model without changing what it computes.
//!
//! Needs `ORT_DYLIB_PATH` (set by `make test`, or
//! `ORT_DYLIB_PATH=$(bash scripts/setup-onnxruntime.sh cpu | tail -1)`).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::module::Module;
use dronedar_core::contract::ModelContract;
use dronedar_core::features::BoxFeatureSet;
use dronedar_core::onnx::tiny_range_model;
use dronedar_core::span::{ClassRatios, SpanPrior};
use dronedar_core::units::RangeUnit;
use dronedar_trainer::dataset::{Dataset, ReadOptions, Split, read_dataset};
use dronedar_trainer::export::{declare_span, export_onnx};
use dronedar_trainer::model::{Arch, ModelSpec, RangeModel, device};
use dronedar_trainer::onnx_eval::{self, EvalOptions, EvalOutput, OnnxModel};
use dronedar_trainer::synth::SynthConfig;
use dronedar_trainer::train::SpanMode;
use dronedar_trainer::train::span::load_class_table;

const PRIOR_M: f64 = 0.5;

/// 6 flights × 4 frames at 320×240, with true spans and focal lengths.
fn dataset(dir: &Path, seed: u64) -> Dataset {
    let cfg = SynthConfig {
        flights: 6,
        ..common::tiny_config(seed, 4)
    };
    common::generate(dir, &cfg);
    read_dataset(dir, &ReadOptions::default()).unwrap()
}

fn contract(architecture: &str, span: Option<SpanPrior>) -> ModelContract {
    ModelContract {
        name: "t".into(),
        version: "1".into(),
        architecture: architecture.into(),
        input_size: 64,
        box_features: BoxFeatureSet::AngularSize,
        output_unit: RangeUnit::Feet,
        training: None,
        span,
        class_ratios: Default::default(),
    }
}

/// An untrained anchored DroneRanger with a `log_var` output, exported
/// with `ln S = ln(PRIOR_M in ft)`; declaring `span` (`None`: as files
/// were exported before models declared spans).
fn anchored_bytes(span: Option<SpanPrior>) -> Vec<u8> {
    anchored_bytes_with(span, ClassRatios::default())
}

/// [`anchored_bytes`] declaring class ratios too.
fn anchored_bytes_with(span: Option<SpanPrior>, class_ratios: ClassRatios) -> Vec<u8> {
    let dev = device();
    let spec = ModelSpec {
        arch: Arch::Ranger,
        input_size: 64,
        box_features: 4,
        gate: true,
        uncertainty: true,
        box_norm: true,
        anchored: true,
        size_blind: false,
        aspect_blind: false,
    };
    let mut model = RangeModel::new(spec, &dev).unwrap();
    model.head = model
        .head
        .with_prior(0.8, (PRIOR_M / 0.3048).ln(), &dev)
        .with_log_var_bias(-3.0, &dev);
    let contract = ModelContract {
        class_ratios,
        ..contract("droneranger-anchored", span)
    };
    export_onnx(&model.valid(), &contract).unwrap()
}

/// The anchored model declaring `PRIOR_M` and a constant paper-head model
/// declaring no span, written into `dir`.
fn models(dir: &Path) -> (PathBuf, PathBuf) {
    let anchored = dir.join("anchored.onnx");
    std::fs::write(&anchored, anchored_bytes(Some(SpanPrior::new(PRIOR_M)))).unwrap();
    let paper = dir.join("paper.onnx");
    std::fs::write(
        &paper,
        tiny_range_model(
            &contract("dronedar-resnet18", None),
            &[0.0; 7],
            120.0,
            Some(5.0),
        )
        .unwrap(),
    )
    .unwrap();
    (anchored, paper)
}

fn eval(ds: &Dataset, paths: &[&Path], opts: &EvalOptions) -> EvalOutput {
    let mut models: Vec<OnnxModel> = paths.iter().map(|p| OnnxModel::load(p).unwrap()).collect();
    onnx_eval::evaluate(&mut models, ds, opts, None).unwrap()
}

fn with_span(span: SpanMode) -> EvalOptions {
    EvalOptions {
        span,
        ..EvalOptions::default()
    }
}

fn test_samples(ds: &mut Dataset) -> &mut Vec<dronedar_trainer::dataset::LabelledBox> {
    &mut ds
        .splits
        .iter_mut()
        .find(|s| s.split == Split::Test)
        .unwrap()
        .samples
}

fn rel(a: f32, b: f32) -> f64 {
    (f64::from(a) / f64::from(b) - 1.0).abs()
}

#[test]
fn the_true_span_rescales_the_model_and_the_pinhole_and_doubling_it_doubles_the_answer() {
    let dir = tempfile::tempdir().unwrap();
    let mut ds = dataset(dir.path(), 11);
    let (anchored, paper) = models(dir.path());
    let paths = [anchored.as_path(), paper.as_path()];
    let own = eval(&ds, &paths, &with_span(SpanMode::None));
    let one = eval(&ds, &paths, &with_span(SpanMode::Sample));
    for s in test_samples(&mut ds).iter_mut() {
        s.span_m = s.span_m.map(|m| 2.0 * m);
    }
    let two = eval(&ds, &paths, &with_span(SpanMode::Sample));
    let n = one.samples.len();
    assert!(n >= 4, "{n} test samples");
    assert_eq!(
        (one.span.spanned, one.span.fell_back),
        (n, 0),
        "{:?}",
        one.span
    );
    assert_eq!(one.span.unchanged, vec!["paper".to_owned()]);
    let row = |o: &EvalOutput, r: usize| o.levels[0].predictions[r].clone();
    // Rows: pinhole, anchored, paper.
    let (a0, a1, a2) = (row(&own, 1), row(&one, 1), row(&two, 1));
    let (lv1, lv2) = (a1.log_var.unwrap(), a2.log_var.unwrap());
    let lv0 = a0.log_var.unwrap();
    for i in 0..n {
        assert!(rel(a2.pred_ft[i], 2.0 * a1.pred_ft[i]) < 1e-6, "sample {i}");
        // Variance × 4: ln 4 apart, to f32 rounding of the logs.
        assert!(
            (f64::from(lv2[i] - lv1[i]) - 4f64.ln()).abs() < 1e-5,
            "sample {i}"
        );
        // And the answer is the model's own × S′/S.
        let k = one.samples[i].span_m.unwrap() / PRIOR_M;
        assert!(
            rel(a1.pred_ft[i], a0.pred_ft[i] * k as f32) < 1e-6,
            "sample {i}"
        );
        assert!((f64::from(lv1[i] - lv0[i]) - 2.0 * k.ln()).abs() < 1e-5);
        // The pinhole told the same span doubles too.
        assert!(rel(row(&two, 0).pred_ft[i], 2.0 * row(&one, 0).pred_ft[i]) < 1e-6);
    }
    // The model that takes no span is untouched.
    assert_eq!(row(&one, 2).pred_ft, row(&own, 2).pred_ft);
    assert_eq!(row(&two, 2).log_var, row(&own, 2).log_var);
    // The pinhole told each sample's true span is exact up to the box.
    assert_ne!(row(&one, 0).pred_ft, row(&own, 0).pred_ft);
    let r = onnx_eval::write_eval_report(&one, None).unwrap();
    assert!(
        r.text.contains(&format!(
            "span: sample (each sample's true span_m): {n} samples with their own span"
        )) && r.text.contains("0 fell back to the prior")
            && r.text.contains("declaring no span, unchanged: paper"),
        "{}",
        r.text
    );
    let r = onnx_eval::write_eval_report(&own, None).unwrap();
    assert!(!r.text.contains("span: "), "{}", r.text);
}

#[test]
fn a_class_span_brings_its_spread_and_an_unknown_class_falls_back_counted() {
    let dir = tempfile::tempdir().unwrap();
    let mut ds = dataset(dir.path(), 12);
    let (anchored, _) = models(dir.path());
    let table = dir.path().join("classes.toml");
    std::fs::write(
        &table,
        "[model]\npath = \"x.onnx\"\n\n[classes.0]\nname = \"quad\"\nspan_m = 0.35\n\
         span_spread = 0.2\n\n[classes.4]\nname = \"wing\"\nspan_m = 1.0\n",
    )
    .unwrap();
    let samples = test_samples(&mut ds);
    let n = samples.len();
    assert!(n >= 4, "{n}");
    let names = [Some("quad"), Some("wing"), Some("tri"), None];
    for (i, s) in samples.iter_mut().enumerate() {
        s.class = names[i % 4].map(str::to_owned);
    }
    let paths = [anchored.as_path()];
    let own = eval(&ds, &paths, &with_span(SpanMode::None));
    let opts = EvalOptions {
        span: SpanMode::Class,
        class_table: Some((
            table.clone(),
            load_class_table(&table, "--class-table").unwrap().1,
        )),
        ..EvalOptions::default()
    };
    let out = eval(&ds, &paths, &opts);
    let count = |k: usize| (0..n).filter(|i| i % 4 == k).count();
    assert_eq!(out.span.spanned, count(0) + count(1));
    assert_eq!(out.span.fell_back, count(2) + count(3));
    assert_eq!(out.span.no_class, count(3));
    assert_eq!(out.span.unknown_class.get("tri"), Some(&count(2)));
    let (p0, p) = (&own.levels[0].predictions, &out.levels[0].predictions);
    let (lv0, lv) = (
        p0[1].log_var.clone().unwrap(),
        p[1].log_var.clone().unwrap(),
    );
    for i in 0..n {
        let (r0, r) = (p0[1].pred_ft[i], p[1].pred_ft[i]);
        match i % 4 {
            0 => {
                let k = 0.35 / PRIOR_M;
                assert!(rel(r, r0 * k as f32) < 1e-6);
                let var = f64::from(lv0[i]).exp() * k * k + f64::from(r).powi(2) * 0.04;
                assert!((f64::from(lv[i]) - var.ln()).abs() < 1e-5, "sample {i}");
                // The pinhole is told the class's span as well.
                assert!(
                    rel(
                        p[0].pred_ft[i],
                        p0[0].pred_ft[i] * (0.35 / own.span_m.unwrap()) as f32
                    ) < 1e-5
                );
            }
            1 => assert!(rel(r, r0 * (1.0 / PRIOR_M) as f32) < 1e-6),
            // Fallen back: the model's own answer, exactly, and the
            // pinhole's default span.
            _ => {
                assert_eq!((r, lv[i]), (r0, lv0[i]));
                assert_eq!(p[0].pred_ft[i], p0[0].pred_ft[i]);
            }
        }
    }
    // ±1σ coverage is of the rescaled variance.
    assert_ne!(p[1].calibration().unwrap(), p0[1].calibration().unwrap());
    let text = onnx_eval::write_eval_report(&out, None).unwrap().text;
    assert!(
        text.contains(&format!("span: class (class table {})", table.display()))
            && text.contains(&format!(
                "{} fell back to the prior ({} without airframe_class; {} of a class not in \
                 the table: \"tri\" {})",
                count(2) + count(3),
                count(3),
                count(2),
                count(2)
            )),
        "{text}"
    );
}

#[test]
fn a_class_the_table_names_applies_the_model_ratio_to_its_true_span_too() {
    let dir = tempfile::tempdir().unwrap();
    let mut ds = dataset(dir.path(), 14);
    let model = dir.path().join("ratios.onnx");
    let ratios = ClassRatios::from_json(r#"{"wing": 0.8, "tri": 1.3}"#).unwrap();
    std::fs::write(
        &model,
        anchored_bytes_with(Some(SpanPrior::new(PRIOR_M)), ratios),
    )
    .unwrap();
    let table = dir.path().join("classes.toml");
    std::fs::write(
        &table,
        "[classes.0]\nname = \"quad\"\nspan_m = 0.35\n\n[classes.4]\nname = \"wing\"\n\
         span_m = 1.0\n",
    )
    .unwrap();
    let samples = test_samples(&mut ds);
    let n = samples.len();
    // "tri" has a ratio but is not in the table: no detector names it.
    let names = [Some("quad"), Some("wing"), Some("tri"), None];
    for (i, s) in samples.iter_mut().enumerate() {
        s.class = names[i % 4].map(str::to_owned);
    }
    let paths = [model.as_path()];
    let plain = eval(&ds, &paths, &with_span(SpanMode::Sample));
    let told = eval(
        &ds,
        &paths,
        &EvalOptions {
            span: SpanMode::Sample,
            class_table: Some((
                table.clone(),
                load_class_table(&table, "--class-table").unwrap().1,
            )),
            ..EvalOptions::default()
        },
    );
    let (p0, p) = (&plain.levels[0].predictions, &told.levels[0].predictions);
    let (lv0, lv) = (
        p0[1].log_var.clone().unwrap(),
        p[1].log_var.clone().unwrap(),
    );
    for i in 0..n {
        let (r0, r) = (p0[1].pred_ft[i], p[1].pred_ft[i]);
        if i % 4 == 1 {
            assert!(rel(r, r0 * 0.8) < 1e-6, "sample {i}: {r} vs {r0}");
            let want = f64::from(lv0[i]) + 2.0 * 0.8f64.ln();
            assert!((f64::from(lv[i]) - want).abs() < 1e-5, "sample {i}");
        } else {
            assert_eq!((r, lv[i]), (r0, lv0[i]), "sample {i}");
        }
        // The pinhole is the pinhole: told the same span, no ratio.
        assert_eq!(p[0].pred_ft[i], p0[0].pred_ft[i]);
    }
}

fn bin(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn eval_span_flags_are_checked_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    dataset(dir.path(), 13);
    let (anchored, _) = models(dir.path());
    let (root, m) = (dir.path().to_str().unwrap(), anchored.to_str().unwrap());
    let table = dir.path().join("classes.toml");
    std::fs::write(&table, "[classes.0]\nname = \"quad\"\nspan_m = 0.35\n").unwrap();
    let t = table.to_str().unwrap();
    for (args, says) in [
        (vec!["--span", "class"], "--span class: needs --class-table"),
        (vec!["--class-table", t], "--class-table"),
        (
            vec!["--span", "box"],
            "--span \"box\": expected none, class or sample",
        ),
    ] {
        let o = bin(&[&["eval", "--model", m, root, "--quiet"][..], &args].concat());
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && stderr.contains(says),
            "{args:?}: {stderr}"
        );
    }
    let out = dir.path().join("eval");
    let shipped = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../models/synthetic-classes.toml"
    );
    let o = bin(&[
        "eval",
        "--model",
        m,
        root,
        "--quiet",
        "--span",
        "class",
        "--class-table",
        shipped,
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("span: class (class table "), "{stdout}");
    assert!(
        stdout.contains("| Model | Full MAE | Full RMSE |"),
        "{stdout}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let span = &v["span"];
    assert_eq!(span["mode"], "class");
    // Every synthetic sample has an airframe_class, and the shipped table
    // has every class synth draws.
    assert_eq!(span["fell_back"], 0, "{span}");
    assert_eq!(span["spanned"], v["samples"], "{span}");
}

#[test]
fn declaring_the_span_changes_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let before = dir.path().join("before.onnx");
    std::fs::write(&before, anchored_bytes(None)).unwrap();
    let after = dir.path().join("after.onnx");
    let o = bin(&[
        "declare-span",
        "--model",
        before.to_str().unwrap(),
        "--out",
        after.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("dronedar.span = proportional"), "{stdout}");
    let d = declare_span(&std::fs::read(&before).unwrap()).unwrap();
    assert_eq!(std::fs::read(&after).unwrap(), d.bytes);
    assert!((d.span.prior_m - PRIOR_M).abs() < 1e-6, "{:?}", d.span);
    let (mut a, mut b) = (
        OnnxModel::load(&before).unwrap(),
        OnnxModel::load(&after).unwrap(),
    );
    assert_eq!(a.contract.span, None);
    assert_eq!(b.contract.span, Some(d.span));
    let n = 5;
    let crops: Vec<f32> = (0..n * 3 * 64 * 64)
        .map(|i| ((i * 7919) % 255) as f32 / 128.0 - 1.0)
        .collect();
    let feats: Vec<f32> = (0..n)
        .flat_map(|i| {
            let w = 0.002 * (i + 1) as f32;
            let h = 0.7 * w;
            [w, h, w * h, w / h]
        })
        .collect();
    let (ra, la) = a.run(n, &crops, &feats).unwrap();
    let (rb, lb) = b.run(n, &crops, &feats).unwrap();
    assert_eq!(ra, rb);
    assert_eq!(la, lb);
    // Refused: writing over the model, and a model without an anchor.
    let o = bin(&[
        "declare-span",
        "--model",
        after.to_str().unwrap(),
        "--out",
        after.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let paper = dir.path().join("paper.onnx");
    std::fs::write(
        &paper,
        tiny_range_model(&contract("dronedar-resnet18", None), &[0.0; 7], 1.0, None).unwrap(),
    )
    .unwrap();
    let o = bin(&[
        "declare-span",
        "--model",
        paper.to_str().unwrap(),
        "--out",
        dir.path().join("x.onnx").to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && stderr.contains("paper.onnx")
            && stderr.contains("not an anchored head"),
        "{stderr}"
    );
}

#[test]
fn the_earlier_default_declares_the_span_its_graph_holds() {
    use prost::Message;
    let shipped =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/dronedar-anchored-2.1.0.onnx");
    let bytes = std::fs::read(&shipped).unwrap();
    let d = declare_span(&bytes).unwrap();
    // Its S started at the training set's pinhole fit, 1.50 ft per radian
    // ≈ 0.458 m (models/README.md), and training moved it.
    assert!((0.2..1.0).contains(&d.span.prior_m), "{:?}", d.span);
    assert_eq!(d.contract.name, "dronedar-effnet-anchored-synthetic");
    // The shipped file is the output of `declare-span` on 2.1.0 as
    // exported: it already declares exactly what its graph holds, so
    // declaring again changes nothing.
    assert_eq!(d.previous, Some(d.span));
    assert!(
        d.bytes == bytes,
        "declaring the 2.1.0 default again changed it"
    );
    let decode = |b: &[u8]| dronedar_core::onnx::ModelProto::decode(b).unwrap();
    let m = decode(&bytes);
    let keys: Vec<&str> = m.metadata_props.iter().map(|e| e.key.as_str()).collect();
    assert!(keys.contains(&"dronedar.span") && keys.contains(&"dronedar.span_prior_m"));
}

#[test]
fn the_shipped_default_declares_its_prior_spread_and_how_it_was_trained() {
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/dronedar-default.onnx");
    let bytes = std::fs::read(&shipped).unwrap();
    let (c, sig) = dronedar_core::onnx::inspect(&bytes)
        .unwrap()
        .contract()
        .unwrap();
    assert_eq!(c.name, "dronedar-effnet-anchored-span-synthetic");
    assert!(sig.has_log_var);
    let span = c.span.unwrap();
    // A DJI Phantom 4 tip to tip (scripts/span-model.sh), and the rms of
    // ln(S/prior) over the training spans that export measured.
    assert_eq!(span.prior_m, 0.59);
    assert!((0.6..0.7).contains(&span.spread), "{span:?}");
    let t: serde_json::Value = serde_json::from_str(c.training.as_deref().unwrap()).unwrap();
    assert_eq!(t["span_prior"]["mode"], "sample");
    // Fitted on the shifted validation split with each sample's class known
    // (models/README.md, "Class ratios").
    assert_eq!(t["correction_scale"], 0.9);
    assert_eq!(t["train_samples"], 4333);
    // The recipe the second shifted validation chose (models/README.md):
    // a correction that sees the box's shape, trained on colour-swapped
    // crops.
    assert_eq!(t["config"]["aspect_blind"], false);
    assert_eq!(t["config"]["augment"]["colour_swap_p"], 0.5);
    // One ratio per trained class, wings below the overall geometry and
    // multirotors above it; none for the unseen tricopter.
    let r: Vec<(&str, f64)> = c.class_ratios.iter().collect();
    assert_eq!(
        r.iter().map(|(n, _)| *n).collect::<Vec<_>>(),
        ["fixed-wing", "flying-wing", "hexa-octo", "quad"]
    );
    assert!(
        r[0].1 < 1.0 && r[1].1 < 1.0 && r[2].1 > 1.0 && r[3].1 > 1.0,
        "{r:?}"
    );
    // Its graph assumes the prior it declares, so declaring again changes
    // nothing; the spread, which is not in the graph, is kept.
    let d = declare_span(&bytes).unwrap();
    assert!((d.span.prior_m - 0.59).abs() < 1e-6, "{:?}", d.span);
    assert_eq!(d.span.spread, span.spread);
    assert_eq!(
        d.contract.class_ratios, c.class_ratios,
        "the ratios are kept"
    );
}
