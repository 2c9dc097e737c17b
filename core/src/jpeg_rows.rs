//! JPEG decoding through libjpeg-turbo: whole frames, or only the rows that
//! boxes need.
//!
//! A 4K frame costs ≈ 60 ms to decode whole, more than the model spends on
//! four crops, yet a drone's box covers a few dozen rows. A JPEG without
//! restart markers cannot be entered in the middle: every MCU's
//! entropy-coded data has to be read to find where the next one starts.
//! But the IDCT, chroma upsampling and colour conversion, most of the cost,
//! are only needed for the rows that are kept. libjpeg-turbo's
//! `jpeg_skip_scanlines` does exactly that split, and no Rust decoder in the
//! registry offers it, hence the C library (built from source by
//! `mozjpeg-sys`) behind a small C shim (`csrc/jpeg_rows.c`) that owns the
//! setjmp error handling libjpeg requires.
//!
//! Every JPEG that trainer and server decode goes through here, whole or in
//! rows, so the rows a box needs are the same pixels in both (tested bit for
//! bit against a whole decode). Files libjpeg is not built for (CMYK/YCCK,
//! arithmetic coding, 12-bit) report [`Support::Elsewhere`] and are decoded
//! whole by the image crate in [`crate::decode`].

use std::ffi::{CStr, c_char, c_int, c_uint, c_void};

// Links the static libjpeg the shim calls into.
use mozjpeg_sys as _;

use crate::cancel::Cancel;
use crate::error::{Error, Result};
use crate::frame::RgbImage;
use crate::image_limits::{check_scans, check_size};

const MSG_LEN: usize = 200;
const OK: c_int = 0;
const UNSUPPORTED: c_int = 2;
const STOPPED: c_int = 3;

unsafe extern "C" {
    fn dd_jpeg_info(
        data: *const u8,
        len: usize,
        width: *mut c_uint,
        height: *mut c_uint,
        msg: *mut c_char,
        msg_len: usize,
    ) -> c_int;
    fn dd_jpeg_rows(
        data: *const u8,
        len: usize,
        width: c_uint,
        height: c_uint,
        spans: *const c_uint,
        n_spans: usize,
        out: *mut u8,
        out_len: usize,
        should_stop: Option<unsafe extern "C" fn(*mut c_void) -> c_int>,
        ctx: *mut c_void,
        msg: *mut c_char,
        msg_len: usize,
    ) -> c_int;
}

/// Rows `[y, y + image.height)` of a frame, decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    pub y: u32,
    pub image: RgbImage,
}

/// Row spans `[lo, hi)` sorted, with overlapping or touching ones joined
/// (both JPEG row decoders decode each joined span once).
pub(crate) fn merge_spans(spans: impl IntoIterator<Item = (u32, u32)>) -> Vec<(u32, u32)> {
    let mut sorted: Vec<(u32, u32)> = spans.into_iter().collect();
    sorted.sort_unstable();
    let mut merged: Vec<(u32, u32)> = Vec::with_capacity(sorted.len());
    for (lo, hi) in sorted {
        match merged.last_mut() {
            Some(last) if lo <= last.1 => last.1 = last.1.max(hi),
            _ => merged.push((lo, hi)),
        }
    }
    merged
}

/// Whether the libjpeg-turbo linked here uses its SIMD code (built with
/// nasm present: scripts/setup-nasm.sh). Pixels are the same either way.
pub const SIMD: bool = matches!(env!("LIBJPEG_WITH_SIMD").as_bytes(), b"1");

/// Whether this decoder handles a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Support {
    /// Yes; the frame's width and height.
    Here { width: u32, height: u32 },
    /// A valid JPEG this libjpeg build does not decode.
    Elsewhere,
}

fn message(buf: &[c_char; MSG_LEN]) -> String {
    // SAFETY: the shim always NUL-terminates within `MSG_LEN` (and the
    // buffer starts zeroed).
    let s = unsafe { CStr::from_ptr(buf.as_ptr()) };
    match s.to_string_lossy().trim() {
        "" => "JPEG decoding failed".to_owned(),
        m => m.to_owned(),
    }
}

/// Reads the header (markers up to the first scan) without decoding pixels.
pub fn info(bytes: &[u8]) -> Result<Support> {
    let (mut w, mut h): (c_uint, c_uint) = (0, 0);
    let mut msg = [0 as c_char; MSG_LEN];
    // SAFETY: pointers and lengths describe live buffers for the call's
    // duration; the shim reads `bytes` only and writes `w`, `h` and `msg`.
    let status = unsafe {
        dd_jpeg_info(
            bytes.as_ptr(),
            bytes.len(),
            &mut w,
            &mut h,
            msg.as_mut_ptr(),
            MSG_LEN,
        )
    };
    match status {
        OK => Ok(Support::Here {
            width: w,
            height: h,
        }),
        UNSUPPORTED => Ok(Support::Elsewhere),
        _ => Err(Error::Decode(message(&msg))),
    }
}

