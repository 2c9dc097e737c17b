//! What the sections send: one pre-cut crop per request, the textured 4K
//! frame as two JPEGs (with and without restart markers), where its boxes
//! go, and one encoded frame with its boxes.

use dronedar_server::proto::{
    self, CameraIntrinsics, Detection, EncodedImage, EstimateRequest, RawImage, estimate_request,
};

use crate::inproc::BoxError;

/// The 4K camera every request claims: a 3840×2160 frame behind a 65° HFOV
/// lens (fx = 1920 / tan 32.5°). Sent always: the shipped default's box
/// features need a focal length, the paper-head model ignores it, so both
/// models serve the same bytes.
pub(crate) fn intrinsics_4k() -> CameraIntrinsics {
    let fx = 1920.0 / 32.5_f64.to_radians().tan();
    CameraIntrinsics {
        fx,
        fy: fx,
        cx: 1920.0,
        cy: 1080.0,
    }
}

/// One detection with its own pre-cut crop (raw RGB at the model's size,
/// so no decoding: what a detector pipeline that cuts crops sends).
pub(crate) fn crop_request(size: u32) -> EstimateRequest {
    let data: Vec<u8> = (0..size * size * 3).map(|i| (i * 31 % 251) as u8).collect();
    EstimateRequest {
        camera_id: "bench".into(),
        frame_width: 3840,
        frame_height: 2160,
        detections: vec![Detection {
            detection_id: "0".into(),
            x_min: 1900.0,
            y_min: 1000.0,
            width: 48.0,
            height: 30.0,
            crop: Some(proto::Image {
                kind: Some(proto::image::Kind::Raw(RawImage {
                    width: size,
                    height: size,
                    format: proto::PixelFormat::Rgb8 as i32,
                    row_stride: 0,
                    data,
                })),
            }),
            ..Default::default()
        }],
        intrinsics: Some(intrinsics_4k()),
        ..Default::default()
    }
}

/// A textured 3840×2160 frame as JPEGs (quality 90): edges and noise so
/// the entropy decoder has real work, as with a camera frame. One is
/// written by the image crate (no restart markers, like most files), one by
/// jpeg-encoder with a restart marker after every MCU row (as cameras and
/// MJPEG streams write them), which the server decodes by bands; the first
/// by skipping rows.
pub(crate) fn jpegs_4k() -> Result<[(&'static str, Vec<u8>); 2], BoxError> {
    let (w, h) = (3840u32, 2160u32);
    let mut state = 0x2545_f491_u32;
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        let n = (state & 31) as u8;
        let sky = (140 + y * 80 / h) as u8;
        let ridge = if (x / 7 + y / 5) % 97 < 3 { 60 } else { 0 };
        image::Rgb([
            sky.saturating_sub(ridge) + n,
            sky - 20 + n / 2,
            200u8.saturating_sub(ridge) + n / 3,
        ])
    });
    let mut plain = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut plain, 90).encode_image(&img)?;
    let mut banded = Vec::new();
    let mut enc = jpeg_encoder::Encoder::new(&mut banded, 90);
    // Quality 90 keeps 4:4:4, so MCUs are 8 px: 480 of them a row.
    enc.set_restart_interval(480);
    enc.encode(
        img.as_raw(),
        w as u16,
        h as u16,
        jpeg_encoder::ColorType::Rgb,
    )?;
    Ok([
        ("no restart markers", plain),
        ("restart marker every MCU row", banded),
    ])
}

/// Where the 4K section puts its 1–4 boxes of 48×30 px: across the middle
/// of the frame, or with the last box on the bottom edge. Without restart
/// markers every row above the lowest box must be entropy-decoded, so the
/// second is the worst case.
pub(crate) const PLACEMENTS: [(&str, [(f32, f32); 4]); 2] = [
    (
        "mid-frame",
        [
            (500.0, 900.0),
            (1200.0, 1000.0),
            (1900.0, 1100.0),
            (2600.0, 1200.0),
        ],
    ),
    (
        "bottom edge",
        [
            (500.0, 2130.0),
            (1200.0, 2030.0),
            (1900.0, 1930.0),
            (2600.0, 1830.0),
        ],
    ),
];

/// One encoded frame with the first `boxes` boxes of `placement`.
pub(crate) fn frame_request(
    jpeg: &[u8],
    placement: &[(f32, f32); 4],
    boxes: usize,
) -> EstimateRequest {
    EstimateRequest {
        camera_id: "bench-4k".into(),
        image: Some(estimate_request::Image::Encoded(EncodedImage {
            data: jpeg.to_vec(),
        })),
        detections: placement[..boxes]
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| Detection {
                detection_id: i.to_string(),
                x_min: x,
                y_min: y,
                width: 48.0,
                height: 30.0,
                ..Default::default()
            })
            .collect(),
        intrinsics: Some(intrinsics_4k()),
        ..Default::default()
    }
}
