//! The generator: determinism by seed and projection geometry.

mod common;

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

use dronedar_trainer::synth::airframe::AIRFRAMES;
use dronedar_trainer::synth::camera::Camera;
use dronedar_trainer::synth::raster::{self, Look};

fn all_files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_owned()];
    while let Some(dir) = stack.pop() {
        for e in fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().display().to_string();
                out.insert(rel, fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn same_seed_same_bytes_other_seed_other_data() {
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    let cfg = common::tiny_config(11, 3);
    common::generate(a.path(), &cfg);
    // A different thread count must not change the output.
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| common::generate(b.path(), &cfg));
    common::generate(c.path(), &common::tiny_config(12, 3));
    let (fa, fb, fc) = (
        all_files(a.path()),
        all_files(b.path()),
        all_files(c.path()),
    );
    // 3 flights × (3 images + 3 labels + 1 CSV) + synth.json.
    assert_eq!(fa.len(), 22);
    assert_eq!(fa, fb);
    assert_eq!(fa.keys().collect::<Vec<_>>(), fc.keys().collect::<Vec<_>>());
    let differing = fa.iter().filter(|(k, v)| fc[*k] != **v).count();
    assert!(
        differing >= 18,
        "only {differing} files differ between seeds"
    );
}

#[test]
fn box_width_times_range_is_constant_for_a_fixed_drone() {
    let cam = Camera::from_hfov(1920, 1080, 50.0, 0.1);
    let look = Look {
        sun: [0.0, 0.0, 1.0],
        haze_colour: [0.8; 3],
        haze: 0.0,
        blur: (0.0, 0.0),
    };
    for frame in [AIRFRAMES[1], AIRFRAMES[4]] {
        let mesh = frame.mesh();
        let rot = raster::attitude(0.3, 0.05, -0.04);
        let mut products = Vec::new();
        for range_m in [8.0, 20.0, 45.0, 90.0, 190.0] {
            let mut rgb = vec![128u8; 1920 * 1080 * 3];
            let pos = cam.to_world(cam.unproject(900.0, 500.0, range_m));
            let [x0, y0, x1, y1] = raster::draw(&mut rgb, &cam, &mesh, pos, &rot, &look).unwrap();
            assert!(x1 > x0 && y1 > y0);
            // The drone changed pixels, and only inside its box.
            let changed: Vec<(usize, usize)> = rgb
                .chunks_exact(3)
                .enumerate()
                .filter(|(_, p)| p != &[128, 128, 128])
                .map(|(i, _)| (i % 1920, i / 1920))
                .collect();
            assert!(!changed.is_empty());
            assert!(changed.iter().all(|&(x, y)| x as f64 >= x0.floor() - 1.0
                && x as f64 <= x1.ceil()
                && y as f64 >= y0.floor() - 1.0
                && y as f64 <= y1.ceil()));
            products.push((x1 - x0) * range_m);
        }
        let mean = products.iter().sum::<f64>() / products.len() as f64;
        for p in &products {
            assert!(
                (p / mean - 1.0).abs() < 0.03,
                "{}: {products:?}",
                frame.name
            );
        }
        // And the constant is the pinhole one: span-scale width × focal length.
        assert!(
            mean / (cam.focal_px * frame.span_m()) > 0.6
                && mean / (cam.focal_px * frame.span_m()) <= 1.0 + 1e-6,
            "{mean}"
        );
    }
}

#[test]
fn annotation_noise_moves_label_edges_by_about_the_asked_fraction() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = common::tiny_config(9, 8);
    cfg.box_noise = 0.1;
    common::generate(dir.path(), &cfg);
    let ds = dronedar_trainer::dataset::read_dataset(dir.path(), &Default::default()).unwrap();
    let mut rel = Vec::new();
    for s in ds.samples() {
        let (date, flight) = (&s.provenance.date, &s.provenance.flight);
        let meta = dir
            .path()
            .join("metadata")
            .join(s.split.name())
            .join(format!("{date}_{flight}_metadata.csv"));
        let csv = fs::read_to_string(meta).unwrap();
        let row = csv
            .lines()
            .find(|l| l.starts_with(&s.provenance.img_name))
            .unwrap();
        let f: Vec<f64> = row
            .split(',')
            .skip(7)
            .take(4)
            .map(|v| v.parse().unwrap())
            .collect();
        let size = f[2].max(f[3]);
        rel.push((f64::from(s.bbox.x_min) - f[0]) / size);
        rel.push((f64::from(s.bbox.y_min) - f[1]) / size);
    }
    let rms = (rel.iter().map(|r| r * r).sum::<f64>() / rel.len() as f64).sqrt();
    // 48 draws of N(0, 0.1): the RMS lies well within 0.05..0.15.
    assert!((0.05..0.15).contains(&rms), "{rms}");
}

