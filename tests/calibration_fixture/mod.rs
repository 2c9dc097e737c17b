//! The fixture both calibration test binaries use: the shipped pinhole
//! told a wrong prior span, targets drawn by code, their requests and
//! truth reports. (Its own module: tests/common is every binary's, and
//! these would be dead code in the others.)

use crate::common::{detection, raw_frame};
use dronedar_server::proto::{self, EstimateRequest, PixelFormat, RawImage, TruthReport};

/// The shipped pinhole (`models/pinhole-hfov50.onnx`: 50° HFOV, answers
/// ∝ the span it assumes), told a wrong prior span: every drone of this
/// test spans about 0.40 m, the server assumes 0.60, so its answers are
/// about 1.5 × too far, as a deployment whose prior is wrong would see.
pub const ASSUMED_SPAN_M: f64 = 0.60;
pub const MEAN_SPAN_M: f64 = 0.40;
pub const FRAME_W: f32 = 1920.0;

pub fn pinhole() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/pinhole-hfov50.onnx")
}

/// A cheap deterministic sequence in [0, 1): the test's fixtures are code.
pub fn unit(i: u64) -> f64 {
    let x = i
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (x >> 11) as f64 / (1u64 << 53) as f64
}

/// One target: its true range (m) and the box a detector would draw for
/// it: width fx·S/R for its own span S (±15 % about the mean) and a
/// 3 % edge jitter.
pub fn target(i: u64) -> (f64, f32) {
    let fx = f64::from(FRAME_W) / 2.0 / 25f64.to_radians().tan();
    let range = 40.0 + 360.0 * unit(3 * i);
    let span = MEAN_SPAN_M * (1.0 + 0.3 * (unit(3 * i + 1) - 0.5));
    let jitter = 1.0 + 0.06 * (unit(3 * i + 2) - 0.5);
    (range, (fx * span / range * jitter) as f32)
}

pub fn crop() -> proto::Image {
    proto::Image {
        kind: Some(proto::image::Kind::Raw(RawImage {
            width: 4,
            height: 4,
            format: PixelFormat::Rgb8 as i32,
            row_stride: 0,
            data: raw_frame(4, 4),
        })),
    }
}

pub fn request(camera: &str, frame_id: u64, width_px: f32, span_m: Option<f32>) -> EstimateRequest {
    EstimateRequest {
        camera_id: camera.into(),
        frame_id,
        frame_width: FRAME_W as u32,
        frame_height: 1080,
        detections: vec![proto::Detection {
            crop: Some(crop()),
            span_m,
            ..detection("d", 900.0, 500.0, width_px, width_px / 2.0)
        }],
        ..Default::default()
    }
}

pub fn report(camera: &str, frame_id: u64, range_m: f64) -> TruthReport {
    TruthReport {
        camera_id: camera.into(),
        frame_id,
        detection_id: "d".into(),
        range_m,
        range_sigma_m: 2.0,
        source: "gps".into(),
        ..Default::default()
    }
}

pub fn served(config: dronedar_server::Config) -> dronedar_server::Config {
    let mut c = config;
    c.model.prior_span_m = Some(ASSUMED_SPAN_M);
    c
}
