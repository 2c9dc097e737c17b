//! The LRDDv3 reader on generated datasets: layout round trip, drops per
//! reason, malformed lines.

mod common;

use std::fs;
use std::path::{Path, PathBuf};

use dronedar_trainer::dataset::labels::YoloBox;
use dronedar_trainer::dataset::{DropReason, ReadOptions, Split, read_dataset, stats};
use dronedar_trainer::synth::{flight_names, flight_split};

fn flight_dir(root: &Path, k: u32) -> PathBuf {
    let (date, flight) = flight_names(k);
    root.join(flight_split(k).name()).join(date).join(flight)
}

fn metadata(root: &Path, k: u32) -> PathBuf {
    let (date, flight) = flight_names(k);
    root.join("metadata")
        .join(flight_split(k).name())
        .join(format!("{date}_{flight}_metadata.csv"))
}

#[test]
fn synthetic_layout_round_trips_through_the_reader() {
    let dir = tempfile::tempdir().unwrap();
    common::generate(dir.path(), &common::tiny_config(7, 4));
    let ds = read_dataset(dir.path(), &ReadOptions::default()).unwrap();
    for split in Split::ALL {
        let s = ds.split(split).unwrap();
        assert_eq!(s.flights, 1, "{split:?}");
        assert_eq!(s.samples.len(), 4, "{split:?}");
        assert_eq!(s.drops.total(), 0, "{split:?}");
    }
    // Every sample's range and box are those the generator wrote.
    for k in 0..3 {
        let csv = fs::read_to_string(metadata(dir.path(), k)).unwrap();
        let split = ds.split(flight_split(k)).unwrap();
        for (row, sample) in csv.lines().skip(1).zip(&split.samples) {
            let f: Vec<&str> = row.split(',').collect();
            assert_eq!(sample.provenance.img_name, f[0]);
            assert_eq!(sample.range_ft, f[1].parse::<f32>().unwrap());
            assert_eq!(sample.span_m, Some(f[2].parse().unwrap()));
            assert_eq!(sample.focal_px, Some(f[3].parse().unwrap()));
            // Noise-free labels: the YOLO box is the true silhouette box.
            let true_x: f32 = f[7].parse().unwrap();
            let true_w: f32 = f[9].parse().unwrap();
            assert!((sample.bbox.x_min - true_x).abs() < 0.01, "{row}");
            assert!((sample.bbox.width - true_w).abs() < 0.01, "{row}");
            assert_eq!((sample.frame.width, sample.frame.height), (320, 240));
            let (date, flight) = flight_names(k);
            assert_eq!(
                (
                    sample.provenance.date.as_str(),
                    sample.provenance.flight.as_str()
                ),
                (date.as_str(), flight.as_str())
            );
            assert!(sample.image.is_file());
        }
    }
    let st = stats::dataset_stats(&ds);
    assert_eq!(
        st.iter()
            .map(|s| s.range_histogram.iter().sum::<usize>())
            .sum::<usize>(),
        12
    );
    assert!(stats::render(&st).contains("[test] flights 1, samples 4, dropped 0"));
}

#[test]
fn bad_rows_are_dropped_and_counted_per_reason() {
    let dir = tempfile::tempdir().unwrap();
    common::generate(dir.path(), &common::tiny_config(3, 10));
    // Flight 0 (train): damage frames 0..=7 in eight different ways.
    let meta = metadata(dir.path(), 0);
    let text = fs::read_to_string(&meta).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let set_distance = |line: &mut String, v: &str| {
        let mut f: Vec<&str> = line.split(',').collect();
        f[1] = v;
        *line = f.join(",");
    };
    set_distance(&mut lines[1], "nan");
    set_distance(&mut lines[2], "");
    set_distance(&mut lines[3], "-12.5");
    set_distance(&mut lines[4], "far");
    fs::write(&meta, lines.join("\n") + "\n").unwrap();
    let fd = flight_dir(dir.path(), 0);
    fs::remove_file(fd.join("images/frame_00004.jpg")).unwrap();
    fs::remove_file(fd.join("labels/frame_00005.txt")).unwrap();
    fs::write(fd.join("labels/frame_00006.txt"), "").unwrap();
    // A label with only a non-drone class is empty for drones.
    fs::write(fd.join("labels/frame_00007.txt"), "3 0.5 0.5 0.1 0.1\n").unwrap();
    // An image nobody listed.
    fs::copy(
        fd.join("images/frame_00009.jpg"),
        fd.join("images/extra.jpg"),
    )
    .unwrap();
    // A box wholly outside the frame (in a file that is otherwise fine).
    let l8 = fd.join("labels/frame_00008.txt");
    let good = fs::read_to_string(&l8).unwrap();
    fs::write(&l8, format!("{good}0 1.04 0.5 0.02 0.02\n")).unwrap();

    let ds = read_dataset(dir.path(), &ReadOptions::default()).unwrap();
    let train = ds.split(Split::Train).unwrap();
    let d = &train.drops;
    assert_eq!(d.get(DropReason::NanDistance), 2);
    assert_eq!(d.get(DropReason::NegativeDistance), 1);
    assert_eq!(d.get(DropReason::NonNumericDistance), 1);
    assert_eq!(d.get(DropReason::MissingImage), 1);
    assert_eq!(d.get(DropReason::MissingLabel), 1);
    assert_eq!(d.get(DropReason::EmptyLabel), 2);
    assert_eq!(d.get(DropReason::NoMetadataRow), 1);
    assert_eq!(d.get(DropReason::BadBox), 1);
    assert_eq!(d.total(), 10);
    // Frames 8 and 9 survive, frame 8 with its one good box.
    let names: Vec<&str> = train
        .samples
        .iter()
        .map(|s| s.provenance.img_name.as_str())
        .collect();
    assert_eq!(names, ["frame_00008.jpg", "frame_00009.jpg"]);
    // Other splits are untouched.
    assert_eq!(ds.split(Split::Val).unwrap().samples.len(), 10);
    let text = stats::render(&stats::dataset_stats(&ds));
    assert!(
        text.contains("drop nan_distance") && text.contains("2"),
        "{text}"
    );
}