#[test]
fn per_flight_cameras_are_drawn_and_recorded_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = common::tiny_config(13, 2);
    cfg.flights = 6;
    cfg.frame_sizes = vec![(256, 192), (320, 240)];
    cfg.hfov_deg = (40.0, 60.0);
    common::generate(dir.path(), &cfg);
    let ds = dronedar_trainer::dataset::read_dataset(dir.path(), &Default::default()).unwrap();
    let mut widths = std::collections::BTreeSet::new();
    let mut focals = std::collections::BTreeSet::new();
    for s in ds.samples() {
        assert!([(256, 192), (320, 240)].contains(&(s.frame.width, s.frame.height)));
        widths.insert(s.frame.width);
        let f = s.focal_px.unwrap();
        // The recorded focal length belongs to an HFOV within the asked range.
        let hfov = 2.0 * (f64::from(s.frame.width) / 2.0 / f).atan().to_degrees();
        assert!((40.0 - 0.01..=60.0 + 0.01).contains(&hfov), "{hfov}");
        focals.insert((f * 1000.0) as u64);
    }
    assert_eq!(widths.len(), 2, "both sizes drawn over 6 flights");
    assert!(
        focals.len() >= 3,
        "focal lengths vary per flight: {focals:?}"
    );
}

#[test]
fn flights_are_smooth_and_ranges_look_like_lrddv3() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = common::tiny_config(17, 10);
    cfg.flights = 3;
    common::generate(dir.path(), &cfg);
    let ds = dronedar_trainer::dataset::read_dataset(dir.path(), &Default::default()).unwrap();
    for split in &ds.splits {
        for pair in split.samples.windows(2) {
            let (a, b) = (&pair[0], &pair[1]);
            // Consecutive frames at 5 frames/s: range and position change a little.
            assert!(
                (b.range_ft / a.range_ft - 1.0).abs() < 0.15,
                "{} → {}",
                a.range_ft,
                b.range_ft
            );
            let (ca, cb) = (
                a.bbox.x_min + a.bbox.width / 2.0,
                b.bbox.x_min + b.bbox.width / 2.0,
            );
            assert!((cb - ca).abs() < 0.1 * a.frame.width as f32, "{ca} → {cb}");
        }
    }

    // One frame from each of 60 flights samples the per-flight range prior.
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = common::tiny_config(18, 1);
    cfg.flights = 60;
    (cfg.width, cfg.height) = (128, 96);
    common::generate(dir.path(), &cfg);
    let ds = dronedar_trainer::dataset::read_dataset(dir.path(), &Default::default()).unwrap();
    let ranges: Vec<f32> = ds.samples().map(|s| s.range_ft).collect();
    assert_eq!(ranges.len(), 60);
    let under_200 = ranges.iter().filter(|&&r| r < 200.0).count();
    assert!(under_200 >= 36, "most flights under 200 ft: {under_200}/60");
    assert!(ranges.iter().any(|&r| r > 300.0), "a long-range tail");
    assert!(ranges.iter().all(|&r| (15.0..=660.0).contains(&r)));
}

