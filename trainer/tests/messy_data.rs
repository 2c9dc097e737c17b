//! The trainer on damaged and real-layout data (issue 19): `prepare` on a
//! set with a truncated (three-drone) and a zero-byte frame, strict and
//! `--lenient`, splits that lose every frame, and `compare`'s pinhole row
//! on a set whose metadata lacks `span_m` and `focal_px`, as LRDDv3's does,
//! and on a set `prepare --lenient` left frames of out.

mod common;

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use dronedar_trainer::cache::CropCache;
use dronedar_trainer::dataset::metadata::{FOCAL_PX, SPAN_M};
use dronedar_trainer::dataset::{Provenance, layout};

fn train_cmd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dronedar-train"))
        .args(args)
        .output()
        .unwrap()
}

/// Runs the command, which must succeed; returns its stdout.
fn ok(args: &[&str]) -> String {
    let out = train_cmd(args);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{args:?}: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// Runs the command, which must fail; returns its stderr.
fn fails(args: &[&str]) -> String {
    let out = train_cmd(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "{args:?} succeeded:\n{}",
        String::from_utf8_lossy(&out.stdout)
    );
    err
}

fn entries(dir: &Path) -> Vec<String> {
    match std::fs::read_dir(dir) {
        Ok(rd) => rd
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect(),
        Err(_) => Vec::new(),
    }
}

/// The frames (distinct images) of the set, in the order `prepare` reads
/// them.
fn frames(root: &Path) -> Vec<PathBuf> {
    let ds = dronedar_trainer::dataset::read_dataset(root, &Default::default()).unwrap();
    let mut out: Vec<PathBuf> = ds.samples().map(|s| s.image.clone()).collect();
    out.dedup();
    out
}

/// The provenance of every sample of `image`.
fn provenance_of(root: &Path, image: &Path) -> HashSet<Provenance> {
    let ds = dronedar_trainer::dataset::read_dataset(root, &Default::default()).unwrap();
    ds.samples()
        .filter(|s| s.image == image)
        .map(|s| s.provenance.clone())
        .collect()
}

/// The YOLO label file of a frame.
fn label_of(image: &Path) -> PathBuf {
    let flight = image.parent().and_then(Path::parent).unwrap();
    let stem = image.file_stem().unwrap().to_str().unwrap();
    layout::label_dir(flight).join(format!("{stem}.txt"))
}

/// The metadata CSV of the flight of `image` (`root/<split>/<date>/<flight>/images/<x>`).
fn metadata_of(root: &Path, image: &Path) -> PathBuf {
    let flight_dir = image.parent().and_then(Path::parent).unwrap();
    let rel = flight_dir.strip_prefix(root).unwrap();
    let parts: Vec<&str> = rel.iter().map(|c| c.to_str().unwrap()).collect();
    let [split, date, flight] = parts[..] else {
        panic!("{rel:?}")
    };
    root.join("metadata")
        .join(split)
        .join(format!("{date}_{flight}_metadata.csv"))
}

/// Rewrites a metadata CSV through `edit` (header, then rows).
fn edit_metadata(path: &Path, edit: impl FnOnce(&mut Vec<String>, &mut Vec<Vec<String>>)) {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let mut header: Vec<String> = reader
        .headers()
        .unwrap()
        .iter()
        .map(str::to_owned)
        .collect();
    let mut rows: Vec<Vec<String>> = reader
        .records()
        .map(|r| r.unwrap().iter().map(str::to_owned).collect())
        .collect();
    edit(&mut header, &mut rows);
    let mut out = csv::Writer::from_writer(Vec::new());
    out.write_record(&header).unwrap();
    for r in &rows {
        out.write_record(r).unwrap();
    }
    std::fs::write(path, out.into_inner().unwrap()).unwrap();
}

/// The index of a frame's metadata row (by its file name).
fn row_of(rows: &[Vec<String>], image: &Path) -> usize {
    let name = image.file_name().unwrap().to_str().unwrap();
    rows.iter().position(|r| r[0] == name).unwrap()
}

/// Appends a second metadata row for `image` with another distance, as a
/// concatenated or hand-edited CSV has.
fn duplicate_row(root: &Path, image: &Path, distance_ft: &str) {
    edit_metadata(&metadata_of(root, image), |header, rows| {
        let d = header.iter().position(|h| h == "distance_3d_ft").unwrap();
        let mut row = rows[row_of(rows, image)].clone();
        row[d] = distance_ft.to_owned();
        rows.push(row);
    });
}

/// Gives the frame `extra` more drones: its drone box again, shrunk about
/// the same centre (so inside the frame) to 80 %, 60 %, …. With `ranged`,
/// the metadata says which drone each distance is of: a `box_index`
/// column, the frame's row for box 0 and one more row per added drone
/// (its distance +10 ft per box); without, the frame has several drones and
/// one distance.
fn add_drones(root: &Path, image: &Path, extra: usize, ranged: bool) {
    let path = label_of(image);
    let text = std::fs::read_to_string(&path).unwrap();
    let line = text.lines().next().unwrap().to_owned();
    let v: Vec<f64> = line
        .split_whitespace()
        .skip(1)
        .map(|x| x.parse().unwrap())
        .collect();
    let mut out = format!("{line}\n");
    for k in 1..=extra {
        let f = 1.0 - 0.2 * k as f64;
        out += &format!("0 {} {} {} {}\n", v[0], v[1], v[2] * f, v[3] * f);
    }
    std::fs::write(&path, out).unwrap();
    if !ranged {
        return;
    }
    edit_metadata(&metadata_of(root, image), |header, rows| {
        let d = header.iter().position(|h| h == "distance_3d_ft").unwrap();
        let b = match header.iter().position(|h| h == "box_index") {
            Some(b) => b,
            None => {
                header.push("box_index".into());
                rows.iter_mut().for_each(|r| r.push(String::new()));
                header.len() - 1
            }
        };
        let at = row_of(rows, image);
        rows[at][b] = "0".into();
        let base: f64 = rows[at][d].parse().unwrap();
        for k in 1..=extra {
            let mut row = rows[at].clone();
            row[b] = k.to_string();
            row[d] = format!("{}", base + 10.0 * k as f64);
            rows.insert(at + k, row);
        }
    });
}

/// Cuts a JPEG to half its bytes: its header (all a read of the set looks
/// at) is intact, its pixels are not.
fn truncate(image: &Path) {
    let bytes = std::fs::read(image).unwrap();
    std::fs::write(image, &bytes[..bytes.len() / 2]).unwrap();
}

#[test]
fn prepare_lenient_leaves_undecodable_frames_out_and_names_them() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    common::generate(&root, &common::tiny_config(19, 4));
    let r = root.to_str().unwrap();
    // The frame to damage carries three drones, so that leaving it out
    // drops three samples and packs the caches across a multi-box gap.
    let frames = frames(&root);
    assert_eq!(frames.len(), 12);
    let victim = frames[1].clone();
    add_drones(&root, &victim, 2, true);
    let lost = provenance_of(&root, &victim);
    let boxes: HashSet<u32> = lost.iter().map(|p| p.box_index).collect();
    assert_eq!(boxes, HashSet::from([0, 1, 2]), "{lost:?}");

    let clean = dir.path().join("clean");
    ok(&[
        "prepare",
        r,
        "--out",
        clean.to_str().unwrap(),
        "--size",
        "32",
    ]);
    let clean = CropCache::open(&clean.join("crops_32.ddc")).unwrap();
    assert_eq!(clean.len(), 14);
    // A folder a successful run prepared, which the strict failure below
    // must empty (caches and their summary).
    let strict = dir.path().join("strict");
    let s = strict.to_str().unwrap();
    ok(&["prepare", r, "--out", s, "--size", "32,40"]);
    assert_eq!(entries(&strict).len(), 4, "{:?}", entries(&strict));

    truncate(&victim);
    let v = victim.display().to_string();
    let out = ok(&["data", "inspect", r]);
    assert!(
        out.contains("[train] flights 1, samples 6, dropped 0"),
        "{out}"
    );

    let err = fails(&["prepare", r, "--out", s, "--size", "32,40", "--force"]);
    assert!(err.contains(&v) && err.contains("--lenient"), "{err}");
    assert!(
        entries(&strict).is_empty(),
        "left behind: {:?}",
        entries(&strict)
    );

    let lenient = dir.path().join("lenient");
    let l = lenient.to_str().unwrap();
    let out = ok(&["prepare", r, "--out", l, "--size", "32", "--lenient"]);
    assert!(out.contains("drop unreadable_image       1"), "{out}");
    assert!(out.contains(&format!("unreadable {v} (")), "{out}");
    assert!(
        out.contains("left out 1 undecodable frame(s) (3 sample(s))"),
        "{out}"
    );
    assert!(out.contains("prepare: 11 frames, 11 samples"), "{out}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(lenient.join("summary.json")).unwrap())
            .unwrap();
    let train = &summary[0];
    assert_eq!(train["split"], "train");
    assert_eq!(train["drops"]["unreadable_image"], 1, "{train}");
    assert_eq!(train["unreadable_images"][0]["path"], v.as_str(), "{train}");
    let total: u64 = (0..3)
        .map(|i| summary[i]["samples"].as_u64().unwrap())
        .sum();
    assert_eq!(total, 11);
    assert_eq!(train["samples"], 3);

    // The cache holds exactly the other samples, packed, each crop as the
    // undamaged run cut it.
    let cache = CropCache::open(&lenient.join("crops_32.ddc")).unwrap();
    assert_eq!(cache.len(), clean.len() - 3);
    assert_eq!(entries(&lenient).len(), 3, "{:?}", entries(&lenient));
    let kept: Vec<usize> = (0..clean.len())
        .filter(|&i| !lost.contains(clean.get(i).provenance))
        .collect();
    assert_eq!(kept.len(), cache.len());
    for (j, &i) in kept.iter().enumerate() {
        let (a, b) = (clean.get(i), cache.get(j));
        assert_eq!(a.provenance, b.provenance);
        assert_eq!(a.crop_u8, b.crop_u8, "crop {j}");
        assert_eq!(a.features, b.features);
        assert_eq!(a.range_ft, b.range_ft);
    }

    // A zero-byte frame (the val split's third) has no header: every read
    // drops it, and names it.
    let empty = frames[6].clone();
    std::fs::write(&empty, b"").unwrap();
    let out = ok(&[
        "prepare",
        r,
        "--out",
        l,
        "--size",
        "32",
        "--lenient",
        "--force",
    ]);
    assert!(
        out.contains(&format!("unreadable {} (", empty.display())),
        "{out}"
    );
    assert!(out.contains("prepare: 10 frames, 10 samples"), "{out}");
    let summary = std::fs::read_to_string(lenient.join("summary.json")).unwrap();
    assert!(summary.contains(&v) && summary.contains(&empty.display().to_string()));
    assert_eq!(
        CropCache::open(&lenient.join("crops_32.ddc"))
            .unwrap()
            .len(),
        10
    );
}

/// Rewrites every metadata CSV under `root` without `span_m` and
/// `focal_px`, the generator's truths that LRDDv3 does not record.
fn strip_truths(root: &Path) {
    for split in ["train", "val", "test"] {
        let dir = root.join("metadata").join(split);
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let mut reader = csv::Reader::from_path(&path).unwrap();
            let headers = reader.headers().unwrap().clone();
            let keep: Vec<usize> = (0..headers.len())
                .filter(|&i| headers[i] != *SPAN_M && headers[i] != *FOCAL_PX)
                .collect();
            assert!(keep.len() + 2 == headers.len(), "{headers:?}");
            let mut out = csv::Writer::from_writer(Vec::new());
            out.write_record(keep.iter().map(|&i| &headers[i])).unwrap();
            for rec in reader.records() {
                let rec = rec.unwrap();
                out.write_record(keep.iter().map(|&i| &rec[i])).unwrap();
            }
            std::fs::write(&path, out.into_inner().unwrap()).unwrap();
        }
    }
}

