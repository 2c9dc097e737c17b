//! The camera's last word on a frame: sensor noise and JPEG compression.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// Length of the Gaussian table; a power of two so wrapping is a mask.
const TABLE: usize = 1 << 20;

/// Gaussian sensor noise from a per-flight table read at a random offset
/// per frame: drawing 6 M normals per 1080p frame would cost more than the
/// rest of the frame, and a 1 M-entry table does not repeat visibly.
#[derive(Debug, Clone)]
pub struct SensorNoise {
    table: Vec<f32>,
}

impl SensorNoise {
    pub fn new(rng: &mut impl Rng) -> Self {
        let table = (0..TABLE).map(|_| StandardNormal.sample(rng)).collect();
        Self { table }
    }

    /// Adds noise of standard deviation `sigma` grey levels.
    pub fn apply(&self, frame: &mut [u8], sigma: f32, rng: &mut impl Rng) {
        let offset = rng.random_range(0..TABLE);
        for (i, v) in frame.iter_mut().enumerate() {
            let n = self.table[(offset + i) & (TABLE - 1)] * sigma;
            *v = (f32::from(*v) + n).round().clamp(0.0, 255.0) as u8;
        }
    }
}

/// Encodes packed RGB as JPEG at `quality` (1–100).
pub fn encode_jpeg(rgb: &[u8], width: u32, height: u32, quality: u8) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(rgb.len() / 8);
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality)
        .encode(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

/// Which JPEG encoder a sensor family writes with: the two encoders make
/// different quantisation and chroma choices, as different cameras do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Encoder {
    /// The image crate's baseline encoder (the original generator's).
    ImageCrate,
    /// The jpeg-encoder crate with a chroma subsampling and optionally
    /// progressive scans.
    JpegEncoder {
        sampling: jpeg_encoder::SamplingFactor,
        progressive: bool,
    },
}

impl Encoder {
    pub fn encode(
        self,
        rgb: &[u8],
        width: u32,
        height: u32,
        quality: u8,
    ) -> Result<Vec<u8>, String> {
        match self {
            Encoder::ImageCrate => encode_jpeg(rgb, width, height, quality),
            Encoder::JpegEncoder {
                sampling,
                progressive,
            } => {
                let (w, h) = (
                    u16::try_from(width).map_err(|e| e.to_string())?,
                    u16::try_from(height).map_err(|e| e.to_string())?,
                );
                let mut out = Vec::with_capacity(rgb.len() / 8);
                let mut enc = jpeg_encoder::Encoder::new(&mut out, quality);
                enc.set_sampling_factor(sampling);
                enc.set_progressive(progressive);
                enc.encode(rgb, w, h, jpeg_encoder::ColorType::Rgb)
                    .map_err(|e| e.to_string())?;
                Ok(out)
            }
        }
    }
}

/// Exposure change in stops, applied in (approximately) linear light so
/// that highlights clip as a sensor's do.
pub fn expose(frame: &mut [u8], stops: f32) {
    let gain = stops.exp2();
    let lut: [u8; 256] = std::array::from_fn(|v| {
        let lin = (v as f32 / 255.0).powf(2.2) * gain;
        (lin.min(1.0).powf(1.0 / 2.2) * 255.0).round() as u8
    });
    for v in frame.iter_mut() {
        *v = lut[usize::from(*v)];
    }
}

