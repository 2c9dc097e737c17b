//! The prepared crop cache: what training memory-maps so that epochs never
//! decode a JPEG. Written by [`crate::prepare`], one file per crop size.
//!
//! # API for the trainer
//!
//! ```no_run
//! use dronedar_trainer::cache::CropCache;
//! use dronedar_trainer::dataset::Split;
//! # fn main() -> dronedar_trainer::Result<()> {
//! let cache = CropCache::open("prepared/crops_220.ddc".as_ref())?;
//! let (s, f) = (cache.input_size(), cache.feature_dim()); // 220, 4
//! for i in cache.indices(Split::Train) {
//!     let sample = cache.get(i);
//!     // sample.crop_u8: s·s·3 bytes, HWC, RGB, row-major, exactly what
//!     //   dronedar_core::sample::Preprocessor::crop_u8 cut from the frame;
//!     // sample.features: f values of cache.feature_set() (core-computed);
//!     // sample.range_ft, sample.split, sample.bbox, sample.frame,
//!     // sample.provenance (date, flight, img_name, box_index).
//!     let mut nchw = vec![0f32; 3 * (s * s) as usize];
//!     cache.normalize_into(i, &mut nchw)?; // ImageNet-normalised CHW, via the core
//! }
//! # Ok(()) }
//! ```
//!
//! # File format (little-endian)
//!
//! A 128-byte header — magic `DDCROPS1`, then u32 version, input size,
//! feature dim, endianness marker, u64 count, the u64 offsets of the
//! sections, and at byte 80 the completion record (magic `DDCDONE1`, u64
//! count, u64 file length, u32 CRC-32 of every byte after the header) —
//! followed by 64-byte-aligned sections: crops (`count·S·S·3`
//! u8), features (`count·F` f32), ranges (`count` f32), boxes (`count·6`
//! f32: x_min, y_min, width, height, frame width, frame height), splits
//! (`count` u8) and a JSON trailer (feature set name, preprocessing
//! identifier, source root, provenance per sample, the samples'
//! [`content_hash`] and the reader's summary; the last two are absent from
//! caches written before they were recorded, whose hash `open` computes).
//!
//! `prepare` writes a cache as `crops_<S>.ddc.partial` with a zeroed
//! header, fills it, and only then writes the header (completion record
//! included) and renames it to `crops_<S>.ddc`; [`CropCache::open`] checks
//! the record, so an interrupted, truncated or damaged file is refused.

use std::path::{Path, PathBuf};

use dronedar_core::features::BoxFeatureSet;
use dronedar_core::geometry::{BoxPx, FrameSize};
use memmap2::Mmap;
use serde::{Deserialize, Serialize};

use crate::dataset::{Provenance, Split};
use crate::error::{Error, Result};

pub const MAGIC: &[u8; 8] = b"DDCROPS1";
/// 2 added the completion record; version 1 files had none.
pub const VERSION: u32 = 2;
/// Marks a cache whose every section was written (header offset 80).
pub const DONE_MAGIC: &[u8; 8] = b"DDCDONE1";
const DONE_OFFSET: usize = 80;
pub const HEADER_LEN: u64 = 128;
/// Written as a native u32; reads back as this only on a little-endian host.
const ENDIAN_MARK: u32 = 0x0102_0304;
/// f32 values stored per sample's box: x_min, y_min, width, height, frame w, h.
pub const BOX_VALUES: usize = 6;

/// Where each section starts, and the sizes that determine them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    pub input_size: u32,
    pub feature_dim: u32,
    pub count: u64,
    pub crops: u64,
    pub features: u64,
    pub ranges: u64,
    pub boxes: u64,
    pub splits: u64,
    pub trailer: u64,
}

fn align(x: u64) -> u64 {
    x.div_ceil(64) * 64
}

impl Layout {
    pub fn new(input_size: u32, feature_dim: u32, count: u64) -> Self {
        let crop_len = 3 * u64::from(input_size) * u64::from(input_size);
        let crops = HEADER_LEN;
        let features = align(crops + count * crop_len);
        let ranges = align(features + count * u64::from(feature_dim) * 4);
        let boxes = align(ranges + count * 4);
        let splits = align(boxes + count * BOX_VALUES as u64 * 4);
        let trailer = align(splits + count);
        Self {
            input_size,
            feature_dim,
            count,
            crops,
            features,
            ranges,
            boxes,
            splits,
            trailer,
        }
    }

    pub fn crop_len(&self) -> usize {
        3 * self.input_size as usize * self.input_size as usize
    }

    /// Length of the whole file, given the trailer's length in bytes.
    pub fn file_len(&self, trailer_len: u64) -> u64 {
        self.trailer + trailer_len
    }

