//! Hostile image shapes, built by code so that tests, fuzz seeds and the
//! benchmark share one definition and no binary blob is committed. Nothing
//! on the request path uses this module.

/// MSB-first entropy-coded bits with JPEG's byte stuffing (every 0xFF data
/// byte is followed by 0x00); the last byte is padded with 1 bits.
struct BitWriter {
    out: Vec<u8>,
    acc: u32,
    n: u32,
}

impl BitWriter {
    fn new() -> Self {
        Self {
            out: Vec::new(),
            acc: 0,
            n: 0,
        }
    }

    fn put(&mut self, value: u32, bits: u32) {
        for i in (0..bits).rev() {
            self.acc = (self.acc << 1) | ((value >> i) & 1);
            self.n += 1;
            if self.n == 8 {
                self.byte();
            }
        }
    }

    fn byte(&mut self) {
        let b = self.acc as u8;
        self.out.push(b);
        if b == 0xFF {
            self.out.push(0);
        }
        self.acc = 0;
        self.n = 0;
    }

    fn finish(mut self) -> Vec<u8> {
        if self.n > 0 {
            let pad = 8 - self.n;
            self.put((1 << pad) - 1, pad);
        }
        self.out
    }
}

fn segment(out: &mut Vec<u8>, marker: u8, body: &[u8]) {
    out.extend_from_slice(&[0xFF, marker]);
    out.extend_from_slice(&((body.len() + 2) as u16).to_be_bytes());
    out.extend_from_slice(body);
}

/// One component, one table each, spectral band `ss..=se`, approximation
/// `ah`/`al`.
fn scan_header(out: &mut Vec<u8>, ss: u8, se: u8, ah: u8, al: u8) {
    segment(out, 0xDA, &[1, 1, 0x00, ss, se, (ah << 4) | al]);
}

/// `blocks` blocks as end-of-band runs (EOBn: symbol n << 4, code n as four
/// bits, then n bits of run − 2ⁿ; at most 32,767 blocks a run).
fn eob_runs(blocks: usize) -> Vec<u8> {
    let mut w = BitWriter::new();
    let mut left = blocks;
    while left > 0 {
        let run = left.min(32_767);
        let r = usize::BITS - 1 - run.leading_zeros();
        w.put(r, 4);
        w.put((run - (1 << r)) as u32, r);
        left -= run;
    }
    w.finish()
}

/// A valid grey `side`×`side` progressive JPEG (one component) whose DC
/// scan and first AC scan are followed by `refinement_scans` AC refinement
/// scans. Each refinement scan is a few dozen bytes (every block in
/// end-of-band runs) yet makes libjpeg visit every coefficient of every
/// block again; the repeats break the progression rules only in a way
/// libjpeg merely warns about. The shape of issue 18's scan bomb: at
/// `side` 4072 and 1000 scans, 64 KB that cost about 15 CPU-seconds.
pub fn progressive_scan_bomb(side: u16, refinement_scans: usize) -> Vec<u8> {
    let blocks_per_side = usize::from(side).div_ceil(8);
    let blocks = blocks_per_side * blocks_per_side;
    let mut out = vec![0xFF, 0xD8];
    let mut dqt = vec![0u8];
    dqt.extend_from_slice(&[1u8; 64]);
    segment(&mut out, 0xDB, &dqt);
    let [hi, lo] = side.to_be_bytes();
    segment(&mut out, 0xC2, &[8, hi, lo, hi, lo, 1, 1, 0x11, 0]);
    // DC table: one 1-bit code, "0", for difference category 0.
    let mut dc = vec![0x00, 1];
    dc.extend_from_slice(&[0u8; 15]);
    dc.push(0x00);
    segment(&mut out, 0xC4, &dc);
    // AC table: EOB0..EOB14 as the 4-bit codes 0000..1110.
    let mut ac = vec![0x10, 0, 0, 0, 15];
    ac.extend_from_slice(&[0u8; 12]);
    ac.extend((0u8..15).map(|r| r << 4));
    segment(&mut out, 0xC4, &ac);

    // DC first scan: one "0" bit per block (every DC difference zero).
    scan_header(&mut out, 0, 0, 0, 0);
    let mut w = BitWriter::new();
    for _ in 0..blocks {
        w.put(0, 1);
    }
    out.extend(w.finish());
    // AC first scan at point transform 1, then refinements of bit 0.
    let runs = eob_runs(blocks);
    scan_header(&mut out, 1, 63, 0, 1);
    out.extend_from_slice(&runs);
    for _ in 0..refinement_scans {
        scan_header(&mut out, 1, 63, 1, 0);
        out.extend_from_slice(&runs);
    }
    out.extend_from_slice(&[0xFF, 0xD9]);
    out
}

/// A zlib stream of `1 + 258·repeats` zero bytes: one literal, then
/// fixed-Huffman matches of 258 at distance 1, 13 bits each (≈ 160×).
pub fn zlib_zeros(repeats: usize) -> Vec<u8> {
    let mut out = vec![0x78, 0x01];
    let (mut acc, mut n) = (0u64, 0u32);
    let mut put = |out: &mut Vec<u8>, v: u32, bits: u32, msb_first: bool| {
        for k in 0..bits {
            let bit = if msb_first {
                (v >> (bits - 1 - k)) & 1
            } else {
                (v >> k) & 1
            };
            acc |= u64::from(bit) << n;
            n += 1;
            if n == 8 {
                out.push(acc as u8);
                (acc, n) = (0, 0);
            }
        }
    };
    put(&mut out, 0b011, 3, false); // BFINAL, fixed Huffman
    put(&mut out, 0b0011_0000, 8, true); // literal 0
    for _ in 0..repeats {
        put(&mut out, 0b1100_0101, 8, true); // length 258
        put(&mut out, 0, 5, true); // distance 1
    }
    put(&mut out, 0, 7, true); // end of block
    put(&mut out, 0, 7, false); // pad to a byte
    let total = 1 + 258 * repeats as u64;
    let adler = (((total % 65_521) as u32) << 16) | 1;
    out.extend_from_slice(&adler.to_be_bytes());
    out
}

