//! Photometric augmentation of cached crops: what a real sensor does to a
//! drone that the generator's training families did not (gain, contrast,
//! optical blur, noise, another JPEG encoder and quality), applied to the
//! u8 crop before the core's normalisation, so the model cannot key its
//! range on one renderer's pixel statistics.
//!
//! It works on the cached `S×S` crop rather than on the frame: decoding
//! and cropping the frame again per sample would cost more than the
//! training step at small `S`. Blur and JPEG at crop scale are not the
//! frame's, but they vary the same statistics (edge sharpness, blocking).

use dronedar_core::decode::decode_rgb8;
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::data::normal;

/// Strengths; each sample draws its own values within them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Photometric {
    /// Gain in `[1 − g, 1 + g]`.
    pub gain: f32,
    /// Contrast about the crop's mean in `[1 − c, 1 + c]`.
    pub contrast: f32,
    /// Probability of a [1 2 1] blur, applied once or twice.
    pub blur_p: f32,
    /// Gaussian noise σ drawn in `[0, noise_max]` (u8 levels).
    pub noise_max: f32,
    /// Probability of a JPEG round trip at a quality in `jpeg_quality`.
    pub jpeg_p: f32,
    pub jpeg_quality: [u8; 2],
    /// Probability of permuting the crop's colour channels (one of the five
    /// non-identity orders). Off by default; `train --colour-swap P`. Why:
    /// a correction that tells a wing from a multirotor by its paint meets
    /// held-out airframes in colours it never saw (issue 30: held-out
    /// multirotors were corrected as wings); with their channels swapped
    /// the training airframes' colours stop naming them, their shapes do not.
    pub colour_swap_p: f32,
}

impl Default for Photometric {
    fn default() -> Self {
        Self {
            gain: 0.35,
            contrast: 0.3,
            blur_p: 0.4,
            noise_max: 10.0,
            jpeg_p: 0.5,
            jpeg_quality: [15, 90],
            colour_swap_p: 0.0,
        }
    }
}

impl Photometric {
    pub fn validate(&self) -> Result<(), String> {
        let unit = |v: f32| (0.0..=1.0).contains(&v);
        if !(unit(self.gain)
            && unit(self.contrast)
            && unit(self.blur_p)
            && unit(self.jpeg_p)
            && unit(self.colour_swap_p))
        {
            return Err(format!(
                "augment gain, contrast, blur_p, jpeg_p and colour_swap_p must be in [0, 1]: \
                 {self:?}"
            ));
        }
        if !(self.noise_max.is_finite() && (0.0..=64.0).contains(&self.noise_max)) {
            return Err(format!(
                "augment noise_max must be in [0, 64], got {}",
                self.noise_max
            ));
        }
        let [lo, hi] = self.jpeg_quality;
        if !(1 <= lo && lo <= hi && hi <= 100) {
            return Err(format!(
                "augment jpeg_quality must be 1 ≤ lo ≤ hi ≤ 100, got {lo}–{hi}"
            ));
        }
        Ok(())
    }

