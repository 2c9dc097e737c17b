//! The `dronedar-train` binary end to end on a tiny set: synth → data
//! inspect → prepare → pinhole → contact sheet, checking what each prints
//! and writes.

use std::process::Command;

fn run(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{args:?}: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// `synth` of 3 flights (one per split) without NaN distances.
/// One epoch of DroneRanger at batch 2 on `cache` into `run`: the
/// cheapest real training, for tests of what `train` accepts.
fn quick_train<'a>(cache: &'a str, run: &'a str) -> [&'a str; 12] {
    [
        "train",
        "--cache",
        cache,
        "--run",
        run,
        "--arch",
        "ranger",
        "--epochs",
        "1",
        "--batch-size",
        "2",
        "--quiet",
    ]
}

fn synth_set(out: &str, seed: u32, frames: u32, (width, height): (u32, u32)) {
    run(&[
        "synth",
        "--out",
        out,
        "--seed",
        &seed.to_string(),
        "--flights",
        "3",
        "--frames-per-flight",
        &frames.to_string(),
        "--width",
        &width.to_string(),
        "--height",
        &height.to_string(),
        "--nan-rate",
        "0",
    ]);
}

#[test]
fn synth_inspect_prepare_pinhole_contact_sheet() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let prep = dir.path().join("prep");
    let r = root.to_str().unwrap();
    let p = prep.to_str().unwrap();
    let out = run(&[
        "synth",
        "--out",
        r,
        "--seed",
        "4",
        "--flights",
        "3",
        "--frames-per-flight",
        "4",
        "--width",
        "256",
        "--height",
        "192",
        "--hfov-deg",
        "40,60",
        "--nan-rate",
        "0",
    ]);
    assert!(
        out.starts_with("synth: 12 frames (256×192, 3 flights, 0 NaN-distance rows)"),
        "{out}"
    );

    let out = run(&["data", "inspect", r, "--out", p]);
    assert!(
        out.contains("[train] flights 1, samples 4, dropped 0"),
        "{out}"
    );
    assert!(out.contains("range ft   0-100:"), "{out}");
    assert!(prep.join("summary.json").is_file());

    let out = Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args(["prepare", r, "--out", p, "--size", "32,40"])
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(
        stdout.contains("prepare: 12 frames, 12 samples, sizes [32, 40]"),
        "{stdout}"
    );
    assert!(prep.join("crops_32.ddc").is_file() && prep.join("crops_40.ddc").is_file());
    // Both sizes are below what `train` accepts, and each is named once.
    for s in [32, 40] {
        let warning = format!(
            "warning: --size {s} is below the 64 px that `train` accepts; \
             no model can be trained on crops_{s}.ddc"
        );
        assert_eq!(stderr.matches(&warning).count(), 1, "{stderr}");
    }

    let out = run(&["pinhole", r]);
    assert!(out.contains("| Model | Full MAE | Full RMSE |"), "{out}");
    assert!(out.contains("| pinhole (test) |"), "{out}");
    // The last column counts samples per regime, Full first: 4 val frames.
    let val = out
        .lines()
        .find(|l| l.starts_with("| pinhole (val) |"))
        .unwrap_or_else(|| panic!("{out}"));
    assert!(
        val.trim_end()
            .rsplit('|')
            .nth(1)
            .unwrap()
            .trim()
            .starts_with("4/"),
        "{val}"
    );

    let sheet = dir.path().join("sheet.png");
    let out = run(&[
        "data",
        "contact-sheet",
        r,
        "--out",
        sheet.to_str().unwrap(),
        "--count",
        "5",
        "--tile",
        "32",
    ]);
    assert!(out.starts_with("contact sheet of 5 crops"), "{out}");
    let img = image::open(&sheet).unwrap();
    assert!(img.width() > 4 * 64 && img.height() > 64);
}

