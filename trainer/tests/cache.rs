//! The crop cache: what `prepare` writes is, bit for bit, what the core cuts
//! from the decoded frames directly.

mod common;

use dronedar_core::decode::decode_rgb8;
use dronedar_core::features::{BoxContext, BoxFeatureSet};
use dronedar_core::sample::Preprocessor;
use dronedar_trainer::cache::{CropCache, cache_file_name};
use dronedar_trainer::dataset::{ReadOptions, Split, read_dataset};
use dronedar_trainer::prepare::prepare;

#[test]
fn cache_round_trip_equals_direct_crops_bit_for_bit() {
    let data = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    let mut cfg = common::tiny_config(21, 4);
    cfg.nan_rate = 0.2;
    common::generate(data.path(), &cfg);
    let ds = read_dataset(data.path(), &ReadOptions::default()).unwrap();
    let n = ds.samples().count();
    assert!(
        n > 0 && n < 12,
        "NaN rows should have dropped some of 12: {n}"
    );
    let report = prepare(
        &ds,
        out.path(),
        &[32, 48],
        BoxFeatureSet::WhAreaAspect,
        None,
    )
    .unwrap();
    assert_eq!(report.samples, n);
    assert_eq!(report.frames, n, "one drone per synthetic frame");
    for size in [32u32, 48] {
        let cache = CropCache::open(&out.path().join(cache_file_name(size))).unwrap();
        assert_eq!(cache.len(), n);
        assert_eq!(cache.input_size(), size);
        assert_eq!(cache.feature_dim(), 4);
        assert_eq!(
            cache.preprocessing(),
            dronedar_core::contract::PREPROCESSING
        );
        let mut pre = Preprocessor::new();
        let mut direct = vec![0u8; (size * size * 3) as usize];
        for (i, s) in ds.samples().enumerate() {
            let c = cache.get(i);
            let img = decode_rgb8(&std::fs::read(&s.image).unwrap(), 1 << 26).unwrap();
            let ctx = BoxContext {
                frame: s.frame,
                intrinsics: None,
            };
            pre.crop_u8(size, &img.view(), &s.bbox, &ctx, &mut direct)
                .unwrap();
            assert_eq!(c.crop_u8, &direct[..], "sample {i}");
            assert_eq!(
                c.features,
                &BoxFeatureSet::WhAreaAspect.compute(&s.bbox, &ctx).unwrap()[..]
            );
            assert_eq!(c.range_ft, s.range_ft);
            assert_eq!(c.split, s.split);
            assert_eq!(c.bbox, s.bbox);
            assert_eq!(c.frame, s.frame);
            assert_eq!(c.provenance, &s.provenance);
            // The crop is not a constant: the drone is in it.
            assert!(c.crop_u8.iter().max() != c.crop_u8.iter().min());
            let mut nchw = vec![0f32; (3 * size * size) as usize];
            cache.normalize_into(i, &mut nchw).unwrap();
            assert!((nchw[0] - (f32::from(c.crop_u8[0]) / 255.0 - 0.485) / 0.229).abs() < 1e-5);
        }
        let per_split: usize = Split::ALL.iter().map(|&s| cache.indices(s).len()).sum();
        assert_eq!(per_split, n);
        assert_eq!(
            cache.indices(Split::Val),
            (0..n)
                .filter(|&i| cache.split(i) == Split::Val)
                .collect::<Vec<_>>()
        );
    }
}

#[test]
fn damaged_caches_are_refused_with_the_path() {
    let data = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    common::generate(data.path(), &common::tiny_config(2, 2));
    let ds = read_dataset(data.path(), &ReadOptions::default()).unwrap();
    prepare(&ds, out.path(), &[32], BoxFeatureSet::WhAreaAspect, None).unwrap();
    let path = out.path().join(cache_file_name(32));
    let bytes = std::fs::read(&path).unwrap();
    let bad = out.path().join("bad.ddc");
    for (what, damaged) in [
        ("magic", [b"XXXXXXXX".as_slice(), &bytes[8..]].concat()),
        ("offsets", bytes[..bytes.len() / 2].to_vec()),
        ("trailer", bytes[..bytes.len() - 5].to_vec()),
        (
            "size",
            [&bytes[..12], &u32::MAX.to_ne_bytes()[..], &bytes[16..]].concat(),
        ),
        (
            "count",
            [&bytes[..24], &u64::MAX.to_le_bytes()[..], &bytes[32..]].concat(),
        ),
        ("one byte short", bytes[..bytes.len() - 1].to_vec()),
        ("crop byte flipped", {
            let mut b = bytes.clone();
            b[200] ^= 0x55;
            b
        }),
        ("no completion record", {
            let mut b = bytes.clone();
            b[80..128].fill(0);
            b
        }),
        (
            "version 1",
            [&bytes[..8], &1u32.to_ne_bytes()[..], &bytes[12..]].concat(),
        ),
    ] {
        std::fs::write(&bad, damaged).unwrap();
        let err = CropCache::open(&bad).unwrap_err().to_string();
        assert!(
            err.contains("bad.ddc") && err.contains("not a usable crop cache"),
            "{what}: {err}"
        );
    }
}

