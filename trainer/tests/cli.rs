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

    let out = run(&["prepare", r, "--out", p, "--size", "32,40"]);
    assert!(
        out.contains("prepare: 12 frames, 12 samples, sizes [32, 40]"),
        "{out}"
    );
    assert!(prep.join("crops_32.ddc").is_file() && prep.join("crops_40.ddc").is_file());

    let out = run(&["pinhole", r]);
    assert!(out.contains("| pinhole (test) | MAE ft |"), "{out}");
    assert!(out.contains("| pinhole (val) | n | 4 |"), "{out}");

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
    assert!(String::from_utf8_lossy(&out.stderr).contains("no train/, val/ or test/"));
}
