//! The request-scoped types every stage hands down: what was asked
//! ([`RequestMeta`], echoed in the answer; [`DetectionIds`]), an image as it
//! arrived ([`ImageInput`]), a detection's box ([`box_px`]), why one
//! detection is not ranged ([`Skip`]) and the span its answer assumes
//! ([`SpanChoice`]). They sit below every stage, so that validation, decoding,
//! preprocessing and the response import them downward and none of those
//! imports another only for its types.

use dronedar_core::frame::{FrameView, PixelFormat};
use dronedar_core::geometry::BoxPx;
use dronedar_core::span::{SpanPrior, SpanUsed};

use crate::limits::Limits;
use crate::proto;

/// A detection's box as the core reads it (full-frame pixels).
pub fn box_px(d: &proto::Detection) -> BoxPx {
    BoxPx {
        x_min: d.x_min,
        y_min: d.y_min,
        width: d.width,
        height: d.height,
    }
}

/// An image as received: compressed bytes with their header read and
/// checked (decoding reads neither again), or raw pixels whose layout has
/// been checked.
#[derive(Debug)]
pub enum ImageInput {
    Encoded {
        data: Vec<u8>,
        header: dronedar_core::decode::Checked,
    },
    Raw {
        data: Vec<u8>,
        width: u32,
        height: u32,
        format: PixelFormat,
        stride: usize,
    },
}

impl ImageInput {
    /// A view of raw pixels (None for encoded images, which need decoding).
    pub fn raw_view(&self) -> Option<Result<FrameView<'_>, dronedar_core::Error>> {
        match self {
            ImageInput::Encoded { .. } => None,
            ImageInput::Raw {
                data,
                width,
                height,
                format,
                stride,
            } => Some(FrameView::new(data, *width, *height, *format, *stride)),
        }
    }
}

/// Why one detection is not ranged.
#[derive(Debug, Clone, PartialEq)]
pub struct Skip {
    pub status: proto::DetectionStatus,
    pub message: String,
}

/// Echoed request identity.
#[derive(Debug, Clone, Default)]
pub struct RequestMeta {
    pub camera_id: String,
    pub frame_id: u64,
    pub capture_time: Option<prost_types::Timestamp>,
}

impl RequestMeta {
    /// The identity a request echoes, taken once from it as it arrived: a
    /// `camera_id` over `limits.max_id_bytes` (which validation refuses)
    /// is echoed empty, never at its own length.
    pub fn echoed(req: &proto::EstimateRequest, limits: &Limits) -> Self {
        RequestMeta {
            camera_id: limits.echoable_id(&req.camera_id),
            frame_id: req.frame_id,
            capture_time: req.capture_time,
        }
    }
}

/// Echo data of one detection.
#[derive(Debug, Clone)]
pub struct DetectionIds {
    pub detection_id: String,
    pub track_id: String,
    /// The span the answer assumes, chosen by validation.
    pub span: SpanChoice,
}

/// What one detection's answer assumes about its size.
#[derive(Debug, Clone, PartialEq)]
pub struct SpanChoice {
    pub source: proto::SpanSource,
    /// The model's prior and the span that replaces it; `None` for a model
    /// that takes no span.
    pub scale: Option<(SpanPrior, SpanUsed)>,
    /// Why the span is not what the request asked for; empty otherwise.
    pub message: String,
}

impl Default for SpanChoice {
    fn default() -> Self {
        Self {
            source: proto::SpanSource::None,
            scale: None,
            message: String::new(),
        }
    }
}
