//! Range-scale augmentation: a cached training sample moved farther away.
//!
//! Why: at the generator's range distribution, box size says which airframe
//! it is. The smallest boxes are the smallest airframes (mean span 0.34 m
//! under 4 px, 0.55 m from 40 px), so in distribution the pinhole
//! overshoots them (1.2–2.4 × the true range below 8 px) and a model learns
//! to shorten every tiny box. On airframe families
//! it never saw that is wrong: on the shifted test split the 2.0.0 default
//! answers 0.75–0.82 × the true range for boxes under 8 px, where the
//! pinhole is right (`scripts/error-by-box-size.py`). Showing each airframe
//! at ranges it was not rendered at loosens the tie, so that what moves the
//! correction has to be the airframe's look rather than its size.
//!
//! A sample at range `r` with a `w×h` px box becomes one at `k·r` with a
//! `w/k × h/k` box: its box features are divided by `k` (both feature sets
//! are linear in the box size) and re-derived with the core's code, and its
//! crop, which holds `min(w, S) × min(h, S)` px of detail, is reduced to
//! `w/k × h/k` px and stretched back to `S×S`, as the smaller box's crop
//! would be. Haze and sensor noise at the longer range are not modelled; the
//! photometric augmentation, applied after this, varies both.
//!
//! Measured, it does not do what it was for: retrained with it, the
//! shipped recipe still answers 0.59–0.77 × the true range under 6 px on
//! new airframes, and its figures are within the spread of two seeds of the
//! recipe without it (`docs/default-model/README.md`, "Range-scale
//! augmentation"). It stays an option, off unless asked for.

use image::imageops::{FilterType, resize};
use image::{ImageBuffer, Rgb};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::data::{TrainingSample, set_box_size};
use crate::error::{Error, Result};
use dronedar_core::features::BoxFeatureSet;

/// The shortest longer side a moved box may have, in px: a detector finds
/// nothing much smaller, and below it the crop is one colour.
pub const MIN_SIDE_PX: f32 = 3.0;

/// How often and how far samples are moved.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeScale {
    /// Probability that a training sample is moved.
    pub p: f32,
    /// `k` is drawn log-uniform in `[1, max_factor]`, then capped so that
    /// `k·r` stays within the training split's longest range and the box's
    /// longer side within [`MIN_SIDE_PX`].
    pub max_factor: f32,
}

impl RangeScale {
    pub fn validate(&self) -> std::result::Result<(), String> {
        if !(self.p.is_finite() && (0.0..=1.0).contains(&self.p)) {
            return Err(format!("range_scale p must be in [0, 1], got {}", self.p));
        }
        if !(self.max_factor.is_finite() && (1.0..=16.0).contains(&self.max_factor)) {
            return Err(format!(
                "range_scale max_factor must be in [1, 16], got {}",
                self.max_factor
            ));
        }
        Ok(())
    }

    /// The factor for a sample at `range_ft` with box `box_px` (`[w, h]`),
    /// at most `max_range_ft / range_ft`: 1 when the sample stays.
    pub fn draw(
        &self,
        range_ft: f32,
        box_px: [f32; 2],
        max_range_ft: f32,
        rng: &mut dyn rand::RngCore,
    ) -> f32 {
        if rng.random::<f32>() >= self.p {
            return 1.0;
        }
        let cap = self
            .max_factor
            .min(max_range_ft / range_ft)
            .min(box_px[0].max(box_px[1]) / MIN_SIDE_PX);
        if !(cap.is_finite() && cap > 1.0) {
            return 1.0;
        }
        (rng.random::<f32>() * cap.ln()).exp()
    }

