//! Issue 19: `dronedar-train <command> | head -1` exits 0. Rust ignores
//! SIGPIPE, so a write to a pipe whose reader has gone fails with
//! `BrokenPipe`; the binary takes that as "nothing more is wanted" and
//! exits 0 without a word (no panic, no death by signal 13, which is exit
//! 141 under `set -o pipefail`).

#![cfg(unix)]

use std::io::BufRead;
use std::process::{Command, Output, Stdio};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The command run with stdout a pipe whose reader has already gone, as
/// `| head -1` is once `head` has its line: every write the command makes
/// meets the closed pipe, however little it prints.
fn with_closed_stdout(args: &[&str]) -> Output {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    bin()
        .args(args)
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap()
}

fn exits_0_quietly(args: &[&str], out: &Output) {
    let err = text(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{args:?}: {:?}: {err}",
        out.status
    );
    for bad in [
        "panicked",
        "Broken pipe",
        "failed printing",
        "writing to stdout",
    ] {
        assert!(!err.contains(bad), "{args:?}: {err}");
    }
}

/// Every command that prints, with its reader gone before it prints: each
/// ends with status 0 at its first line, having done the work that comes
/// before it (synth's frames, prepare's caches and summary files, train's
/// finished run and test split, export's ONNX).
#[test]
fn every_command_exits_0_when_its_reader_has_gone() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let prep = dir.path().join("prep");
    let (r, p) = (root.to_str().unwrap(), prep.to_str().unwrap());
    let cache = prep.join("crops_64.ddc");
    let c = cache.to_str().unwrap();
    let synth = [
        "synth",
        "--out",
        r,
        "--seed",
        "5",
        "--flights",
        "3",
        "--frames-per-flight",
        "3",
        "--width",
        "128",
        "--height",
        "96",
        "--nan-rate",
        "0",
    ];
    let fresh = dir.path().join("fresh");
    let commands: [&[&str]; 7] = [
        &["--help"],
        &["train", "--help"],
        &synth,
        &["data", "inspect", r],
        &["prepare", r, "--out", p, "--size", "64"],
        &["pinhole", r],
        // Its first line comes before training, so nothing is trained.
        &["train", "--cache", c, "--run", fresh.to_str().unwrap()],
    ];
    for args in commands {
        exits_0_quietly(args, &with_closed_stdout(args));
    }
    assert!(root.join("metadata").is_dir());
    assert!(cache.is_file());
    assert!(prep.join("summary.json").is_file());
    assert!(!fresh.join("resume").exists());

    // `| head -1` as it happens: the reader takes the first line (printed
    // before training) and closes; the lines printed after training meet
    // the closed pipe.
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
    let mut child = bin()
        .args(train)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    let mut reader = std::io::BufReader::new(child.stdout.take().unwrap());
    reader.read_line(&mut first).unwrap();
    assert!(first.starts_with("cache "), "{first}");
    drop(reader);
    let out = child.wait_with_output().unwrap();
    exits_0_quietly(&train, &out);
    assert!(runs.join("summary.json").is_file());
    assert!(runs.join("test").is_dir());

    let onnx = dir.path().join("m.onnx");
    let export = ["export", "--run", rd, "--out", onnx.to_str().unwrap()];
    exits_0_quietly(&export, &with_closed_stdout(&export));
    assert!(onnx.is_file());
}
