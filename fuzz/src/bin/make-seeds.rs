//! Writes the seed corpus for `request_bytes`: well-formed requests of every
//! shape the API takes (PNG and JPEG frames, raw RGB/BGR/gray frames with
//! padded strides, pre-cut crops, boxes on and off the frame, NaN sizes),
//! protobuf-encoded. Generated, not committed: `bash fuzz/run.sh` runs it.

use std::path::PathBuf;

use dronedar_server::proto::{
    Detection, EncodedImage, EstimateRequest, Image, PixelFormat, RawImage, estimate_request, image,
};
use prost::Message;

fn encoded(w: u32, h: u32, format: ::image::ImageFormat) -> Vec<u8> {
    let img = ::image::RgbImage::from_fn(w, h, |x, y| {
        ::image::Rgb([(x * 9) as u8, (y * 5) as u8, 77])
    });
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), format)
        .expect("encoding an in-memory image");
    out
}

fn det(x: f32, y: f32, w: f32, h: f32) -> Detection {
    Detection {
        detection_id: format!("{x}-{y}"),
        x_min: x,
        y_min: y,
        width: w,
        height: h,
        ..Default::default()
    }
}

fn main() -> std::io::Result<()> {
    let dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "fuzz/corpus/request_bytes".into()),
    );
    std::fs::create_dir_all(&dir)?;
    let boxes = vec![
        det(2.0, 3.0, 10.5, 6.25),
        det(-5.0, -5.0, 8.0, 8.0),
        det(30.0, 1.0, 4.0, 4.0),
        det(100.0, 100.0, 3.0, 3.0),
        det(1.0, 1.0, f32::NAN, 2.0),
        det(1.0, 1.0, 0.0, 2.0),
    ];
    let mut seeds = Vec::new();
    // Hostile frames (issue 18): a scan bomb and a PNG whose iCCP chunk
    // inflates to 2.6 MB (small, so the fuzzer stays fast).
    for data in [
        dronedar_core::fixtures::progressive_scan_bomb(40, 70),
        dronedar_core::fixtures::png_with_inflating_iccp(
            &encoded(40, 24, ::image::ImageFormat::Png),
            10_000,
        ),
    ] {
        seeds.push(EstimateRequest {
            image: Some(estimate_request::Image::Encoded(EncodedImage { data })),
            detections: boxes.clone(),
            ..Default::default()
        });
    }
    for fmt in [::image::ImageFormat::Png, ::image::ImageFormat::Jpeg] {
        seeds.push(EstimateRequest {
            image: Some(estimate_request::Image::Encoded(EncodedImage {
                data: encoded(40, 24, fmt),
            })),
            detections: boxes.clone(),
            ..Default::default()
        });
    }
    for (format, c, pad) in [
        (PixelFormat::Rgb8, 3, 0),
        (PixelFormat::Bgr8, 3, 5),
        (PixelFormat::Gray8, 1, 3),
    ] {
        let (w, h) = (33u32, 21u32);
        let stride = w * c + pad;
        seeds.push(EstimateRequest {
            image: Some(estimate_request::Image::Raw(RawImage {
                width: w,
                height: h,
                format: format as i32,
                row_stride: stride,
                data: (0..stride * h).map(|i| (i * 7) as u8).collect(),
            })),
            detections: boxes.clone(),
            ..Default::default()
        });
    }
    let mut with_crops = boxes.clone();
    for (i, d) in with_crops.iter_mut().enumerate() {
        d.crop = Some(Image {
            kind: Some(if i % 2 == 0 {
                image::Kind::Encoded(EncodedImage {
                    data: encoded(12, 8, ::image::ImageFormat::Png),
                })
            } else {
                image::Kind::Raw(RawImage {
                    width: 6,
                    height: 4,
                    format: PixelFormat::Rgb8 as i32,
                    row_stride: 0,
                    data: vec![99; 72],
                })
            }),
        });
    }
    seeds.push(EstimateRequest {
        frame_width: 64,
        frame_height: 48,
        detections: with_crops,
        ..Default::default()
    });
    for (i, s) in seeds.iter().enumerate() {
        std::fs::write(dir.join(format!("seed-{i:02}.pb")), s.encode_to_vec())?;
    }
    println!("{} seeds in {}", seeds.len(), dir.display());

    // dataset_text: byte 0 = flags (bit 0 lenient, bit 1 metadata), then the file.
    let ds = dir.parent().unwrap_or(&dir).join("dataset_text");
    std::fs::create_dir_all(&ds)?;
    let labels = "0 0.50000000 0.40000000 0.02000000 0.01500000\n\n1 0.1 0.9 0.3 0.2\n";
    let bad_labels = "0 0.5 0.4 0.02\n0 nan 0.4 0.1 0.1\n0 0.5 0.4 -1 0.1\n";
    let metadata = "img_name,distance_3d_ft,span_m,focal_px\nf_0001.jpg,123.5,0.35,2058.8\nf_0002.jpg,,0.35,2058.8\nf_0003.jpg,nan\n";
    let bad_metadata = "img,distance\n\"unterminated,1\n";
    let files: [(u8, &str); 6] = [
        (0, labels),
        (1, bad_labels),
        (0, bad_labels),
        (2, metadata),
        (3, bad_metadata),
        (2, bad_metadata),
    ];
    for (i, (flags, text)) in files.iter().enumerate() {
        let mut bytes = vec![*flags];
        bytes.extend_from_slice(text.as_bytes());
        std::fs::write(ds.join(format!("seed-{i:02}")), bytes)?;
    }
    println!("{} seeds in {}", files.len(), ds.display());

    // jpeg_bands: JPEGs with restart intervals (4:2:0 and 4:4:4, aligned
    // with rows, spanning rows, and one that fits neither).
    jpeg_seeds(
        &dir.parent().unwrap_or(&dir).join("jpeg_bands"),
        &[(80, 3), (80, 6), (95, 6), (80, 5)],
        "jpg",
    )?;

    // jpeg_rows: whole JPEGs (4:2:0 and 4:4:4; no, aligned and misaligned
    // restart markers). `Arbitrary` takes the spans from the first bytes,
    // so a seed starts as a damaged file with a few spans and libFuzzer's
    // mutations find the rest.
    let rows_dir = dir.parent().unwrap_or(&dir).join("jpeg_rows");
    jpeg_seeds(&rows_dir, &[(80, 0), (95, 0), (80, 6), (80, 5)], "bin")?;
    // Hostile shapes (issue 18): progressive scan bombs under and over the
    // scan limit.
    use dronedar_core::decode::MAX_JPEG_SCANS;
    use dronedar_core::fixtures::progressive_scan_bomb;
    for (i, scans) in [MAX_JPEG_SCANS - 2, MAX_JPEG_SCANS + 10].into_iter().enumerate() {
        std::fs::write(
            rows_dir.join(format!("scan-bomb-{i:02}.bin")),
            progressive_scan_bomb(48, scans),
        )?;
    }
    Ok(())
}

/// One 48×40 textured JPEG per (quality, restart interval) in `dir`.
fn jpeg_seeds(dir: &std::path::Path, cases: &[(u8, u16)], ext: &str) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let rgb: Vec<u8> = (0..48u32 * 40 * 3).map(|i| (i * 13 % 251) as u8).collect();
    for (i, (quality, interval)) in cases.iter().enumerate() {
        let mut out = Vec::new();
        let mut enc = jpeg_encoder::Encoder::new(&mut out, *quality);
        enc.set_restart_interval(*interval);
        enc.encode(&rgb, 48, 40, jpeg_encoder::ColorType::Rgb)
            .map_err(std::io::Error::other)?;
        std::fs::write(dir.join(format!("seed-{i:02}.{ext}")), out)?;
    }
    println!("{} seeds in {}", cases.len(), dir.display());
    Ok(())
}
