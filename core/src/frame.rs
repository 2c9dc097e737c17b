//! Borrowed views of pixel buffers in the layouts clients send, validated
//! once so the crop code can index them without further checks.

use crate::error::{Error, Result};

/// Pixel layouts accepted for raw images.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    Rgb8,
    Bgr8,
    Gray8,
}

impl PixelFormat {
    /// Bytes per pixel.
    pub const fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
            PixelFormat::Gray8 => 1,
        }
    }
}

/// A validated, borrowed image: rows of `width` pixels `stride` bytes apart.
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    data: &'a [u8],
    width: u32,
    height: u32,
    stride: usize,
    format: PixelFormat,
}

impl<'a> FrameView<'a> {
    /// Validates the layout. `stride` 0 means tightly packed. The buffer must
    /// hold `stride × (height − 1) + width × bpp` bytes; padding after the
    /// last row is optional, as many capture APIs omit it.
    pub fn new(
        data: &'a [u8],
        width: u32,
        height: u32,
        format: PixelFormat,
        stride: usize,
    ) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::RawLayout(format!(
                "size must be at least 1×1, got {width}×{height}"
            )));
        }
        let row = (width as usize)
            .checked_mul(format.bytes_per_pixel())
            .ok_or_else(|| Error::RawLayout("row size overflows".into()))?;
        let stride = if stride == 0 { row } else { stride };
        if stride < row {
            return Err(Error::RawLayout(format!(
                "row stride {stride} is smaller than width × bytes per pixel = {row}"
            )));
        }
        let need = stride
            .checked_mul(height as usize - 1)
            .and_then(|n| n.checked_add(row))
            .ok_or_else(|| Error::RawLayout("buffer size overflows".into()))?;
        if data.len() < need {
            return Err(Error::RawLayout(format!(
                "buffer holds {} bytes, {need} needed for {width}×{height} with stride {stride}",
                data.len()
            )));
        }
        Ok(Self {
            data,
            width,
            height,
            stride,
            format,
        })
    }

    /// A tightly packed RGB8 view.
    pub fn rgb8(data: &'a [u8], width: u32, height: u32) -> Result<Self> {
        Self::new(data, width, height, PixelFormat::Rgb8, 0)
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    pub fn format(&self) -> PixelFormat {
        self.format
    }

    /// The bytes of pixels `x..x + n` of row `y`. Callers stay within the
    /// validated size (the crop code only asks for clamped rectangles).
    pub(crate) fn row_span(&self, y: u32, x: u32, n: u32) -> &'a [u8] {
        let bpp = self.format.bytes_per_pixel();
        let start = y as usize * self.stride + x as usize * bpp;
        &self.data[start..start + n as usize * bpp]
    }
}

/// An owned, tightly packed RGB8 image (what decoding produces).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl RgbImage {
    /// A view of the whole image.
    pub fn view(&self) -> FrameView<'_> {
        FrameView {
            data: &self.data,
            width: self.width,
            height: self.height,
            stride: self.width as usize * 3,
            format: PixelFormat::Rgb8,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_checks() {
        let buf = vec![0u8; 100];
        assert!(FrameView::new(&buf, 0, 1, PixelFormat::Rgb8, 0).is_err());
        assert!(FrameView::new(&buf, 1, 0, PixelFormat::Rgb8, 0).is_err());
        // 5×6 RGB packed = 90 bytes: fits.
        assert!(FrameView::new(&buf, 5, 6, PixelFormat::Rgb8, 0).is_ok());
        // 5×7 needs 105.
        assert!(FrameView::new(&buf, 5, 7, PixelFormat::Rgb8, 0).is_err());
        // Stride smaller than a row.
        let e = FrameView::new(&buf, 5, 2, PixelFormat::Rgb8, 14).unwrap_err();
        assert!(e.to_string().contains("stride 14"), "{e}");
        // Stride 20, 5 rows: 20 × 4 + 15 = 95 ≤ 100 (no padding after the last row).
        assert!(FrameView::new(&buf, 5, 5, PixelFormat::Bgr8, 20).is_ok());
        assert!(FrameView::new(&buf, 5, 6, PixelFormat::Bgr8, 20).is_err());
        // Gray: 100 bytes is 10×10.
        assert!(FrameView::new(&buf, 10, 10, PixelFormat::Gray8, 0).is_ok());
        // Overflowing declarations are errors, not panics.
        assert!(FrameView::new(&buf, u32::MAX, u32::MAX, PixelFormat::Rgb8, usize::MAX).is_err());
    }
}