    /// Moves `s` (cropped at `size`² from a `box_px` box) to `k` times its
    /// range, as the module describes; `k = 1` leaves it as it is.
    pub fn apply(
        s: &mut TrainingSample,
        set: BoxFeatureSet,
        box_px: [f32; 2],
        size: u32,
        k: f32,
    ) -> Result<()> {
        if k <= 1.0 {
            return Ok(());
        }
        let (w, h) = (s.features[0] / k, s.features[1] / k);
        set_box_size(set, &mut s.features, w, h)?;
        s.range_ft *= k;
        let side = size as f32;
        let detail = |px: f32| (px / k).round().clamp(1.0, side) as u32;
        let (tw, th) = (detail(box_px[0]), detail(box_px[1]));
        // A box still at least S px each way keeps all the crop's detail.
        if tw >= size && th >= size {
            return Ok(());
        }
        let img = ImageBuffer::<Rgb<u8>, _>::from_raw(size, size, std::mem::take(&mut s.crop))
            .ok_or_else(|| Error::Data(format!("crop is not {size}×{size} RGB")))?;
        let small = resize(&img, tw, th, FilterType::Triangle);
        s.crop = resize(&small, size, size, FilterType::Triangle).into_raw();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    fn sample(s: u32) -> TrainingSample {
        // A checkerboard: all detail, so any loss of resolution shows.
        let crop = (0..s * s)
            .flat_map(|i| {
                let v = if (i % s + i / s).is_multiple_of(2) {
                    230
                } else {
                    20
                };
                [v, v, v]
            })
            .collect();
        TrainingSample {
            crop,
            features: vec![0.02, 0.01, 0.0002, 2.0],
            range_ft: 100.0,
        }
    }

    #[test]
    fn a_moved_sample_is_farther_smaller_and_coarser() {
        let mut s = sample(16);
        RangeScale::apply(&mut s, BoxFeatureSet::AngularSize, [8.0, 4.0], 16, 2.0).unwrap();
        assert_eq!(s.range_ft, 200.0);
        let f = &s.features;
        assert!(
            (f[0] - 0.01).abs() < 1e-7 && (f[1] - 0.005).abs() < 1e-7,
            "{f:?}"
        );
        // Derived features recomputed by the core, not scaled by hand.
        assert!((f[2] - f[0] * f[1]).abs() < 1e-9);
        assert!((f[3] - f[0] / (f[1] + 1e-6)).abs() < 1e-3);
        assert_eq!(s.crop.len(), 16 * 16 * 3);
        // 4×2 px of detail: the checkerboard averages out towards grey.
        let spread = |c: &[u8]| {
            let (lo, hi) = c
                .iter()
                .fold((255u8, 0u8), |(lo, hi), &v| (lo.min(v), hi.max(v)));
            hi - lo
        };
        assert_eq!(spread(&sample(16).crop), 210);
        assert!(spread(&s.crop) < 120, "spread {}", spread(&s.crop));
    }

    #[test]
    fn a_box_larger_than_the_crop_keeps_its_pixels() {
        let mut s = sample(16);
        RangeScale::apply(&mut s, BoxFeatureSet::WhAreaAspect, [80.0, 40.0], 16, 2.0).unwrap();
        assert_eq!(s.crop, sample(16).crop);
        assert_eq!(s.range_ft, 200.0);
        // k = 1 changes nothing at all.
        let mut same = sample(16);
        RangeScale::apply(&mut same, BoxFeatureSet::AngularSize, [8.0, 4.0], 16, 1.0).unwrap();
        assert_eq!(same, sample(16));
    }

    #[test]
    fn factors_stay_within_every_cap_and_are_seeded() {
        let rs = RangeScale {
            p: 1.0,
            max_factor: 4.0,
        };
        let mut rng = StdRng::seed_from_u64(7);
        let ks: Vec<f32> = (0..500)
            .map(|_| rs.draw(100.0, [30.0, 10.0], 600.0, &mut rng))
            .collect();
        assert!(ks.iter().all(|&k| (1.0..=4.0).contains(&k)));
        assert!(ks.iter().any(|&k| k > 3.0) && ks.iter().any(|&k| k < 1.5));
        // The training split's longest range caps k·r.
        assert!((0..200).all(|_| rs.draw(500.0, [30.0, 10.0], 600.0, &mut rng) <= 1.2));
        // So does the smallest box a detector would report.
        assert!((0..200).all(|_| rs.draw(100.0, [6.0, 2.0], 600.0, &mut rng) <= 2.0));
        // Already at the longest range, or tiny: never moved.
        assert_eq!(rs.draw(600.0, [30.0, 10.0], 600.0, &mut rng), 1.0);
        assert_eq!(rs.draw(100.0, [2.0, 1.0], 600.0, &mut rng), 1.0);
        let again: Vec<f32> = {
            let mut rng = StdRng::seed_from_u64(7);
            (0..500)
                .map(|_| rs.draw(100.0, [30.0, 10.0], 600.0, &mut rng))
                .collect()
        };
        assert_eq!(ks, again);
        let never = RangeScale { p: 0.0, ..rs };
        assert!((0..100).all(|_| never.draw(100.0, [30.0, 10.0], 600.0, &mut rng) == 1.0));
    }

    #[test]
    fn bad_settings_are_refused() {
        let ok = RangeScale {
            p: 0.5,
            max_factor: 3.0,
        };
        assert!(ok.validate().is_ok());
        assert!(
            RangeScale { p: 1.5, ..ok }
                .validate()
                .unwrap_err()
                .contains("p")
        );
        assert!(
            RangeScale {
                max_factor: 0.5,
                ..ok
            }
            .validate()
            .unwrap_err()
            .contains("max_factor")
        );
    }
}
