//! Structured requests: arbitrary encoded-image bytes, raw image headers
//! (width, height, format, stride) against arbitrary buffers, arbitrary
//! boxes and per-detection crops. Reaches deeper than raw protobuf bytes
//! because every message is well-formed.
#![no_main]

use arbitrary::Arbitrary;
use dronedar_server::proto::{
    Detection, EncodedImage, EstimateRequest, Image, RawImage, estimate_request, image,
};
use libfuzzer_sys::fuzz_target;

#[derive(Arbitrary, Debug)]
enum Pixels {
    Encoded(Vec<u8>),
    Raw {
        width: u32,
        height: u32,
        format: i32,
        stride: u32,
        data: Vec<u8>,
    },
}

#[derive(Arbitrary, Debug)]
struct Det {
    x: f32,
    y: f32,
    w: f32,
    h: f32,
    crop: Option<Pixels>,
    span_m: Option<f32>,
    class_id: Option<u32>,
}

#[derive(Arbitrary, Debug)]
struct Input {
    frame: Option<Pixels>,
    frame_width: u32,
    frame_height: u32,
    detections: Vec<Det>,
}

/// The two image kinds, as both the frame's and a crop's oneof take them.
fn kinds(p: Pixels) -> (Option<EncodedImage>, Option<RawImage>) {
    match p {
        Pixels::Encoded(data) => (Some(EncodedImage { data }), None),
        Pixels::Raw {
            width,
            height,
            format,
            stride,
            data,
        } => (
            None,
            Some(RawImage {
                width,
                height,
                format,
                row_stride: stride,
                data,
            }),
        ),
    }
}

fn crop(p: Pixels) -> Image {
    Image {
        kind: match kinds(p) {
            (Some(e), _) => Some(image::Kind::Encoded(e)),
            (_, r) => r.map(image::Kind::Raw),
        },
    }
}

fn frame(p: Pixels) -> Option<estimate_request::Image> {
    match kinds(p) {
        (Some(e), _) => Some(estimate_request::Image::Encoded(e)),
        (_, r) => r.map(estimate_request::Image::Raw),
    }
}

fuzz_target!(|input: Input| {
    let req = EstimateRequest {
        image: input.frame.and_then(frame),
        frame_width: input.frame_width,
        frame_height: input.frame_height,
        detections: input
            .detections
            .into_iter()
            .map(|d| Detection {
                x_min: d.x,
                y_min: d.y,
                width: d.w,
                height: d.h,
                crop: d.crop.map(crop),
                span_m: d.span_m,
                class_id: d.class_id,
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    };
    dronedar_fuzz::run(req);
});