#[test]
fn compare_pinhole_row_on_a_set_without_span_m() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let mut cfg = common::tiny_config(23, 4);
    cfg.hfov_deg = (50.0, 50.0);
    common::generate(&root, &cfg);
    strip_truths(&root);
    let r = root.to_str().unwrap();
    let o = dir.path().join("cmp");
    let o = o.to_str().unwrap();

    // Flags are refused before the (nonexistent) root is read.
    let err = fails(&[
        "compare",
        "--pinhole",
        "/nonexistent-never",
        "--span-m=-1",
        "--out",
        o,
    ]);
    assert!(
        err.contains("--span-m -1: must be a positive number"),
        "{err}"
    );
    let err = fails(&["compare", "--span-m", "0.5", "--run", "x", "--out", o]);
    assert!(err.contains("give --pinhole ROOT"), "{err}");

    let err = fails(&["compare", "--pinhole", r, "--out", o]);
    assert!(
        err.contains("no span_m") && err.contains("--span-m"),
        "{err}"
    );
    let err = fails(&["compare", "--pinhole", r, "--span-m", "0.5", "--out", o]);
    assert!(err.contains("--focal-px or --hfov-deg"), "{err}");

    let out = ok(&[
        "compare",
        "--pinhole",
        r,
        "--span-m",
        "0.5",
        "--hfov-deg",
        "50",
        "--out",
        o,
    ]);
    let row = out
        .lines()
        .find(|l| l.starts_with("| pinhole |"))
        .unwrap_or_else(|| panic!("{out}"));
    // Every one of the 4 test samples scored (the count column: `4/…`).
    assert!(row.contains("| 4/"), "{row}\n{out}");
    assert!(out.contains("span 0.5000 m"), "{out}");

    // `pinhole` takes the same flags and agrees with the row.
    let p = ok(&["pinhole", r, "--span-m", "0.5", "--hfov-deg", "50"]);
    let test = p
        .lines()
        .find(|l| l.starts_with("| pinhole (test) |"))
        .unwrap_or_else(|| panic!("{p}"));
    let cells = |l: &str| l.split('|').nth(2).map(|c| c.trim().to_owned());
    assert_eq!(cells(test), cells(row), "{test}\n{row}");
}

