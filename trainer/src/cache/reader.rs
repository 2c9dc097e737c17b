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
        if feature_set.dim() != layout.feature_dim as usize
            || trailer.provenance.len() as u64 != layout.count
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
        }
    }

    /// Sample `i`'s crop, ImageNet-normalised into CHW `out` by the core.
    pub fn normalize_into(&self, i: usize, out: &mut [f32]) -> Result<()> {
        dronedar_core::crop::normalize_into(self.get(i).crop_u8, self.input_size(), out)
            .map_err(|e| Error::core(&self.path, e))
    }
}
