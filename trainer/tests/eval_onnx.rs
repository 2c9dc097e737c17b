//! `eval` on exported ONNX models: the shipped pinhole graph through
//! onnxruntime against the eval's own pinhole row, box jitter, lenient
//! skips and the argument checks, on a synthetic set made on the spot.
//!
//! Needs `ORT_DYLIB_PATH` (set by `make test`, or
//! `ORT_DYLIB_PATH=$(bash scripts/setup-onnxruntime.sh cpu | tail -1)`).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use dronedar_trainer::dataset::{Dataset, ReadOptions, Split, read_dataset};
use dronedar_trainer::onnx_eval::{self, EvalOptions, EvalOutput, OnnxModel, ReportFiles};
use dronedar_trainer::pinhole::focal_from_hfov;
use dronedar_trainer::synth::SynthConfig;

/// The span `models/pinhole-hfov50.onnx` was built with (models/README.md).
const SHIPPED_SPAN_M: f64 = 0.3984;

fn pinhole_model_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/pinhole-hfov50.onnx")
}

/// 6 flights × 4 frames at 320×240, HFOV 50° (the generator's default).
fn dataset(dir: &Path, seed: u64) -> Dataset {
    let cfg = SynthConfig {
        flights: 6,
        ..common::tiny_config(seed, 4)
    };
    common::generate(dir, &cfg);
    read_dataset(dir, &ReadOptions::default()).unwrap()
}

fn shipped_opts() -> EvalOptions {
    EvalOptions {
        span_m: Some(SHIPPED_SPAN_M),
        ..EvalOptions::default()
    }
}

fn run(ds: &Dataset, opts: &EvalOptions) -> dronedar_trainer::Result<EvalOutput> {
    let mut models = vec![OnnxModel::load(&pinhole_model_path()).unwrap()];
    onnx_eval::evaluate(&mut models, ds, opts, None)
}

fn max_rel_diff(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(&x, &y)| f64::from((x - y).abs()) / f64::from(y.abs()))
        .fold(0.0, f64::max)
}

#[test]
fn onnx_pinhole_matches_the_pinhole_row_and_counts_every_sample() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), 3);
    let test = &ds.split(Split::Test).unwrap().samples;
    assert!(test.len() >= 4, "{} test samples", test.len());
    // What makes the two agree: the metadata's focal length is the one the
    // shipped graph assumes (50° over the frame width).
    for s in test {
        let f = s.focal_px.unwrap();
        assert!(
            (f - focal_from_hfov(s.frame.width, 50.0)).abs() < 1e-6 * f,
            "{f}"
        );
    }
    let out = run(&ds, &shipped_opts()).unwrap();
    assert_eq!(out.samples.len(), test.len());
    assert_eq!(out.levels.len(), 1);
    let [pinhole, onnx] = &out.levels[0].predictions[..] else {
        panic!("{:?}", out.levels[0].predictions);
    };
    assert_eq!(
        (pinhole.label.as_str(), onnx.label.as_str()),
        ("pinhole", "pinhole-hfov50")
    );
    let want: Vec<f32> = test.iter().map(|s| s.range_ft).collect();
    assert_eq!(pinhole.truth_ft, want);
    assert_eq!(onnx.truth_ft, want);
    let rel = max_rel_diff(&onnx.pred_ft, &pinhole.pred_ft);
    assert!(rel < 1e-4, "ONNX pinhole vs pinhole row: {rel}");
    let full = onnx.regimes().unwrap()[0];
    assert_eq!(full.count, test.len());
    assert_eq!(out.span_m, Some(SHIPPED_SPAN_M));
}

