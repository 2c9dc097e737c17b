//! Boxes, frame sizes, intrinsics, and how a float box becomes the integer
//! pixel rectangle that is cropped.

use crate::error::{Error, Result};

/// Size of the full camera frame that box coordinates refer to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameSize {
    pub width: u32,
    pub height: u32,
}

impl FrameSize {
    /// A frame size; both sides must be ≥ 1.
    pub fn new(width: u32, height: u32) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::InvalidFrameSize { width, height });
        }
        Ok(Self { width, height })
    }
}

/// A detector box in full-frame pixel coordinates (origin top-left, y down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxPx {
    pub x_min: f32,
    pub y_min: f32,
    pub width: f32,
    pub height: f32,
}

/// Pinhole intrinsics in pixels of the full frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// An integer pixel rectangle inside a frame, at least 1×1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelRect {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl PixelRect {
    /// The whole of a `width`×`height` image.
    pub fn full(width: u32, height: u32) -> Self {
        Self {
            x: 0,
            y: 0,
            width,
            height,
        }
    }
}

impl BoxPx {
    /// Checks that every value is finite and both sizes are positive.
    pub fn validate(&self) -> Result<()> {
        for (field, value) in [
            ("x_min", self.x_min),
            ("y_min", self.y_min),
            ("width", self.width),
            ("height", self.height),
        ] {
            if !value.is_finite() {
                return Err(Error::NonFiniteBox { field, value });
            }
        }
        for (field, value) in [("width", self.width), ("height", self.height)] {
            if value <= 0.0 {
                return Err(Error::DegenerateBox { field, value });
            }
        }
        Ok(())
    }

    /// The pixel rectangle cropped for this box.
    ///
    /// The reference implementation crops with Pillow, whose `Image.crop`
    /// rounds each edge with Python's `round` (ties to even) before cutting;
    /// doing the same here is what keeps a model trained there servable here.
    /// Unlike Pillow (which pads outside pixels with black) the edges are then
    /// clamped to the frame, and a box that overlaps the frame by less than a
    /// pixel still yields the 1-pixel rectangle it touches.
    pub fn crop_rect(&self, frame: FrameSize) -> Result<PixelRect> {
        self.validate()?;
        let (fw, fh) = (f64::from(frame.width), f64::from(frame.height));
        let x0 = f64::from(self.x_min);
        let y0 = f64::from(self.y_min);
        let x1 = x0 + f64::from(self.width);
        let y1 = y0 + f64::from(self.height);
        if x0 >= fw || y0 >= fh || x1 <= 0.0 || y1 <= 0.0 {
            return Err(Error::BoxOutsideFrame {
                x_min: self.x_min,
                y_min: self.y_min,
                width: self.width,
                height: self.height,
                frame_width: frame.width,
                frame_height: frame.height,
            });
        }
        let (x, width) = edge_span(x0, x1, frame.width);
        let (y, height) = edge_span(y0, y1, frame.height);
        Ok(PixelRect {
            x,
            y,
            width,
            height,
        })
    }
}

/// Rounds one axis' edges like Pillow, clamps them to `0..=limit` and
/// guarantees a span of at least one pixel. `limit` ≥ 1 and the float span
/// overlaps `(0, limit)`, so the casts below are in range.
fn edge_span(lo: f64, hi: f64, limit: u32) -> (u32, u32) {
    let max = f64::from(limit);
    let lo = lo.round_ties_even().clamp(0.0, max - 1.0) as u32;
    let hi = (hi.round_ties_even().clamp(0.0, max) as u32).max(lo + 1);
    (lo, hi - lo)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: u32, h: u32) -> FrameSize {
        FrameSize::new(w, h).expect("valid frame")
    }

    fn bx(x_min: f32, y_min: f32, width: f32, height: f32) -> BoxPx {
        BoxPx {
            x_min,
            y_min,
            width,
            height,
        }
    }

    #[test]
    fn inside_box_rounds_like_pillow() {
        // 10.4 → 10, 10.4 + 20.2 = 30.6 → 31; 4.5 → 4 (ties to even), 4.5 + 3 = 7.5 → 8.
        let r = bx(10.4, 4.5, 20.2, 3.0).crop_rect(frame(100, 50)).unwrap();
        assert_eq!(
            r,
            PixelRect {
                x: 10,
                y: 4,
                width: 21,
                height: 4
            }
        );
    }

    #[test]
    fn partly_outside_box_is_clamped() {
        let r = bx(-5.0, 40.0, 20.0, 30.0)
            .crop_rect(frame(100, 50))
            .unwrap();
        assert_eq!(
            r,
            PixelRect {
                x: 0,
                y: 40,
                width: 15,
                height: 10
            }
        );
        let r = bx(90.0, -10.0, 50.0, 500.0)
            .crop_rect(frame(100, 50))
            .unwrap();
        assert_eq!(
            r,
            PixelRect {
                x: 90,
                y: 0,
                width: 10,
                height: 50
            }
        );
    }

    #[test]
    fn sliver_inside_frame_gives_one_pixel() {
        // Overlaps the last column by 0.3 px: rounding alone would give an empty span.
        let r = bx(99.7, 0.0, 0.4, 0.2).crop_rect(frame(100, 50)).unwrap();
        assert_eq!(
            r,
            PixelRect {
                x: 99,
                y: 0,
                width: 1,
                height: 1
            }
        );
    }

    #[test]
    fn wholly_outside_boxes_are_rejected() {
        for b in [
            bx(100.0, 0.0, 5.0, 5.0),
            bx(-10.0, 0.0, 10.0, 5.0),
            bx(0.0, 50.0, 5.0, 5.0),
            bx(0.0, -6.0, 5.0, 6.0),
        ] {
            assert!(
                matches!(
                    b.crop_rect(frame(100, 50)),
                    Err(Error::BoxOutsideFrame { .. })
                ),
                "{b:?}"
            );
        }
    }

    #[test]
    fn bad_sizes_and_values_are_typed_errors() {
        let f = frame(100, 50);
        assert!(matches!(
            bx(0.0, 0.0, 0.0, 5.0).crop_rect(f),
            Err(Error::DegenerateBox { field: "width", .. })
        ));
        assert!(matches!(
            bx(0.0, 0.0, 5.0, -1.0).crop_rect(f),
            Err(Error::DegenerateBox {
                field: "height",
                ..
            })
        ));
        assert!(matches!(
            bx(f32::NAN, 0.0, 5.0, 5.0).crop_rect(f),
            Err(Error::NonFiniteBox { field: "x_min", .. })
        ));
        assert!(matches!(
            bx(0.0, 0.0, f32::INFINITY, 5.0).crop_rect(f),
            Err(Error::NonFiniteBox { field: "width", .. })
        ));
        assert!(matches!(
            bx(0.0, f32::NEG_INFINITY, 5.0, 5.0).crop_rect(f),
            Err(Error::NonFiniteBox { field: "y_min", .. })
        ));
    }

    #[test]
    fn zero_frame_is_rejected() {
        assert_eq!(
            FrameSize::new(0, 10),
            Err(Error::InvalidFrameSize {
                width: 0,
                height: 10
            })
        );
    }
}
