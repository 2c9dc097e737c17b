//! What the soak sends: the well-behaved mix (JPEG, PNG and raw frames with
//! 1–3 boxes, and pre-cut crops) that unary callers and streams both draw
//! from, and the hostile shapes of the trickle with what each must be
//! answered.

use dronedar_core::fixtures::{png_with_inflating_iccp, progressive_scan_bomb};
use dronedar_server::proto::{
    self, CameraIntrinsics, Detection, EncodedImage, EstimateRequest, RawImage, estimate_request,
};
use rand::Rng;
use tonic::Code;

use crate::BoxError;

/// The kinds of well-behaved request, with their share of the mix: what a
/// detector pipeline sends (mostly pre-cut crops and JPEG frames).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Kind {
    Jpeg,
    Png,
    Raw,
    Crops,
}

const SHARES: [(Kind, u32); 4] = [
    (Kind::Jpeg, 25),
    (Kind::Png, 15),
    (Kind::Raw, 20),
    (Kind::Crops, 40),
];

/// A box a request asks about, in frame pixels; `track` for streams.
#[derive(Clone)]
pub struct Target {
    pub x: f32,
    pub y: f32,
    pub w: f32,
    pub h: f32,
    pub track: Option<String>,
}

/// Encoded frames built once (encoding is the client's cost, not the
/// server's) and the crop size of the served model.
pub struct Mix {
    jpeg: Vec<u8>,
    png: Vec<u8>,
    raw: Vec<u8>,
    crop: Vec<u8>,
    crop_size: u32,
}

/// Frame size of each kind: a 720p JPEG camera, a 640×512 PNG (a
/// machine-vision sensor), a 640×480 raw RGB feed; crops claim a 4K frame.
pub fn frame_size(kind: Kind) -> (u32, u32) {
    match kind {
        Kind::Jpeg => (1280, 720),
        Kind::Png => (640, 512),
        Kind::Raw => (640, 480),
        Kind::Crops => (3840, 2160),
    }
}

/// A 65° HFOV lens on a frame `w` wide: the shipped default needs fx.
fn intrinsics(w: u32, h: u32) -> CameraIntrinsics {
    let fx = f64::from(w) / 2.0 / 32.5_f64.to_radians().tan();
    CameraIntrinsics {
        fx,
        fy: fx,
        cx: f64::from(w) / 2.0,
        cy: f64::from(h) / 2.0,
    }
}

/// Sky with a gradient and noise, so decoders and crops do real work.
fn textured(w: u32, h: u32) -> image::RgbImage {
    let mut state = 0x9e37_79b9_u32;
    image::RgbImage::from_fn(w, h, |x, y| {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        let n = (state & 15) as u8;
        let sky = (150 + y * 60 / h) as u8;
        let ridge = if (x / 5 + y / 3) % 89 < 2 { 70 } else { 0 };
        image::Rgb([sky.saturating_sub(ridge) + n, sky - 30 + n, 210 - ridge + n])
    })
}

impl Mix {
    pub fn new(crop_size: u32) -> Result<Self, BoxError> {
        let (jw, jh) = frame_size(Kind::Jpeg);
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
            .encode_image(&textured(jw, jh))?;
        let (pw, ph) = frame_size(Kind::Png);
        let mut png = Vec::new();
        textured(pw, ph).write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
        let (rw, rh) = frame_size(Kind::Raw);
        let raw = textured(rw, rh).into_raw();
        let crop = textured(crop_size, crop_size).into_raw();
        Ok(Self {
            jpeg,
            png,
            raw,
            crop,
            crop_size,
        })
    }

    /// A kind drawn by the mix's shares.
    pub fn draw(rng: &mut impl Rng) -> Kind {
        let total: u32 = SHARES.iter().map(|s| s.1).sum();
        let mut pick = rng.random_range(0..total);
        for (kind, share) in SHARES {
            if pick < share {
                return kind;
            }
            pick -= share;
        }
        Kind::Crops
    }

    /// 1–3 boxes of 20–80 px somewhere inside a `kind` frame.
    pub fn targets(kind: Kind, rng: &mut impl Rng) -> Vec<Target> {
        let (w, h) = frame_size(kind);
        (0..rng.random_range(1..=3))
            .map(|_| {
                let bw = rng.random_range(20.0..80.0_f32);
                let bh = bw * rng.random_range(0.4..0.9_f32);
                Target {
                    x: rng.random_range(0.0..w as f32 - bw),
                    y: rng.random_range(0.0..h as f32 - bh),
                    w: bw,
                    h: bh,
                    track: None,
                }
            })
            .collect()
    }

