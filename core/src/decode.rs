//! JPEG/PNG decoding to RGB8. Trainer and server decode through here so that
//! a frame becomes the same pixels in both. JPEGs go to libjpeg-turbo
//! ([`crate::jpeg_rows`]), the decoder the server also uses for the rows of
//! a frame its boxes need, so that a band and a whole decode agree bit for
//! bit; PNG, and the rare JPEG that libjpeg build does not handle, go to the
//! image crate.

use std::io::Cursor;

use image::{ImageFormat, ImageReader};

use crate::cancel::Cancel;
use crate::error::{Error, Result};
use crate::frame::RgbImage;
use crate::image_limits::{check_scan_count, check_size};
use crate::jpeg_rows::{self, Support};

pub use crate::image_limits::{
    DECODED_BYTES_PER_PIXEL, MAX_JPEG_SCANS, PROGRESSIVE_BYTES_PER_PIXEL, jpeg_is_progressive,
    jpeg_scans,
};

/// Encoded formats we accept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncodedFormat {
    Jpeg,
    Png,
}

/// Recognises JPEG and PNG by their signatures; anything else is `None`.
pub fn sniff(bytes: &[u8]) -> Option<EncodedFormat> {
    const PNG: &[u8] = b"\x89PNG\r\n\x1a\n";
    if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some(EncodedFormat::Jpeg)
    } else if bytes.starts_with(PNG) {
        Some(EncodedFormat::Png)
    } else {
        None
    }
}

fn reader(bytes: &[u8]) -> Result<ImageReader<Cursor<&[u8]>>> {
    let format = match sniff(bytes) {
        Some(EncodedFormat::Jpeg) => ImageFormat::Jpeg,
        Some(EncodedFormat::Png) => ImageFormat::Png,
        None => return Err(Error::UnsupportedFormat(bytes.len())),
    };
    Ok(ImageReader::with_format(Cursor::new(bytes), format))
}

/// Width and height from the header alone, without decoding pixels.
pub fn dimensions(bytes: &[u8]) -> Result<(u32, u32)> {
    size(bytes).map(|(w, h, _)| (w, h))
}

/// Width, height and whether libjpeg-turbo decodes the image.
fn size(bytes: &[u8]) -> Result<(u32, u32, bool)> {
    match sniff(bytes) {
        Some(EncodedFormat::Jpeg) => {
            if let Support::Here { width, height } = jpeg_rows::info(bytes)? {
                return Ok((width, height, true));
            }
        }
        // The png crate reads every chunk before the first IDAT to find the
        // size, inflating an iCCP or zTXt profile up to the allocation limit
        // (≈ 0.5 GB in 0.3 s for a 1 MiB chunk); IHDR alone holds the size.
        Some(EncodedFormat::Png) => return png_ihdr_size(bytes).map(|(w, h)| (w, h, false)),
        None => {}
    }
    reader(bytes)?
        .into_dimensions()
        .map(|(w, h)| (w, h, false))
        .map_err(|e| Error::Decode(e.to_string()))
}

const PNG_SIGNATURE_LEN: usize = 8;

/// The size in a PNG's IHDR, which the format requires to be the first
/// chunk and 13 bytes long.
fn png_ihdr_size(bytes: &[u8]) -> Result<(u32, u32)> {
    let broken = || Error::Decode("PNG does not start with a 13-byte IHDR chunk".into());
    let be32 = |i: usize| -> Option<u32> {
        Some(u32::from_be_bytes(bytes.get(i..i + 4)?.try_into().ok()?))
    };
    if be32(PNG_SIGNATURE_LEN) != Some(13) || bytes.get(12..16) != Some(b"IHDR".as_slice()) {
        return Err(broken());
    }
    let (width, height) = be32(16).zip(be32(20)).ok_or_else(broken)?;
    if width == 0 || height == 0 || width > i32::MAX as u32 || height > i32::MAX as u32 {
        return Err(Error::Decode(format!(
            "PNG declares {width}×{height} pixels"
        )));
    }
    Ok((width, height))
}