#[test]
fn malformed_label_is_an_error_naming_file_and_line_or_a_lenient_skip() {
    let dir = tempfile::tempdir().unwrap();
    common::generate(dir.path(), &common::tiny_config(5, 3));
    let label = flight_dir(dir.path(), 1).join("labels/frame_00002.txt");
    let good = fs::read_to_string(&label).unwrap();
    fs::write(&label, format!("{good}0 0.5 0.5 0.1\n")).unwrap();
    let err = read_dataset(dir.path(), &ReadOptions::default())
        .unwrap_err()
        .to_string();
    let want = format!("{}:2:", label.display());
    assert!(err.starts_with(&want), "{err}");
    assert!(err.contains("expected 5 fields"), "{err}");

    let ds = read_dataset(
        dir.path(),
        &ReadOptions {
            lenient: true,
            ..Default::default()
        },
    )
    .unwrap();
    let val = ds.split(Split::Val).unwrap();
    assert_eq!(
        val.samples.len(),
        3,
        "the good line of the file still counts"
    );
    assert_eq!(val.drops.get(DropReason::MalformedLabelLine), 1);
    // The kept box is exactly the good line.
    let kept = YoloBox::parse(good.trim())
        .unwrap()
        .to_px(val.samples[2].frame);
    assert_eq!(val.samples[2].bbox, kept);
}

#[test]
fn malformed_csv_line_is_an_error_or_a_lenient_skip() {
    let dir = tempfile::tempdir().unwrap();
    common::generate(dir.path(), &common::tiny_config(5, 3));
    let meta = metadata(dir.path(), 2);
    let text = fs::read_to_string(&meta).unwrap();
    fs::write(
        &meta,
        text.replacen("frame_00001.jpg,", "frame_00001.jpg;", 1)
            .replace(",nan", ""),
    )
    .unwrap();
    // frame_00001's row now has one field fewer than the header.
    let broken = fs::read_to_string(&meta).unwrap();
    assert!(
        broken
            .lines()
            .nth(2)
            .unwrap()
            .starts_with("frame_00001.jpg;")
    );
    let err = read_dataset(dir.path(), &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains(&format!("{}:3:", meta.display())), "{err}");
    let ds = read_dataset(
        dir.path(),
        &ReadOptions {
            lenient: true,
            ..Default::default()
        },
    )
    .unwrap();
    let test = ds.split(Split::Test).unwrap();
    assert_eq!(test.drops.get(DropReason::MalformedCsvLine), 1);
    // The skipped row's img_name is mangled (`frame_00001.jpg;<distance>`),
    // so it names no image and frame_00001 is an image without a row.
    assert_eq!(test.drops.get(DropReason::NoMetadataRow), 1);
    assert_eq!(test.samples.len(), 2);

    // A short row whose img_name is intact: the image is that line's drop,
    // not counted again as one without a row (one bad line, one drop).
    let meta = metadata(dir.path(), 1);
    let text = fs::read_to_string(&meta).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let short = lines[2].rsplit_once(',').unwrap().0.to_owned();
    lines[2] = short;
    fs::write(&meta, lines.join("\n") + "\n").unwrap();
    let ds = read_dataset(
        dir.path(),
        &ReadOptions {
            lenient: true,
            ..Default::default()
        },
    )
    .unwrap();
    let val = ds.split(Split::Val).unwrap();
    assert_eq!(val.drops.get(DropReason::MalformedCsvLine), 1);
    assert_eq!(val.drops.total(), 1, "{:?}", val.drops);
    assert_eq!(val.samples.len(), 2);

    // Likewise a label file whose one line is malformed: that line, not
    // also an empty label.
    let label = flight_dir(dir.path(), 0).join("labels/frame_00001.txt");
    fs::write(&label, "0 0.5 0.5 0.1\n").unwrap();
    let ds = read_dataset(
        dir.path(),
        &ReadOptions {
            lenient: true,
            ..Default::default()
        },
    )
    .unwrap();
    let train = ds.split(Split::Train).unwrap();
    assert_eq!(train.drops.get(DropReason::MalformedLabelLine), 1);
    assert_eq!(train.drops.total(), 1, "{:?}", train.drops);
    assert_eq!(train.samples.len(), 2);
}

#[test]
fn a_root_without_splits_is_a_layout_error() {
    let dir = tempfile::tempdir().unwrap();
    let err = read_dataset(dir.path(), &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("no train/, val/ or test/"), "{err}");
}