    /// Augments `crop` (`size·size·3` RGB bytes) in place.
    pub fn apply(&self, crop: &mut [u8], size: u32, rng: &mut dyn rand::RngCore) {
        let s = size as usize;
        if crop.len() != s * s * 3 {
            return;
        }
        // Drawn only when enabled, so runs without it keep their draws.
        if self.colour_swap_p > 0.0 && rng.random::<f32>() < self.colour_swap_p {
            const ORDERS: [[usize; 3]; 5] = [[0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
            let order = ORDERS[rng.random_range(0..ORDERS.len())];
            for p in crop.chunks_exact_mut(3) {
                let v = [p[0], p[1], p[2]];
                for (o, &c) in p.iter_mut().zip(&order) {
                    *o = v[c];
                }
            }
        }
        let mut px: Vec<f32> = crop.iter().map(|&v| f32::from(v)).collect();
        let gain = 1.0 + self.gain * rng.random_range(-1.0f32..=1.0);
        let contrast = 1.0 + self.contrast * rng.random_range(-1.0f32..=1.0);
        let mean = px.iter().sum::<f32>() / px.len() as f32;
        for v in &mut px {
            *v = ((*v - mean) * contrast + mean) * gain;
        }
        if rng.random::<f32>() < self.blur_p {
            for _ in 0..rng.random_range(1..=2) {
                blur121(&mut px, s);
            }
        }
        let sigma = self.noise_max * rng.random::<f32>();
        if sigma > 0.0 {
            for v in &mut px {
                *v += sigma * normal(rng);
            }
        }
        for (o, v) in crop.iter_mut().zip(&px) {
            *o = v.round().clamp(0.0, 255.0) as u8;
        }
        if rng.random::<f32>() < self.jpeg_p {
            let [lo, hi] = self.jpeg_quality;
            jpeg_round_trip(crop, size, rng.random_range(lo..=hi));
        }
    }
}

/// Separable [1 2 1]/4 blur, edges clamped.
fn blur121(px: &mut [f32], s: usize) {
    let at = |i: usize, d: isize| (i as isize + d).clamp(0, s as isize - 1) as usize;
    let mut tmp = px.to_vec();
    for y in 0..s {
        for x in 0..s {
            for c in 0..3 {
                let p = |xx: usize| px[(y * s + xx) * 3 + c];
                tmp[(y * s + x) * 3 + c] = 0.25 * p(at(x, -1)) + 0.5 * p(x) + 0.25 * p(at(x, 1));
            }
        }
    }
    for y in 0..s {
        for x in 0..s {
            for c in 0..3 {
                let p = |yy: usize| tmp[(yy * s + x) * 3 + c];
                px[(y * s + x) * 3 + c] = 0.25 * p(at(y, -1)) + 0.5 * p(y) + 0.25 * p(at(y, 1));
            }
        }
    }
}

/// Encodes with `jpeg-encoder` (not the generator's `image` encoder) and
/// decodes with the server's decoder; on any failure the crop stays as it
/// was, since a skipped augmentation is harmless and a training run should
/// not die of one.
fn jpeg_round_trip(crop: &mut [u8], size: u32, quality: u8) {
    let Ok(side) = u16::try_from(size) else {
        return;
    };
    let mut out = Vec::new();
    let enc = jpeg_encoder::Encoder::new(&mut out, quality);
    if enc
        .encode(crop, side, side, jpeg_encoder::ColorType::Rgb)
        .is_err()
    {
        return;
    }
    if let Ok(img) = decode_rgb8(&out, u64::from(size) * u64::from(size))
        && img.data.len() == crop.len()
    {
        crop.copy_from_slice(&img.data);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    fn crop(s: usize) -> Vec<u8> {
        (0..s * s * 3).map(|i| ((i * 7) % 200 + 20) as u8).collect()
    }

    /// Every photometric draw off: a crop comes out as it went in.
    fn all_off() -> Photometric {
        Photometric {
            gain: 0.0,
            contrast: 0.0,
            blur_p: 0.0,
            noise_max: 0.0,
            jpeg_p: 0.0,
            jpeg_quality: [90, 90],
            colour_swap_p: 0.0,
        }
    }

    #[test]
    fn augmentation_changes_pixels_within_its_strengths_and_is_seeded() {
        let base = crop(32);
        let aug = Photometric::default();
        let run = |seed| {
            let mut c = base.clone();
            aug.apply(&mut c, 32, &mut StdRng::seed_from_u64(seed));
            c
        };
        let (a, b) = (run(1), run(1));
        assert_eq!(a, b, "same seed, same augmentation");
        let differs = (0..8).map(run).filter(|c| c != &base).count();
        assert_eq!(differs, 8, "every draw changes the crop");
        // Nothing at all: the identity.
        let off = all_off();
        let mut c = base.clone();
        off.apply(&mut c, 32, &mut StdRng::seed_from_u64(3));
        assert_eq!(c, base);
        // A pure gain of at most 10 % moves the mean by at most ~10 %.
        let gain = Photometric { gain: 0.1, ..off };
        let mean = |c: &[u8]| c.iter().map(|&v| f64::from(v)).sum::<f64>() / c.len() as f64;
        for seed in 0..10 {
            let mut c = base.clone();
            gain.apply(&mut c, 32, &mut StdRng::seed_from_u64(seed));
            let r = mean(&c) / mean(&base);
            assert!((0.89..=1.11).contains(&r), "{r}");
        }
    }

    #[test]
    fn a_colour_swap_permutes_channels_and_keeps_every_pixel_value() {
        let base = crop(16);
        let swap = Photometric {
            colour_swap_p: 1.0,
            ..all_off()
        };
        let sorted = |c: &[u8]| {
            let mut v: Vec<[u8; 3]> = c
                .chunks_exact(3)
                .map(|p| {
                    let mut q = [p[0], p[1], p[2]];
                    q.sort_unstable();
                    q
                })
                .collect();
            v.sort_unstable();
            v
        };
        for seed in 0..6 {
            let mut c = base.clone();
            swap.apply(&mut c, 16, &mut StdRng::seed_from_u64(seed));
            assert_ne!(c, base, "a swap is never the identity");
            assert_eq!(sorted(&c), sorted(&base));
        }
        assert!(
            Photometric {
                colour_swap_p: 1.5,
                ..swap
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn jpeg_round_trip_and_blur_keep_the_crop_recognisable() {
        let base = crop(48);
        let mut c = base.clone();
        jpeg_round_trip(&mut c, 48, 30);
        assert_ne!(c, base);
        let mad = c
            .iter()
            .zip(&base)
            .map(|(&a, &b)| (f64::from(a) - f64::from(b)).abs())
            .sum::<f64>()
            / c.len() as f64;
        assert!(mad < 60.0, "mean abs difference {mad}");
        let mut px: Vec<f32> = vec![0.0; 5 * 5 * 3];
        px[(2 * 5 + 2) * 3] = 16.0;
        blur121(&mut px, 5);
        assert_eq!(px[(2 * 5 + 2) * 3], 4.0);
        assert_eq!(px[(2 * 5 + 1) * 3], 2.0);
        assert_eq!(px.iter().sum::<f32>(), 16.0);
    }

    #[test]
    fn bad_strengths_are_refused() {
        assert!(Photometric::default().validate().is_ok());
        let bad = Photometric {
            jpeg_quality: [50, 20],
            ..Photometric::default()
        };
        assert!(bad.validate().unwrap_err().contains("jpeg_quality"));
        let bad = Photometric {
            gain: 1.5,
            ..Photometric::default()
        };
        assert!(bad.validate().is_err());
    }
}
