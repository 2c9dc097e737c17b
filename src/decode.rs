//! Stage 2: decoding. Compressed frames and crops become pixels (through
//! `dronedar-core`, the same decoder the trainer uses); raw images pass
//! through untouched. Runs on the blocking pool.

use std::time::Instant;

use dronedar_core::features::BoxContext;
use dronedar_core::frame::{FrameView, RgbImage};
use dronedar_core::geometry::BoxPx;

use crate::error::ServerError;
use crate::proto;
use crate::validate::{ImageInput, RequestMeta, Skip, ValidRequest};

/// Pixels ready for cropping.
#[derive(Debug)]
pub enum Pixels {
    Decoded(RgbImage),
    Raw(ImageInput),
}

impl Pixels {
    pub fn view(&self) -> Result<FrameView<'_>, dronedar_core::Error> {
        match self {
            Pixels::Decoded(img) => Ok(img.view()),
            Pixels::Raw(raw) => raw.raw_view().unwrap_or_else(|| {
                Err(dronedar_core::Error::Decode(
                    "internal: encoded image was not decoded".into(),
                ))
            }),
        }
    }
}

/// One detection with its pixels decoded.
#[derive(Debug)]
pub struct DecodedDetection {
    pub detection_id: String,
    pub track_id: String,
    pub bx: BoxPx,
    pub crop: Option<Pixels>,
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

fn decode_one(img: ImageInput, max_pixels: u64) -> Result<Pixels, dronedar_core::Error> {
    match img {
        ImageInput::Encoded(bytes) => {
            dronedar_core::decode::decode_rgb8(&bytes, max_pixels).map(Pixels::Decoded)
        }
        raw @ ImageInput::Raw { .. } => Ok(Pixels::Raw(raw)),
    }
}

/// Decodes the frame (a failure fails the request: its header was valid,
/// its body is not) and each crop (a failure skips that detection).
pub fn request(valid: ValidRequest, max_pixels: u64) -> Result<DecodedRequest, ServerError> {
    let t = Instant::now();
    // No detection needs the frame: do not pay for decoding it.
    let frame_needed = valid
        .detections
        .iter()
        .any(|d| d.skip.is_none() && d.crop.is_none());
    let frame = match valid.frame {
        Some(img) if frame_needed => Some(
            decode_one(img, max_pixels)
                .map_err(|e| ServerError::InvalidArgument(format!("frame: {e}")))?,
        ),
        _ => None,
    };
    let detections = valid
        .detections
        .into_iter()
        .map(|d| {
            let mut skip = d.skip;
            let crop = match d.crop {
                Some(img) if skip.is_none() => match decode_one(img, max_pixels) {
                    Ok(p) => Some(p),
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
            DecodedDetection {
                detection_id: d.detection_id,
                track_id: d.track_id,
                bx: d.bx,
                crop,
                skip,
            }
        })
        .collect();
    Ok(DecodedRequest {
        meta: valid.meta,
        frame,
        ctx: valid.ctx,
        detections,
        decode_us: t.elapsed().as_micros() as u64,
    })
}
