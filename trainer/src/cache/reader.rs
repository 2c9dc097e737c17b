//! Opening a crop cache: mapping the file, checking it against the
//! format, and reading samples out of the map; and finding the cache of a
//! crop size among directories.

use std::path::{Path, PathBuf};

use dronedar_core::features::BoxFeatureSet;
use dronedar_core::geometry::{BoxPx, FrameSize};
use memmap2::Mmap;

use super::format::{BOX_VALUES, Layout, Trailer, cache_file_name, content_hash, read_header};
use super::identity::CacheIdentity;
use crate::dataset::{Provenance, Split};
use crate::error::{Error, Result};

/// One cached sample, borrowed from the map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CachedSample<'a> {
    /// `S·S·3` bytes, HWC RGB.
    pub crop_u8: &'a [u8],
    pub features: &'a [f32],
    pub range_ft: f32,
    pub split: Split,
    /// The label box in frame pixels.
    pub bbox: BoxPx,
    pub frame: FrameSize,
    pub provenance: &'a Provenance,
    /// The target's true span in metres, where the metadata recorded one.
    pub span_m: Option<f64>,
    /// The target's class name (`airframe_class`), where recorded.
    pub class: Option<&'a str>,
}

/// A memory-mapped crop cache.
#[derive(Debug)]
pub struct CropCache {
    path: PathBuf,
    map: Mmap,
    layout: Layout,
    feature_set: BoxFeatureSet,
    trailer: Trailer,
    splits: Vec<Split>,
}

