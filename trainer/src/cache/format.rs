//! The crop cache's file format: the header and its completion record, the
//! section layout, the JSON trailer, the body checksum, the samples'
//! content hash and the file name. The `reader` and the `writer` are its
//! two sides; nothing else knows these bytes.

use std::path::PathBuf;

use dronedar_core::geometry::{BoxPx, FrameSize};
use serde::{Deserialize, Serialize};

use crate::dataset::{Provenance, Split};

/// The cache file name for a crop size.
pub fn cache_file_name(size: u32) -> String {
    format!("crops_{size}.ddc")
}

pub const MAGIC: &[u8; 8] = b"DDCROPS1";
/// 2 added the completion record; version 1 files had none.
pub const VERSION: u32 = 2;
/// Marks a cache whose every section was written (header offset 80).
pub const DONE_MAGIC: &[u8; 8] = b"DDCDONE1";
pub(super) const DONE_OFFSET: usize = 80;
pub const HEADER_LEN: u64 = 128;
/// Written as a native u32; reads back as this only on a little-endian host.
pub(super) const ENDIAN_MARK: u32 = 0x0102_0304;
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
    /// [`content_hash`] of the samples, as the writer computed it (absent in
    /// caches written before it was recorded; `CropCache::open` then
    /// computes it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub content_hash: Option<String>,
    /// The reader's summary of what the cache holds (per split: samples,
    /// drops per reason and per flight), as `summary.json` has it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub read_summary: Option<serde_json::Value>,
    /// Each sample's true span in metres, where its metadata records one
    /// (`LabelledBox::span_m`). Absent in caches written before spans were
    /// kept, and in caches none of whose samples has one: a sample then has
    /// none. Not part of the content hash, so an older cache of the same
    /// samples stays the same data to the runs trained on it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub span_m: Option<Vec<Option<f64>>>,
    /// Each sample's class name (`airframe_class`), absent as `span_m` is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<Vec<Option<String>>>,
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

fn u32_le(map: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([map[o], map[o + 1], map[o + 2], map[o + 3]])
}

fn u32_ne(map: &[u8], o: usize) -> u32 {
    u32::from_ne_bytes([map[o], map[o + 1], map[o + 2], map[o + 3]])
}

fn u64_le(map: &[u8], o: usize) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&map[o..o + 8]);
    u64::from_le_bytes(b)
}

/// Checks a whole mapped file's header (what it is, that it was finished
/// and is undamaged, that its sections fit) and gives its layout; the
/// error is the reason, without the path.
pub(super) fn read_header(map: &[u8]) -> Result<Layout, String> {
    check_kind(map)?;
    check_completion(map)?;
    layout_of(map)
}

/// The magic, the writer's endianness and the version.
fn check_kind(map: &[u8]) -> Result<(), String> {
    if map.len() < HEADER_LEN as usize || &map[..8] != MAGIC {
        return Err(
            "missing DDCROPS1 magic (an unfinished `prepare` leaves its header \
             unwritten; re-run `dronedar-train prepare`)"
                .into(),
        );
    }
    if u32_ne(map, 20) != ENDIAN_MARK {
        return Err("written on a host of other endianness".into());
    }
    let version = u32_ne(map, 8);
    if version == 1 {
        return Err(
            "version 1 cache, written before caches carried a completion record, so \
             it may be incomplete; re-run `dronedar-train prepare`"
                .into(),
        );
    }
    if version != VERSION {
        return Err(format!("version {version}, this build reads {VERSION}"));
    }
    Ok(())
}

/// The completion record: present, agreeing with the header and the
/// file's length, and its checksum that of the body.
fn check_completion(map: &[u8]) -> Result<(), String> {
    if &map[DONE_OFFSET..DONE_OFFSET + 8] != DONE_MAGIC {
        return Err(
            "no completion record: `prepare` did not finish writing it; \
             re-run `dronedar-train prepare`"
                .into(),
        );
    }
    let (done_count, file_len) = (u64_le(map, DONE_OFFSET + 8), u64_le(map, DONE_OFFSET + 16));
    if done_count != u64_le(map, 24) {
        return Err(format!(
            "completion record counts {done_count} samples, the header {}",
            u64_le(map, 24)
        ));
    }
    if file_len != map.len() as u64 {
        return Err(format!(
            "{} bytes, but the completion record says {file_len} (truncated or \
             appended to); re-run `dronedar-train prepare`",
            map.len()
        ));
    }
    if body_crc(map) != u32_le(map, DONE_OFFSET + 24) {
        return Err(
            "checksum mismatch: the file is damaged; re-run `dronedar-train prepare`".into(),
        );
    }
    Ok(())
}

/// The layout the header's sizes give, checked against the offsets it
/// stores and the file's length.
fn layout_of(map: &[u8]) -> Result<Layout, String> {
    let (size, dim, count) = (u32_ne(map, 12), u32_ne(map, 16), u64_le(map, 24));
    // Bound the header's sizes before any arithmetic on them, so a
    // corrupt header is an error rather than an overflow.
    if size == 0
        || size > dronedar_core::contract::MAX_INPUT_SIZE
        || dim > 4096
        || count > map.len() as u64
    {
        return Err(format!(
            "implausible header: size {size}, feature dim {dim}, count {count}"
        ));
    }
    let layout = Layout::new(size, dim, count);
    let stored = [32, 40, 48, 56, 64, 72].map(|o| u64_le(map, o));
    let expected = [
        layout.crops,
        layout.features,
        layout.ranges,
        layout.boxes,
        layout.splits,
        layout.trailer,
    ];
    if stored != expected || layout.trailer > map.len() as u64 {
        return Err("section offsets do not match the header sizes (truncated file?)".into());
    }
    Ok(layout)
}