#[test]
fn bad_arguments_fail_with_a_message() {
    let out = Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args(["synth", "--out", "/nonexistent-never/x", "--flights", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--flights and --frames-per-flight must be ≥ 1"),
        "{err}"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args(["data", "inspect", "/nonexistent-never"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    // A root that is not there says so, not that it lacks split folders.
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/nonexistent-never: no such directory"),
        "{err}"
    );
}

/// Fails, and says `expect` on stderr.
fn refused(args: &[&str], expect: &str) {
    let out = Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args(args)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} succeeded");
    assert!(err.contains(expect), "{args:?}: {err}");
}

#[test]
fn bad_values_are_refused_before_any_data_is_read() {
    // Nonexistent cache and root: the flag is what is reported.
    let train = [
        "train",
        "--cache",
        "/nonexistent-never/c.ddc",
        "--run",
        "/nonexistent-never/r",
    ];
    refused(
        &[&train[..], &["--epochs", "0"]].concat(),
        "--epochs 0: train at least one epoch",
    );
    refused(
        &[&train[..], &["--arch", "vgg16"]].concat(),
        "unknown architecture \"vgg16\"",
    );
    refused(
        &[&train[..], &["--range-scale", "1.5,4"]].concat(),
        "range_scale p must be in [0, 1], got 1.5",
    );
    refused(
        &[&train[..], &["--range-scale", "0.5"]].concat(),
        "expected P,MAX",
    );
    refused(
        &[&train[..], &["--colour-swap", "0.5"]].concat(),
        "--augment",
    );
    refused(
        &[&train[..], &["--augment", "--colour-swap", "2"]].concat(),
        "\"2\": a probability in [0, 1]",
    );
    refused(
        &[&train[..], &["--span-prior", "size"]].concat(),
        "--span-prior \"size\": expected none, class or sample",
    );
    refused(
        &[&train[..], &["--span-prior", "sample"]].concat(),
        "--span-prior sample: needs --anchored",
    );
    refused(
        &[&train[..], &["--anchored", "--span-prior", "class"]].concat(),
        "--span-prior class: needs --class-table FILE",
    );
    refused(
        &[&train[..], &["--anchored", "--prior-span-m", "0.4"]].concat(),
        "--prior-span-m 0.4: only with --span-prior class or sample",
    );
    refused(
        &[
            &train[..],
            &[
                "--anchored",
                "--span-prior",
                "sample",
                "--prior-span-m",
                "0",
            ],
        ]
        .concat(),
        "--prior-span-m 0: a span must be finite and within 0.05..=50 m",
    );
    refused(
        &[
            &train[..],
            &[
                "--anchored",
                "--span-prior",
                "sample",
                "--class-table",
                "/nonexistent-never/t.toml",
            ],
        ]
        .concat(),
        "--class-table /nonexistent-never/t.toml: read only with --span-prior class",
    );
    refused(
        &[
            &train[..],
            &[
                "--anchored",
                "--span-prior",
                "class",
                "--class-table",
                "/nonexistent-never/t.toml",
            ],
        ]
        .concat(),
        "/nonexistent-never/t.toml",
    );
    let export = [
        "export",
        "--run",
        "/nonexistent-never/r",
        "--out",
        "/nonexistent-never/m.onnx",
    ];
    refused(
        &[&export[..], &["--correction-scale", "1.5"]].concat(),
        "--correction-scale 1.5: a share of the image correction, from 0",
    );
    refused(
        &[&export[..], &["--correction-scale", "most"]].concat(),
        "\"most\": a number from 0 to 1, or `fit`",
    );
    refused(
        &[&export[..], &["--correction-scale", "fit"]].concat(),
        "--correction-scale fit needs --cache",
    );
    refused(
        &[&export[..], &["--correction-scale", "0.5"]].concat(),
        "--correction-scale 0.5 needs --cache: the correction is scaled about its centre",
    );
    // Class ratios are fitted against the uncorrected answer, which only
    // --correction-scale computes.
    refused(
        &[&export[..], &["--class-ratios"]].concat(),
        "--correction-scale",
    );
    refused(
        &[
            "prepare",
            "/nonexistent-never",
            "--out",
            "/nonexistent-never/p",
            "--size",
            "64,0",
        ],
        "--size 0: crop sizes must be within 1..=2048",
    );
}

#[test]
fn a_closed_stdout_pipe_does_not_panic() {
    use std::process::Stdio;
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let r = root.to_str().unwrap();
    run(&[
        "synth",
        "--out",
        r,
        "--flights",
        "3",
        "--frames-per-flight",
        "2",
        "--width",
        "128",
        "--height",
        "96",
    ]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args(["data", "inspect", r])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Close the reading end before the command prints, as `| head -0` would.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !err.contains("panicked") && !err.contains("Broken pipe"),
        "{err}"
    );
    // Exit 0 (issue 19): not a panic (101), nor death by SIGPIPE (141).
    assert_eq!(out.status.code(), Some(0), "{:?}: {err}", out.status);
}

#[test]
fn train_evaluate_and_export_from_a_prepared_cache() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let prep = dir.path().join("prep");
    let runs = dir.path().join("run");
    // A parent directory that does not exist yet: export creates it.
    let onnx = dir.path().join("models").join("sub").join("model.onnx");
    let (r, p) = (root.to_str().unwrap(), prep.to_str().unwrap());
    synth_set(r, 9, 3, (256, 192));
    run(&["prepare", r, "--out", p, "--size", "64"]);
    let cache = prep.join("crops_64.ddc");
    let out = run(&[
        "train",
        "--cache",
        cache.to_str().unwrap(),
        "--run",
        runs.to_str().unwrap(),
        "--arch",
        "resnet18",
        "--epochs",
        "1",
        "--batch-size",
        "4",
        "--quiet",
    ]);
    assert!(
        out.contains("3 train, 3 val, 3 test samples at 64²"),
        "{out}"
    );
    assert!(out.contains("| dronedar-resnet18 |"), "{out}");
    assert!(out.contains("best epoch 1: validation MAE "), "{out}");
    assert!(!out.contains("Some(") && !out.contains("None"), "{out}");
    assert!(runs.join("best.safetensors").is_file());
    assert!(runs.join("test").join("predictions.csv").is_file() || runs.join("test").is_dir());

    let out = run(&[
        "export",
        "--run",
        runs.to_str().unwrap(),
        "--out",
        onnx.to_str().unwrap(),
        "--name",
        "cli-test",
        "--version",
        "9.9.9",
        "--cache",
        cache.to_str().unwrap(),
    ]);
    assert!(out.contains("test split: 3 samples"), "{out}");
    assert!(out.contains("dronedar-resnet18"), "{out}");
    let bytes = std::fs::read(&onnx).unwrap();
    let (contract, _) = dronedar_core::onnx::inspect(&bytes)
        .unwrap()
        .contract()
        .unwrap();
    assert_eq!(
        (contract.name.as_str(), contract.version.as_str()),
        ("cli-test", "9.9.9")
    );
    assert_eq!(contract.input_size, 64);
    let training = contract.training.unwrap();
    assert!(training.contains("synthetic"), "{training}");
    assert!(training.contains("\"test\":{\"samples\":3,"), "{training}");
    // The paper head has no correction to scale.
    let err = Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args(["export", "--run", runs.to_str().unwrap(), "--out"])
        .arg(dir.path().join("scaled.onnx"))
        .args([
            "--cache",
            cache.to_str().unwrap(),
            "--correction-scale",
            "fit",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&err.stderr);
    assert!(!err.status.success(), "{stderr}");
    assert!(stderr.contains("is not an anchored model"), "{stderr}");

    // Side by side with the pinhole baseline: table, CSV, plot, predictions.
    let cmp = dir.path().join("compare");
    let out = run(&[
        "compare",
        "--caches",
        p,
        "--run",
        &format!("r18={}", runs.display()),
        "--pinhole",
        r,
        "--bin-ft",
        "100",
        "--out",
        cmp.to_str().unwrap(),
    ]);
    assert!(
        out.contains("| pinhole |") && out.contains("| r18 |"),
        "{out}"
    );
    for f in [
        "results.md",
        "results.csv",
        "error-by-range.csv",
        "error-by-range.png",
        "predictions-r18.csv",
        "predictions-pinhole.csv",
    ] {
        assert!(cmp.join(f).is_file(), "{f} missing: {out}");
    }
    let preds = std::fs::read_to_string(cmp.join("predictions-r18.csv")).unwrap();
    assert_eq!(preds.lines().count(), 1 + 3, "{preds}");

    // A two-cell ablation (gate × no gate) on the same cache.
    let abl = dir.path().join("ablate");
    let out = run(&[
        "ablate",
        "--caches",
        p,
        "--out",
        abl.to_str().unwrap(),
        "--arch",
        "ranger",
        "--size",
        "64",
        "--gate",
        "gate,nogate",
        "--epochs",
        "1",
        "--batch-size",
        "4",
        "--quiet",
    ]);
    assert!(out.contains("| ranger-huber-64-gate |"), "{out}");
    assert!(out.contains("| ranger-huber-64-nogate |"), "{out}");
    let table = std::fs::read_to_string(abl.join("ablation.md")).unwrap();
    assert_eq!(table.lines().count(), 2 + 2, "{table}");
    // Re-running reuses the finished cells instead of training again.
    let weights = abl.join("ranger-huber-64-gate").join("best.safetensors");
    let written = std::fs::metadata(&weights).unwrap().modified().unwrap();
    let again = run(&[
        "ablate",
        "--caches",
        p,
        "--out",
        abl.to_str().unwrap(),
        "--arch",
        "ranger",
        "--size",
        "64",
        "--epochs",
        "1",
        "--batch-size",
        "4",
        "--quiet",
    ]);
    assert_eq!(
        std::fs::read_to_string(abl.join("ablation.md")).unwrap(),
        table,
        "{again}"
    );
    assert_eq!(
        std::fs::metadata(&weights).unwrap().modified().unwrap(),
        written
    );

    // A second run into the same directory is refused with a message.
    let again = Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args([
            "train",
            "--cache",
            cache.to_str().unwrap(),
            "--run",
            runs.to_str().unwrap(),
            "--quiet",
        ])
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already holds a run"));
}

/// The camera-aware and uncertainty paths end to end: a set with a lens per
/// flight, the `angular_size` cache (from the metadata's focal lengths), an
/// uncertainty run on it, its export (a `log_var` output and the feature set
/// in the metadata) and the calibration table of `compare`.
#[test]
fn angular_features_and_uncertainty_from_synth_to_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let (ang, wh) = (dir.path().join("ang"), dir.path().join("wh"));
    let runs = dir.path().join("run");
    let r = root.to_str().unwrap();
    run(&[
        "synth",
        "--out",
        r,
        "--seed",
        "5",
        "--flights",
        "3",
        "--frames-per-flight",
        "4",
        "--sizes",
        "256x192,320x180",
        "--hfov-deg",
        "30,60",
        "--nan-rate",
        "0",
    ]);
    run(&[
        "prepare",
        r,
        "--out",
        ang.to_str().unwrap(),
        "--size",
        "64",
        "--box-features",
        "angular_size",
    ]);
    run(&["prepare", r, "--out", wh.to_str().unwrap(), "--size", "64"]);
    let out = run(&[
        "train",
        "--cache",
        ang.join("crops_64.ddc").to_str().unwrap(),
        "--run",
        runs.to_str().unwrap(),
        "--arch",
        "ranger",
        "--epochs",
        "1",
        "--batch-size",
        "4",
        "--uncertainty",
        "--quiet",
    ]);
    assert!(out.contains("| droneranger |"), "{out}");

    let onnx = dir.path().join("m.onnx");
    run(&[
        "export",
        "--run",
        runs.to_str().unwrap(),
        "--out",
        onnx.to_str().unwrap(),
    ]);
    let bytes = std::fs::read(&onnx).unwrap();
    let (contract, sig) = dronedar_core::onnx::inspect(&bytes)
        .unwrap()
        .contract()
        .unwrap();
    assert_eq!(contract.box_features.name(), "angular_size");
    assert!(sig.has_log_var);

    // Both caches are offered; the run's feature set picks the right one.
    let cmp = dir.path().join("cmp");
    let out = run(&[
        "compare",
        "--caches",
        wh.to_str().unwrap(),
        "--caches",
        ang.to_str().unwrap(),
        "--run",
        &format!("u={}", runs.display()),
        "--out",
        cmp.to_str().unwrap(),
    ]);
    assert!(
        out.contains(&format!("{}", ang.join("crops_64.ddc").display())),
        "{out}"
    );
    let cal = std::fs::read_to_string(cmp.join("calibration.md")).unwrap();
    assert!(cal.contains("| u (raw σ) | Full | "), "{cal}");
    assert!(cal.contains("from val) | Full | "), "{cal}");
    let preds = std::fs::read_to_string(cmp.join("predictions-u.csv")).unwrap();
    assert!(
        preds.starts_with("index,true_ft,pred_ft,sigma_ft\n"),
        "{preds}"
    );

    // Without focal lengths the angular set is refused with the reason.
    let meta = root.join("metadata");
    for entry in walk(&meta) {
        let text = std::fs::read_to_string(&entry).unwrap();
        let stripped: String = text
            .lines()
            .map(|l| {
                l.split(',')
                    .enumerate()
                    .filter(|(i, _)| *i != 3)
                    .map(|(_, v)| v)
                    .collect::<Vec<_>>()
                    .join(",")
            })
            .collect::<Vec<_>>()
            .join("\n");
        std::fs::write(&entry, stripped + "\n").unwrap();
    }
    let out = Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args([
            "prepare",
            r,
            "--out",
            ang.to_str().unwrap(),
            "--box-features",
            "angular_size",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("needs each frame's focal length"), "{err}");
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn a_run_interrupted_before_its_first_epoch_is_explained_and_restartable() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let prep = dir.path().join("prep");
    let runs = dir.path().join("run");
    let (r, p) = (root.to_str().unwrap(), prep.to_str().unwrap());
    synth_set(r, 3, 2, (128, 96));
    run(&["prepare", r, "--out", p, "--size", "64"]);
    let cache = prep.join("crops_64.ddc");
    let train = quick_train(cache.to_str().unwrap(), runs.to_str().unwrap());
    run(&train);
    // What a run stopped before training began (or one interrupted in its
    // first epoch by a version that saved no starting state) leaves:
    // config, no resume state.
    std::fs::remove_dir_all(runs.join("resume")).unwrap();
    refused(
        &[&train[..5], &["--resume"]].concat(),
        "was interrupted before its first epoch finished",
    );
    refused(&train, "--restart to start it over");
    let out = run(&[&train[..], &["--restart"]].concat());
    assert!(
        out.contains("--restart: deleted the unfinished run"),
        "{out}"
    );
    assert!(runs.join("resume").join("state.json").is_file());
    // A run with a finished epoch is not deleted by --restart.
    refused(
        &[&train[..], &["--restart"]].concat(),
        "is not a run interrupted",
    );
}

/// A cache whose validation split came out empty (here: the val flight's
/// metadata file is missing) is refused by `train` unless told otherwise,
/// before any run file exists; with `--no-validation` it trains and says
/// that the last epoch is kept.
#[test]
fn an_empty_validation_split_is_refused_unless_told_otherwise() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let prep = dir.path().join("prep");
    let runs = dir.path().join("run");
    let (r, p) = (root.to_str().unwrap(), prep.to_str().unwrap());
    synth_set(r, 5, 2, (256, 192));
    for csv in std::fs::read_dir(root.join("metadata").join("val")).unwrap() {
        std::fs::remove_file(csv.unwrap().path()).unwrap();
    }
    run(&["prepare", r, "--out", p, "--size", "64"]);
    let cache = prep.join("crops_64.ddc");
    let train = |extra: &[&str]| {
        let mut args = quick_train(cache.to_str().unwrap(), runs.to_str().unwrap()).to_vec();
        args.extend_from_slice(extra);
        Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
            .args(&args)
            .output()
            .unwrap()
    };
    let refused = train(&[]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("no validation samples") && stderr.contains("--no-validation"),
        "{stderr}"
    );
    assert!(!runs.exists(), "a refused run left {}", runs.display());

    let trained = train(&["--no-validation"]);
    let stdout = String::from_utf8_lossy(&trained.stdout);
    assert!(
        trained.status.success(),
        "{}",
        String::from_utf8_lossy(&trained.stderr)
    );
    assert!(
        stdout.contains("2 train, 0 val, 2 test samples"),
        "{stdout}"
    );
    assert!(
        stdout.contains("no validation MAE (empty validation split; the last epoch is kept)"),
        "{stdout}"
    );
}
