//! Crops: cut the box's pixels, resize them to the model's square input, and
//! normalise them into a caller-provided slice of the batch tensor.
//!
//! Resizing is split from normalising so that the trainer can cache the u8
//! crop (what [`Cropper::crop_resize_u8`] writes) and normalise at training
//! time with [`normalize_into`], while the server does both per request: the
//! same two functions, so cache and live path cannot drift apart.

use fast_image_resize::images::{Image, ImageRef};
use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};

use crate::error::{Error, Result};
use crate::frame::{FrameView, PixelFormat};
use crate::geometry::PixelRect;

/// ImageNet channel means (RGB), applied after scaling to [0, 1].
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Number of f32 values of one normalised `3×size×size` crop.
pub const fn crop_len(size: u32) -> usize {
    3 * size as usize * size as usize
}

/// Reusable cropping state: the resampler's buffers and the contiguous copy of
/// the crop region. One per thread; reusing it avoids per-crop allocations.
#[derive(Default)]
pub struct Cropper {
    resizer: Resizer,
    region: Vec<u8>,
}

impl std::fmt::Debug for Cropper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Cropper").finish_non_exhaustive()
    }
}

impl Cropper {
    pub fn new() -> Self {
        Self::default()
    }

    /// Cuts `rect` out of `src` (which must contain it), converts it to RGB
    /// and resizes it to `size`×`size` with antialiased bilinear convolution,
    /// the filter Pillow's `resize(BILINEAR)` uses, stretching (no
    /// letterbox). `out` receives `size·size·3` bytes, row-major RGB.
    pub fn crop_resize_u8(
        &mut self,
        src: &FrameView<'_>,
        rect: PixelRect,
        size: u32,
        out: &mut [u8],
    ) -> Result<()> {
        let need = crop_len(size);
        if out.len() != need || size == 0 {
            return Err(Error::BufferSize {
                need,
                got: out.len(),
            });
        }
        if rect.width == 0
            || rect.height == 0
            || u64::from(rect.x) + u64::from(rect.width) > u64::from(src.width())
            || u64::from(rect.y) + u64::from(rect.height) > u64::from(src.height())
        {
            return Err(Error::Resize(format!(
                "rectangle {rect:?} is not inside the {}×{} image",
                src.width(),
                src.height()
            )));
        }
        // Copy the region contiguously as RGB: the resampler wants packed
        // rows, and the copy doubles as the pixel-format conversion. Crops are
        // small next to frames, so this costs little.
        self.region.clear();
        self.region
            .reserve(crop_len(1) * rect.width as usize * rect.height as usize);
        for y in rect.y..rect.y + rect.height {
            let row = src.row_span(y, rect.x, rect.width);
            match src.format() {
                PixelFormat::Rgb8 => self.region.extend_from_slice(row),
                PixelFormat::Bgr8 => {
                    for px in row.chunks_exact(3) {
                        self.region.extend_from_slice(&[px[2], px[1], px[0]]);
                    }
                }
                PixelFormat::Gray8 => {
                    for &g in row {
                        self.region.extend_from_slice(&[g, g, g]);
                    }
                }
            }
        }
        let src_img = ImageRef::new(rect.width, rect.height, &self.region, PixelType::U8x3)
            .map_err(|e| Error::Resize(e.to_string()))?;
        let mut dst = Image::from_slice_u8(size, size, out, PixelType::U8x3)
            .map_err(|e| Error::Resize(e.to_string()))?;
        let options = ResizeOptions::new().resize_alg(ResizeAlg::Convolution(FilterType::Bilinear));
        self.resizer
            .resize(&src_img, &mut dst, &options)
            .map_err(|e| Error::Resize(e.to_string()))
    }
}

/// Turns a `size×size` RGB u8 crop into the model's NCHW f32 layout for one
/// sample: scale to [0, 1], subtract the ImageNet mean, divide by its std.
/// `out` must hold `3·size·size` values (one sample's slot in the batch).
pub fn normalize_into(rgb: &[u8], size: u32, out: &mut [f32]) -> Result<()> {
    let plane = size as usize * size as usize;
    if rgb.len() != 3 * plane {
        return Err(Error::BufferSize {
            need: 3 * plane,
            got: rgb.len(),
        });
    }
    if out.len() != 3 * plane {
        return Err(Error::BufferSize {
            need: 3 * plane,
            got: out.len(),
        });
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { normalize_planes_avx2(rgb, plane, out) };
        return Ok(());
    }
    normalize_planes(rgb, plane, out);
    Ok(())
}

/// [`normalize_planes`] compiled for AVX2. The baseline x86-64 build
/// leaves the RGB-to-planes loop scalar (45 µs for a 220² crop here);
/// with AVX2 the compiler vectorises it (13 µs). Rust never contracts
/// `v·a + c` into an FMA, so both give the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn normalize_planes_avx2(rgb: &[u8], plane: usize, out: &mut [f32]) {
    normalize_planes(rgb, plane, out);
}