/// The first of `dirs` that holds the cache for crop side `size`.
pub fn find_in(dirs: &[PathBuf], size: u32) -> Result<PathBuf> {
    let name = cache_file_name(size);
    dirs.iter()
        .map(|d| d.join(&name))
        .find(|p| p.is_file())
        .ok_or_else(|| {
            Error::Argument(format!(
                "no {name} in {}; run `dronedar-train prepare --size {size}` first",
                dirs.iter()
                    .map(|d| d.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })
}

/// The first cache in `dirs` for crop side `size` whose box features are
/// `set`: a run evaluated on another feature set's cache would silently
/// read the wrong numbers.
pub fn find_matching(
    dirs: &[PathBuf],
    size: u32,
    set: BoxFeatureSet,
) -> Result<(PathBuf, CropCache)> {
    let name = cache_file_name(size);
    let mut seen = Vec::new();
    for path in dirs.iter().map(|d| d.join(&name)).filter(|p| p.is_file()) {
        let cache = CropCache::open(&path)?;
        if cache.feature_set() == set {
            return Ok((path, cache));
        }
        seen.push(format!(
            "{} ({})",
            path.display(),
            cache.feature_set().name()
        ));
    }
    if seen.is_empty() {
        // find_in's message names the file and the command that makes it.
        find_in(dirs, size)?;
    }
    Err(Error::Argument(format!(
        "no {name} with box features {} among {}",
        set.name(),
        seen.join(", ")
    )))
}

/// Maps `path` read-only.
fn map_file(path: &Path) -> Result<Mmap> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    // SAFETY: the map is read-only and caches are written once by
    // `prepare` and not modified afterwards; a file truncated behind our
    // back is the one hazard, as with any memory-mapped data loader.
    unsafe { Mmap::map(&file) }.map_err(|e| Error::io(path, e))
}

/// The split of every sample, from its code byte.
fn read_splits(map: &[u8], layout: &Layout) -> std::result::Result<Vec<Split>, String> {
    let split_bytes = &map[layout.splits as usize..(layout.splits + layout.count) as usize];
    split_bytes
        .iter()
        .map(|&c| Split::from_code(c).ok_or_else(|| format!("split code {c}")))
        .collect()
}

impl CropCache {
    /// Maps and checks a cache file; every section must lie inside it.
    pub fn open(path: &Path) -> Result<Self> {
        let bad = |reason: String| Error::Cache {
            path: path.to_owned(),
            reason,
        };
        let map = map_file(path)?;
        let layout = read_header(&map).map_err(bad)?;
        let trailer: Trailer = serde_json::from_slice(&map[layout.trailer as usize..])
            .map_err(|e| bad(format!("trailer: {e}")))?;
        let feature_set =
            BoxFeatureSet::from_name(&trailer.feature_set).map_err(|e| bad(e.to_string()))?;
        let per_sample = |n: Option<usize>| n.is_none_or(|n| n as u64 == layout.count);
        if feature_set.dim() != layout.feature_dim as usize
            || trailer.provenance.len() as u64 != layout.count
            || !per_sample(trailer.span_m.as_ref().map(Vec::len))
            || !per_sample(trailer.class.as_ref().map(Vec::len))
        {
            return Err(bad("trailer disagrees with the header".into()));
        }
        let splits = read_splits(&map, &layout).map_err(bad)?;
        let mut cache = Self {
            path: path.to_owned(),
            map,
            layout,
            feature_set,
            trailer,
            splits,
        };
        cache.check_f32_sections()?;
        cache.check_content_hash()?;
        Ok(cache)
    }

    /// Casting checks alignment once, here, rather than per sample.
    fn check_f32_sections(&self) -> Result<()> {
        let l = &self.layout;
        self.f32_section(l.features, l.feature_dim as u64)?;
        self.f32_section(l.ranges, 1)?;
        self.f32_section(l.boxes, BOX_VALUES as u64)?;
        Ok(())
    }

    /// The samples' content hash against the one `prepare` recorded, or,
    /// in a cache written before it was recorded, recorded now.
    fn check_content_hash(&mut self) -> Result<()> {
        let hash = content_hash((0..self.len()).map(|i| {
            let s = self.get(i);
            (s.split, s.provenance, s.range_ft, s.bbox, s.frame)
        }));
        match &self.trailer.content_hash {
            Some(stored) if *stored != hash => Err(Error::Cache {
                path: self.path.clone(),
                reason: format!(
                    "content hash {stored} recorded, {hash} computed from its samples; \
                     re-run `dronedar-train prepare`"
                ),
            }),
            Some(_) => Ok(()),
            None => {
                self.trailer.content_hash = Some(hash);
                Ok(())
            }
        }
    }

    /// What a run records of the cache it trains on.
    pub fn identity(&self) -> CacheIdentity {
        let count = |s: Split| self.splits.iter().filter(|&&x| x == s).count();
        CacheIdentity {
            content_hash: self.trailer.content_hash.clone().unwrap_or_default(),
            path: self.path.clone(),
            source_root: self.trailer.source_root.clone(),
            input_size: self.input_size(),
            feature_set: self.feature_set.name().to_owned(),
            samples: Split::ALL.map(count),
        }
    }

    /// The reader's summary `prepare` recorded (caches written before it
    /// did have none).
    pub fn read_summary(&self) -> Option<&serde_json::Value> {
        self.trailer.read_summary.as_ref()
    }

    /// The file this cache was opened from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn f32_section(&self, offset: u64, per_sample: u64) -> Result<&[f32]> {
        let end = offset + self.layout.count * per_sample * 4;
        bytemuck::try_cast_slice(&self.map[offset as usize..end as usize]).map_err(|e| {
            Error::Cache {
                path: self.path.clone(),
                reason: format!("f32 section: {e}"),
            }
        })
    }

    pub fn len(&self) -> usize {
        self.layout.count as usize
    }

    pub fn is_empty(&self) -> bool {
        self.layout.count == 0
    }

    /// Side of the square crops.
    pub fn input_size(&self) -> u32 {
        self.layout.input_size
    }

    pub fn feature_dim(&self) -> usize {
        self.layout.feature_dim as usize
    }

    pub fn feature_set(&self) -> BoxFeatureSet {
        self.feature_set
    }

    /// The core's preprocessing identifier the crops were cut with.
    pub fn preprocessing(&self) -> &str {
        &self.trailer.preprocessing
    }

    pub fn source_root(&self) -> &Path {
        &self.trailer.source_root
    }

    pub fn split(&self, i: usize) -> Split {
        self.splits[i]
    }

    /// Indices of one split's samples, in file order.
    pub fn indices(&self, split: Split) -> Vec<usize> {
        (0..self.len())
            .filter(|&i| self.splits[i] == split)
            .collect()
    }

    /// Sample `i`; panics if `i >= len()`, like slice indexing.
    pub fn get(&self, i: usize) -> CachedSample<'_> {
        let l = &self.layout;
        let crop_len = l.crop_len();
        let c0 = l.crops as usize + i * crop_len;
        let fd = l.feature_dim as usize;
        let sections = (
            self.f32_section(l.features, fd as u64),
            self.f32_section(l.ranges, 1),
            self.f32_section(l.boxes, BOX_VALUES as u64),
        );
        // Alignment and bounds were checked in `open`, so these cannot fail.
        let (Ok(features), Ok(ranges), Ok(boxes)) = sections else {
            unreachable!("sections checked in open")
        };
        let b = &boxes[i * BOX_VALUES..(i + 1) * BOX_VALUES];
        CachedSample {
            crop_u8: &self.map[c0..c0 + crop_len],
            features: &features[i * fd..(i + 1) * fd],
            range_ft: ranges[i],
            split: self.splits[i],
            bbox: BoxPx {
                x_min: b[0],
                y_min: b[1],
                width: b[2],
                height: b[3],
            },
            frame: FrameSize {
                width: b[4] as u32,
                height: b[5] as u32,
            },
            provenance: &self.trailer.provenance[i],
            span_m: self.trailer.span_m.as_ref().and_then(|v| v[i]),
            class: self.trailer.class.as_ref().and_then(|v| v[i].as_deref()),
        }
    }

    /// Sample `i`'s crop, ImageNet-normalised into CHW `out` by the core.
    pub fn normalize_into(&self, i: usize, out: &mut [f32]) -> Result<()> {
        dronedar_core::crop::normalize_into(self.get(i).crop_u8, self.input_size(), out)
            .map_err(|e| Error::core(&self.path, e))
    }
}