    /// The 128-byte header with its completion record: `crc` is the CRC-32
    /// of bytes `HEADER_LEN..file_len`; see [`body_crc`].
    pub fn header(&self, file_len: u64, crc: u32) -> Vec<u8> {
        let mut h = Vec::with_capacity(HEADER_LEN as usize);
        h.extend_from_slice(MAGIC);
        for v in [VERSION, self.input_size, self.feature_dim, ENDIAN_MARK] {
            h.extend_from_slice(&v.to_ne_bytes());
        }
        for v in [
            self.count,
            self.crops,
            self.features,
            self.ranges,
            self.boxes,
            self.splits,
            self.trailer,
        ] {
            h.extend_from_slice(&v.to_le_bytes());
        }
        debug_assert_eq!(h.len(), DONE_OFFSET);
        h.extend_from_slice(DONE_MAGIC);
        h.extend_from_slice(&self.count.to_le_bytes());
        h.extend_from_slice(&file_len.to_le_bytes());
        h.extend_from_slice(&crc.to_le_bytes());
        h.resize(HEADER_LEN as usize, 0);
        h
    }
}

/// The completion record's checksum: CRC-32 of everything after the header.
pub fn body_crc(file: &[u8]) -> u32 {
    crc32fast::hash(file.get(HEADER_LEN as usize..).unwrap_or(&[]))
}

/// The JSON trailer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trailer {
    pub feature_set: String,
    pub preprocessing: String,
    pub source_root: PathBuf,
    pub provenance: Vec<Provenance>,
    /// [`content_hash`] of the samples, as `prepare` computed it (absent in
    /// caches written before it was recorded; [`CropCache::open`] then
    /// computes it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub content_hash: Option<String>,
    /// The reader's summary of what the cache holds (per split: samples,
    /// drops per reason and per flight), as `summary.json` has it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub read_summary: Option<serde_json::Value>,
}

/// What ties a run to the cache it was trained on (`cache.json` in the
/// run): the samples' content hash, where they came from, and how they
/// were cut. Two caches are the same data where [`CacheIdentity::same_data`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheIdentity {
    /// [`content_hash`] of the samples (not of the crops' pixels).
    pub content_hash: String,
    /// The cache file when the identity was taken (caches may move; not
    /// compared).
    pub path: PathBuf,
    pub source_root: PathBuf,
    pub input_size: u32,
    pub feature_set: String,
    /// Samples per split: train, val, test.
    pub samples: [usize; 3],
}

impl CacheIdentity {
    /// Same samples (split, provenance, range, box, frame), crop size and
    /// box features.
    pub fn same_data(&self, other: &CacheIdentity) -> bool {
        self.content_hash == other.content_hash
            && self.input_size == other.input_size
            && self.feature_set == other.feature_set
    }

    /// One line for messages: path, size, sample counts, root and hash.
    pub fn describe(&self) -> String {
        let [tr, va, te] = self.samples;
        format!(
            "{} ({}², {}; {tr} train, {va} val, {te} test samples from {}; content {})",
            self.path.display(),
            self.input_size,
            self.feature_set,
            self.source_root.display(),
            self.content_hash
        )
    }
}

/// FNV-1a, 64 bits: stable across builds and platforms (unlike std's
/// hasher), and cheap on the few MB of labels a large cache has.
fn fnv1a64(bytes: impl IntoIterator<Item = u8>) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// The content hash of a cache's samples: FNV-1a 64 of their sorted
/// lines `split|date|flight|img_name|box_index|range|box|frame` (floats
/// as their bits), so it names the labelled sample list, whatever order
/// it was written in, and not the crops' pixels (gigabytes).
pub fn content_hash<'a>(
    samples: impl IntoIterator<Item = (Split, &'a Provenance, f32, BoxPx, FrameSize)>,
) -> String {
    let mut lines: Vec<String> = samples
        .into_iter()
        .map(|(split, p, range, b, f)| {
            format!(
                "{}|{}|{}|{}|{}|{:08x}|{:08x},{:08x},{:08x},{:08x}|{}x{}",
                split.name(),
                p.date,
                p.flight,
                p.img_name,
                p.box_index,
                range.to_bits(),
                b.x_min.to_bits(),
                b.y_min.to_bits(),
                b.width.to_bits(),
                b.height.to_bits(),
                f.width,
                f.height
            )
        })
        .collect();
    lines.sort_unstable();
    let h = fnv1a64(lines.iter().flat_map(|l| l.bytes().chain([b'\n'])));
    format!("fnv1a64:{h:016x}")
}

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
    let name = crate::prepare::cache_file_name(size);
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
    let name = crate::prepare::cache_file_name(size);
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

fn u32_at_le(map: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([map[o], map[o + 1], map[o + 2], map[o + 3]])
}