/// Chunks that change the RGB8 pixels we return; every other chunk is
/// metadata (colour profiles, text, EXIF, animation control) that the png
/// crate would otherwise parse and, for iCCP, zTXt and iTXt, inflate: a
/// 1 MiB iCCP can inflate to a gigabyte, bounded only by the allocation
/// limit that must leave room for the pixels.
const PNG_PIXEL_CHUNKS: [&[u8; 4]; 5] = [b"IHDR", b"PLTE", b"tRNS", b"IDAT", b"IEND"];

/// The PNG with only [`PNG_PIXEL_CHUNKS`] kept, byte for byte (each chunk's
/// CRC covers only itself). Borrowed when there is nothing to drop, the
/// usual case for camera frames.
fn png_pixel_chunks_only(bytes: &[u8]) -> Result<std::borrow::Cow<'_, [u8]>> {
    let mut spans = Vec::new();
    let mut dropped = false;
    let mut i = PNG_SIGNATURE_LEN;
    while i < bytes.len() {
        let chunk = bytes
            .get(i..i + 8)
            .and_then(|h| {
                let len = usize::try_from(u32::from_be_bytes(h[..4].try_into().ok()?)).ok()?;
                // Length, type, data, CRC.
                let end = i.checked_add(12)?.checked_add(len)?;
                (end <= bytes.len()).then_some((&h[4..8], end))
            })
            .ok_or_else(|| Error::Decode(format!("PNG chunk at byte {i} is truncated")))?;
        let (kind, end) = chunk;
        if PNG_PIXEL_CHUNKS.iter().any(|k| k.as_slice() == kind) {
            spans.push(i..end);
        } else {
            dropped = true;
        }
        i = end;
        if kind == b"IEND" {
            break;
        }
    }
    if !dropped {
        return Ok(std::borrow::Cow::Borrowed(&bytes[..i]));
    }
    let mut out = Vec::with_capacity(spans.iter().map(|s| s.len()).sum::<usize>() + 8);
    out.extend_from_slice(&bytes[..PNG_SIGNATURE_LEN]);
    for s in spans {
        out.extend_from_slice(&bytes[s]);
    }
    Ok(std::borrow::Cow::Owned(out))
}

/// The size a JPEG's SOF or a PNG's IHDR declares, read straight from the
/// header bytes without a decoder. Decoders refuse some sizes outright
/// (libjpeg above 65,500 px a side, PNG sides above 2³¹ − 1) with an error
/// that would read as "undecodable"; a caller that wants to tell "too big"
/// from "broken" looks here first. `None` when no size can be found.
pub fn declared_size(bytes: &[u8]) -> Option<(u32, u32)> {
    let be16 = |i: usize| {
        Some(u32::from(u16::from_be_bytes([
            *bytes.get(i)?,
            *bytes.get(i + 1)?,
        ])))
    };
    match sniff(bytes)? {
        EncodedFormat::Png => {
            // Signature (8), IHDR length (4) and type (4), then width, height.
            if bytes.get(12..16)? != b"IHDR" {
                return None;
            }
            let be32 = |i: usize| Some(u32::from_be_bytes(bytes.get(i..i + 4)?.try_into().ok()?));
            Some((be32(16)?, be32(20)?))
        }
        EncodedFormat::Jpeg => {
            let mut i = 2;
            loop {
                if *bytes.get(i)? != 0xFF {
                    return None;
                }
                let marker = *bytes.get(i + 1)?;
                match marker {
                    // Fill byte before a marker.
                    0xFF => i += 1,
                    // Markers without a length.
                    0x01 | 0xD0..=0xD7 => i += 2,
                    0xD9 | 0xDA => return None,
                    // SOF0..SOF15 except DHT (C4), JPG (C8) and DAC (CC):
                    // length, precision, height, width.
                    0xC0..=0xCF if !matches!(marker, 0xC4 | 0xC8 | 0xCC) => {
                        return Some((be16(i + 7)?, be16(i + 5)?));
                    }
                    _ => i += 2 + usize::try_from(be16(i + 2)?).ok()?,
                }
            }
        }
    }
}

