//! Issue 19, item 4: Ctrl-C (SIGINT) during `train` stops at a safe point,
//! leaves every file of the run whole and says how to resume; `--resume`
//! continues it (and `--epochs` extends a run, never silently ignored);
//! `export` of the stopped run says what it is.

#![cfg(unix)]

mod common;

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(out.status.success(), "{args:?}: {}", text(&out.stderr));
    text(&out.stdout)
}

fn fails(args: &[&str]) -> String {
    let out = run(args);
    assert!(!out.status.success(), "{args:?}: {}", text(&out.stdout));
    text(&out.stderr)
}

/// Files whose name marks a write that did not finish.
fn temp_files(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for d in [dir.to_owned(), dir.join("resume")] {
        for e in std::fs::read_dir(&d).unwrap() {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            if name.contains(".tmp") {
                out.push(name);
            }
        }
    }
    out
}

fn metric_epochs(run: &Path) -> Vec<u64> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["epoch"]
                .as_u64()
                .unwrap()
        })
        .collect()
}

#[test]
fn ctrl_c_stops_cleanly_and_resume_continues() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    common::generate(&root, &common::tiny_config(59, 4));
    let prep = dir.path().join("prep");
    let r = root.to_str().unwrap();
    ok(&[
        "prepare",
        r,
        "--out",
        prep.to_str().unwrap(),
        "--size",
        "64",
    ]);
    let cache = prep.join("crops_64.ddc");
    let c = cache.to_str().unwrap();
    let runs = dir.path().join("run");
    let rd = runs.to_str().unwrap();

    let child = bin()
        .args([
            "train",
            "--cache",
            c,
            "--run",
            rd,
            "--arch",
            "ranger",
            "--epochs",
            "100000",
            "--batch-size",
            "1",
            "--quiet",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Once the first epoch is saved, Ctrl-C (the state of 0 epochs done is
    // there from the start).
    let state = runs.join("resume").join("state.json");
    let start = Instant::now();
    while epochs_done(&state) < 1 {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no epoch finished"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // SAFETY: kill(2) on the child this test spawned.
    let rc = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    assert_eq!(rc, 0);
    let out = child.wait_with_output().unwrap();
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{err}");
    let done: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap();
    let k = done["epochs_done"].as_u64().unwrap();
    assert!(k >= 1, "{done}");
    assert!(
        err.contains(&format!("interrupted: run {rd} stopped in epoch"))
            && err.contains(&format!("epoch {k} is its last complete one (saved)"))
            && err.contains(&format!(
                "dronedar-train train --cache {c} --run {rd} --resume"
            )),
        "{err}"
    );
    assert!(temp_files(&runs).is_empty(), "{:?}", temp_files(&runs));
    assert_eq!(metric_epochs(&runs), (1..=k).collect::<Vec<_>>());
    assert!(!runs.join("summary.json").exists());

    // export names what the run is instead of a missing summary.json.
    let onnx = dir.path().join("m.onnx");
    let err = fails(&["export", "--run", rd, "--out", onnx.to_str().unwrap()]);
    assert!(
        err.contains(&format!(
            "run {rd} is not finished: it stopped after epoch {k} of 100000"
        )) && err.contains("--resume"),
        "{err}"
    );

    // --resume with other flags would ignore them: refused.
    let err = fails(&[
        "train", "--cache", c, "--run", rd, "--resume", "--arch", "resnet18",
    ]);
    assert!(
        err.contains("--resume continues") && err.contains("--arch"),
        "{err}"
    );
    // --resume --epochs K+1 continues from epoch K+1 and ends there.
    let n = (k + 1).to_string();
    let out = ok(&[
        "train", "--cache", c, "--run", rd, "--resume", "--epochs", &n, "--quiet",
    ]);
    assert!(out.contains(&format!("goes on to {n} epochs")), "{out}");
    assert_eq!(metric_epochs(&runs), (1..=k + 1).collect::<Vec<_>>());
    assert!(runs.join("summary.json").is_file());
    let mut resume: Vec<String> = std::fs::read_dir(runs.join("resume"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    resume.sort();
    assert_eq!(
        resume,
        [
            format!("model-e{n}.bpk"),
            format!("optim-e{n}.bpk"),
            "state.json".into()
        ]
    );
    ok(&["export", "--run", rd, "--out", onnx.to_str().unwrap()]);

    // A finished run: --resume says there is nothing to train, --epochs
    // below what it has is refused, more epochs extend it.
    let out = ok(&["train", "--cache", c, "--run", rd, "--resume", "--quiet"]);
    assert!(
        out.contains(&format!(
            "has already finished its {n} epochs: nothing to train"
        )),
        "{out}"
    );
    let err = fails(&[
        "train", "--cache", c, "--run", rd, "--resume", "--epochs", "0",
    ]);
    assert!(err.contains("--epochs 0"), "{err}");
    if k >= 1 {
        let fewer = k.to_string();
        let err = fails(&[
            "train", "--cache", c, "--run", rd, "--resume", "--epochs", &fewer,
        ]);
        assert!(
            err.contains(&format!("has already finished {n} epochs")),
            "{err}"
        );
    }
    let more = (k + 2).to_string();
    ok(&[
        "train", "--cache", c, "--run", rd, "--resume", "--epochs", &more, "--quiet",
    ]);
    assert_eq!(metric_epochs(&runs), (1..=k + 2).collect::<Vec<_>>());
}

#[test]
fn a_config_whose_input_size_is_not_the_caches_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    common::generate(&root, &common::tiny_config(61, 2));
    let prep = dir.path().join("prep");
    ok(&[
        "prepare",
        root.to_str().unwrap(),
        "--out",
        prep.to_str().unwrap(),
        "--size",
        "64",
    ]);
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, "arch = \"ranger\"\ninput_size = 96\nepochs = 1\n").unwrap();
    let cache = prep.join("crops_64.ddc");
    let runs = dir.path().join("run");
    let args = [
        "train",
        "--cache",
        cache.to_str().unwrap(),
        "--run",
        runs.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--quiet",
    ];
    let err = fails(&args);
    assert!(
        err.contains(&format!(
            "--config {} sets input_size = 96, but --cache {} holds 64² crops",
            cfg.display(),
            cache.display()
        )),
        "{err}"
    );
    assert!(!runs.exists());
    // Without input_size the cache's is used.
    std::fs::write(&cfg, "arch = \"ranger\"\nepochs = 1\nbatch_size = 2\n").unwrap();
    ok(&args);
}

/// `epochs_done` of a resume state (0 while there is none).
fn epochs_done(state: &Path) -> u64 {
    std::fs::read_to_string(state)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["epochs_done"].as_u64())
        .unwrap_or(0)
}

/// The run's resume folder, sorted.
fn resume_files(run: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(run.join("resume"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// Issue 19: a Ctrl-C inside epoch 1 leaves a run that `--resume`
/// continues (the starting state is saved before epoch 1), the message
/// says so, `export` explains that there is no best checkpoint yet, and
/// the resumed run ends valid: all epochs, a summary, an ONNX export.
#[test]
fn ctrl_c_in_the_first_epoch_then_resume_finishes_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    // Small frames, many of them: one epoch at batch size 1 is several
    // hundred steps, seconds long, so the signal (sent once the starting
    // state is on disk) lands inside epoch 1.
    let mut cfg = common::tiny_config(67, 400);
    cfg.width = 128;
    cfg.height = 96;
    common::generate(&root, &cfg);
    let prep = dir.path().join("prep");
    ok(&[
        "prepare",
        root.to_str().unwrap(),
        "--out",
        prep.to_str().unwrap(),
        "--size",
        "64",
    ]);
    let cache = prep.join("crops_64.ddc");
    let c = cache.to_str().unwrap();
    let runs = dir.path().join("run");
    let rd = runs.to_str().unwrap();
    let train = [
        "train",
        "--cache",
        c,
        "--run",
        rd,
        "--arch",
        "ranger",
        "--epochs",
        "2",
        "--batch-size",
        "1",
        "--quiet",
    ];

    let child = bin()
        .args(train)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The state of 0 epochs done is written just before epoch 1 starts.
    let state = runs.join("resume").join("state.json");
    let start = Instant::now();
    while !state.is_file() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "training did not start"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: kill(2) on the child this test spawned.
    let rc = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    assert_eq!(rc, 0);
    let out = child.wait_with_output().unwrap();
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{err}");
    let done: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap();
    assert_eq!(
        done["epochs_done"].as_u64(),
        Some(0),
        "epoch 1 finished before the signal arrived (make it longer): {done}"
    );
    assert!(
        err.contains(&format!("interrupted: run {rd} stopped in epoch 1 of 2"))
            && err.contains("no epoch had finished; its starting state is saved")
            && err.contains(&format!(
                "dronedar-train train --cache {c} --run {rd} --resume"
            ))
            && !err.contains("--restart"),
        "{err}"
    );
    assert!(temp_files(&runs).is_empty(), "{:?}", temp_files(&runs));
    assert_eq!(
        resume_files(&runs),
        ["model-e0.bpk", "optim-e0.bpk", "state.json"]
    );
    assert_eq!(metric_epochs(&runs), Vec::<u64>::new());
    assert!(!runs.join("summary.json").exists());
    assert!(!runs.join("best.safetensors").exists());

    // export (with or without --cache) says there is no best checkpoint
    // yet, and how to finish the run; not a missing file.
    let onnx = dir.path().join("m.onnx");
    let o = onnx.to_str().unwrap();
    for extra in [&[][..], &["--cache", c][..]] {
        let err = fails(&[&["export", "--run", rd, "--out", o][..], extra].concat());
        assert!(
            err.contains(&format!(
                "run {rd} is not finished: it was stopped in epoch 1 of 2, before any epoch \
                 finished, so it has no best checkpoint yet"
            )) && err.contains("--resume")
                && !err.contains("no such file"),
            "{err}"
        );
    }
    // Training into it afresh is refused, naming --resume.
    let err = fails(&train);
    assert!(
        err.contains("interrupted in its first epoch; continue it with --resume"),
        "{err}"
    );

    // --resume runs epoch 1 again and goes on to the end.
    let out = ok(&["train", "--cache", c, "--run", rd, "--resume", "--quiet"]);
    assert!(out.contains("best epoch"), "{out}");
    assert_eq!(metric_epochs(&runs), [1, 2]);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(runs.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["epochs"].as_array().unwrap().len(), 2, "{summary}");
    assert!(summary["best_epoch"].as_u64().is_some(), "{summary}");
    assert_eq!(
        resume_files(&runs),
        ["model-e2.bpk", "optim-e2.bpk", "state.json"]
    );
    assert!(temp_files(&runs).is_empty(), "{:?}", temp_files(&runs));
    let out = ok(&["export", "--run", rd, "--out", o]);
    assert!(out.contains(&format!("wrote {o}")), "{out}");
    assert!(std::fs::metadata(&onnx).unwrap().len() > 0);
}

/// Generated samples with something to learn (range sets box and haze).
fn samples(n: usize, offset: usize) -> dronedar_trainer::train::VecSource {
    use dronedar_core::features::BoxFeatureSet;
    let size = 64u32;
    let samples = (0..n)
        .map(|i| {
            let k = (i * 37 + offset * 11) % n;
            let r = 50.0 + 350.0 * k as f32 / n as f32;
            let (w, h) = (8.0 / r, 4.8 / r);
            let v = (120.0 + r * 0.3) as u8;
            dronedar_trainer::train::TrainingSample {
                crop: vec![v; (size * size * 3) as usize],
                features: vec![w, h, w * h, w / h],
                range_ft: r,
            }
        })
        .collect();
    dronedar_trainer::train::VecSource {
        input_size: size,
        box_features: BoxFeatureSet::WhAreaAspect,
        samples,
    }
}

/// "Runs epoch 1 again from the same start": a run stopped before its
/// first batch and resumed records the same epochs, to the bit, as one
/// never stopped (same weights, Adam state, batch order and dropout draws).
/// (In-process: the stop flag is this test binary's own; the other tests
/// here run the trainer as a child process.)
#[test]
fn a_run_stopped_in_epoch_1_resumes_as_if_it_never_stopped() {
    use dronedar_trainer::train::{TrainConfig, interrupt, resume, run};
    let (train, val) = (samples(24, 1), samples(8, 5));
    let config = TrainConfig {
        arch: dronedar_trainer::model::Arch::Ranger,
        input_size: 64,
        batch_size: 4,
        epochs: 2,
        seed: 11,
        progress: false,
        ..TrainConfig::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let (once, stopped) = (dir.path().join("once"), dir.path().join("stopped"));
    let straight = run(&config, &train, &val, &once).unwrap();

    interrupt::request();
    let err = run(&config, &train, &val, &stopped).unwrap_err();
    interrupt::clear();
    let msg = err.to_string();
    assert!(
        matches!(
            err,
            dronedar_trainer::Error::Interrupted {
                epoch: 1,
                epochs_done: 0,
                ..
            }
        ) && msg.contains("--resume"),
        "{msg}"
    );
    let resumed = resume(&stopped, &train, &val).unwrap();
    assert_eq!(resumed.epochs.len(), 2);
    for (a, b) in straight.epochs.iter().zip(&resumed.epochs) {
        assert_eq!(
            (a.epoch, a.train_loss, a.train_mae, a.val_mae, a.best),
            (b.epoch, b.train_loss, b.train_mae, b.val_mae, b.best)
        );
    }
}
