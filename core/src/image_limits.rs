//! Limits checked on an encoded image's header and markers before any
//! decoder allocates or works: the one place both JPEG decoders and the
//! PNG path take them from, so no decoder module depends on another.

use crate::error::{Error, Result};

/// A header's size, refused when empty or over `max_pixels`.
pub(crate) fn check_size(width: u32, height: u32, max_pixels: u64) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::Decode(format!(
            "image declares {width}×{height} pixels"
        )));
    }
    if u64::from(width) * u64::from(height) > max_pixels {
        return Err(Error::TooManyPixels {
            width,
            height,
            limit: max_pixels,
        });
    }
    Ok(())
}

/// Most scans a JPEG may have. A baseline file has one per colour
/// component at most, libjpeg's progressive script ten, mozjpeg's optimised
/// ones a dozen or so; but every progressive scan walks all of the frame's
/// coefficients again, and an AC refinement scan costs about 15 ms on a
/// 4072² frame while its data can be a few dozen bytes, so a 64 KB file
/// with 1000 of them cost 15 CPU-seconds. Checked before any decoding.
pub const MAX_JPEG_SCANS: usize = 64;

/// Bytes a pixel of a decoded image costs its caller: RGB8 out. With
/// [`PROGRESSIVE_BYTES_PER_PIXEL`], what a server admits a frame by before
/// it decodes (its header gives the size, not the memory).
pub const DECODED_BYTES_PER_PIXEL: u64 = 3;

/// A progressive JPEG also holds every DCT coefficient while it decodes
/// (2 bytes a sample, up to 3 full-size components): 3 + 6.
pub const PROGRESSIVE_BYTES_PER_PIXEL: u64 = 9;

/// The JPEG's start-of-scan markers, counted without parsing: entropy-coded
/// data stuffs every 0xFF byte with 0x00, so FF DA appears only as a marker
/// (or inside an embedded thumbnail, which only makes the count safer).
pub fn jpeg_scans(bytes: &[u8]) -> usize {
    memchr::memmem::find_iter(bytes, &[0xFF, 0xDA]).count()
}

/// Whether a JPEG is progressive (an SOF2 marker before its first scan).
/// Header data (EXIF) could hold the same two bytes, which only makes a
/// cost estimate safer.
pub fn jpeg_is_progressive(bytes: &[u8]) -> bool {
    let header = memchr::memmem::find(bytes, &[0xFF, 0xDA]).map_or(bytes, |sos| &bytes[..sos]);
    memchr::memmem::find(header, &[0xFF, 0xC2]).is_some()
}

pub(crate) fn check_scans(bytes: &[u8]) -> Result<()> {
    check_scan_count(jpeg_scans(bytes))
}

/// [`MAX_JPEG_SCANS`] against a count already taken.
pub(crate) fn check_scan_count(scans: usize) -> Result<()> {
    if scans > MAX_JPEG_SCANS {
        return Err(Error::TooManyScans {
            scans,
            limit: MAX_JPEG_SCANS,
        });
    }
    Ok(())
}