/// `png` with a chunk inserted right after IHDR.
pub fn png_with_chunk(png: &[u8], kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let ihdr_end = 33.min(png.len());
    let mut crc = crc32fast::Hasher::new();
    crc.update(kind);
    crc.update(data);
    let mut out = png[..ihdr_end].to_vec();
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    out.extend_from_slice(&crc.finalize().to_be_bytes());
    out.extend_from_slice(&png[ihdr_end..]);
    out
}

/// Issue 18's ancillary-chunk shape: `png` with an iCCP profile that
/// inflates to `1 + 258·repeats` bytes (645,000 repeats: a 1 MiB chunk,
/// 166 MB inflated).
pub fn png_with_inflating_iccp(png: &[u8], repeats: usize) -> Vec<u8> {
    let mut iccp = b"bomb\0\0".to_vec(); // name, NUL, compression method 0
    iccp.extend_from_slice(&zlib_zeros(repeats));
    png_with_chunk(png, b"iCCP", &iccp)
}

/// Encoded test images the core's unit tests share (jpeg-encoder is a
/// dev-dependency, so these exist in test builds only).
#[cfg(test)]
pub(crate) mod test_images {
    use crate::frame::RgbImage;

    /// A textured frame as a JPEG with a restart interval (0: none; and
    /// 4:2:0 at quality < 90, the encoder's default). Shared by the
    /// `jpeg_bands` and `jpeg_rows` tests.
    pub(crate) fn jpeg_with_restarts(w: u32, h: u32, interval: u16, quality: u8) -> Vec<u8> {
        let rgb: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let (x, y) = (i % w, i / w);
                [(x * 7 + y) as u8, (y * 5) as u8, ((x ^ y) * 3) as u8]
            })
            .collect();
        let mut out = Vec::new();
        let mut enc = jpeg_encoder::Encoder::new(&mut out, quality);
        enc.set_restart_interval(interval);
        enc.encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        out
    }

    pub(crate) fn rows(img: &RgbImage, y0: u32, y1: u32) -> &[u8] {
        let stride = img.width as usize * 3;
        &img.data[y0 as usize * stride..y1 as usize * stride]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cancel::Cancel;
    use crate::decode::{
        MAX_JPEG_SCANS, decode_rgb8, decode_rgb8_cancellable, jpeg_is_progressive, jpeg_scans,
    };
    use crate::error::Error;
    use std::time::{Duration, Instant};

    #[test]
    fn the_bomb_is_a_valid_grey_jpeg_with_the_scans_asked_for() {
        let bomb = progressive_scan_bomb(100, 5);
        assert_eq!(jpeg_scans(&bomb), 7);
        assert!(jpeg_is_progressive(&bomb));
        let img = decode_rgb8(&bomb, 1 << 20).unwrap();
        assert_eq!((img.width, img.height), (100, 100));
        assert!(img.data.iter().all(|&v| v == 128), "not mid-grey");
    }

    #[test]
    fn more_scans_than_the_limit_are_refused_before_decoding() {
        let bomb = progressive_scan_bomb(4072, 1000);
        assert!(bomb.len() < 100_000, "{} bytes", bomb.len());
        let t = Instant::now();
        let e = decode_rgb8(&bomb, 1 << 25).unwrap_err();
        assert_eq!(
            e,
            Error::TooManyScans {
                scans: 1002,
                limit: MAX_JPEG_SCANS
            }
        );
        // Counting 64 KB is microseconds; decoding it would be seconds.
        assert!(
            t.elapsed() < Duration::from_millis(500),
            "{:?}",
            t.elapsed()
        );
        assert!(decode_rgb8(&progressive_scan_bomb(64, MAX_JPEG_SCANS - 2), 1 << 20).is_ok());
    }

    #[test]
    fn a_cancelled_or_expired_decode_is_abandoned() {
        // Under the scan limit, but seconds of work without a stop.
        let bomb = progressive_scan_bomb(4072, MAX_JPEG_SCANS - 2);
        let expired = Cancel::with_deadline(Some(Instant::now()));
        let e = decode_rgb8_cancellable(&bomb, 1 << 25, &expired).unwrap_err();
        assert_eq!(
            e,
            Error::Abandoned(crate::cancel::StopReason::DeadlinePassed)
        );

        let cancel = Cancel::default();
        let other = cancel.clone();
        let t = Instant::now();
        let stopper = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(50));
            other.cancel();
        });
        let e = decode_rgb8_cancellable(&bomb, 1 << 25, &cancel).unwrap_err();
        let took = t.elapsed();
        stopper.join().unwrap();
        assert_eq!(e, Error::Abandoned(crate::cancel::StopReason::Cancelled));
        assert!(took >= Duration::from_millis(50), "{took:?}");
    }
}