/// Separable Gaussian blur of packed RGB (optics, and the low-pass half of
/// unsharp masking). Kernel radius 3σ, edges clamped.
pub fn gaussian_blur(frame: &[u8], width: u32, height: u32, sigma: f32) -> Vec<u8> {
    let (w, h) = (width as usize, height as usize);
    let r = (sigma * 3.0).ceil().max(1.0) as isize;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-((i * i) as f32) / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= sum);
    let pass = |src: &[f32], horizontal: bool| -> Vec<f32> {
        let mut out = vec![0f32; src.len()];
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    let mut acc = 0.0;
                    for (j, kv) in k.iter().enumerate() {
                        let d = j as isize - r;
                        let (sx, sy) = if horizontal {
                            ((x as isize + d).clamp(0, w as isize - 1) as usize, y)
                        } else {
                            (x, (y as isize + d).clamp(0, h as isize - 1) as usize)
                        };
                        acc += kv * src[(sy * w + sx) * 3 + c];
                    }
                    out[(y * w + x) * 3 + c] = acc;
                }
            }
        }
        out
    };
    let src: Vec<f32> = frame.iter().map(|&v| f32::from(v)).collect();
    let out = pass(&pass(&src, true), false);
    out.iter()
        .map(|v| v.round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// In-camera sharpening: `v + amount · (v − blur(v))`, which rings around
/// edges (and amplifies noise) as cheap cameras do.
pub fn unsharp(frame: &mut [u8], width: u32, height: u32, amount: f32) {
    let low = gaussian_blur(frame, width, height, 1.0);
    for (v, l) in frame.iter_mut().zip(low) {
        let s = f32::from(*v) + amount * (f32::from(*v) - f32::from(l));
        *v = s.round().clamp(0.0, 255.0) as u8;
    }
}

/// Camera shake over the exposure (a linear blur of the whole frame along
/// `(dx, dy)` pixels) and rolling-shutter wobble (each row shifted sideways
/// by `wobble_px · sin(2π·y/period + phase)` as a vibrating mast does).
pub fn shake(
    frame: &[u8],
    width: u32,
    height: u32,
    motion: (f64, f64),
    wobble_px: f64,
    wobble_period_rows: f64,
    wobble_phase: f64,
) -> Vec<u8> {
    let (w, h) = (width as usize, height as usize);
    let taps = motion.0.hypot(motion.1).ceil().max(1.0) as usize + 1;
    let mut out = vec![0u8; frame.len()];
    for y in 0..h {
        let shift = wobble_px
            * (std::f64::consts::TAU * y as f64 / wobble_period_rows + wobble_phase).sin();
        for x in 0..w {
            let mut acc = [0f64; 3];
            for t in 0..taps {
                let f = t as f64 / (taps - 1) as f64 - 0.5;
                let sx = (x as f64 + shift + motion.0 * f)
                    .round()
                    .clamp(0.0, w as f64 - 1.0);
                let sy = (y as f64 + motion.1 * f).round().clamp(0.0, h as f64 - 1.0);
                let o = (sy as usize * w + sx as usize) * 3;
                for c in 0..3 {
                    acc[c] += f64::from(frame[o + c]);
                }
            }
            let o = (y * w + x) * 3;
            for c in 0..3 {
                out[o + c] = (acc[c] / taps as f64).round() as u8;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exposure_clips_highlights_and_keeps_black() {
        let mut f = vec![0u8, 128, 200, 255];
        expose(&mut f, 2.0);
        assert_eq!(f[0], 0);
        assert!(f[1] > 160 && f[2] == 255 && f[3] == 255, "{f:?}");
        let mut g = vec![0u8, 128, 255];
        expose(&mut g, -2.0);
        assert!(g[1] < 90 && g[2] < 150, "{g:?}");
    }

    #[test]
    fn blur_keeps_flat_fields_and_spreads_a_point() {
        let (w, h) = (9u32, 9u32);
        let mut f = vec![100u8; (w * h * 3) as usize];
        let flat = gaussian_blur(&f, w, h, 1.0);
        assert!(flat.iter().all(|&v| v == 100));
        f[(4 * 9 + 4) * 3] = 255;
        let b = gaussian_blur(&f, w, h, 1.0);
        assert!(b[(4 * 9 + 4) * 3] < 255 && b[(4 * 9 + 5) * 3] > 100);
        let s = shake(&f, w, h, (4.0, 0.0), 0.0, 100.0, 0.0);
        assert!(s[(4 * 9 + 4) * 3] < 255 && s[(4 * 9 + 6) * 3] > 100);
    }

    #[test]
    fn both_encoders_write_decodable_jpegs_of_the_frame_size() {
        let (w, h) = (48u32, 32u32);
        let f: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
        for enc in [
            Encoder::ImageCrate,
            Encoder::JpegEncoder {
                sampling: jpeg_encoder::SamplingFactor::R_4_2_2,
                progressive: true,
            },
        ] {
            let jpeg = enc.encode(&f, w, h, 40).unwrap();
            let img = image::load_from_memory(&jpeg).unwrap();
            assert_eq!((img.width(), img.height()), (w, h));
        }
    }
}