    /// The request for `targets` in a `kind` frame.
    pub fn request(
        &self,
        kind: Kind,
        camera: &str,
        frame_id: u64,
        targets: &[Target],
    ) -> EstimateRequest {
        let (w, h) = frame_size(kind);
        let image = match kind {
            Kind::Jpeg => Some(estimate_request::Image::Encoded(EncodedImage {
                data: self.jpeg.clone(),
            })),
            Kind::Png => Some(estimate_request::Image::Encoded(EncodedImage {
                data: self.png.clone(),
            })),
            Kind::Raw => Some(estimate_request::Image::Raw(RawImage {
                width: w,
                height: h,
                format: proto::PixelFormat::Rgb8 as i32,
                row_stride: 0,
                data: self.raw.clone(),
            })),
            Kind::Crops => None,
        };
        let crop = (kind == Kind::Crops).then(|| proto::Image {
            kind: Some(proto::image::Kind::Raw(RawImage {
                width: self.crop_size,
                height: self.crop_size,
                format: proto::PixelFormat::Rgb8 as i32,
                row_stride: 0,
                data: self.crop.clone(),
            })),
        });
        EstimateRequest {
            camera_id: camera.to_owned(),
            frame_id,
            capture_time: Some(std::time::SystemTime::now().into()),
            image,
            frame_width: w,
            frame_height: h,
            detections: targets
                .iter()
                .enumerate()
                .map(|(i, t)| Detection {
                    detection_id: i.to_string(),
                    track_id: t.track.clone().unwrap_or_default(),
                    x_min: t.x,
                    y_min: t.y,
                    width: t.w,
                    height: t.h,
                    crop: crop.clone(),
                    ..Default::default()
                })
                .collect(),
            intrinsics: Some(intrinsics(w, h)),
            ..Default::default()
        }
    }
}

/// One hostile request of the trickle and the answers it may get: an RPC
/// status among `codes`, or OK as `ok` allows. Anything else is mishandled.
pub struct Hostile {
    pub name: &'static str,
    pub request: EstimateRequest,
    pub deadline: Option<std::time::Duration>,
    pub codes: &'static [Code],
    pub ok: OkMeans,
}

/// What an OK answer to a hostile request must hold to be right.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum OkMeans {
    /// OK is wrong: the request as a whole is malformed.
    Wrong,
    /// A bad detection in a good request: OK, with that detection refused.
    Refused,
    /// The hostile part is one the server skips unread (a PNG's iCCP
    /// chunk): OK is right whatever the detection's status.
    Fine,
}

fn with_image(data: Vec<u8>, w: u32, h: u32) -> EstimateRequest {
    EstimateRequest {
        camera_id: "soak-hostile".into(),
        image: Some(estimate_request::Image::Encoded(EncodedImage { data })),
        frame_width: w,
        frame_height: h,
        detections: vec![Detection {
            detection_id: "0".into(),
            x_min: 0.0,
            y_min: (h as f32 - 8.0).max(0.0),
            width: 8.0,
            height: 8.0,
            ..Default::default()
        }],
        intrinsics: Some(intrinsics(w.max(8), h.max(8))),
        ..Default::default()
    }
}

/// The statuses a malformed request may be refused with.
const BAD: &[Code] = &[
    Code::InvalidArgument,
    Code::ResourceExhausted,
    Code::OutOfRange,
];

pub fn hostile(mix: &Mix) -> Vec<Hostile> {
    let mut negative = mix.request(Kind::Jpeg, "soak-hostile", 0, &[]);
    negative.detections.push(Detection {
        detection_id: "0".into(),
        x_min: 10.0,
        y_min: 10.0,
        width: -5.0,
        height: f32::NAN,
        ..Default::default()
    });
    // One detection: the request is refused by that detection's status.
    let mut one = Mix::targets(Kind::Crops, &mut rand::rng());
    one.truncate(1);
    let mut long_id = mix.request(Kind::Crops, "soak-hostile", 0, &one);
    long_id.detections[0].detection_id = "x".repeat(4096);
    let mut short_raw = mix.request(
        Kind::Raw,
        "soak-hostile",
        0,
        &Mix::targets(Kind::Raw, &mut rand::rng()),
    );
    if let Some(estimate_request::Image::Raw(r)) = &mut short_raw.image {
        r.data.truncate(r.data.len() / 2);
    }
    let truncated = mix.jpeg[..mix.jpeg.len() / 3].to_vec();
    let small_png = {
        let mut out = Vec::new();
        image::RgbImage::new(8, 8)
            .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap_or_default();
        out
    };
    vec![
        Hostile {
            name: "negative width, NaN height",
            request: negative,
            deadline: None,
            codes: BAD,
            ok: OkMeans::Refused,
        },
        Hostile {
            name: "detection id of 4096 bytes",
            request: long_id,
            deadline: None,
            codes: BAD,
            ok: OkMeans::Refused,
        },
        Hostile {
            name: "raw frame half its length",
            request: short_raw,
            deadline: None,
            codes: BAD,
            ok: OkMeans::Wrong,
        },
        Hostile {
            name: "JPEG cut to a third",
            request: with_image(truncated, 1280, 720),
            deadline: None,
            codes: BAD,
            ok: OkMeans::Wrong,
        },
        Hostile {
            name: "not an image",
            request: with_image(b"GIF89a, or so it says".to_vec(), 64, 64),
            deadline: None,
            codes: BAD,
            ok: OkMeans::Wrong,
        },
        Hostile {
            name: "8×8 PNG with an iCCP chunk inflating to 166 MB",
            request: with_image(png_with_inflating_iccp(&small_png, 645_000), 8, 8),
            deadline: None,
            codes: BAD,
            ok: OkMeans::Fine,
        },
        Hostile {
            name: "4072² progressive JPEG, 1000 scans, 300 ms deadline",
            request: with_image(progressive_scan_bomb(4072, 1000), 4072, 4072),
            deadline: Some(std::time::Duration::from_millis(300)),
            codes: &[
                Code::InvalidArgument,
                Code::ResourceExhausted,
                Code::DeadlineExceeded,
            ],
            ok: OkMeans::Wrong,
        },
    ]
}
