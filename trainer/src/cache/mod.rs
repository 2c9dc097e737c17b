//! The prepared crop cache: what training memory-maps so that epochs never
//! decode a JPEG, one file per crop size. This module owns the whole file
//! format; `prepare` cuts the crops and hands them to a
//! [`CacheWriter`].
//!
//! * `format`: the header, completion record, section layout, trailer,
//!   checksum, content hash and file name.
//! * `reader`: [`CropCache`], a mapped and checked cache, and finding one
//!   among directories.
//! * `writer`: [`CacheWriter`], the `.partial` files of a run until they
//!   are complete and renamed.
//! * `identity`: [`CacheIdentity`], what a run records of its cache.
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
//!     // sample.provenance (date, flight, img_name, box_index),
//!     // sample.span_m and sample.class where the metadata had them.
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
//! content hash (`format::content_hash`), the reader's summary, and each
//! sample's true span and class name where known; these are absent from
//! caches written before they were recorded, whose hash `open` computes and
//! whose samples have no span or class). The file format version stays 2:
//! a reader of version 2 ignores trailer members it does not know.
//!
//! [`CacheWriter`] writes a cache as `crops_<S>.ddc.partial` with a zeroed
//! header, fills it, and only then writes the header (completion record
//! included) and renames it to `crops_<S>.ddc`; [`CropCache::open`] checks
//! the record, so an interrupted, truncated or damaged file is refused.

mod format;
mod identity;
mod reader;
mod writer;

// The format's own bytes (magic, header, layout, trailer, CRC, content
// hash) stay in `format`: the reader and writer are their only users.
pub use format::cache_file_name;
pub use identity::CacheIdentity;
pub use reader::{CachedSample, CropCache, find_in, find_matching};
pub use writer::{CacheOrigin, CacheWriter, SampleRecord, SampleTarget};
