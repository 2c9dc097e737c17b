//! Decoding only the rows of a JPEG that boxes need, through its restart
//! markers.
//!
//! A 4K frame costs ≈ 55 ms to decode whole, more than the model spends on
//! four crops, yet a drone's box covers a few dozen rows. A baseline JPEG
//! written with a restart interval (DRI; surveillance cameras and MJPEG
//! streams use one) is a sequence of independently decodable entropy
//! segments, each covering a fixed run of MCUs, with the DC predictors reset
//! at every RSTn marker. When the segments line up with MCU rows, the rows
//! of a band can be cut out without decoding anything: this module indexes
//! the segments and assembles a small, valid JPEG holding just those rows
//! (the original tables, a SOF with the band's height, the selected segments
//! renumbered RST0..RST7), which the ordinary decoder then decodes.
//!
//! No decoder in the registry does region decoding of this kind, hence the
//! hand-written marker walk; it parses only what it must, and any file it
//! does not fully understand (progressive, several scans, no or misaligned
//! restart interval, a segment count that does not add up) gets `None` and
//! is decoded whole as before.
//!
//! Bands are padded by one MCU row on each side, because chroma upsampling
//! reads the neighbouring rows: the rows a caller asked for are then the
//! same pixels a whole-frame decode gives (tested bit for bit).

use crate::error::{Error, Result};
use crate::jpeg_rows::{self, Band, merge_spans};

/// The restart structure of a baseline, single-scan JPEG.
#[derive(Debug, Clone)]
pub struct RestartIndex<'a> {
    /// DQT and DHT segments, markers included, in file order.
    tables: Vec<&'a [u8]>,
    /// The SOF segment (marker included); its height is patched per band.
    sof: &'a [u8],
    /// The SOS segment (marker included).
    sos: &'a [u8],
    /// Entropy-coded segments between restart markers, in order.
    segments: Vec<&'a [u8]>,
    interval: u16,
    width: u32,
    height: u32,
    mcu_height: u32,
    /// MCU rows per restart segment group: a band starts and ends on these.
    rows_per_unit: u32,
    /// Segments per such group.
    segments_per_unit: usize,
}

fn be16(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_be_bytes([*b.get(at)?, *b.get(at + 1)?]))
}

impl<'a> RestartIndex<'a> {
    /// Indexes `bytes`, or `None` when band decoding does not apply.
    pub fn parse(bytes: &'a [u8]) -> Option<Self> {
        if !bytes.starts_with(&[0xFF, 0xD8]) {
            return None;
        }
        let mut at = 2;
        let (mut tables, mut sof, mut interval) = (Vec::new(), None, 0u16);
        let sos = loop {
            // Markers may be preceded by fill bytes (0xFF).
            while bytes.get(at) == Some(&0xFF) && bytes.get(at + 1) == Some(&0xFF) {
                at += 1;
            }
            if *bytes.get(at)? != 0xFF {
                return None;
            }
            let marker = *bytes.get(at + 1)?;
            let len = usize::from(be16(bytes, at + 2)?);
            if len < 2 {
                return None;
            }
            let seg = bytes.get(at..at + 2 + len)?;
            match marker {
                0xC0 | 0xC1 => sof = Some(seg),
                // Progressive, lossless, arithmetic or hierarchical.
                0xC2 | 0xC3 | 0xC5..=0xC7 | 0xC9..=0xCB | 0xCD..=0xCF | 0xDE => return None,
                0xC4 | 0xDB => tables.push(seg),
                0xDD => interval = be16(seg, 4)?,
                0xDA => break seg,
                // APPn, COM and the like carry nothing the decoder needs.
                _ => {}
            }
            at += 2 + len;
        };
        let sof = sof?;
        if interval == 0 {
            return None;
        }
        let height = u32::from(be16(sof, 5)?);
        let width = u32::from(be16(sof, 7)?);
        let components = usize::from(*sof.get(9)?);
        // One interleaved scan with every component, or nothing.
        if width == 0 || height == 0 || components == 0 || usize::from(*sos.get(4)?) != components {
            return None;
        }
        let (mut h_max, mut v_max) = (1u32, 1u32);
        for c in 0..components {
            let hv = *sof.get(11 + 3 * c)?;
            h_max = h_max.max(u32::from(hv >> 4));
            v_max = v_max.max(u32::from(hv & 15));
        }
        // A single-component scan is not interleaved: its MCU is one block.
        let (mcu_w, mcu_h) = if components == 1 {
            (8, 8)
        } else {
            (8 * h_max, 8 * v_max)
        };
        let mcus_per_row = width.div_ceil(mcu_w);
        let mcu_rows = height.div_ceil(mcu_h);
        let ri = u32::from(interval);
        let (rows_per_unit, segments_per_unit) = if mcus_per_row.is_multiple_of(ri) {
            (1, (mcus_per_row / ri) as usize)
        } else if ri.is_multiple_of(mcus_per_row) {
            (ri / mcus_per_row, 1)
        } else {
            return None;
        };

        // Split the entropy-coded data at RSTn; stop at any other marker.
        let data_start = at + 2 + usize::from(be16(bytes, at + 2)?);
        let mut segments = Vec::new();
        let (mut start, mut i) = (data_start, data_start);
        let mut expect_rst = 0u8;
        loop {
            i += bytes.get(i..)?.iter().position(|&b| b == 0xFF)?;
            let next = *bytes.get(i + 1)?;
            match next {
                0x00 => i += 2,
                0xFF => i += 1,
                0xD0..=0xD7 => {
                    if next - 0xD0 != expect_rst {
                        return None;
                    }
                    expect_rst = (expect_rst + 1) % 8;
                    segments.push(bytes.get(start..i)?);
                    i += 2;
                    start = i;
                }
                0xD9 => {
                    segments.push(bytes.get(start..i)?);
                    break;
                }
                // Another scan or table: not the single-scan layout.
                _ => return None,
            }
        }
        let total_mcus = u64::from(mcus_per_row) * u64::from(mcu_rows);
        if segments.len() as u64 != total_mcus.div_ceil(u64::from(ri)) {
            return None;
        }
        Some(Self {
            tables,
            sof,
            sos,
            segments,
            interval,
            width,
            height,
            mcu_height: mcu_h,
            rows_per_unit,
            segments_per_unit,
        })
    }

