//! Stage 1: validation. Turns a decoded protobuf request into typed, checked
//! inputs before any expensive work: limits first (nothing is allocated for
//! an oversize declaration), then the frame's layout and the focal length
//! (the request's intrinsics, else the camera table), then each box and its
//! span (the request's, the class table's or the prior). Errors
//! that spoil the whole request are returned; problems with one detection
//! become that detection's status.

use dronedar_core::decode::Header;
use dronedar_core::decode::{DECODED_BYTES_PER_PIXEL, PROGRESSIVE_BYTES_PER_PIXEL};
use dronedar_core::features::BoxContext;
use dronedar_core::frame::{FrameView, PixelFormat};
use dronedar_core::geometry::{BoxPx, FrameSize, Intrinsics};
use dronedar_core::sample::InputSpec;

use crate::cameras::{CameraTable, toml_key};
use crate::error::ServerError;
use crate::limits::Limits;
use crate::proto;
use crate::request::{ImageInput, RequestMeta, Skip, SpanChoice, box_px};
use crate::span::Spans;

/// The start-up tables validation consults.
#[derive(Debug, Clone, Copy)]
pub struct Tables<'a> {
    pub cameras: &'a CameraTable,
    pub spans: &'a Spans,
}

/// One detection after validation.
#[derive(Debug)]
pub struct DetectionInput {
    pub detection_id: String,
    pub track_id: String,
    pub bx: BoxPx,
    pub crop: Option<ImageInput>,
    /// The span the answer will assume.
    pub span: SpanChoice,
    /// Set when the box itself is unusable; the detection is then skipped.
    pub skip: Option<Skip>,
}

/// A request whose every field has been checked.
#[derive(Debug)]
pub struct ValidRequest {
    pub meta: RequestMeta,
    pub frame: Option<ImageInput>,
    pub ctx: BoxContext,
    pub detections: Vec<DetectionInput>,
    /// What decoding the images that will be decoded costs in memory, from
    /// their headers (see [`decoded_cost`]).
    pub decoded_bytes: u64,
}

impl ValidRequest {
    /// Detections that go to the model.
    pub fn crops_needed(&self) -> usize {
        self.detections.iter().filter(|d| d.skip.is_none()).count()
    }
}

fn invalid(msg: impl Into<String>) -> ServerError {
    ServerError::InvalidArgument(msg.into())
}

/// libjpeg's largest side; a larger declared side is a size limit, not a
/// broken file.
const MAX_JPEG_SIDE: u32 = 65_500;

/// protobuf's Timestamp range: 0001-01-01T00:00:00Z ..= 9999-12-31T23:59:59Z.
const TIMESTAMP_SECONDS: std::ops::RangeInclusive<i64> = -62_135_596_800..=253_402_300_799;

/// Why `id` is too long for `field`, or None.
fn id_too_long(field: &str, id: &str, limits: &Limits) -> Option<String> {
    id_over(field, id, limits.max_id_bytes)
}

/// Why an id is too long, if it is: the one message for every id a client
/// sends (requests, detections, truth reports).
pub(crate) fn id_over(field: &str, id: &str, max_id_bytes: usize) -> Option<String> {
    (id.len() > max_id_bytes).then(|| {
        format!(
            "{field} is {} bytes, above the limit of {max_id_bytes} (limits.max_id_bytes)",
            id.len()
        )
    })
}

fn check_timestamp(t: Option<&prost_types::Timestamp>) -> Result<(), ServerError> {
    match t {
        Some(t)
            if !TIMESTAMP_SECONDS.contains(&t.seconds)
                || !(0..1_000_000_000).contains(&t.nanos) =>
        {
            Err(invalid(format!(
                "capture_time {{seconds: {}, nanos: {}}} is outside google.protobuf.Timestamp's valid range \
                 (seconds {}..={}, nanos 0..=999999999)",
                t.seconds,
                t.nanos,
                TIMESTAMP_SECONDS.start(),
                TIMESTAMP_SECONDS.end()
            )))
        }
        _ => Ok(()),
    }
}