#[test]
fn box_noise_moves_predictions_and_the_seed_reproduces_them() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), 4);
    let opts = |seed| EvalOptions {
        box_noise: vec![0.0, 0.1],
        seed,
        ..shipped_opts()
    };
    let (a, b, c) = (
        run(&ds, &opts(5)).unwrap(),
        run(&ds, &opts(5)).unwrap(),
        run(&ds, &opts(6)).unwrap(),
    );
    assert_eq!(a, b, "same seed, same result");
    let preds =
        |o: &EvalOutput, level: usize, row: usize| o.levels[level].predictions[row].pred_ft.clone();
    for row in 0..2 {
        assert_ne!(
            preds(&a, 0, row),
            preds(&a, 1, row),
            "row {row}: jitter changed nothing"
        );
        assert_eq!(
            preds(&a, 0, row),
            preds(&c, 0, row),
            "level 0 depends on the seed"
        );
        assert_ne!(
            preds(&a, 1, row),
            preds(&c, 1, row),
            "row {row}: seed changed nothing"
        );
    }
    // Every row sees the same jittered box, and the graph's features were
    // recomputed from it: the two pinholes still agree.
    let rel = max_rel_diff(&preds(&a, 1, 1), &preds(&a, 1, 0));
    assert!(rel < 1e-4, "jittered ONNX pinhole vs pinhole row: {rel}");
    let md = onnx_eval::box_noise_markdown(&a.levels).unwrap();
    assert!(
        md.contains("| ±0 Full MAE | ±0 0-100 MAE | ±0 Full RMSE | ±0.1 Full MAE |"),
        "{md}"
    );
    assert!(
        md.contains("\n| pinhole | ") && md.contains("\n| pinhole-hfov50 | "),
        "{md}"
    );
    let csv = onnx_eval::box_noise_csv(&a.levels).unwrap();
    assert!(
        csv.starts_with("model,full_mae_ft@0,mae_0_100_ft@0,full_rmse_ft@0,full_mae_ft@0.1,"),
        "{csv}"
    );
    assert_eq!(csv.lines().count(), 3, "{csv}");
}

#[test]
fn lenient_skips_and_names_a_truncated_frame_and_a_bad_label_line() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), 5);
    let test = ds.split(Split::Test).unwrap().samples.clone();
    let broken = test[1].image.clone();
    let bytes = std::fs::read(&broken).unwrap();
    std::fs::write(&broken, &bytes[..bytes.len() / 2]).unwrap();
    let label = broken
        .parent()
        .unwrap()
        .with_file_name("labels")
        .join(broken.with_extension("txt").file_name().unwrap());
    let mut text = std::fs::read_to_string(&label).unwrap();
    text.push_str("0 0.5 abc 0.1 0.1\n");
    std::fs::write(&label, text).unwrap();

    // Strict: the reader stops at the label line, naming it...
    let err = read_dataset(dir.path(), &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains(&label.display().to_string()), "{err}");
    // ...and without that line the frame is the error, named.
    std::fs::write(
        &label,
        std::fs::read_to_string(&label)
            .unwrap()
            .replace("0 0.5 abc 0.1 0.1\n", ""),
    )
    .unwrap();
    let strict = read_dataset(dir.path(), &ReadOptions::default()).unwrap();
    let err = run(&strict, &shipped_opts()).unwrap_err().to_string();
    assert!(err.contains(&broken.display().to_string()), "{err}");

    let mut text = std::fs::read_to_string(&label).unwrap();
    text.push_str("0 0.5 abc 0.1 0.1\n");
    std::fs::write(&label, text).unwrap();
    let lenient = read_dataset(
        dir.path(),
        &ReadOptions {
            lenient: true,
            ..ReadOptions::default()
        },
    )
    .unwrap();
    let opts = EvalOptions {
        lenient: true,
        ..shipped_opts()
    };
    let out = run(&lenient, &opts).unwrap();
    assert_eq!(out.samples.len(), test.len() - 1);
    assert!(out.samples.iter().all(|s| s.image != broken));
    assert_eq!(out.skipped.len(), 2, "{:?}", out.skipped);
    let frame = out.skipped.iter().find(|s| s.line.is_none()).unwrap();
    assert_eq!((frame.path.as_path(), frame.samples), (broken.as_path(), 1));
    assert!(frame.reason.contains("decode"), "{}", frame.reason);
    let line = out.skipped.iter().find(|s| s.line.is_some()).unwrap();
    assert_eq!(line.path, label);
    assert!(line.reason.contains("abc"), "{}", line.reason);

    let report_dir = dir.path().join("report");
    let font = dronedar_trainer::eval::find_font(None).unwrap();
    let files = ReportFiles {
        dir: &report_dir,
        font: &font,
        bin_ft: 50.0,
    };
    let r = onnx_eval::write_eval_report(&out, Some(files)).unwrap();
    assert!(
        r.text
            .contains("skipped (--lenient): 1 frame(s) (1 sample(s)), 1 line(s):"),
        "{}",
        r.text
    );
    assert!(r.text.contains(&broken.display().to_string()), "{}", r.text);
    let json = std::fs::read_to_string(report_dir.join("summary.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["samples"], test.len() - 1);
    let skipped = v["skipped"].as_array().unwrap();
    assert!(
        skipped
            .iter()
            .any(|s| s["path"] == broken.display().to_string()),
        "{json}"
    );
    assert!(
        skipped
            .iter()
            .any(|s| s["path"] == label.display().to_string()),
        "{json}"
    );
}

#[test]
fn missing_span_bad_levels_and_bad_models_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let mut ds = dataset(dir.path(), 6);
    // No train split, so no span prior.
    ds.splits.retain(|s| s.split != Split::Train);
    let err = run(&ds, &EvalOptions::default()).unwrap_err().to_string();
    assert!(err.contains("--span-m"), "{err}");
    // --no-pinhole needs none.
    let out = run(
        &ds,
        &EvalOptions {
            pinhole: false,
            ..EvalOptions::default()
        },
    )
    .unwrap();
    assert_eq!(out.levels[0].predictions.len(), 1);
    let err = run(
        &ds,
        &EvalOptions {
            box_noise: vec![0.6],
            ..shipped_opts()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("--box-noise 0.6"), "{err}");
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"not a model").unwrap();
    let err = onnx_eval::check(&junk).unwrap_err().to_string();
    assert!(err.contains("junk.onnx"), "{err}");
    assert!(OnnxModel::load(&dir.path().join("absent.onnx")).is_err());
}

