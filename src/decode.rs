//! Stage 2: decoding. Compressed frames and crops become pixels (through
//! `dronedar-core`, the same decoder the trainer uses); raw images pass
//! through untouched. A JPEG frame is decoded only in the rows its boxes
//! need: by its restart markers where it has them
//! (`dronedar_core::jpeg_bands`), else by skipping the other rows
//! (`dronedar_core::jpeg_rows`). Runs on the blocking pool, polling the
//! request's [`Cancel`] so that a decode whose caller left or whose deadline
//! passed stops (within one MCU row for JPEG) instead of burning CPU.

use std::time::Instant;

use dronedar_core::cancel::{Cancel, StopReason};
use dronedar_core::decode::EncodedFormat;
use dronedar_core::features::BoxContext;
use dronedar_core::frame::{FrameView, RgbImage};
use dronedar_core::geometry::{BoxPx, FrameSize};
use dronedar_core::jpeg_bands::RestartIndex;
use dronedar_core::jpeg_rows::Band;
use dronedar_core::sample::CropSource;

use crate::error::ServerError;
use crate::proto;
use crate::request::{ImageInput, RequestMeta, Skip, SpanChoice};
use crate::validate::ValidRequest;

/// Pixels ready for cropping.
#[derive(Debug)]
pub enum Pixels {
    Decoded(RgbImage),
    Raw(ImageInput),
    /// Only these rows of the frame were decoded.
    Bands(Vec<Band>),
}

impl Pixels {
    /// The whole image (a crop, or a frame decoded whole).
    pub fn view(&self) -> Result<FrameView<'_>, dronedar_core::Error> {
        match self {
            Pixels::Decoded(img) => Ok(img.view()),
            Pixels::Raw(raw) => raw.raw_view().unwrap_or_else(|| {
                Err(dronedar_core::Error::Decode(
                    "internal: encoded image was not decoded".into(),
                ))
            }),
            Pixels::Bands(_) => Err(dronedar_core::Error::Decode(
                "internal: a banded frame has no whole view".into(),
            )),
        }
    }

    /// Where the crop of `bx` comes from when this is the frame.
    pub fn frame_source(
        &self,
        bx: &BoxPx,
        frame: FrameSize,
    ) -> Result<CropSource<'_>, dronedar_core::Error> {
        let Pixels::Bands(bands) = self else {
            return self.view().map(CropSource::Frame);
        };
        let rect = bx.crop_rect(frame)?;
        bands
            .iter()
            .find(|b| b.y <= rect.y && rect.y + rect.height <= b.y + b.image.height)
            .map(|b| CropSource::Rows {
                view: b.image.view(),
                top: b.y,
            })
            .ok_or_else(|| {
                dronedar_core::Error::Decode("internal: no decoded band holds this box".into())
            })
    }
}

/// The frame's pixels. A JPEG is decoded only in the rows its boxes need:
/// through its restart markers when it has usable ones and the bands are at
/// most half the frame (nothing outside them is even entropy-decoded),
/// otherwise by skipping the rows between the boxes
/// (`dronedar_core::jpeg_rows`). Anything else is decoded whole.
fn decode_frame(
    img: ImageInput,
    boxes: &[&BoxPx],
    frame: FrameSize,
    max_pixels: u64,
    cancel: &Cancel,
) -> Result<Pixels, dronedar_core::Error> {
    if let ImageInput::Encoded {
        data: bytes,
        header,
    } = &img
        && header.header().format == EncodedFormat::Jpeg
    {
        let rows: Vec<(u32, u32)> = boxes
            .iter()
            .filter_map(|b| b.crop_rect(frame).ok())
            .map(|r| (r.y, r.y + r.height))
            .collect();
        if let Some(index) = RestartIndex::parse(bytes)
            && index.dimensions() == (frame.width, frame.height)
        {
            let merged = index.covering_bands(rows.iter().copied());
            let banded: u32 = merged.iter().map(|(lo, hi)| hi - lo).sum();
            if !merged.is_empty() && banded <= frame.height / 2 {
                let bands: Result<Vec<_>, _> = merged
                    .into_iter()
                    .map(|(lo, hi)| index.decode_band(lo, hi, max_pixels))
                    .collect();
                // A band that fails falls through to the skipping decoder,
                // whose verdict (pixels or the error the client sees) is
                // the reference.
                if let Ok(bands) = bands {
                    return Ok(Pixels::Bands(bands));
                }
            }
        }
        // Rows after the last box are never read, so damage there goes
        // unnoticed: the pixels the boxes need are still exactly right.
        if !rows.is_empty()
            && let Some(bands) =
                dronedar_core::decode::decode_spans_checked(bytes, header, &rows, cancel)?
        {
            return Ok(Pixels::Bands(bands));
        }
    }
    decode_one(img, cancel)
}