fn check_pixels(what: &str, width: u32, height: u32, limits: &Limits) -> Result<(), ServerError> {
    let pixels = u64::from(width) * u64::from(height);
    if pixels > limits.max_pixels {
        return Err(ServerError::ResourceExhausted(format!(
            "{what} declares {width}×{height} = {pixels} pixels, above the limit of {}",
            limits.max_pixels
        )));
    }
    Ok(())
}

/// A JPEG's scans cost CPU its header does not show (each progressive scan
/// walks every coefficient again), so their number is a limit like size.
fn check_scans(what: &str, header: &Header) -> Result<(), ServerError> {
    use dronedar_core::decode::MAX_JPEG_SCANS;
    if header.scans > MAX_JPEG_SCANS {
        return Err(ServerError::ResourceExhausted(format!(
            "{what} is a JPEG of {} scans, above the limit of {MAX_JPEG_SCANS}",
            header.scans
        )));
    }
    Ok(())
}

/// Memory that decoding `img` of `size` takes; raw pixels are used in place.
fn decoded_cost(img: &ImageInput, size: FrameSize) -> u64 {
    let ImageInput::Encoded { header, .. } = img else {
        return 0;
    };
    let per_pixel = if header.header().progressive {
        PROGRESSIVE_BYTES_PER_PIXEL
    } else {
        DECODED_BYTES_PER_PIXEL
    };
    u64::from(size.width) * u64::from(size.height) * per_pixel
}

fn image(
    what: &str,
    encoded: Option<proto::EncodedImage>,
    raw: Option<proto::RawImage>,
    limits: &Limits,
) -> Result<(ImageInput, FrameSize), ServerError> {
    if let Some(e) = encoded {
        if e.data.is_empty() {
            return Err(invalid(format!("{what}.encoded.data is empty")));
        }
        // Sizes the decoders refuse outright are still "too large", so the
        // header's own declaration is checked before a decoder sees it.
        if let Some((w, h)) = dronedar_core::decode::declared_size(&e.data) {
            check_pixels(what, w, h, limits)?;
            if w > MAX_JPEG_SIDE || h > MAX_JPEG_SIDE {
                return Err(ServerError::ResourceExhausted(format!(
                    "{what} declares {w}×{h} pixels, above the decoder's limit of {MAX_JPEG_SIDE} a side"
                )));
            }
        }
        let header =
            Header::read(&e.data).map_err(|err| invalid(format!("{what}.encoded: {err}")))?;
        check_pixels(what, header.width, header.height, limits)?;
        check_scans(what, &header)?;
        let size = FrameSize::new(header.width, header.height)
            .map_err(|err| invalid(format!("{what}: {err}")))?;
        // Within both limits just checked, so this cannot refuse it.
        let header = header
            .check(limits.max_pixels)
            .map_err(|err| ServerError::ResourceExhausted(format!("{what}: {err}")))?;
        return Ok((
            ImageInput::Encoded {
                data: e.data,
                header,
            },
            size,
        ));
    }
    let Some(r) = raw else {
        return Err(invalid(format!("{what} has no image")));
    };
    let format = match proto::PixelFormat::try_from(r.format) {
        Ok(proto::PixelFormat::Rgb8) => PixelFormat::Rgb8,
        Ok(proto::PixelFormat::Bgr8) => PixelFormat::Bgr8,
        Ok(proto::PixelFormat::Gray8) => PixelFormat::Gray8,
        _ => {
            return Err(invalid(format!(
                "{what}.raw.format must be RGB8, BGR8 or GRAY8 (got {})",
                r.format
            )));
        }
    };
    if r.width == 0 || r.height == 0 || r.width > 65_535 || r.height > 65_535 {
        return Err(invalid(format!(
            "{what}.raw size {}×{} is outside 1..=65535",
            r.width, r.height
        )));
    }
    check_pixels(what, r.width, r.height, limits)?;
    FrameView::new(&r.data, r.width, r.height, format, r.row_stride as usize)
        .map_err(|err| invalid(format!("{what}.{err}")))?;
    let size =
        FrameSize::new(r.width, r.height).map_err(|err| invalid(format!("{what}: {err}")))?;
    Ok((
        ImageInput::Raw {
            data: r.data,
            width: r.width,
            height: r.height,
            format,
            stride: r.row_stride as usize,
        },
        size,
    ))
}

