//! One model input sample: a detection becomes its normalised crop and its
//! box features, written straight into the caller's batch slots.

use crate::contract::ModelContract;
use crate::crop::{Cropper, crop_len, normalize_into};
use crate::error::{Error, Result};
use crate::features::{BoxContext, BoxFeatureSet};
use crate::frame::FrameView;
use crate::geometry::{BoxPx, PixelRect};

/// The model's input geometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputSpec {
    /// Side of the square crop.
    pub size: u32,
    pub box_features: BoxFeatureSet,
}

impl InputSpec {
    /// f32 values of one crop slot.
    pub const fn crop_len(&self) -> usize {
        crop_len(self.size)
    }

    /// f32 values of one box-feature slot.
    pub const fn feature_len(&self) -> usize {
        self.box_features.dim()
    }
}

impl From<&ModelContract> for InputSpec {
    fn from(c: &ModelContract) -> Self {
        Self {
            size: c.input_size,
            box_features: c.box_features,
        }
    }
}

/// Where the crop's pixels come from.
#[derive(Debug, Clone, Copy)]
pub enum CropSource<'a> {
    /// The full frame: the box is cut out of it.
    Frame(FrameView<'a>),
    /// The caller already cut the box: the whole image is the crop.
    PreCut(FrameView<'a>),
    /// Rows `top..top + view.height()` of the frame (a band decoded from a
    /// JPEG's restart segments); the box's crop must lie inside them.
    Rows { view: FrameView<'a>, top: u32 },
}

/// Scratch buffers reused across samples (one per worker thread).
#[derive(Debug, Default)]
pub struct Preprocessor {
    cropper: Cropper,
    resized: Vec<u8>,
}

impl Preprocessor {
    pub fn new() -> Self {
        Self::default()
    }

    /// Writes one sample: the box's crop, resized and normalised, into
    /// `crop_out` (`spec.crop_len()` values) and its features into
    /// `features_out` (`spec.feature_len()` values). Errors are per
    /// detection: the caller reports them on that detection alone.
    pub fn prepare(
        &mut self,
        spec: &InputSpec,
        source: CropSource<'_>,
        bx: &BoxPx,
        ctx: &BoxContext,
        crop_out: &mut [f32],
        features_out: &mut [f32],
    ) -> Result<()> {
        if crop_out.len() != spec.crop_len() {
            return Err(Error::BufferSize {
                need: spec.crop_len(),
                got: crop_out.len(),
            });
        }
        let mut resized = std::mem::take(&mut self.resized);
        resized.resize(spec.crop_len(), 0);
        let result = self
            .prepare_u8(spec, source, bx, ctx, &mut resized, features_out)
            .and_then(|()| normalize_into(&resized, spec.size, crop_out));
        self.resized = resized;
        result
    }

    /// Everything of [`prepare`](Self::prepare) that can fail, stopping
    /// before normalisation: the resized crop as `size·size·3` RGB bytes
    /// (HWC) in `crop_out`, the features in `features_out`. The server uses
    /// it so that a queued crop holds a quarter of the bytes and is
    /// normalised by [`normalize_into`] straight into its batch row.
    pub fn prepare_u8(
        &mut self,
        spec: &InputSpec,
        source: CropSource<'_>,
        bx: &BoxPx,
        ctx: &BoxContext,
        crop_out: &mut [u8],
        features_out: &mut [f32],
    ) -> Result<()> {
        // Validate the box against the frame first, for both sources, so a
        // pre-cut crop of an impossible box is rejected the same way.
        let rect = bx.crop_rect(ctx.frame)?;
        spec.box_features.compute_into(bx, ctx, features_out)?;
        let (view, rect) = match source {
            CropSource::Frame(v) => (v, rect),
            CropSource::PreCut(v) => (v, PixelRect::full(v.width(), v.height())),
            CropSource::Rows { view, top } => {
                let bottom = u64::from(top) + u64::from(view.height());
                if rect.y < top || u64::from(rect.y) + u64::from(rect.height) > bottom {
                    return Err(Error::Resize(format!(
                        "crop rows {}..{} are not in the decoded rows {top}..{bottom}",
                        rect.y,
                        rect.y + rect.height
                    )));
                }
                (
                    view,
                    PixelRect {
                        y: rect.y - top,
                        ..rect
                    },
                )
            }
        };
        self.cropper
            .crop_resize_u8(&view, rect, spec.size, crop_out)
    }

    /// The u8 crop only (what the trainer caches).
    pub fn crop_u8(
        &mut self,
        size: u32,
        frame: &FrameView<'_>,
        bx: &BoxPx,
        ctx: &BoxContext,
        out: &mut [u8],
    ) -> Result<()> {
        let rect = bx.crop_rect(ctx.frame)?;
        self.cropper.crop_resize_u8(frame, rect, size, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::FrameSize;

    #[test]
    fn frame_and_precut_sources_agree() {
        // A frame with a gradient; cutting the box ourselves and sending it
        // pre-cut must give the same sample as cutting it from the frame.
        let (w, h) = (40u32, 30u32);
        let frame: Vec<u8> = (0..w * h)
            .flat_map(|i| [(i % 251) as u8, (i * 7 % 256) as u8, (i / 5 % 256) as u8])
            .collect();
        let view = FrameView::rgb8(&frame, w, h).unwrap();
        let bx = BoxPx {
            x_min: 10.0,
            y_min: 5.0,
            width: 12.0,
            height: 9.0,
        };
        let ctx = BoxContext {
            frame: FrameSize::new(w, h).unwrap(),
            intrinsics: None,
        };
        let spec = InputSpec {
            size: 16,
            box_features: BoxFeatureSet::WhAreaAspect,
        };
        let mut cut = Vec::new();
        for y in 5..14 {
            let s = ((y * w + 10) * 3) as usize;
            cut.extend_from_slice(&frame[s..s + 12 * 3]);
        }
        let cut_view = FrameView::rgb8(&cut, 12, 9).unwrap();
        let mut p = Preprocessor::new();
        let (mut a, mut fa) = (vec![0.0; spec.crop_len()], vec![0.0; 4]);
        let (mut b, mut fb) = (vec![0.0; spec.crop_len()], vec![0.0; 4]);
        p.prepare(&spec, CropSource::Frame(view), &bx, &ctx, &mut a, &mut fa)
            .unwrap();
        p.prepare(
            &spec,
            CropSource::PreCut(cut_view),
            &bx,
            &ctx,
            &mut b,
            &mut fb,
        )
        .unwrap();
        assert_eq!(a, b);
        assert_eq!(fa, fb);
        assert_eq!(fa[0], 12.0 / 40.0);
    }

    #[test]
    fn prepare_is_prepare_u8_then_normalize() {
        let (w, h) = (23u32, 17u32);
        let frame: Vec<u8> = (0..w * h * 3).map(|i| (i * 13 % 256) as u8).collect();
        let view = FrameView::rgb8(&frame, w, h).unwrap();
        let bx = BoxPx {
            x_min: 3.5,
            y_min: 2.25,
            width: 11.0,
            height: 7.5,
        };
        let ctx = BoxContext {
            frame: FrameSize::new(w, h).unwrap(),
            intrinsics: None,
        };
        let spec = InputSpec {
            size: 9,
            box_features: BoxFeatureSet::WhAreaAspect,
        };
        let mut p = Preprocessor::new();
        let (mut direct, mut fa) = (vec![0.0; spec.crop_len()], vec![0.0; 4]);
        p.prepare(
            &spec,
            CropSource::Frame(view),
            &bx,
            &ctx,
            &mut direct,
            &mut fa,
        )
        .unwrap();
        let (mut bytes, mut fb) = (vec![0u8; spec.crop_len()], vec![0.0; 4]);
        p.prepare_u8(
            &spec,
            CropSource::Frame(view),
            &bx,
            &ctx,
            &mut bytes,
            &mut fb,
        )
        .unwrap();
        let mut staged = vec![0.0; spec.crop_len()];
        normalize_into(&bytes, spec.size, &mut staged).unwrap();
        assert_eq!(direct, staged);
        assert_eq!(fa, fb);
        // A wrong-sized output is refused, not written past.
        let mut short = vec![0.0; spec.crop_len() - 1];
        assert!(matches!(
            p.prepare(
                &spec,
                CropSource::Frame(view),
                &bx,
                &ctx,
                &mut short,
                &mut fa
            ),
            Err(Error::BufferSize { .. })
        ));
    }

    #[test]
    fn bad_box_fails_before_touching_pixels() {
        let frame = vec![0u8; 10 * 10 * 3];
        let view = FrameView::rgb8(&frame, 10, 10).unwrap();
        let ctx = BoxContext {
            frame: FrameSize::new(10, 10).unwrap(),
            intrinsics: None,
        };
        let spec = InputSpec {
            size: 8,
            box_features: BoxFeatureSet::WhAreaAspect,
        };
        let bx = BoxPx {
            x_min: 20.0,
            y_min: 0.0,
            width: 3.0,
            height: 3.0,
        };
        let (mut c, mut f) = (vec![0.0; spec.crop_len()], vec![0.0; 4]);
        let err = Preprocessor::new()
            .prepare(&spec, CropSource::Frame(view), &bx, &ctx, &mut c, &mut f)
            .unwrap_err();
        assert!(matches!(err, Error::BoxOutsideFrame { .. }));
    }

    mod prop {
        use super::*;
        use proptest::prelude::*;

        /// Any f32 at all, with the awkward ones over-represented.
        fn any_coord() -> impl Strategy<Value = f32> {
            prop_oneof![
                Just(f32::NAN),
                Just(f32::INFINITY),
                Just(f32::NEG_INFINITY),
                Just(0.0),
                Just(-0.0),
                Just(f32::MIN_POSITIVE),
                Just(f32::MAX),
                Just(f32::MIN),
                -1e4f32..1e4,
                any::<f32>(),
            ]
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(2000))]

            #[test]
            fn any_box_on_any_frame_is_ok_or_a_typed_error(
                fw in 1u32..300, fh in 1u32..300,
                x in any_coord(), y in any_coord(), w in any_coord(), h in any_coord(),
                size in 1u32..40,
            ) {
                let frame = vec![128u8; (fw * fh * 3) as usize];
                let view = FrameView::rgb8(&frame, fw, fh).unwrap();
                let ctx = BoxContext { frame: FrameSize::new(fw, fh).unwrap(), intrinsics: None };
                let spec = InputSpec { size, box_features: BoxFeatureSet::WhAreaAspect };
                let bx = BoxPx { x_min: x, y_min: y, width: w, height: h };
                let (mut c, mut f) = (vec![0.0; spec.crop_len()], vec![0.0; 4]);
                match Preprocessor::new().prepare(&spec, CropSource::Frame(view), &bx, &ctx, &mut c, &mut f) {
                    Ok(()) => {
                        // A grey frame normalises to the same value everywhere in a plane.
                        let want = (128.0 / 255.0 - 0.485) / 0.229;
                        prop_assert!((c[0] - want).abs() < 1e-4);
                        prop_assert!(f.iter().all(|v| v.is_finite()));
                        let r = bx.crop_rect(ctx.frame).unwrap();
                        prop_assert!(r.width >= 1 && r.height >= 1);
                        prop_assert!(r.x + r.width <= fw && r.y + r.height <= fh);
                    }
                    Err(e) => prop_assert!(matches!(
                        e,
                        Error::NonFiniteBox { .. } | Error::DegenerateBox { .. } | Error::BoxOutsideFrame { .. }
                    ), "{e:?}"),
                }
            }

            #[test]
            fn any_raw_layout_is_ok_or_a_typed_error(
                len in 0usize..2000, w in 0u32..100, h in 0u32..100,
                stride in prop_oneof![Just(0usize), 0usize..400, Just(usize::MAX)],
                fmt in prop_oneof![Just(crate::frame::PixelFormat::Rgb8), Just(crate::frame::PixelFormat::Bgr8), Just(crate::frame::PixelFormat::Gray8)],
            ) {
                let data = vec![7u8; len];
                if let Ok(view) = FrameView::new(&data, w, h, fmt, stride) {
                    // A valid view can be cropped anywhere inside it.
                    let mut out = vec![0u8; crate::crop::crop_len(3)];
                    Cropper::new().crop_resize_u8(&view, PixelRect::full(w, h), 3, &mut out).unwrap();
                    prop_assert!(out.iter().all(|&v| v == 7));
                }
            }
        }
    }
}