impl CropCache {
    /// Maps and checks a cache file; every section must lie inside it.
    pub fn open(path: &Path) -> Result<Self> {
        let bad = |reason: String| Error::Cache {
            path: path.to_owned(),
            reason,
        };
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        // SAFETY: the map is read-only and caches are written once by
        // `prepare` and not modified afterwards; a file truncated behind our
        // back is the one hazard, as with any memory-mapped data loader.
        let map = unsafe { Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
        if map.len() < HEADER_LEN as usize || &map[..8] != MAGIC {
            return Err(bad(
                "missing DDCROPS1 magic (an unfinished `prepare` leaves its header \
                 unwritten; re-run `dronedar-train prepare`)"
                    .into(),
            ));
        }
        let u32_at = |o: usize| u32::from_ne_bytes([map[o], map[o + 1], map[o + 2], map[o + 3]]);
        let u64_at = |o: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&map[o..o + 8]);
            u64::from_le_bytes(b)
        };
        if u32_at(20) != ENDIAN_MARK {
            return Err(bad("written on a host of other endianness".into()));
        }
        if u32_at(8) == 1 {
            return Err(bad(
                "version 1 cache, written before caches carried a completion record, so \
                 it may be incomplete; re-run `dronedar-train prepare`"
                    .into(),
            ));
        }
        if u32_at(8) != VERSION {
            return Err(bad(format!(
                "version {}, this build reads {VERSION}",
                u32_at(8)
            )));
        }
        if &map[DONE_OFFSET..DONE_OFFSET + 8] != DONE_MAGIC {
            return Err(bad(
                "no completion record: `prepare` did not finish writing it; \
                 re-run `dronedar-train prepare`"
                    .into(),
            ));
        }
        let (done_count, file_len) = (u64_at(DONE_OFFSET + 8), u64_at(DONE_OFFSET + 16));
        if done_count != u64_at(24) {
            return Err(bad(format!(
                "completion record counts {done_count} samples, the header {}",
                u64_at(24)
            )));
        }
        if file_len != map.len() as u64 {
            return Err(bad(format!(
                "{} bytes, but the completion record says {file_len} (truncated or \
                 appended to); re-run `dronedar-train prepare`",
                map.len()
            )));
        }
        let crc = u32_at_le(&map, DONE_OFFSET + 24);
        if body_crc(&map) != crc {
            return Err(bad(
                "checksum mismatch: the file is damaged; re-run `dronedar-train prepare`".into(),
            ));
        }
        let (size, dim, count) = (u32_at(12), u32_at(16), u64_at(24));
        // Bound the header's sizes before any arithmetic on them, so a
        // corrupt header is an error rather than an overflow.
        if size == 0
            || size > dronedar_core::contract::MAX_INPUT_SIZE
            || dim > 4096
            || count > map.len() as u64
        {
            return Err(bad(format!(
                "implausible header: size {size}, feature dim {dim}, count {count}"
            )));
        }
        let layout = Layout::new(size, dim, count);
        let stored = [
            u64_at(32),
            u64_at(40),
            u64_at(48),
            u64_at(56),
            u64_at(64),
            u64_at(72),
        ];
        let expected = [
            layout.crops,
            layout.features,
            layout.ranges,
            layout.boxes,
            layout.splits,
            layout.trailer,
        ];
        if stored != expected || layout.trailer > map.len() as u64 {
            return Err(bad(
                "section offsets do not match the header sizes (truncated file?)".into(),
            ));
        }
        let trailer: Trailer = serde_json::from_slice(&map[layout.trailer as usize..])
            .map_err(|e| bad(format!("trailer: {e}")))?;
        let feature_set =
            BoxFeatureSet::from_name(&trailer.feature_set).map_err(|e| bad(e.to_string()))?;
        if feature_set.dim() != layout.feature_dim as usize
            || trailer.provenance.len() as u64 != layout.count
        {
            return Err(bad("trailer disagrees with the header".into()));
        }
        let split_bytes = &map[layout.splits as usize..(layout.splits + layout.count) as usize];
        let splits = split_bytes
            .iter()
            .map(|&c| Split::from_code(c).ok_or_else(|| bad(format!("split code {c}"))))
            .collect::<Result<_>>()?;
        let mut cache = Self {
            path: path.to_owned(),
            map,
            layout,
            feature_set,
            trailer,
            splits,
        };
        // Casting checks alignment once, here, rather than per sample.
        cache.f32_section(layout.features, layout.feature_dim as u64)?;
        cache.f32_section(layout.ranges, 1)?;
        cache.f32_section(layout.boxes, BOX_VALUES as u64)?;
        let hash = content_hash((0..cache.len()).map(|i| {
            let s = cache.get(i);
            (s.split, s.provenance, s.range_ft, s.bbox, s.frame)
        }));
        match &cache.trailer.content_hash {
            Some(stored) if *stored != hash => {
                return Err(bad(format!(
                    "content hash {stored} recorded, {hash} computed from its samples; \
                     re-run `dronedar-train prepare`"
                )));
            }
            Some(_) => {}
            None => cache.trailer.content_hash = Some(hash),
        }
        Ok(cache)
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
