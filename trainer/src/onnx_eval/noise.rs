//! `--box-noise`: how much a model's error grows when the detector's box
//! is off. Each edge moves independently by `u·F·size` (`u` uniform in
//! [−1, 1], size = box width for the x edges, height for the y edges). The
//! `u` of every sample are drawn once from the seed, so every model and the
//! pinhole row see the same boxes at one level, and a larger `F` moves the
//! same edges further in the same direction.

use dronedar_core::geometry::{BoxPx, FrameSize};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};

/// The largest jitter: at 0.5 two edges can meet, beyond it they can cross.
pub const MAX_BOX_NOISE: f64 = 0.5;

/// Seeded unit edge offsets for a list of samples.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxJitter {
    /// `[x_min, x_max, y_min, y_max]` offsets in [−1, 1] per sample.
    unit: Vec<[f64; 4]>,
}

/// Refuses a jitter level outside [0, [`MAX_BOX_NOISE`]].
pub fn check_level(level: f64) -> Result<()> {
    if (0.0..=MAX_BOX_NOISE).contains(&level) {
        Ok(())
    } else {
        Err(Error::Argument(format!(
            "--box-noise {level}: each level must be within [0, {MAX_BOX_NOISE}] \
             (a fraction of the box size)"
        )))
    }
}

impl BoxJitter {
    /// Offsets for `samples` samples from `seed`, in sample order.
    pub fn new(samples: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let unit = (0..samples)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..=1.0)))
            .collect();
        Self { unit }
    }

    /// Sample `i`'s box at jitter `level`. Level 0 is the label's box as it
    /// is (not clamped: the un-jittered row must be the plain evaluation).
    /// Otherwise the moved edges are clamped to the frame, and a box that
    /// became narrower than a pixel is widened to one around its centre.
    pub fn apply(&self, i: usize, bx: &BoxPx, frame: FrameSize, level: f64) -> BoxPx {
        let Some(u) = self.unit.get(i) else {
            return *bx;
        };
        if level == 0.0 {
            return *bx;
        }
        let (x, w) = jitter_span(bx.x_min, bx.width, u[0], u[1], level, frame.width);
        let (y, h) = jitter_span(bx.y_min, bx.height, u[2], u[3], level, frame.height);
        BoxPx {
            x_min: x,
            y_min: y,
            width: w,
            height: h,
        }
    }
}

/// One axis: `(start, length)` after moving both edges and clamping.
fn jitter_span(start: f32, len: f32, u_lo: f64, u_hi: f64, level: f64, limit: u32) -> (f32, f32) {
    let (start, len, limit) = (f64::from(start), f64::from(len), f64::from(limit));
    let lo = (start + u_lo * level * len).clamp(0.0, limit);
    let hi = (start + len + u_hi * level * len).clamp(0.0, limit);
    let (lo, hi) = if hi - lo >= 1.0 {
        (lo, hi)
    } else {
        // max/min rather than clamp: a 1-pixel frame makes both bounds 0.5.
        let centre = ((lo + hi) / 2.0).max(0.5).min(limit - 0.5);
        (centre - 0.5, centre + 0.5)
    };
    (lo as f32, (hi - lo) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> FrameSize {
        FrameSize::new(100, 50).unwrap()
    }

    #[test]
    fn same_seed_same_boxes_and_zero_is_identity() {
        let bx = BoxPx {
            x_min: 40.0,
            y_min: 20.0,
            width: 10.0,
            height: 4.0,
        };
        let (a, b) = (BoxJitter::new(8, 3), BoxJitter::new(8, 3));
        assert_eq!(a, b);
        assert_ne!(a, BoxJitter::new(8, 4));
        assert_eq!(a.apply(2, &bx, frame(), 0.0), bx);
        let j = a.apply(2, &bx, frame(), 0.2);
        assert_ne!(j, bx);
        // Each edge moves by at most F × the box's size on its axis.
        assert!((j.x_min - bx.x_min).abs() <= 2.0 + 1e-4);
        assert!((j.x_min + j.width - 50.0).abs() <= 2.0 + 1e-4);
        assert!((j.y_min - bx.y_min).abs() <= 0.8 + 1e-4);
        assert!((j.y_min + j.height - 24.0).abs() <= 0.8 + 1e-4);
    }

    #[test]
    fn clamped_to_the_frame_and_at_least_a_pixel() {
        let j = BoxJitter {
            unit: vec![[-1.0, 1.0, 1.0, -1.0]],
        };
        // At the frame's corner: the growing x edges are clamped.
        let bx = BoxPx {
            x_min: 0.0,
            y_min: 49.0,
            width: 100.0,
            height: 1.0,
        };
        let out = j.apply(0, &bx, frame(), 0.5);
        assert_eq!((out.x_min, out.width), (0.0, 100.0));
        // The y edges meet (1 px box, both edges moved 0.5 px inwards) and
        // the 1-pixel minimum is restored inside the frame.
        assert_eq!((out.y_min, out.height), (49.0, 1.0));
        assert!(check_level(0.5).is_ok() && check_level(0.0).is_ok());
        for bad in [-0.1, 0.51, f64::NAN] {
            let e = check_level(bad).unwrap_err().to_string();
            assert!(e.contains("--box-noise"), "{e}");
        }
    }
}
