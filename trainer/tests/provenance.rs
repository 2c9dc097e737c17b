//! Issue 19, item 6: a cache records its root, the reader's summary and a
//! content hash; a run records its cache; `export --cache`, `compare`,
//! `ablate` and `train --resume` refuse another dataset's cache unless
//! told (and then say so); `prepare` does not overwrite a cache without
//! `--force`; `compare`'s row labels are unique.

mod common;

use std::path::Path;
use std::process::{Command, Output};

use dronedar_trainer::cache::CropCache;
use dronedar_trainer::train::provenance::{CACHE_FILE, run_cache};

fn train_cmd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args(args)
        .output()
        .unwrap()
}

/// Runs the command, which must succeed; returns stdout and stderr.
fn ok(args: &[&str]) -> (String, String) {
    let out = train_cmd(args);
    let (o, e) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "{args:?}: {e}\n{o}");
    (o, e)
}

/// Runs the command, which must fail; returns its stderr.
fn fails(args: &[&str]) -> String {
    let out = train_cmd(args);
    assert!(
        !out.status.success(),
        "{args:?} succeeded:\n{}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_run_refuses_another_datasets_cache_unless_told() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    common::generate(&a, &common::tiny_config(41, 3));
    common::generate(&b, &common::tiny_config(43, 3));
    let (pa, pb) = (dir.path().join("prep-a"), dir.path().join("prep-b"));
    ok(&["prepare", s(&a), "--out", s(&pa), "--size", "64"]);
    ok(&["prepare", s(&b), "--out", s(&pb), "--size", "64"]);
    let (ca, cb) = (pa.join("crops_64.ddc"), pb.join("crops_64.ddc"));

    // The cache records its root, summary and content hash.
    let cache_a = CropCache::open(&ca).unwrap();
    let id_a = cache_a.identity();
    assert!(id_a.content_hash.starts_with("fnv1a64:"), "{id_a:?}");
    assert_eq!(id_a.samples, [3, 3, 3]);
    assert_eq!(id_a.source_root, a);
    let summary = cache_a.read_summary().unwrap();
    assert_eq!(summary[0]["split"], "train");
    assert_eq!(summary[0]["samples"], 3);
    let id_b = CropCache::open(&cb).unwrap().identity();
    assert_ne!(id_a.content_hash, id_b.content_hash);

    // prepare does not overwrite without --force; the same data again
    // gives the same content hash.
    let err = fails(&["prepare", s(&a), "--out", s(&pa), "--size", "64"]);
    assert!(
        err.contains(&format!("{} already exist(s); give --force", ca.display())),
        "{err}"
    );
    ok(&["prepare", s(&a), "--out", s(&pa), "--size", "64", "--force"]);
    assert_eq!(CropCache::open(&ca).unwrap().identity(), id_a);

    let run = dir.path().join("run");
    let train = |cache: &Path, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--cache",
            s(cache),
            "--run",
            s(&run),
            "--arch",
            "ranger",
            "--epochs",
            "1",
            "--batch-size",
            "4",
            "--quiet",
        ];
        args.extend_from_slice(extra);
        args.into_iter().map(str::to_owned).collect::<Vec<_>>()
    };
    let args = train(&ca, &[]);
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let recorded = run_cache(&run).unwrap().unwrap();
    assert!(recorded.same_data(&id_a), "{recorded:?}");

    // export --cache: the run's cache is fine, another is refused with
    // both named, and --other-cache says it loudly.
    let onnx = dir.path().join("m.onnx");
    let (_, err) = ok(&[
        "export",
        "--run",
        s(&run),
        "--out",
        s(&onnx),
        "--cache",
        s(&ca),
    ]);
    assert!(!err.contains("WARNING"), "{err}");
    let export_b = [
        "export",
        "--run",
        s(&run),
        "--out",
        s(&onnx),
        "--cache",
        s(&cb),
    ];
    let err = fails(&export_b);
    assert!(
        err.contains(&format!(
            "export --cache: {} is not the cache run {} was trained on",
            cb.display(),
            run.display()
        )) && err.contains(&id_a.content_hash)
            && err.contains(&id_b.content_hash)
            && err.contains("--other-cache"),
        "{err}"
    );
    let (_, err) = ok(&[&export_b[..], &["--other-cache"]].concat());
    assert!(
        err.contains("WARNING: export --cache: run") && err.contains("NOT trained on"),
        "{err}"
    );

    // compare: refused through --caches, allowed by DIR@CACHE_DIR (loudly).
    let cmp = dir.path().join("cmp");
    let err = fails(&[
        "compare",
        "--caches",
        s(&pb),
        "--run",
        s(&run),
        "--out",
        s(&cmp),
    ]);
    assert!(
        err.contains("compare: ") && err.contains("is not the cache run"),
        "{err}"
    );
    let at_b = format!("{}@{}", run.display(), pb.display());
    let (_, err) = ok(&["compare", "--run", &at_b, "--out", s(&cmp)]);
    assert!(err.contains("WARNING: compare: run"), "{err}");

    // Two rows of one default label get distinct ones; two given labels
    // that are the same are refused before anything runs.
    let (out, _) = ok(&[
        "compare",
        "--caches",
        s(&pa),
        "--run",
        s(&run),
        "--run",
        s(&run),
        "--out",
        s(&cmp),
    ]);
    let rows: Vec<&str> = out
        .lines()
        .filter(|l| l.starts_with("| droneranger"))
        .collect();
    assert_eq!(rows.len(), 2, "{out}");
    let label = |l: &str| l.split('|').nth(1).unwrap().trim().to_owned();
    assert_ne!(label(rows[0]), label(rows[1]), "{out}");
    let twice = format!("m={}", run.display());
    let err = fails(&[
        "compare",
        "--caches",
        s(&pa),
        "--run",
        &twice,
        "--run",
        &twice,
        "--out",
        s(&cmp),
    ]);
    assert!(err.contains("label \"m\" is given twice"), "{err}");

    // train --resume on another cache is refused.
    let err = fails(&["train", "--cache", s(&cb), "--run", s(&run), "--resume"]);
    assert!(err.contains("train --resume: "), "{err}");

    // A run from before runs recorded their cache: said, not refused.
    std::fs::remove_file(run.join(CACHE_FILE)).unwrap();
    let (_, err) = ok(&export_b);
    assert!(err.contains("records no cache"), "{err}");
}