/// Polled by the shim's progress monitor; `ctx` is the `&Cancel` of the
/// decode in progress. Cannot panic, so nothing unwinds into C.
unsafe extern "C" fn should_stop(ctx: *mut c_void) -> c_int {
    // SAFETY: `decode_merged` passes a pointer to a `Cancel` that outlives
    // the shim call, and the shim passes it back unchanged.
    let cancel = unsafe { &*(ctx as *const Cancel) };
    c_int::from(cancel.stopped().is_some())
}

/// The frame's size after the pixel and scan limits, or `None` for
/// [`Support::Elsewhere`].
fn checked_size(bytes: &[u8], max_pixels: u64) -> Result<Option<(u32, u32)>> {
    let Support::Here { width, height } = info(bytes)? else {
        return Ok(None);
    };
    check_size(width, height, max_pixels)?;
    check_scans(bytes)?;
    Ok(Some((width, height)))
}

/// Decodes only the rows in `spans` (half-open `[y0, y1)`, in any order;
/// overlapping or touching spans are merged). Each merged span becomes one
/// [`Band`]. The frame must be within `max_pixels` even though only the
/// bands are allocated: libjpeg's own buffers grow with the frame
/// (a progressive file keeps every coefficient). Once `cancel` says stop,
/// the decode ends with [`Error::Abandoned`] within one MCU row.
/// `Ok(None)`: a file for the whole-image decoder.
pub fn decode_spans(
    bytes: &[u8],
    spans: &[(u32, u32)],
    max_pixels: u64,
    cancel: &Cancel,
) -> Result<Option<Vec<Band>>> {
    let Some((width, height)) = checked_size(bytes, max_pixels)? else {
        return Ok(None);
    };
    decode_sized(bytes, width, height, spans, cancel)
}

/// [`decode_spans`] of a frame whose header the caller has read and checked
/// (`decode::Checked`), so that it is not read again.
pub(crate) fn decode_sized(
    bytes: &[u8],
    width: u32,
    height: u32,
    spans: &[(u32, u32)],
    cancel: &Cancel,
) -> Result<Option<Vec<Band>>> {
    decode_merged(
        bytes,
        width,
        height,
        merge_spans(spans.iter().copied()),
        cancel,
    )
}

/// [`decode_spans`] once the header has been read and checked.
fn decode_merged(
    bytes: &[u8],
    width: u32,
    height: u32,
    merged: Vec<(u32, u32)>,
    cancel: &Cancel,
) -> Result<Option<Vec<Band>>> {
    if let Some(&(y0, y1)) = merged.iter().find(|(y0, y1)| y0 >= y1 || *y1 > height) {
        return Err(Error::Decode(format!(
            "rows {y0}..{y1} are not inside the {height}-row frame"
        )));
    }
    let rows: usize = merged.iter().map(|(y0, y1)| (y1 - y0) as usize).sum();
    let row_len = width as usize * 3;
    let mut out = vec![0u8; rows * row_len];
    let flat: Vec<c_uint> = merged.iter().flat_map(|&(y0, y1)| [y0, y1]).collect();
    let mut msg = [0 as c_char; MSG_LEN];
    // SAFETY: as in `info`; `out` is exactly the spans' rows long, which the
    // shim checks again before writing; `cancel` outlives the call and
    // `should_stop` only reads it.
    let status = unsafe {
        dd_jpeg_rows(
            bytes.as_ptr(),
            bytes.len(),
            width,
            height,
            flat.as_ptr(),
            merged.len(),
            out.as_mut_ptr(),
            out.len(),
            Some(should_stop),
            cancel as *const Cancel as *mut c_void,
            msg.as_mut_ptr(),
            MSG_LEN,
        )
    };
    match status {
        OK => {}
        UNSUPPORTED => return Ok(None),
        STOPPED => {
            return Err(Error::Abandoned(
                cancel
                    .stopped()
                    .unwrap_or(crate::cancel::StopReason::Cancelled),
            ));
        }
        _ => return Err(Error::Decode(message(&msg))),
    }
    // Split from the back: the first band (a whole frame: the only one)
    // keeps the decoder's buffer, so 25 MB of 4K pixels are not copied.
    let mut bands = Vec::with_capacity(merged.len());
    let mut end = out.len();
    for &(y0, y1) in merged.iter().rev() {
        let start = end - (y1 - y0) as usize * row_len;
        let data = if start == 0 {
            std::mem::take(&mut out)
        } else {
            out.split_off(start)
        };
        end = start;
        bands.push(Band {
            y: y0,
            image: RgbImage {
                width,
                height: y1 - y0,
                data,
            },
        });
    }
    bands.reverse();
    Ok(Some(bands))
}