fn intrinsics(i: Option<proto::CameraIntrinsics>) -> Result<Option<Intrinsics>, ServerError> {
    let Some(i) = i else { return Ok(None) };
    let ok = [i.fx, i.fy, i.cx, i.cy].iter().all(|v| v.is_finite()) && i.fx > 0.0 && i.fy > 0.0;
    if !ok {
        return Err(invalid(format!(
            "intrinsics must be finite with fx, fy > 0 (got fx {}, fy {}, cx {}, cy {})",
            i.fx, i.fy, i.cx, i.cy
        )));
    }
    Ok(Some(Intrinsics {
        fx: i.fx,
        fy: i.fy,
        cx: i.cx,
        cy: i.cy,
    }))
}

/// Where the focal length comes from: (1) the request's intrinsics; else,
/// for a model whose box features need one, (2) the camera table's entry for
/// `camera_id`, scaled to the frame; else (3) INVALID_ARGUMENT naming the
/// camera and the config key that would fix it. The table is not consulted
/// for models that need no intrinsics.
fn resolve_intrinsics(
    given: Option<proto::CameraIntrinsics>,
    camera_id: &str,
    frame: FrameSize,
    cameras: &CameraTable,
    spec: &InputSpec,
) -> Result<Option<Intrinsics>, ServerError> {
    if let Some(k) = intrinsics(given)? {
        return Ok(Some(k));
    }
    if !spec.box_features.needs_intrinsics() {
        return Ok(None);
    }
    match cameras.get(camera_id) {
        Some(cam) => cam.intrinsics(camera_id, frame).map(Some),
        None => Err(invalid(format!(
            "the model's box feature set {} needs a focal length: camera {camera_id:?} has no \
             intrinsics in the request and no [cameras.{}] entry in the server config \
             (fx/fy or hfov_deg)",
            spec.box_features.name(),
            toml_key(camera_id)
        ))),
    }
}

fn box_skip(bx: &BoxPx, ctx: &BoxContext, spec: &InputSpec, limits: &Limits) -> Option<Skip> {
    use dronedar_core::Error as E;
    let skip = |status, message: String| Some(Skip { status, message });
    let status = match bx.crop_rect(ctx.frame) {
        Ok(_) => {
            let (fw, fh) = (f64::from(ctx.frame.width), f64::from(ctx.frame.height));
            let ratio = limits.max_box_frame_ratio;
            if f64::from(bx.width) > ratio * fw || f64::from(bx.height) > ratio * fh {
                return skip(
                    proto::DetectionStatus::InvalidBox,
                    format!(
                        "box {}×{} is more than {ratio} times the {}×{} frame on a side (limits.max_box_frame_ratio)",
                        bx.width, bx.height, ctx.frame.width, ctx.frame.height
                    ),
                );
            }
            // Features that overflow f32 are a bad box, not a small one.
            return match spec.box_features.compute(bx, ctx) {
                Ok(_) => None,
                Err(e) => skip(proto::DetectionStatus::InvalidBox, e.to_string()),
            };
        }
        Err(e @ E::NonFiniteBox { .. }) => (proto::DetectionStatus::InvalidBox, e),
        Err(e @ E::DegenerateBox { .. }) => (proto::DetectionStatus::DegenerateBox, e),
        Err(e) => (proto::DetectionStatus::BoxOutsideFrame, e),
    };
    skip(status.0, status.1.to_string())
}

