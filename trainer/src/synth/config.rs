//! What the generator is asked for ([`SynthConfig`]), and how flights are
//! named and split.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::style::StylePlan;
use crate::dataset::Split;
use crate::error::{Error, Result};

/// Generator settings; `Default` is what `dronedar-train synth` uses.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SynthConfig {
    pub seed: u64,
    pub flights: u32,
    pub frames_per_flight: u32,
    pub width: u32,
    pub height: u32,
    /// When not empty, each flight draws its frame size from this list
    /// instead of using `width`×`height`.
    pub frame_sizes: Vec<(u32, u32)>,
    /// Horizontal field of view, degrees; drawn per flight from
    /// `hfov_deg.0..=hfov_deg.1` (equal ends: one camera for the whole set).
    pub hfov_deg: (f64, f64),
    /// Standard deviation of label-edge jitter, as a fraction of box size.
    pub box_noise: f64,
    /// Fraction of metadata rows written with a NaN distance.
    pub nan_rate: f64,
    /// JPEG quality drawn per frame from this inclusive range.
    pub jpeg_quality: (u8, u8),
    pub fps: f64,
    /// Draw every flight from style families (`None`: the original
    /// generator's one look, byte for byte).
    pub styles: Option<StylePlan>,
    /// Flights of held-out families written under `OUT/shifted/` (needs
    /// `styles`), alternating val and test.
    pub shifted_flights: u32,
    /// Flights of the unseen airframe class (tricopters) with held-out
    /// families, written under `OUT/unseen-class/` (needs `styles`),
    /// alternating val and test.
    pub unseen_class_flights: u32,
    /// Multiplies the camera families' frame sizes (fields of view are
    /// kept): small sets for quick looks and tests.
    pub camera_scale: f64,
    /// With `styles`: every flight (in-distribution and shifted) uses the
    /// camera of `width`/`height`/`frame_sizes`/`hfov_deg` instead of a
    /// camera family, e.g. to test a model on its own training camera.
    pub fixed_camera: bool,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            flights: 40,
            frames_per_flight: 50,
            width: 1920,
            height: 1080,
            frame_sizes: Vec::new(),
            hfov_deg: (50.0, 50.0),
            box_noise: 0.0,
            nan_rate: 0.01,
            jpeg_quality: (60, 95),
            fps: 5.0,
            styles: None,
            shifted_flights: 0,
            unseen_class_flights: 0,
            camera_scale: 1.0,
            fixed_camera: false,
        }
    }
}

impl SynthConfig {
    pub fn validate(&self) -> Result<()> {
        let bad = |m: &str| Err(Error::Argument(m.to_owned()));
        if self.flights == 0 || self.frames_per_flight == 0 {
            return bad("--flights and --frames-per-flight must be ≥ 1");
        }
        let sizes =
            std::iter::once((self.width, self.height)).chain(self.frame_sizes.iter().copied());
        if sizes
            .into_iter()
            .any(|(w, h)| !(64..=8192).contains(&w) || !(64..=8192).contains(&h))
        {
            return bad("frame sides must be within 64..=8192");
        }
        let (lo, hi) = self.hfov_deg;
        if !(lo > 1.0 && hi < 170.0 && lo <= hi) {
            return bad("--hfov-deg must lie within (1, 170) with min ≤ max");
        }
        if !(0.0..=0.5).contains(&self.box_noise) || !(0.0..=1.0).contains(&self.nan_rate) {
            return bad("--box-noise must be in [0, 0.5] and --nan-rate in [0, 1]");
        }
        let (qlo, qhi) = self.jpeg_quality;
        if qlo == 0 || qhi > 100 || qlo > qhi {
            return bad("JPEG quality must be within 1..=100 with min ≤ max");
        }
        if self.fps.is_nan() || self.fps <= 0.0 {
            return bad("--fps must be > 0");
        }
        if self.styles.is_some()
            && !self.fixed_camera
            && (!self.frame_sizes.is_empty() || self.hfov_deg != (50.0, 50.0))
        {
            return bad(
                "with --families the camera family sets frame size and HFOV: drop --sizes/--hfov-deg, or add --fixed-camera to use them for every flight",
            );
        }
        if self.fixed_camera && self.styles.is_none() {
            return bad("--fixed-camera only applies with --families");
        }
        if !(0.05..=1.0).contains(&self.camera_scale) {
            return bad("--camera-scale must be within 0.05..=1");
        }
        if self.shifted_flights > 0 && self.styles.is_none() {
            return bad(
                "--shifted-flights needs --families (the shifted split is made of held-out families)",
            );
        }
        if self.unseen_class_flights > 0 && self.styles.is_none() {
            return bad(
                "--unseen-class-flights needs --families (the unseen class is one of the airframe classes)",
            );
        }
        Ok(())
    }
}

/// Split of flight `k`: a fixed 20-flight pattern, 14 train / 3 val / 3
/// test, with val and test among the first three so small sets have all
/// three splits.
pub fn flight_split(k: u32) -> Split {
    const V: Split = Split::Val;
    const T: Split = Split::Test;
    const R: Split = Split::Train;
    const PATTERN: [Split; 20] = [R, V, T, R, R, R, R, V, R, T, R, R, R, V, R, R, T, R, R, R];
    PATTERN[(k % 20) as usize]
}

/// Date and flight directory names of flight `k` (eight flights a day).
pub fn flight_names(k: u32) -> (String, String) {
    (format!("2025{:04}", 601 + k / 8), format!("flight{k:03}"))
}

/// Date and flight directory names of shifted flight `k`; other dates than
/// the in-distribution flights', so the two never share a name.
pub fn shifted_flight_names(k: u32) -> (String, String) {
    (format!("2025{:04}", 901 + k / 8), format!("shifted{k:03}"))
}

/// Date and flight directory names of unseen-class flight `k`; dates of
/// their own, like the shifted flights'.
pub fn unseen_class_flight_names(k: u32) -> (String, String) {
    (format!("2025{:04}", 1101 + k / 8), format!("unseen{k:03}"))
}

/// The shifted root written beside an in-distribution one.
pub fn shifted_root(out: &Path) -> PathBuf {
    out.join("shifted")
}

/// The unseen-class root written beside an in-distribution one: the
/// airframe class no training or shifted flight draws.
pub fn unseen_class_root(out: &Path) -> PathBuf {
    out.join("unseen-class")
}