/// Every metadata row of a root: its split and the named columns.
fn metadata_rows(root: &Path, columns: &[&str]) -> Vec<(String, Vec<String>)> {
    let mut rows = Vec::new();
    for split in ["train", "val", "test"] {
        let dir = root.join("metadata").join(split);
        let Ok(entries) = fs::read_dir(&dir) else {
            continue;
        };
        for e in entries {
            let mut r = csv::Reader::from_path(e.unwrap().path()).unwrap();
            let header = r.headers().unwrap().clone();
            let idx: Vec<usize> = columns
                .iter()
                .map(|c| header.iter().position(|h| h == *c).unwrap())
                .collect();
            for rec in r.records() {
                let rec = rec.unwrap();
                rows.push((
                    split.to_owned(),
                    idx.iter().map(|&i| rec[i].to_owned()).collect(),
                ));
            }
        }
    }
    rows
}

#[test]
fn shifted_split_holds_only_held_out_families_and_training_never_sees_them() {
    use dronedar_trainer::synth::drone::{UNSEEN_CLASS, find_model};
    use dronedar_trainer::synth::style::{Axis, StylePlan};
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = common::tiny_config(21, 2);
    cfg.flights = 6;
    cfg.shifted_flights = 4;
    cfg.unseen_class_flights = 2;
    cfg.camera_scale = 0.1;
    cfg.styles = Some(StylePlan::default());
    common::generate(dir.path(), &cfg);
    let plan = StylePlan::default();
    // The airframe axis holds out models; the class is recorded beside them.
    let axes = [
        "airframe",
        "background",
        "lighting",
        "sensor",
        "camera",
        "airframe_class",
        "airframe_family",
    ];
    let id = metadata_rows(dir.path(), &axes);
    let shifted_root = dronedar_trainer::synth::shifted_root(dir.path());
    let shifted = metadata_rows(&shifted_root, &axes);
    let unseen_root = dronedar_trainer::synth::unseen_class_root(dir.path());
    let unseen = metadata_rows(&unseen_root, &axes);
    assert_eq!(id.len(), 12);
    assert_eq!(shifted.len(), 8);
    assert_eq!(unseen.len(), 4);
    // Every row's class is its model's class, in both class columns.
    for (_, f) in id.iter().chain(&shifted).chain(&unseen) {
        let class = find_model(&f[0]).map(|(c, _)| c.name);
        assert_eq!(class, Some(f[5].as_str()), "{f:?}");
        assert_eq!(f[5], f[6], "{f:?}");
    }
    for (split, fams) in &shifted {
        assert!(split == "val" || split == "test", "{split}");
        for (axis, f) in Axis::ALL.iter().zip(fams) {
            assert!(plan.held_out(*axis).contains(&f.as_str()), "{axis} {f}");
        }
    }
    for (_, fams) in &id {
        for (axis, f) in Axis::ALL.iter().zip(fams) {
            assert!(plan.training(*axis).contains(&f.as_str()), "{axis} {f}");
        }
    }
    for (split, fams) in &unseen {
        assert!(split == "val" || split == "test", "{split}");
        assert_eq!(fams[5], UNSEEN_CLASS);
        for (axis, f) in Axis::ALL.iter().zip(fams).skip(1) {
            assert!(plan.held_out(*axis).contains(&f.as_str()), "{axis} {f}");
        }
    }
    assert!(id.iter().chain(&shifted).all(|(_, f)| f[5] != UNSEEN_CLASS));
    // The roots read as LRDDv3; the in-distribution one never reaches into
    // shifted/ or unseen-class/, and neither of those has a training split.
    let opts = Default::default();
    let ds = dronedar_trainer::dataset::read_dataset(dir.path(), &opts).unwrap();
    let sh = dronedar_trainer::dataset::read_dataset(&shifted_root, &opts).unwrap();
    let un = dronedar_trainer::dataset::read_dataset(&unseen_root, &opts).unwrap();
    assert_eq!(ds.samples().count(), 12);
    assert_eq!(sh.samples().count(), 8);
    assert_eq!(un.samples().count(), 4);
    assert!(sh.split(dronedar_trainer::dataset::Split::Train).is_none());
    assert!(un.split(dronedar_trainer::dataset::Split::Train).is_none());
    assert!(unseen_root.join("synth.json").is_file());
    // 4:3 machine-vision frames, scaled: 128×96, 144×108 or 205×154.
    for s in sh.samples().chain(un.samples()) {
        let aspect = f64::from(s.frame.width) / f64::from(s.frame.height);
        assert!((aspect - 4.0 / 3.0).abs() < 0.02, "{aspect}");
        assert!(s.focal_px.is_some() && s.bbox.width > 0.0);
    }
    // Adding shifted and unseen-class flights leaves the in-distribution
    // flights unchanged.
    let other = tempfile::tempdir().unwrap();
    cfg.shifted_flights = 0;
    cfg.unseen_class_flights = 0;
    common::generate(other.path(), &cfg);
    // (synth.json records the configuration, so it differs.)
    let frames = |root: &Path| -> BTreeMap<String, Vec<u8>> {
        all_files(root)
            .into_iter()
            .filter(|(k, _)| {
                !k.starts_with("shifted") && !k.starts_with("unseen-class") && k != "synth.json"
            })
            .collect()
    };
    let (a, b) = (frames(dir.path()), frames(other.path()));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    let differing: Vec<&String> = a.keys().filter(|k| a[*k] != b[*k]).collect();
    assert!(differing.is_empty(), "{differing:?}");
}