#[cfg(test)]
mod tests {
    use dronedar_core::features::BoxFeatureSet;
    use dronedar_core::geometry::{BoxPx, FrameSize};

    use super::*;
    use crate::cache::{CacheOrigin, CacheWriter, SampleRecord, SampleTarget};

    const SIZE: u32 = 8;

    fn provenance(i: u32) -> Provenance {
        Provenance {
            date: "2024-01-01".into(),
            flight: "f".into(),
            img_name: format!("{i}.jpg"),
            box_index: 0,
        }
    }

    /// A three-sample cache written with `targets` (empty: none known, as
    /// every cache was before spans and classes were kept).
    fn write(dir: &Path, targets: &[SampleTarget]) -> PathBuf {
        let provs: Vec<Provenance> = (0..3).map(provenance).collect();
        let features = [0.1f32, 0.05, 0.005, 2.0];
        let mut w = CacheWriter::create(dir, &[SIZE], 4).unwrap();
        let records: Vec<SampleRecord> = provs
            .iter()
            .enumerate()
            .map(|(i, p)| {
                w.push_crops(&vec![i as u8; w.sample_bytes()]).unwrap();
                SampleRecord {
                    features: &features,
                    range_ft: 100.0 + i as f32,
                    split: Split::ALL[i],
                    bbox: BoxPx {
                        x_min: 1.0,
                        y_min: 2.0,
                        width: 10.0,
                        height: 5.0,
                    },
                    frame: FrameSize {
                        width: 100,
                        height: 80,
                    },
                    provenance: p,
                }
            })
            .collect();
        let origin = CacheOrigin {
            feature_set: BoxFeatureSet::WhAreaAspect,
            source_root: dir.to_owned(),
            read_summary: serde_json::json!({}),
        };
        w.finish_with_targets(&records, targets, &origin)
            .unwrap()
            .remove(0)
    }

    #[test]
    fn spans_and_classes_round_trip_and_an_old_cache_has_none() {
        let dir = tempfile::tempdir().unwrap();
        let targets = [
            SampleTarget {
                span_m: Some(0.35),
                class: Some("quad"),
            },
            SampleTarget::default(),
            SampleTarget {
                span_m: None,
                class: Some("fixed-wing"),
            },
        ];
        let path = write(dir.path(), &targets);
        let cache = CropCache::open(&path).unwrap();
        let got: Vec<(Option<f64>, Option<&str>)> = (0..3)
            .map(|i| (cache.get(i).span_m, cache.get(i).class))
            .collect();
        assert_eq!(
            got,
            vec![
                (Some(0.35), Some("quad")),
                (None, None),
                (None, Some("fixed-wing"))
            ]
        );
        let with = cache.identity();
        drop(cache);

        // Written without targets, the trailer has exactly the members of
        // a cache from before they existed, and reads as no span, no class.
        let old_dir = tempfile::tempdir().unwrap();
        let old = write(old_dir.path(), &[]);
        let bytes = std::fs::read(&old).unwrap();
        let text = String::from_utf8_lossy(&bytes);
        assert!(!text.contains("\"span_m\"") && !text.contains("\"class\""));
        let cache = CropCache::open(&old).unwrap();
        assert!((0..3).all(|i| cache.get(i).span_m.is_none() && cache.get(i).class.is_none()));
        // The same samples are the same data, spans or not.
        assert!(cache.identity().same_data(&with));
        assert_eq!(cache.get(2).range_ft, 102.0);
    }

    #[test]
    fn targets_must_be_one_per_sample() {
        let dir = tempfile::tempdir().unwrap();
        let provs = [provenance(0)];
        let mut w = CacheWriter::create(dir.path(), &[SIZE], 4).unwrap();
        w.push_crops(&vec![0; w.sample_bytes()]).unwrap();
        let records = [SampleRecord {
            features: &[0.1, 0.1, 0.01, 1.0],
            range_ft: 1.0,
            split: Split::Train,
            bbox: BoxPx {
                x_min: 0.0,
                y_min: 0.0,
                width: 1.0,
                height: 1.0,
            },
            frame: FrameSize {
                width: 10,
                height: 10,
            },
            provenance: &provs[0],
        }];
        let origin = CacheOrigin {
            feature_set: BoxFeatureSet::WhAreaAspect,
            source_root: dir.path().to_owned(),
            read_summary: serde_json::json!({}),
        };
        let two = [SampleTarget::default(); 2];
        let err = w
            .finish_with_targets(&records, &two, &origin)
            .unwrap_err()
            .to_string();
        assert!(err.contains("2 sample targets for 1"), "{err}");
        // Nothing is left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