/// The normalisation itself, on checked lengths: `rgb` is `3·plane` bytes
/// (HWC), `out` `3·plane` values (CHW).
#[inline(always)]
fn normalize_planes(rgb: &[u8], plane: usize, out: &mut [f32]) {
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    // Precomputed affine per channel: (v/255 − mean)/std = v·a + c.
    let a: [f32; 3] = std::array::from_fn(|c| 1.0 / (255.0 * IMAGENET_STD[c]));
    let c: [f32; 3] = std::array::from_fn(|c| -IMAGENET_MEAN[c] / IMAGENET_STD[c]);
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        r[i] = f32::from(px[0]) * a[0] + c[0];
        g[i] = f32::from(px[1]) * a[1] + c[1];
        b[i] = f32::from(px[2]) * a[2] + c[2];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dispatched_normalisation_gives_the_portable_bits() {
        // Every byte value in every channel, at a size whose plane is not a
        // multiple of any vector width.
        let size = 37u32;
        let plane = (size * size) as usize;
        let rgb: Vec<u8> = (0..3 * plane).map(|i| (i * 7 % 256) as u8).collect();
        let mut dispatched = vec![0.0f32; 3 * plane];
        let mut portable = vec![0.0f32; 3 * plane];
        normalize_into(&rgb, size, &mut dispatched).unwrap();
        normalize_planes(&rgb, plane, &mut portable);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&dispatched), bits(&portable));
    }

    /// Pillow's antialiased bilinear resampling of one axis, written
    /// independently of fast_image_resize: output pixel centre maps to
    /// `(i + 0.5)·scale`, the triangle filter's support widens by the scale
    /// when downsampling, and the weights are normalised to sum to 1.
    fn reference_resample_1d(src: &[f64], out_len: usize) -> Vec<f64> {
        let scale = src.len() as f64 / out_len as f64;
        let filter_scale = scale.max(1.0);
        let support = filter_scale; // bilinear support is 1 before scaling
        (0..out_len)
            .map(|i| {
                let center = (i as f64 + 0.5) * scale;
                let lo = (center - support).floor().max(0.0) as usize;
                let hi = ((center + support).ceil() as usize).min(src.len());
                let (mut acc, mut wsum) = (0.0, 0.0);
                for (j, &v) in src.iter().enumerate().take(hi).skip(lo) {
                    let x = ((j as f64 + 0.5 - center) / filter_scale).abs();
                    let w = (1.0 - x).max(0.0);
                    acc += w * v;
                    wsum += w;
                }
                acc / wsum
            })
            .collect()
    }

    fn gray_row_image(values: &[u8]) -> Vec<u8> {
        values.iter().flat_map(|&v| [v, v, v]).collect()
    }

    #[test]
    fn halving_matches_hand_derived_weights() {
        // Downscaling 8 → 4 by 2: interior weights are 1/8, 3/8, 3/8, 1/8
        // over the four nearest input pixels; at the edges the weights that
        // fall outside are dropped and the rest renormalised (3/7, 3/7, 1/7).
        let row = [0u8, 80, 160, 240, 0, 80, 160, 240];
        let src: Vec<u8> = (0..8).flat_map(|_| gray_row_image(&row)).collect();
        let view = FrameView::rgb8(&src, 8, 8).unwrap();
        let mut out = vec![0u8; crop_len(4)];
        let mut c = Cropper::new();
        // Rows are identical, so the vertical pass is the identity and each
        // output row is the 1-D resample derived above.
        c.crop_resize_u8(&view, PixelRect::full(8, 8), 4, &mut out)
            .unwrap();
        let first_row: Vec<u8> = out[..12].chunks(3).map(|p| p[0]).collect();
        // Pixel 0: (3·0 + 3·80 + 1·160)/7 = 57.14 (one tap falls off the edge).
        let p1 = (80.0 + 3.0 * 160.0 + 3.0 * 240.0 + 0.0) / 8.0; // 160
        let p2 = (240.0 + 3.0 * 0.0 + 3.0 * 80.0 + 160.0) / 8.0; // 80
        let p3 = (80.0 + 3.0 * 160.0 + 3.0 * 240.0) / 7.0; // 182.86
        let expected = [400.0_f64 / 7.0, p1, p2, p3];
        for (got, want) in first_row.iter().zip(expected) {
            assert!(
                (f64::from(*got) - want).abs() <= 1.0,
                "{first_row:?} vs {expected:?}"
            );
        }
    }

    #[test]
    fn arbitrary_resizes_match_reference_within_one_level() {
        // Separable test image: value depends on x only, so every output row
        // must equal the 1-D reference of the source row.
        for (w, size) in [(37u32, 11u32), (5, 23), (64, 64), (3, 1), (1, 9), (220, 7)] {
            let row: Vec<u8> = (0..w).map(|x| ((x * 97 + 13) % 256) as u8).collect();
            let src: Vec<u8> = (0..w).flat_map(|_| gray_row_image(&row)).collect();
            let view = FrameView::rgb8(&src, w, w).unwrap();
            let mut out = vec![0u8; crop_len(size)];
            Cropper::new()
                .crop_resize_u8(&view, PixelRect::full(w, w), size, &mut out)
                .unwrap();
            let reference = reference_resample_1d(
                &row.iter().map(|&v| f64::from(v)).collect::<Vec<_>>(),
                size as usize,
            );
            for y in 0..size as usize {
                for x in 0..size as usize {
                    let got = f64::from(out[(y * size as usize + x) * 3]);
                    assert!(
                        (got - reference[x]).abs() <= 1.0,
                        "w={w} size={size} ({x},{y}): {got} vs {}",
                        reference[x]
                    );
                }
            }
        }
    }

    #[test]
    fn crop_takes_only_the_rectangle_and_converts_formats() {
        // 6×4 BGR image whose pixel (x, y) is (b, g, r) = (x, y, 100).
        let mut bgr = Vec::new();
        for y in 0..4u8 {
            for x in 0..6u8 {
                bgr.extend_from_slice(&[x, y, 100]);
            }
        }
        let view = FrameView::new(&bgr, 6, 4, PixelFormat::Bgr8, 0).unwrap();
        let mut out = vec![0u8; crop_len(1)];
        // A 1×1 rectangle at (4, 2) resized to 1×1 is that pixel, as RGB.
        Cropper::new()
            .crop_resize_u8(
                &view,
                PixelRect {
                    x: 4,
                    y: 2,
                    width: 1,
                    height: 1,
                },
                1,
                &mut out,
            )
            .unwrap();
        assert_eq!(out, vec![100, 2, 4]);

        // Gray replicates into three channels; a constant image stays constant.
        let gray = vec![42u8; 9 * 9];
        let view = FrameView::new(&gray, 9, 9, PixelFormat::Gray8, 0).unwrap();
        let mut out = vec![0u8; crop_len(5)];
        Cropper::new()
            .crop_resize_u8(
                &view,
                PixelRect {
                    x: 2,
                    y: 1,
                    width: 7,
                    height: 3,
                },
                5,
                &mut out,
            )
            .unwrap();
        assert!(out.iter().all(|&v| v == 42));
    }

    #[test]
    fn padded_stride_is_respected() {
        // 2×2 RGB with a 4-byte pad per row filled with 255 that must not leak in.
        let data = [
            10, 10, 10, 20, 20, 20, 255, 255, 255, 255, //
            30, 30, 30, 40, 40, 40,
        ];
        let view = FrameView::new(&data, 2, 2, PixelFormat::Rgb8, 10).unwrap();
        let mut out = vec![0u8; crop_len(2)];
        Cropper::new()
            .crop_resize_u8(&view, PixelRect::full(2, 2), 2, &mut out)
            .unwrap();
        assert_eq!(out, vec![10, 10, 10, 20, 20, 20, 30, 30, 30, 40, 40, 40]);
    }

    #[test]
    fn rect_outside_or_bad_buffer_is_an_error() {
        let data = vec![0u8; 4 * 4 * 3];
        let view = FrameView::rgb8(&data, 4, 4).unwrap();
        let mut out = vec![0u8; crop_len(2)];
        let mut c = Cropper::new();
        let r = PixelRect {
            x: 3,
            y: 0,
            width: 2,
            height: 1,
        };
        assert!(c.crop_resize_u8(&view, r, 2, &mut out).is_err());
        let mut short = vec![0u8; 5];
        assert!(matches!(
            c.crop_resize_u8(&view, PixelRect::full(4, 4), 2, &mut short),
            Err(Error::BufferSize { need: 12, got: 5 })
        ));
    }

    #[test]
    fn normalisation_is_imagenet_chw() {
        // 1×1 crop (R, G, B) = (255, 0, 124).
        let mut out = [0f32; 3];
        normalize_into(&[255, 0, 124], 1, &mut out).unwrap();
        let want = [
            (1.0 - 0.485) / 0.229,
            (0.0 - 0.456) / 0.224,
            (124.0 / 255.0 - 0.406) / 0.225,
        ];
        for (o, w) in out.iter().zip(want) {
            assert!((o - w).abs() < 1e-5, "{out:?} vs {want:?}");
        }
        // Planes are channel-major: 2×2 crop, red plane first.
        let rgb: Vec<u8> = (0..4).flat_map(|i| [i as u8, 100, 200]).collect();
        let mut out = vec![0f32; 12];
        normalize_into(&rgb, 2, &mut out).unwrap();
        assert!((out[1] - (1.0 / 255.0 - 0.485) / 0.229).abs() < 1e-5);
        assert!((out[4] - (100.0 / 255.0 - 0.456) / 0.224).abs() < 1e-5);
        assert!((out[11] - (200.0 / 255.0 - 0.406) / 0.225).abs() < 1e-5);
        assert!(normalize_into(&rgb, 3, &mut out).is_err());
    }
}