/// What an encoded image says about itself, read in one go: a caller that
/// checks images before decoding them (the server's validation) hands the
/// [`Checked`] header on to [`decode_checked`] or [`decode_spans_checked`],
/// which then neither read the header nor count the scans again (the count
/// is a pass over the whole file).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    pub format: EncodedFormat,
    pub width: u32,
    pub height: u32,
    /// Start-of-scan markers ([`jpeg_scans`]); 0 for a PNG.
    pub scans: usize,
    /// A progressive JPEG, which holds every coefficient while it decodes.
    pub progressive: bool,
    /// Decoded by libjpeg-turbo; otherwise by the image crate.
    libjpeg: bool,
}

impl Header {
    /// Reads the format, the size and, for a JPEG, the scans; no limit is
    /// applied yet (see [`Header::check`]).
    pub fn read(bytes: &[u8]) -> Result<Self> {
        let format = sniff(bytes).ok_or(Error::UnsupportedFormat(bytes.len()))?;
        let (width, height, libjpeg) = size(bytes)?;
        let jpeg = format == EncodedFormat::Jpeg;
        Ok(Self {
            format,
            width,
            height,
            scans: if jpeg { jpeg_scans(bytes) } else { 0 },
            progressive: jpeg && jpeg_is_progressive(bytes),
            libjpeg,
        })
    }

    /// The limits every decoder applies: at most `max_pixels` pixels and
    /// [`MAX_JPEG_SCANS`] scans.
    pub fn check(self, max_pixels: u64) -> Result<Checked> {
        check_size(self.width, self.height, max_pixels)?;
        check_scan_count(self.scans)?;
        Ok(Checked {
            header: self,
            max_pixels,
        })
    }
}

/// A [`Header`] within the decoders' limits, the only way to the
/// `*_checked` decoders, so none of them can skip a check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Checked {
    header: Header,
    max_pixels: u64,
}

impl Checked {
    pub fn header(&self) -> &Header {
        &self.header
    }
}

/// Decodes to tightly packed RGB8. The header is read first and an image of
/// more than `max_pixels` pixels, or a JPEG of more than
/// [`MAX_JPEG_SCANS`] scans, is refused before any pixel buffer exists, so
/// a hostile header cannot make us allocate gigabytes.
pub fn decode_rgb8(bytes: &[u8], max_pixels: u64) -> Result<RgbImage> {
    decode_rgb8_cancellable(bytes, max_pixels, &Cancel::default())
}

/// [`decode_rgb8`] that gives up with [`Error::Abandoned`] once `cancel`
/// says stop: JPEGs through libjpeg within one MCU row; PNGs (bounded by
/// `max_pixels` alone, a few hundred ms at most) are not interrupted.
pub fn decode_rgb8_cancellable(bytes: &[u8], max_pixels: u64, cancel: &Cancel) -> Result<RgbImage> {
    decode_checked(bytes, &Header::read(bytes)?.check(max_pixels)?, cancel)
}

/// [`decode_rgb8_cancellable`] of `bytes`, whose header is `checked`.
pub fn decode_checked(bytes: &[u8], checked: &Checked, cancel: &Cancel) -> Result<RgbImage> {
    let h = checked.header;
    if h.libjpeg
        && let Some(mut bands) =
            jpeg_rows::decode_sized(bytes, h.width, h.height, &[(0, h.height)], cancel)?
        && let Some(band) = bands.pop()
    {
        return Ok(band.image);
    }
    let max_pixels = checked.max_pixels;
    let pixel_chunks;
    let bytes = if h.format == EncodedFormat::Png {
        pixel_chunks = png_pixel_chunks_only(bytes)?;
        &pixel_chunks[..]
    } else {
        bytes
    };
    let mut r = reader(bytes)?;
    let mut limits = image::Limits::default();
    // Decoder-internal buffers are bounded too (16-bit RGBA is the worst case).
    limits.max_alloc = Some(max_pixels.saturating_mul(8).max(1 << 20));
    r.limits(limits);
    let img = r.decode().map_err(|e| Error::Decode(e.to_string()))?;
    let rgb = img.into_rgb8();
    let (width, height) = rgb.dimensions();
    Ok(RgbImage {
        width,
        height,
        data: rgb.into_raw(),
    })
}