/// One detection with its pixels decoded.
#[derive(Debug)]
pub struct DecodedDetection {
    pub detection_id: String,
    pub track_id: String,
    pub bx: BoxPx,
    pub crop: Option<Pixels>,
    pub span: SpanChoice,
    pub skip: Option<Skip>,
}

/// A request with every image decoded.
#[derive(Debug)]
pub struct DecodedRequest {
    pub meta: RequestMeta,
    pub frame: Option<Pixels>,
    pub ctx: BoxContext,
    pub detections: Vec<DecodedDetection>,
    pub decode_us: u64,
}

/// Within the pixel limit validation checked its header against.
fn decode_one(img: ImageInput, cancel: &Cancel) -> Result<Pixels, dronedar_core::Error> {
    match img {
        ImageInput::Encoded { data, header } => {
            dronedar_core::decode::decode_checked(&data, &header, cancel).map(Pixels::Decoded)
        }
        raw @ ImageInput::Raw { .. } => Ok(Pixels::Raw(raw)),
    }
}

/// A decode given up is the request's end, whichever image it was.
fn abandoned(reason: StopReason) -> ServerError {
    match reason {
        StopReason::DeadlinePassed => ServerError::DeadlineExceeded,
        StopReason::Cancelled => ServerError::Cancelled,
    }
}