    /// Frame width and height from the SOF.
    pub fn dimensions(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Pixel rows per unit of band alignment.
    fn unit_rows(&self) -> u32 {
        self.mcu_height * self.rows_per_unit
    }

    /// The band a request for rows `[y0, y1)` decodes: aligned to restart
    /// units and padded by one MCU row each side (clamped to the frame).
    pub fn band_rows(&self, y0: u32, y1: u32) -> (u32, u32) {
        let unit = self.unit_rows();
        let lo = y0.saturating_sub(self.mcu_height) / unit * unit;
        let hi = y1
            .saturating_add(self.mcu_height)
            .div_ceil(unit)
            .saturating_mul(unit)
            .min(self.height);
        (lo.min(self.height), hi.max(lo.min(self.height)))
    }

    /// The bands that cover every row range in `rows`: each range's
    /// [`band_rows`](Self::band_rows), overlapping or touching ones merged,
    /// in order. Each result can go to [`decode_band`](Self::decode_band).
    pub fn covering_bands(&self, rows: impl IntoIterator<Item = (u32, u32)>) -> Vec<(u32, u32)> {
        merge_spans(rows.into_iter().map(|(y0, y1)| self.band_rows(y0, y1)))
    }

    /// Decodes the band holding rows `[y0, y1)`; the result starts at
    /// `band_rows(y0, y1).0` and may hold more rows than asked for.
    pub fn decode_rows(&self, y0: u32, y1: u32, max_pixels: u64) -> Result<Band> {
        if y0 >= y1 || y1 > self.height {
            return Err(Error::Decode(format!(
                "rows {y0}..{y1} are not inside the {}-row frame",
                self.height
            )));
        }
        let (lo, hi) = self.band_rows(y0, y1);
        self.decode_band(lo, hi, max_pixels)
    }

    /// Decodes rows `[lo, hi)`, which must be a [`band_rows`](Self::band_rows)
    /// result or a union of touching ones (aligned to restart units).
    pub fn decode_band(&self, lo: u32, hi: u32, max_pixels: u64) -> Result<Band> {
        let unit = self.unit_rows();
        if lo >= hi
            || hi > self.height
            || !lo.is_multiple_of(unit)
            || (!hi.is_multiple_of(unit) && hi != self.height)
        {
            return Err(Error::Decode(format!(
                "rows {lo}..{hi} are not a band of the {}-row frame",
                self.height
            )));
        }
        let (u0, u1) = ((lo / unit) as usize, hi.div_ceil(unit) as usize);
        let segs = self
            .segments
            .get(
                u0 * self.segments_per_unit..(u1 * self.segments_per_unit).min(self.segments.len()),
            )
            .ok_or_else(|| Error::Decode("restart segments out of range".into()))?;
        let band_height = hi - lo;
        let size: usize = self.tables.iter().map(|t| t.len()).sum::<usize>()
            + self.sof.len()
            + self.sos.len()
            + segs.iter().map(|s| s.len() + 2).sum::<usize>()
            + 16;
        let mut jpeg = Vec::with_capacity(size);
        jpeg.extend_from_slice(&[0xFF, 0xD8]);
        for t in &self.tables {
            jpeg.extend_from_slice(t);
        }
        let sof_at = jpeg.len();
        jpeg.extend_from_slice(self.sof);
        // The SOF's height field (after marker, length and precision).
        let h = u16::try_from(band_height)
            .map_err(|_| Error::Decode("band taller than a JPEG allows".into()))?;
        jpeg[sof_at + 5..sof_at + 7].copy_from_slice(&h.to_be_bytes());
        jpeg.extend_from_slice(&[0xFF, 0xDD, 0, 4]);
        jpeg.extend_from_slice(&self.interval.to_be_bytes());
        jpeg.extend_from_slice(self.sos);
        for (k, s) in segs.iter().enumerate() {
            if k > 0 {
                jpeg.extend_from_slice(&[0xFF, 0xD0 + ((k - 1) % 8) as u8]);
            }
            jpeg.extend_from_slice(s);
        }
        jpeg.extend_from_slice(&[0xFF, 0xD9]);
        // Bands are cut from baseline files only, which libjpeg decodes.
        let image = jpeg_rows::decode_whole(&jpeg, max_pixels, &Default::default())?
            .ok_or_else(|| Error::Decode("a band libjpeg cannot decode".into()))?;
        if image.height != band_height || image.width != self.width {
            return Err(Error::Decode(format!(
                "band decoded to {}×{}, expected {}×{band_height}",
                image.width, image.height, self.width
            )));
        }
        Ok(Band { y: lo, image })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decode::decode_rgb8;
    use crate::fixtures::test_images::{jpeg_with_restarts, rows};

    #[test]
    fn bands_are_the_rows_of_a_whole_decode_bit_for_bit() {
        let (w, h) = (200u32, 150u32);
        for (interval, quality) in [(13u16, 80u8), (1, 95), (26, 80)] {
            // 200 px at 16-px MCUs is 13 MCUs a row: 13 and 26 align, 1 too.
            let bytes = jpeg_with_restarts(w, h, interval, quality);
            let whole = decode_rgb8(&bytes, 1 << 20).unwrap();
            let index = RestartIndex::parse(&bytes).expect("restart markers found");
            assert_eq!(index.dimensions(), (w, h));
            for (y0, y1) in [(0, 1), (37, 52), (61, 62), (140, 150), (0, 150)] {
                let band = index.decode_rows(y0, y1, 1 << 20).unwrap();
                assert!(band.y <= y0 && band.y + band.image.height >= y1);
                assert_eq!(
                    rows(&band.image, y0 - band.y, y1 - band.y),
                    rows(&whole, y0, y1),
                    "interval {interval}, rows {y0}..{y1}"
                );
            }
        }
    }

    #[test]
    fn files_it_cannot_band_are_left_to_the_whole_decoder() {
        // No restart interval.
        assert!(RestartIndex::parse(&jpeg_with_restarts(64, 48, 0, 80)).is_none());
        // An interval that straddles rows (64 px = 4 MCUs a row; 3 does not fit).
        assert!(RestartIndex::parse(&jpeg_with_restarts(64, 48, 3, 80)).is_none());
        // Not a JPEG, truncated, empty.
        let good = jpeg_with_restarts(64, 48, 4, 80);
        assert!(RestartIndex::parse(b"\x89PNG\r\n\x1a\n").is_none());
        assert!(RestartIndex::parse(&good[..good.len() / 2]).is_none());
        assert!(RestartIndex::parse(&[]).is_none());
        assert!(RestartIndex::parse(&good).is_some());
    }

    #[test]
    fn a_corrupt_segment_is_an_error_not_a_panic() {
        let mut bytes = jpeg_with_restarts(64, 48, 4, 80);
        let index = RestartIndex::parse(&bytes).unwrap();
        let n = index.segments.len();
        drop(index);
        // Garbage inside the entropy data (no 0xFF, so markers stay put).
        let len = bytes.len();
        for b in &mut bytes[len - 60..len - 10] {
            if *b != 0xFF && *b != 0x00 {
                *b = 0x5A;
            }
        }
        if let Some(index) = RestartIndex::parse(&bytes) {
            assert_eq!(index.segments.len(), n);
            for y in [0, 20, 40] {
                let _ = index.decode_rows(y, y + 4, 1 << 20);
            }
        }
        let good = jpeg_with_restarts(64, 48, 4, 80);
        let index = RestartIndex::parse(&good).unwrap();
        assert!(index.decode_rows(60, 70, 1 << 20).is_err());
        assert!(index.decode_band(3, 16, 1 << 20).is_err(), "unaligned");
        assert!(index.decode_band(16, 16, 1 << 20).is_err(), "empty");
        assert!(matches!(
            index.decode_rows(0, 48, 10),
            Err(Error::TooManyPixels { .. })
        ));
    }
}