/// [`jpeg_rows::decode_spans`] of `bytes`, whose header is `checked`;
/// `Ok(None)` for an image libjpeg does not decode (a PNG included).
pub fn decode_spans_checked(
    bytes: &[u8],
    checked: &Checked,
    spans: &[(u32, u32)],
    cancel: &Cancel,
) -> Result<Option<Vec<jpeg_rows::Band>>> {
    let h = checked.header;
    if !h.libjpeg {
        return Ok(None);
    }
    jpeg_rows::decode_sized(bytes, h.width, h.height, spans, cancel)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png_bytes(w: u32, h: u32) -> Vec<u8> {
        let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8, y as u8, 7]));
        let mut out = Vec::new();
        img.write_to(&mut Cursor::new(&mut out), ImageFormat::Png)
            .unwrap();
        out
    }

    fn jpeg_bytes(w: u32, h: u32) -> Vec<u8> {
        let img = image::RgbImage::from_fn(w, h, |_, _| image::Rgb([200, 100, 50]));
        let mut out = Vec::new();
        img.write_to(&mut Cursor::new(&mut out), ImageFormat::Jpeg)
            .unwrap();
        out
    }

    #[test]
    fn png_round_trips_exactly() {
        let bytes = png_bytes(5, 3);
        assert_eq!(sniff(&bytes), Some(EncodedFormat::Png));
        assert_eq!(dimensions(&bytes).unwrap(), (5, 3));
        let img = decode_rgb8(&bytes, 1000).unwrap();
        assert_eq!((img.width, img.height), (5, 3));
        assert_eq!(&img.data[..6], &[0, 0, 7, 1, 0, 7]);
    }

    #[test]
    fn jpeg_decodes_close_to_source() {
        let bytes = jpeg_bytes(16, 16);
        assert_eq!(sniff(&bytes), Some(EncodedFormat::Jpeg));
        let img = decode_rgb8(&bytes, 1000).unwrap();
        assert_eq!(img.data.len(), 16 * 16 * 3);
        for px in img.data.chunks(3) {
            assert!((i32::from(px[0]) - 200).abs() <= 3, "{px:?}");
        }
    }

    #[test]
    fn declared_size_reads_headers_without_decoding() {
        assert_eq!(declared_size(&png_bytes(5, 3)), Some((5, 3)));
        assert_eq!(declared_size(&jpeg_bytes(16, 9)), Some((16, 9)));
        let mut huge = png_bytes(5, 3);
        huge[16..20].copy_from_slice(&0x7FFF_FFFFu32.to_be_bytes());
        assert_eq!(declared_size(&huge), Some((0x7FFF_FFFF, 3)));
        assert_eq!(declared_size(b"GIF89a"), None);
        assert_eq!(declared_size(&[0xFF, 0xD8, 0xFF]), None);
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        assert_eq!(decode_rgb8(&[], 10), Err(Error::UnsupportedFormat(0)));
        assert_eq!(decode_rgb8(b"GIF89a", 10), Err(Error::UnsupportedFormat(6)));
        let mut truncated = png_bytes(8, 8);
        truncated.truncate(40);
        assert!(matches!(
            decode_rgb8(&truncated, 1000),
            Err(Error::Decode(_))
        ));
        let big = png_bytes(40, 30);
        assert_eq!(
            decode_rgb8(&big, 1000),
            Err(Error::TooManyPixels {
                width: 40,
                height: 30,
                limit: 1000
            })
        );
        // A JPEG signature followed by garbage.
        assert!(matches!(
            decode_rgb8(&[0xFF, 0xD8, 0xFF, 0, 1, 2, 3], 1000),
            Err(Error::Decode(_))
        ));
    }

    /// The hostile frame: 8×8 pixels and a ≈ 1 MiB iCCP chunk that
    /// inflates to ≈ 166 MB. Its pixels decode as without the chunk, quickly.
    #[test]
    fn an_inflating_iccp_chunk_costs_neither_time_nor_memory() {
        let plain = png_bytes(8, 8);
        let hostile = crate::fixtures::png_with_inflating_iccp(&plain, 645_000);
        assert!(hostile.len() > 1_000_000, "{}", hostile.len());
        let started = std::time::Instant::now();
        assert_eq!(dimensions(&hostile).unwrap(), (8, 8));
        let img = decode_rgb8(&hostile, 1 << 20).unwrap();
        let took = started.elapsed();
        assert_eq!(img, decode_rgb8(&plain, 1 << 20).unwrap());
        assert!(took < std::time::Duration::from_millis(100), "{took:?}");
    }

    #[test]
    fn a_header_read_once_decodes_as_the_bytes_alone_do() {
        use crate::fixtures::{progressive_scan_bomb, test_images::jpeg_with_restarts};
        let cancel = Cancel::default();
        let cases = [
            (png_bytes(5, 3), EncodedFormat::Png, 0, false),
            (
                jpeg_with_restarts(40, 24, 0, 80),
                EncodedFormat::Jpeg,
                1,
                false,
            ),
            (progressive_scan_bomb(24, 3), EncodedFormat::Jpeg, 5, true),
        ];
        for (bytes, format, scans, progressive) in cases {
            let h = Header::read(&bytes).unwrap();
            assert_eq!(
                (h.format, h.scans, h.progressive),
                (format, scans, progressive)
            );
            assert_eq!((h.width, h.height), dimensions(&bytes).unwrap());
            let checked = h.check(1 << 20).unwrap();
            assert_eq!(
                decode_checked(&bytes, &checked, &cancel).unwrap(),
                decode_rgb8(&bytes, 1 << 20).unwrap()
            );
            if format == EncodedFormat::Jpeg {
                let spans = [(1, 3)];
                assert_eq!(
                    decode_spans_checked(&bytes, &checked, &spans, &cancel).unwrap(),
                    jpeg_rows::decode_spans(&bytes, &spans, 1 << 20, &cancel).unwrap()
                );
            }
        }
        assert_eq!(
            decode_spans_checked(
                &png_bytes(5, 3),
                &Header::read(&png_bytes(5, 3)).unwrap().check(99).unwrap(),
                &[(0, 1)],
                &cancel
            ),
            Ok(None)
        );
    }

    #[test]
    fn a_header_is_checked_as_the_decoders_check() {
        let bomb = crate::fixtures::progressive_scan_bomb(16, MAX_JPEG_SCANS);
        assert_eq!(
            Header::read(&bomb).unwrap().check(1 << 20),
            Err(decode_rgb8(&bomb, 1 << 20).unwrap_err())
        );
        let big = png_bytes(40, 30);
        assert_eq!(
            Header::read(&big).unwrap().check(1000),
            Err(decode_rgb8(&big, 1000).unwrap_err())
        );
        assert_eq!(Header::read(b"GIF89a"), Err(Error::UnsupportedFormat(6)));
    }

    #[test]
    fn only_pixel_chunks_reach_the_decoder() {
        let plain = png_bytes(3, 2);
        let texty = crate::fixtures::png_with_chunk(&plain, b"tEXt", b"Comment\0hello");
        assert!(matches!(
            png_pixel_chunks_only(&plain).unwrap(),
            std::borrow::Cow::Borrowed(b) if b == plain.as_slice()
        ));
        assert_eq!(
            png_pixel_chunks_only(&texty).unwrap().as_ref(),
            plain.as_slice()
        );
        let mut cut = texty.clone();
        cut.truncate(40);
        assert!(matches!(png_pixel_chunks_only(&cut), Err(Error::Decode(_))));
        let mut not_ihdr = plain.clone();
        not_ihdr[12..16].copy_from_slice(b"tEXt");
        assert!(matches!(dimensions(&not_ihdr), Err(Error::Decode(_))));
    }
}