#[test]
fn prepare_refuses_a_val_split_it_cannot_decode_and_warns_of_test() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    common::generate(&root, &common::tiny_config(29, 2));
    let r = root.to_str().unwrap();
    // Train, val, test: two frames each.
    let frames = frames(&root);
    assert_eq!(frames.len(), 6);
    let out = dir.path().join("prep");
    let o = out.to_str().unwrap();

    for f in &frames[2..4] {
        truncate(f);
    }
    let err = fails(&["prepare", r, "--out", o, "--size", "32", "--lenient"]);
    assert!(
        err.contains("none of the 2 val frame(s) could be decoded")
            && err.contains(&frames[2].display().to_string()),
        "{err}"
    );
    assert!(entries(&out).is_empty(), "{:?}", entries(&out));

    let root = dir.path().join("data2");
    common::generate(&root, &common::tiny_config(29, 2));
    let r = root.to_str().unwrap();
    for f in &self::frames(&root)[4..] {
        truncate(f);
    }
    let run = train_cmd(&["prepare", r, "--out", o, "--size", "32", "--lenient"]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr),
    );
    assert!(run.status.success(), "{stderr}\n{stdout}");
    assert!(
        stderr.contains("warning: prepare --lenient: no test frame could be decoded"),
        "{stderr}"
    );
    assert!(stdout.contains("prepare: 4 frames, 4 samples"), "{stdout}");
}