/// Decodes the frame (a failure fails the request: its header was valid,
/// its body is not) and each crop (a failure skips that detection); once
/// `cancel` says stop, the request ends with DEADLINE_EXCEEDED or CANCELLED.
pub fn request(
    valid: ValidRequest,
    max_pixels: u64,
    cancel: &Cancel,
) -> Result<DecodedRequest, ServerError> {
    let t = Instant::now();
    // The boxes cut from the frame; with none, do not pay for decoding it.
    let boxes: Vec<&BoxPx> = valid
        .detections
        .iter()
        .filter(|d| d.skip.is_none() && d.crop.is_none())
        .map(|d| &d.bx)
        .collect();
    let frame = match valid.frame {
        Some(img) if !boxes.is_empty() => Some(
            decode_frame(img, &boxes, valid.ctx.frame, max_pixels, cancel).map_err(
                |e| match e {
                    dronedar_core::Error::Abandoned(why) => abandoned(why),
                    e => ServerError::InvalidArgument(format!("frame: {e}")),
                },
            )?,
        ),
        _ => None,
    };
    let mut detections = Vec::with_capacity(valid.detections.len());
    for d in valid.detections {
        let mut skip = d.skip;
        let crop = match d.crop {
            Some(img) if skip.is_none() => match decode_one(img, cancel) {
                Ok(p) => Some(p),
                Err(dronedar_core::Error::Abandoned(why)) => return Err(abandoned(why)),
                Err(e) => {
                    skip = Some(Skip {
                        status: proto::DetectionStatus::InvalidCrop,
                        message: format!("crop: {e}"),
                    });
                    None
                }
            },
            _ => None,
        };
        detections.push(DecodedDetection {
            detection_id: d.detection_id,
            track_id: d.track_id,
            bx: d.bx,
            crop,
            span: d.span,
            skip,
        });
    }
    Ok(DecodedRequest {
        meta: valid.meta,
        frame,
        ctx: valid.ctx,
        detections,
        decode_us: t.elapsed().as_micros() as u64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg(w: u32, h: u32, interval: u16) -> Vec<u8> {
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
        let mut out = Vec::new();
        let mut enc = jpeg_encoder::Encoder::new(&mut out, 80);
        enc.set_restart_interval(interval);
        enc.encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        out
    }

    fn encoded(bytes: &[u8]) -> ImageInput {
        ImageInput::Encoded {
            data: bytes.to_vec(),
            header: dronedar_core::decode::Header::read(bytes)
                .unwrap()
                .check(1 << 20)
                .unwrap(),
        }
    }

    fn bx(y: f32, height: f32) -> BoxPx {
        BoxPx {
            x_min: 5.0,
            y_min: y,
            width: 20.0,
            height,
        }
    }

    #[test]
    fn small_boxes_decode_only_their_bands_and_big_ones_the_whole_frame() {
        let frame = FrameSize::new(256, 512).unwrap();
        let bytes = jpeg(256, 512, 16);
        let (a, b) = (bx(20.0, 10.0), bx(400.0, 12.0));
        let Pixels::Bands(bands) = decode_frame(
            encoded(&bytes),
            &[&a, &b],
            frame,
            1 << 20,
            &Cancel::default(),
        )
        .unwrap() else {
            panic!("two small boxes should be band-decoded");
        };
        assert_eq!(bands.len(), 2, "far-apart boxes get separate bands");
        let rows: u32 = bands.iter().map(|b| b.image.height).sum();
        assert!(rows < 512 / 4, "{rows} rows decoded");
        for (b, want) in bands.iter().zip([&a, &b]) {
            assert!(matches!(
                Pixels::Bands(vec![b.clone()]).frame_source(want, frame),
                Ok(CropSource::Rows { .. })
            ));
        }
        // More than half the frame in restart bands: the skipping decoder
        // takes the box's rows alone.
        let tall = bx(10.0, 300.0);
        let Pixels::Bands(bands) = decode_frame(
            encoded(&bytes),
            &[&tall],
            frame,
            1 << 20,
            &Cancel::default(),
        )
        .unwrap() else {
            panic!("a tall box should still be decoded by rows");
        };
        assert_eq!(bands.len(), 1);
        assert_eq!((bands[0].y, bands[0].image.height), (10, 300));
    }

    #[test]
    fn a_jpeg_without_restart_markers_decodes_the_boxes_rows_as_a_whole_decode_would() {
        let frame = FrameSize::new(256, 512).unwrap();
        let bytes = jpeg(256, 512, 0);
        let whole = dronedar_core::decode::decode_rgb8(&bytes, 1 << 20).unwrap();
        let (a, b) = (bx(20.5, 10.0), bx(400.0, 12.3));
        let pixels = decode_frame(
            encoded(&bytes),
            &[&a, &b],
            frame,
            1 << 20,
            &Cancel::default(),
        )
        .unwrap();
        let Pixels::Bands(bands) = &pixels else {
            panic!("boxes of a plain JPEG should be decoded by rows");
        };
        let rows: u32 = bands.iter().map(|b| b.image.height).sum();
        assert!(rows < 512 / 10, "{rows} rows decoded");
        let stride = 256 * 3;
        for want in [&a, &b] {
            assert!(matches!(
                pixels.frame_source(want, frame),
                Ok(CropSource::Rows { .. })
            ));
            let r = want.crop_rect(frame).unwrap();
            let band = bands
                .iter()
                .find(|b| b.y <= r.y && r.y + r.height <= b.y + b.image.height)
                .unwrap();
            let got =
                &band.image.data[(r.y - band.y) as usize * stride..][..r.height as usize * stride];
            assert_eq!(
                got,
                &whole.data[r.y as usize * stride..][..r.height as usize * stride]
            );
        }
        // A PNG frame is decoded whole.
        let mut png = Vec::new();
        image::RgbImage::new(256, 512)
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        assert!(matches!(
            decode_frame(encoded(&png), &[&a], frame, 1 << 20, &Cancel::default()).unwrap(),
            Pixels::Decoded(_)
        ));
    }
}