fn bin(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn eval_command_writes_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), 7);
    let root = dir.path().to_str().unwrap();
    let out_dir = dir.path().join("eval");
    let model = pinhole_model_path();
    let m = model.to_str().unwrap();
    let o = out_dir.to_str().unwrap();
    let ok = bin(&[
        "eval",
        "--model",
        m,
        "--model",
        m,
        root,
        "--out",
        o,
        "--box-noise",
        "0,0.1",
        "--seed",
        "3",
        "--quiet",
    ]);
    let stdout = String::from_utf8_lossy(&ok.stdout);
    assert!(
        ok.status.success(),
        "{}\n{stdout}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(
        stdout.contains("| Model | Full MAE | Full RMSE |"),
        "{stdout}"
    );
    assert!(stdout.contains("\n| pinhole | "), "{stdout}");
    // Two models with one file name: two rows, two prediction files.
    assert!(stdout.contains("\n| pinhole-hfov50 (2) | "), "{stdout}");
    for f in [
        "box-noise.md",
        "box-noise.csv",
        "box-noise.png",
        "summary.json",
        "samples.csv",
        "box-noise-0/results.md",
        "box-noise-0/error-by-range.png",
        "box-noise-0.1/results.csv",
        "box-noise-0.1/predictions-pinhole.csv",
        "box-noise-0.1/predictions-pinhole-hfov50.csv",
        "box-noise-0.1/predictions-pinhole-hfov50__2_.csv",
    ] {
        assert!(out_dir.join(f).is_file(), "{f} missing; wrote:\n{stdout}");
    }
    let table = std::fs::read_to_string(out_dir.join("box-noise-0/results.md")).unwrap();
    assert!(table.contains("\n| pinhole | "), "{table}");

    // Refused before any data is read, with the flag named.
    let bad = bin(&["eval", "--model", m, root, "--box-noise", "0.7"]);
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && stderr.contains("--box-noise 0.7"),
        "{stderr}"
    );
    let bad = bin(&["eval", "--model", "/nonexistent.onnx", root]);
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && stderr.contains("/nonexistent.onnx"),
        "{stderr}"
    );

    // A frame that does not decode: an error naming it and no table, or
    // with --lenient a named skip.
    let broken = ds.split(Split::Test).unwrap().samples[0].image.clone();
    let bytes = std::fs::read(&broken).unwrap();
    std::fs::write(&broken, &bytes[..bytes.len() / 2]).unwrap();
    let name = broken.display().to_string();
    let strict = bin(&["eval", "--model", m, root, "--quiet"]);
    let stderr = String::from_utf8_lossy(&strict.stderr);
    assert!(
        !strict.status.success() && stderr.contains(&name),
        "{stderr}"
    );
    assert!(
        strict.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&strict.stdout)
    );
    let lenient = bin(&["eval", "--model", m, root, "--quiet", "--lenient"]);
    let stdout = String::from_utf8_lossy(&lenient.stdout);
    assert!(
        lenient.status.success(),
        "{}",
        String::from_utf8_lossy(&lenient.stderr)
    );
    assert!(
        stdout.contains(&format!("  {name}: cannot decode:")),
        "{stdout}"
    );
}