/// Decodes the whole frame, stopping as [`decode_spans`] does; `Ok(None)`:
/// a file for the image crate.
pub fn decode_whole(bytes: &[u8], max_pixels: u64, cancel: &Cancel) -> Result<Option<RgbImage>> {
    let Some((width, height)) = checked_size(bytes, max_pixels)? else {
        return Ok(None);
    };
    Ok(
        decode_merged(bytes, width, height, vec![(0, height)], cancel)?
            .and_then(|mut bands| bands.pop())
            .map(|b| b.image),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::test_images::{jpeg_with_restarts, rows};

    #[test]
    fn spans_are_the_rows_of_a_whole_decode_bit_for_bit() {
        let (w, h) = (203u32, 157u32);
        // 4:2:0 (fancy upsampling reads the neighbouring rows) and 4:4:4,
        // with and without restart markers.
        for (quality, restart) in [(80u8, 0u16), (95, 0), (80, 13)] {
            let bytes = jpeg_with_restarts(w, h, restart, quality);
            let whole = decode_whole(&bytes, 1 << 20, &Cancel::default())
                .unwrap()
                .unwrap();
            assert_eq!((whole.width, whole.height), (w, h));
            let spans = [(0, 1), (15, 17), (37, 52), (61, 62), (140, 157)];
            let bands = decode_spans(&bytes, &spans, 1 << 20, &Cancel::default())
                .unwrap()
                .unwrap();
            assert_eq!(bands.len(), spans.len());
            for (band, &(y0, y1)) in bands.iter().zip(&spans) {
                assert_eq!((band.y, band.image.height), (y0, y1 - y0));
                assert_eq!(
                    rows(&band.image, 0, y1 - y0),
                    rows(&whole, y0, y1),
                    "quality {quality}, restart {restart}, rows {y0}..{y1}"
                );
            }
        }
    }

    #[test]
    fn overlapping_spans_merge_and_bad_ones_are_errors() {
        let bytes = jpeg_with_restarts(64, 48, 0, 80);
        let bands = decode_spans(
            &bytes,
            &[(30, 40), (5, 9), (8, 12), (40, 41)],
            1 << 20,
            &Cancel::default(),
        )
        .unwrap()
        .unwrap();
        let got: Vec<_> = bands.iter().map(|b| (b.y, b.image.height)).collect();
        assert_eq!(got, [(5, 7), (30, 11)]);
        assert!(matches!(
            decode_spans(&bytes, &[(40, 49)], 1 << 20, &Cancel::default()),
            Err(Error::Decode(_))
        ));
        assert!(matches!(
            decode_spans(&bytes, &[(3, 3)], 1 << 20, &Cancel::default()),
            Err(Error::Decode(_))
        ));
        assert!(matches!(
            decode_spans(&bytes, &[(0, 1)], 100, &Cancel::default()),
            Err(Error::TooManyPixels { .. })
        ));
    }

    #[test]
    fn corrupt_and_truncated_files_are_errors_not_crashes() {
        let good = jpeg_with_restarts(64, 48, 0, 80);
        assert_eq!(
            info(&good).unwrap(),
            Support::Here {
                width: 64,
                height: 48
            }
        );
        for cut in [0, 2, 3, 20, good.len() / 2, good.len() - 2] {
            let r = decode_whole(&good[..cut], 1 << 20, &Cancel::default());
            assert!(matches!(r, Err(Error::Decode(_))), "cut at {cut}: {r:?}");
        }
        // Garbage in the entropy-coded data.
        let mut bad = good.clone();
        let n = bad.len();
        for b in &mut bad[n / 2..n - 10] {
            *b = 0xFF;
        }
        assert!(matches!(
            decode_whole(&bad, 1 << 20, &Cancel::default()),
            Err(Error::Decode(_))
        ));
        let msg =
            decode_whole(&[0xFF, 0xD8, 0xFF, 0xE0, 0, 2], 1 << 20, &Cancel::default()).unwrap_err();
        assert!(msg.to_string().len() > "image could not be decoded: ".len());
    }
}