/// Validates a request against the limits, the camera table and the
/// model's input spec; `meta` is its identity as the caller took it
/// ([`RequestMeta::echoed`]), carried on to the answer.
pub fn request(
    req: proto::EstimateRequest,
    meta: RequestMeta,
    limits: &Limits,
    tables: Tables<'_>,
    spec: &InputSpec,
) -> Result<ValidRequest, ServerError> {
    if req.detections.len() > limits.max_detections {
        return Err(ServerError::ResourceExhausted(format!(
            "{} detections in one request, above the limit of {}",
            req.detections.len(),
            limits.max_detections
        )));
    }
    if let Some(msg) = id_too_long("camera_id", &req.camera_id, limits) {
        return Err(invalid(msg));
    }
    check_timestamp(req.capture_time.as_ref())?;
    let (frame, frame_size) = match req.image {
        Some(proto::estimate_request::Image::Encoded(e)) => {
            let (img, size) = image("frame", Some(e), None, limits)?;
            (Some(img), size)
        }
        Some(proto::estimate_request::Image::Raw(r)) => {
            let (img, size) = image("frame", None, Some(r), limits)?;
            (Some(img), size)
        }
        None => {
            if let Some(i) = req.detections.iter().position(|d| d.crop.is_none()) {
                return Err(invalid(format!(
                    "no frame was sent and detections[{i}] has no crop: send a frame or a crop for every detection"
                )));
            }
            let size = FrameSize::new(req.frame_width, req.frame_height).map_err(|_| {
                invalid(format!(
                    "frame_width and frame_height must be > 0 when no frame is sent (got {}×{})",
                    req.frame_width, req.frame_height
                ))
            })?;
            (None, size)
        }
    };
    if frame.is_some()
        && (req.frame_width != 0 || req.frame_height != 0)
        && (req.frame_width != frame_size.width || req.frame_height != frame_size.height)
    {
        return Err(invalid(format!(
            "frame_width×frame_height {}×{} does not match the frame's {}×{}",
            req.frame_width, req.frame_height, frame_size.width, frame_size.height
        )));
    }
    let intrinsics = resolve_intrinsics(
        req.intrinsics,
        &req.camera_id,
        frame_size,
        tables.cameras,
        spec,
    )?;
    let ctx = BoxContext {
        frame: frame_size,
        intrinsics,
    };
    let mut detections = Vec::with_capacity(req.detections.len());
    let mut decoded_bytes = 0u64;
    for mut d in req.detections {
        let bx = box_px(&d);
        let mut skip = None;
        for (field, id) in [
            ("detection_id", &mut d.detection_id),
            ("track_id", &mut d.track_id),
        ] {
            if let Some(message) = id_too_long(field, id, limits) {
                // Not echoed: an answer must not grow with what it refuses.
                id.clear();
                skip.get_or_insert(Skip {
                    status: proto::DetectionStatus::InvalidId,
                    message,
                });
            }
        }
        if skip.is_none() {
            skip = box_skip(&bx, &ctx, spec, limits);
        }
        let span = match tables.spans.choose(&d) {
            Ok(span) => span,
            Err(bad) => {
                skip.get_or_insert(bad);
                SpanChoice::default()
            }
        };
        // A crop is only looked at for detections that reach the model; a
        // bad crop spoils its own detection, never the request.
        let crop = match (d.crop.and_then(|c| c.kind), &skip) {
            (Some(kind), None) => {
                let (enc, raw) = match kind {
                    proto::image::Kind::Encoded(e) => (Some(e), None),
                    proto::image::Kind::Raw(r) => (None, Some(r)),
                };
                match image("crop", enc, raw, limits) {
                    Ok((img, size)) => {
                        decoded_bytes += decoded_cost(&img, size);
                        Some(img)
                    }
                    Err(e) => {
                        skip = Some(Skip {
                            status: proto::DetectionStatus::InvalidCrop,
                            message: e.to_string(),
                        });
                        None
                    }
                }
            }
            _ => None,
        };
        if frame.is_none() && crop.is_none() && skip.is_none() {
            skip = Some(Skip {
                status: proto::DetectionStatus::InvalidCrop,
                message: "the crop has no image and no frame was sent".into(),
            });
        }
        detections.push(DetectionInput {
            detection_id: d.detection_id,
            track_id: d.track_id,
            bx,
            crop,
            span,
            skip,
        });
    }
    // The frame is decoded only for boxes cut from it.
    if let Some(img) = &frame
        && detections
            .iter()
            .any(|d| d.skip.is_none() && d.crop.is_none())
    {
        decoded_bytes += decoded_cost(img, frame_size);
    }
    Ok(ValidRequest {
        meta,
        frame,
        ctx,
        detections,
        decoded_bytes,
    })
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use dronedar_core::features::BoxFeatureSet;

    use super::*;
    use crate::cameras::CameraConfig;

    const ANGULAR: InputSpec = InputSpec {
        size: 32,
        box_features: BoxFeatureSet::AngularSize,
    };
    const PLAIN: InputSpec = InputSpec {
        size: 32,
        box_features: BoxFeatureSet::WhAreaAspect,
    };

    fn table() -> CameraTable {
        let mut entries = BTreeMap::new();
        entries.insert(
            "north-mast".to_owned(),
            CameraConfig {
                hfov_deg: Some(90.0),
                width: Some(640),
                height: Some(480),
                ..CameraConfig::default()
            },
        );
        CameraTable::new(&entries, &Limits::default()).unwrap()
    }

    fn resolve(
        given: Option<proto::CameraIntrinsics>,
        camera_id: &str,
        spec: &InputSpec,
    ) -> Result<Option<Intrinsics>, ServerError> {
        let frame = FrameSize::new(320, 240).unwrap();
        resolve_intrinsics(given, camera_id, frame, &table(), spec)
    }

    #[test]
    fn the_request_wins_then_the_table_then_a_named_refusal() {
        let given = proto::CameraIntrinsics {
            fx: 1234.0,
            fy: 1234.0,
            cx: 1.0,
            cy: 2.0,
        };
        let k = resolve(Some(given), "north-mast", &ANGULAR)
            .unwrap()
            .unwrap();
        assert_eq!(k.fx, 1234.0);
        // 90° across 640 px is fx = 320; the 320×240 frame is half that.
        let k = resolve(None, "north-mast", &ANGULAR).unwrap().unwrap();
        assert!((k.fx - 160.0).abs() < 1e-9 && (k.fy - 160.0).abs() < 1e-9);
        assert_eq!((k.cx, k.cy), (160.0, 120.0));

        let e = resolve(None, "cam-7", &ANGULAR).unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert_eq!(
            e.to_string(),
            "the model's box feature set angular_size needs a focal length: camera \"cam-7\" has \
             no intrinsics in the request and no [cameras.cam-7] entry in the server config \
             (fx/fy or hfov_deg)"
        );
        let e = resolve(None, "gate 2", &ANGULAR).unwrap_err().to_string();
        assert!(e.contains("[cameras.\"gate 2\"]"), "{e}");
        // Ids are matched exactly.
        assert!(resolve(None, "North-Mast", &ANGULAR).is_err());
    }

    #[test]
    fn models_without_intrinsics_never_consult_the_table() {
        assert_eq!(resolve(None, "cam-7", &PLAIN).unwrap(), None);
        assert_eq!(resolve(None, "north-mast", &PLAIN).unwrap(), None);
        // Broken request intrinsics are refused for any model, as before.
        let bad = proto::CameraIntrinsics {
            fx: f64::NAN,
            ..Default::default()
        };
        assert!(resolve(Some(bad), "north-mast", &PLAIN).is_err());
    }
}