#[test]
fn ablate_refuses_to_rescore_cells_on_other_caches() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    common::generate(&a, &common::tiny_config(47, 3));
    common::generate(&b, &common::tiny_config(53, 3));
    let (pa, pb) = (dir.path().join("prep-a"), dir.path().join("prep-b"));
    ok(&["prepare", s(&a), "--out", s(&pa), "--size", "64"]);
    ok(&["prepare", s(&b), "--out", s(&pb), "--size", "64"]);
    let out = dir.path().join("ablate");
    let grid = |caches: &Path| {
        [
            "ablate",
            "--caches",
            s(caches),
            "--out",
            s(&out),
            "--arch",
            "ranger",
            "--loss",
            "huber",
            "--size",
            "64",
            "--gate",
            "gate",
            "--epochs",
            "1",
            "--batch-size",
            "4",
            "--quiet",
        ]
        .map(str::to_owned)
        .to_vec()
    };
    ok(&refs(&grid(&pa)));
    // Reusing the finished cell on the same caches is fine.
    let (_, err) = ok(&refs(&grid(&pa)));
    assert!(!err.contains("WARNING"), "{err}");
    let err = fails(&refs(&grid(&pb)));
    assert!(
        err.contains("ablate (cell ranger-huber-64-gate): ")
            && err.contains("is not the cache run")
            && err.contains("--other-cache"),
        "{err}"
    );
    let mut told = grid(&pb);
    told.push("--other-cache".into());
    let (_, err) = ok(&refs(&told));
    assert!(err.contains("WARNING: ablate (cell"), "{err}");
}
