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