/// The pinhole row of `compare` scores the samples the model rows do: a
/// set with a malformed label line (`--lenient` to read) and an
/// undecodable three-drone test frame, which the caches leave out.
#[test]
fn compare_pinhole_row_scores_what_the_caches_hold() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    common::generate(&root, &common::tiny_config(31, 3));
    let r = root.to_str().unwrap();
    let frames = frames(&root);
    let victim = &frames[7];
    add_drones(&root, victim, 2, true);
    truncate(victim);
    let label = label_of(&frames[0]);
    let mut text = std::fs::read_to_string(&label).unwrap();
    text += "not a label line\n";
    std::fs::write(&label, text).unwrap();

    let caches = dir.path().join("caches");
    let c = caches.to_str().unwrap();
    ok(&["prepare", r, "--out", c, "--size", "64", "--lenient"]);
    let runs = dir.path().join("run");
    ok(&[
        "train",
        "--cache",
        caches.join("crops_64.ddc").to_str().unwrap(),
        "--run",
        runs.to_str().unwrap(),
        "--arch",
        "ranger",
        "--epochs",
        "1",
        "--batch-size",
        "4",
        "--quiet",
    ]);
    let o = dir.path().join("cmp");
    let run = format!("m={}", runs.display());
    let args = [
        "compare",
        "--caches",
        c,
        "--run",
        &run,
        "--pinhole",
        r,
        "--out",
        o.to_str().unwrap(),
    ];
    let err = fails(&args);
    assert!(err.contains(&label.display().to_string()), "{err}");
    let err = fails(&[
        "compare",
        "--lenient",
        "--run",
        "x",
        "--out",
        o.to_str().unwrap(),
    ]);
    assert!(err.contains("give --pinhole ROOT"), "{err}");

    let out = ok(&[&args[..], &["--lenient"]].concat());
    // Test: 3 frames, the last with 3 drones, undecodable → 2 samples.
    assert!(
        out.contains("pinhole: 2 test samples from")
            && out.contains("those in the runs' caches (3 not)"),
        "{out}"
    );
    for row in ["| pinhole |", "| m |"] {
        let line = out
            .lines()
            .find(|l| l.starts_with(row))
            .unwrap_or_else(|| panic!("{row}: {out}"));
        assert!(line.contains("| 2/"), "{line}\n{out}");
    }
    let preds = std::fs::read_to_string(o.join("predictions-pinhole.csv")).unwrap();
    assert_eq!(preds.lines().count(), 1 + 2, "{preds}");
}

