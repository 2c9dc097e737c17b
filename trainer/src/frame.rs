//! A dataset's frames: its samples grouped by the frame they share, what
//! box features may use of a frame, and decoding a frame from its file,
//! the one way every stage that needs pixels (prepare, onnx-eval, the
//! contact sheet) does it, with the one decode limit.

use std::ops::Range;
use std::path::Path;

use dronedar_core::features::BoxContext;
use dronedar_core::frame::RgbImage;
use dronedar_core::geometry::Intrinsics;

use crate::dataset::LabelledBox;
use crate::error::{Error, Result};

/// Frames larger than this are refused when decoding (16K × 16K).
pub const MAX_PIXELS: u64 = 1 << 28;

/// Reads and decodes the frame at `path` to RGB8: a file that cannot be
/// read is an [`Error::Io`], pixels the core cannot decode (or more than
/// [`MAX_PIXELS`] of them) an [`Error::CoreAt`], both naming the file.
pub fn decode_frame(path: &Path) -> Result<RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    dronedar_core::decode::decode_rgb8(&bytes, MAX_PIXELS).map_err(|e| Error::core(path, e))
}

/// Runs of consecutive samples from the same image (the reader emits a
/// frame's drones together), so each frame is decoded once.
pub(crate) fn frames_of(samples: &[&LabelledBox]) -> Vec<Range<usize>> {
    let mut out: Vec<Range<usize>> = Vec::new();
    for (i, s) in samples.iter().enumerate() {
        match out.last_mut() {
            Some(r) if samples[r.start].image == s.image => r.end = i + 1,
            _ => out.push(i..i + 1),
        }
    }
    out
}

/// What features may use of a sample's frame: its size and, where the
/// metadata (or else `fallback_focal_px`) gives a focal length, a centred
/// pinhole lens.
pub(crate) fn context(s: &LabelledBox, fallback_focal_px: Option<f64>) -> BoxContext {
    BoxContext {
        frame: s.frame,
        intrinsics: s.focal_px.or(fallback_focal_px).map(|f| Intrinsics {
            fx: f,
            fy: f,
            cx: f64::from(s.frame.width) / 2.0,
            cy: f64::from(s.frame.height) / 2.0,
        }),
    }
}