#[test]
fn hand_truncated_cache_is_refused_naming_path_and_cause() {
    let data = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    common::generate(data.path(), &common::tiny_config(4, 2));
    let ds = read_dataset(data.path(), &ReadOptions::default()).unwrap();
    prepare(&ds, out.path(), &[32], BoxFeatureSet::WhAreaAspect, None).unwrap();
    let path = out.path().join(cache_file_name(32));
    assert!(CropCache::open(&path).is_ok());
    let len = std::fs::metadata(&path).unwrap().len();
    let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    f.set_len(len - 100).unwrap();
    drop(f);
    let err = CropCache::open(&path).unwrap_err().to_string();
    assert!(
        err.contains(&path.display().to_string()) && err.contains("truncated"),
        "{err}"
    );
}

#[test]
fn prepare_failing_midway_leaves_no_cache() {
    let data = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    common::generate(data.path(), &common::tiny_config(5, 3));
    let ds = read_dataset(data.path(), &ReadOptions::default()).unwrap();
    // A complete cache from an earlier run must not survive a failed one.
    prepare(
        &ds,
        out.path(),
        &[32, 48],
        BoxFeatureSet::WhAreaAspect,
        None,
    )
    .unwrap();
    let frames: Vec<_> = ds.samples().map(|s| s.image.clone()).collect();
    let victim = &frames[frames.len() / 2];
    let bytes = std::fs::read(victim).unwrap();
    std::fs::write(victim, &bytes[..bytes.len() / 3]).unwrap();
    let err = prepare(
        &ds,
        out.path(),
        &[32, 48],
        BoxFeatureSet::WhAreaAspect,
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains(&victim.display().to_string()), "{err}");
    let left: Vec<_> = std::fs::read_dir(out.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn range_scale_trains_on_a_crop_cache_which_knows_each_box_in_pixels() {
    use dronedar_trainer::model::Arch;
    use dronedar_trainer::train::data::SampleSource;
    use dronedar_trainer::train::{CacheSource, RangeScale, Subset, TrainConfig, run};
    let data = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    common::generate(data.path(), &common::tiny_config(23, 4));
    let ds = read_dataset(data.path(), &ReadOptions::default()).unwrap();
    prepare(&ds, out.path(), &[64], BoxFeatureSet::WhAreaAspect, None).unwrap();
    let cache = CropCache::open(&out.path().join(cache_file_name(64))).unwrap();
    let all = CacheSource { cache: &cache };
    let b = cache.get(0).bbox;
    assert_eq!(all.box_px(0), Some([b.width, b.height]));
    assert_eq!(all.box_px(cache.len()), None);
    let split = |s| Subset {
        source: &all,
        indices: cache.indices(s),
    };
    let (train, val) = (split(Split::Train), split(Split::Val));
    assert_eq!(train.box_px(0), all.box_px(train.indices[0]));
    let cfg = TrainConfig {
        arch: Arch::Ranger,
        input_size: 64,
        epochs: 1,
        seed: 3,
        progress: false,
        range_scale: Some(RangeScale {
            p: 1.0,
            max_factor: 4.0,
        }),
        ..TrainConfig::default()
    };
    let run_dir = out.path().join("run");
    let summary = run(&cfg, &train, &val, &run_dir).unwrap();
    assert_eq!(summary.epochs.len(), 1);
    let saved = std::fs::read_to_string(run_dir.join("config.toml")).unwrap();
    assert!(saved.contains("[range_scale]"), "{saved}");
}