/// Item 5 of issue 19: a duplicated `img_name`, a frame with two drones
/// and one distance, a frame whose metadata ranges each of its three
/// drones, a flight with both label folders and one without a metadata
/// file, each counted per reason and per flight and named.
#[test]
fn silent_changes_to_the_training_set_are_counted_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let mut cfg = common::tiny_config(37, 3);
    // Flights 0, 3 and 4 are train, 1 val, 2 test.
    cfg.flights = 5;
    common::generate(&root, &cfg);
    let r = root.to_str().unwrap();
    let frames = frames(&root);
    assert_eq!(frames.len(), 15);
    let flight_of = |i: usize| {
        frames[i]
            .parent()
            .and_then(Path::parent)
            .unwrap()
            .to_owned()
    };
    // Train frames come first: 0..3 flight 0, 3..6 flight 3, 6..9 flight 4.
    let names: Vec<String> = [0, 3, 6]
        .map(|i| {
            flight_of(i)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .to_vec();
    assert_eq!(names, ["flight000", "flight003", "flight004"]);
    duplicate_row(&root, &frames[0], "999.0");
    add_drones(&root, &frames[1], 1, false);
    add_drones(&root, &frames[3], 2, true);
    let f3 = flight_of(3);
    let finals = f3.join("final_labels");
    std::fs::create_dir(&finals).unwrap();
    for name in entries(&f3.join("labels")).iter().take(2) {
        std::fs::copy(f3.join("labels").join(name), finals.join(name)).unwrap();
    }
    let missing = metadata_of(&root, &frames[6]);
    std::fs::remove_file(&missing).unwrap();

    let summary_dir = dir.path().join("inspect");
    let out = train_cmd(&["data", "inspect", r, "--out", summary_dir.to_str().unwrap()]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(
        stdout.contains("[train] flights 3, samples 6, dropped 6"),
        "{stdout}"
    );
    for (reason, n) in [
        ("duplicate_row", 2),
        ("several_drones", 1),
        ("no_metadata_file", 3),
    ] {
        assert!(
            stdout.contains(&format!("drop {reason:<22} {n}\n")),
            "{reason}: {stdout}"
        );
    }
    let meta0 = metadata_of(&root, &frames[0]);
    for want in [
        format!(
            "warning: {}: img_name frame_00000.jpg on lines 2, 5; all 2 rows dropped as duplicate_row",
            meta0.display()
        ),
        format!(
            "warning: {}: both labels/ (3 files) and final_labels/ (2 files); reading labels/, \
             ignoring final_labels/",
            f3.display()
        ),
        format!(
            "no metadata file {}; its 3 image(s) dropped as no_metadata_file",
            missing.display()
        ),
    ] {
        assert!(stderr.contains(&want), "{want}\n{stderr}");
    }
    assert!(
        stdout.contains(&format!("no metadata file {}", missing.display())),
        "{stdout}"
    );

    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(summary_dir.join("summary.json")).unwrap())
            .unwrap();
    let flights = json[0]["per_flight"].as_array().unwrap();
    let per: Vec<(String, u64, serde_json::Value)> = flights
        .iter()
        .map(|f| {
            (
                f["flight"].as_str().unwrap().to_owned(),
                f["samples"].as_u64().unwrap(),
                f["drops"].clone(),
            )
        })
        .collect();
    assert_eq!(
        per,
        [
            (
                "flight000".to_owned(),
                1,
                serde_json::json!({"duplicate_row": 2, "several_drones": 1})
            ),
            ("flight003".to_owned(), 5, serde_json::json!({})),
            (
                "flight004".to_owned(),
                0,
                serde_json::json!({"no_metadata_file": 3})
            ),
        ]
    );
    assert_eq!(
        json[0]["duplicate_rows"][0]["lines"],
        serde_json::json!([2, 5])
    );
    assert_eq!(
        json[0]["missing_metadata"][0]["expected"],
        missing.to_str().unwrap()
    );
    assert_eq!(json[0]["label_dir_choices"][0]["used"], "labels");

    // The caches hold exactly those samples: each of frame 3's three
    // drones at the distance its row gives.
    let prep = dir.path().join("prep");
    ok(&[
        "prepare",
        r,
        "--out",
        prep.to_str().unwrap(),
        "--size",
        "16",
    ]);
    let cache = CropCache::open(&prep.join("crops_16.ddc")).unwrap();
    let train_ids: Vec<(String, u32, f32)> = cache
        .indices(dronedar_trainer::dataset::Split::Train)
        .into_iter()
        .map(|i| {
            let s = cache.get(i);
            (
                s.provenance.img_name.clone(),
                s.provenance.box_index,
                s.range_ft,
            )
        })
        .collect();
    assert_eq!(train_ids.len(), 6, "{train_ids:?}");
    let nine: Vec<&(String, u32, f32)> = train_ids
        .iter()
        .filter(|(name, ..)| frames[3].ends_with(name))
        .collect();
    assert_eq!(nine.iter().map(|t| t.1).collect::<Vec<_>>(), [0, 1, 2]);
    assert_eq!(nine[1].2 - nine[0].2, 10.0);
    assert_eq!(nine[2].2 - nine[0].2, 20.0);
    let summary = std::fs::read_to_string(prep.join("summary.json")).unwrap();
    assert!(summary.contains("\"per_flight\""), "{summary}");
}