#[test]
fn classic_sets_record_the_airframe_class_of_each_row() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = common::tiny_config(23, 2);
    cfg.flights = 8;
    (cfg.width, cfg.height) = (128, 96);
    common::generate(dir.path(), &cfg);
    let rows = metadata_rows(
        dir.path(),
        &["airframe", "airframe_class", "airframe_family"],
    );
    assert_eq!(rows.len(), 16);
    for (_, f) in &rows {
        let want = if f[0] == "heavy-hex" {
            "hexa-octo"
        } else {
            "quad"
        };
        assert_eq!(f[1], want, "{f:?}");
        assert_eq!(f[2], "classic");
    }
    // The reader keeps the class with each sample.
    let ds = dronedar_trainer::dataset::read_dataset(dir.path(), &Default::default()).unwrap();
    assert!(
        ds.samples()
            .all(|s| matches!(s.class.as_deref(), Some("quad" | "hexa-octo")))
    );
}

#[test]
fn family_sets_are_reproducible_and_the_generator_refuses_mixed_camera_flags() {
    use dronedar_trainer::synth::style::StylePlan;
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let mut cfg = common::tiny_config(5, 1);
    cfg.flights = 4;
    cfg.shifted_flights = 2;
    cfg.unseen_class_flights = 1;
    cfg.camera_scale = 0.1;
    cfg.styles = Some(StylePlan::default());
    common::generate(a.path(), &cfg);
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| common::generate(b.path(), &cfg));
    assert_eq!(all_files(a.path()), all_files(b.path()));
    let mut bad = cfg.clone();
    bad.hfov_deg = (30.0, 40.0);
    let e = dronedar_trainer::synth::generate(a.path(), &bad, None).unwrap_err();
    assert!(e.to_string().contains("camera family"), "{e}");
    let mut bad = cfg.clone();
    bad.styles = None;
    let e = dronedar_trainer::synth::generate(a.path(), &bad, None).unwrap_err();
    assert!(e.to_string().contains("--families"), "{e}");
    bad.shifted_flights = 0;
    let e = dronedar_trainer::synth::generate(a.path(), &bad, None).unwrap_err();
    assert!(
        e.to_string()
            .contains("--unseen-class-flights needs --families"),
        "{e}"
    );
}
