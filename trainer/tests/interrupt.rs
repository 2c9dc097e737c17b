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
    // Once the first epoch is saved, Ctrl-C.
    let state = runs.join("resume").join("state.json");
    let start = Instant::now();
    while !state.is_file() {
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
