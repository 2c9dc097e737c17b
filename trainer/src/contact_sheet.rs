//! A PNG contact sheet of a dataset: one full frame with its box, then crops
//! across the range spectrum, each shown as context (the box's surroundings)
//! beside the exact model crop `prepare` caches. Everything is cut by
//! `dronedar-core`, so the sheet shows what training sees.

use std::path::Path;

use dronedar_core::features::BoxContext;
use dronedar_core::geometry::BoxPx;
use dronedar_core::sample::Preprocessor;

use crate::dataset::LabelledBox;
use crate::error::{Error, Result};
use crate::frame::decode_frame;

const LABEL_ROWS: u32 = 14;

/// Picks `n` samples at evenly spaced range quantiles.
pub fn pick_across_ranges(samples: &[LabelledBox], n: usize) -> Vec<&LabelledBox> {
    let mut sorted: Vec<&LabelledBox> = samples.iter().collect();
    sorted.sort_by(|a, b| a.range_ft.total_cmp(&b.range_ft));
    if sorted.is_empty() || n == 0 {
        return Vec::new();
    }
    (0..n)
        .map(|i| sorted[(i * (sorted.len() - 1)) / (n - 1).max(1)])
        .collect()
}

/// Renders the sheet for `samples` (typically [`pick_across_ranges`]) with
/// tiles of `tile`×`tile` pixels per panel, `cols` tiles a row.
pub fn render(samples: &[&LabelledBox], tile: u32, cols: u32, out: &Path) -> Result<()> {
    if samples.is_empty() || tile < 16 || cols == 0 {
        return Err(Error::Argument(
            "contact sheet needs samples, tile ≥ 16 and cols ≥ 1".into(),
        ));
    }
    let rows = (samples.len() as u32).div_ceil(cols);
    let cell_w = 2 * tile + 6;
    let cell_h = tile + LABEL_ROWS + 6;
    let width = cols * cell_w + 6;
    let first = samples[samples.len() / 2];
    let frame = decode_frame(&first.image)?;
    let banner_h =
        (u64::from(frame.height) * u64::from(width - 12) / u64::from(frame.width)) as u32;
    let height = banner_h + 12 + rows * cell_h + 6;
    let mut sheet = image::RgbImage::from_pixel(width, height, image::Rgb([24, 24, 28]));
    let mut pre = Preprocessor::new();

    // The banner: a whole frame, so the reader sees how small the drone is.
    let mut banner = vec![0u8; (banner_h * (width - 12) * 3) as usize];
    resize_whole(&frame, width - 12, banner_h, &mut banner, first)?;
    blit(&mut sheet, &banner, width - 12, banner_h, 6, 6);
    let s = f64::from(width - 12) / f64::from(frame.width);
    outline(&mut sheet, first.bbox, s, 6, 6, [255, 60, 40]);

    let mut context = vec![0u8; (tile * tile * 3) as usize];
    let mut model = vec![0u8; (tile * tile * 3) as usize];
    for (i, sample) in samples.iter().enumerate() {
        let img = decode_frame(&sample.image)?;
        let ctx = BoxContext {
            frame: sample.frame,
            intrinsics: None,
        };
        let b = sample.bbox;
        let side = (4.0 * b.width.max(b.height)).max(48.0);
        let around = BoxPx {
            x_min: b.x_min + b.width / 2.0 - side / 2.0,
            y_min: b.y_min + b.height / 2.0 - side / 2.0,
            width: side,
            height: side,
        };
        let path = &sample.image;
        pre.crop_u8(tile, &img.view(), &around, &ctx, &mut context)
            .map_err(|e| Error::core(path, e))?;
        pre.crop_u8(tile, &img.view(), &b, &ctx, &mut model)
            .map_err(|e| Error::core(path, e))?;
        let (cx, cy) = (
            6 + (i as u32 % cols) * cell_w,
            banner_h + 12 + (i as u32 / cols) * cell_h,
        );
        blit(&mut sheet, &context, tile, tile, cx, cy);
        blit(&mut sheet, &model, tile, tile, cx + tile + 2, cy);
        let label = format!("{:.0} ft {:.0}x{:.0}", sample.range_ft, b.width, b.height);
        text(&mut sheet, &label, cx + 2, cy + tile + 3, 2);
    }
    sheet
        .save_with_format(out, image::ImageFormat::Png)
        .map_err(|e| Error::Encode {
            path: out.to_owned(),
            reason: e.to_string(),
        })
}

/// The whole frame resized for display. The core resizes to squares only,
/// and this picture feeds no model, so the image crate does it.
fn resize_whole(
    frame: &dronedar_core::frame::RgbImage,
    w: u32,
    h: u32,
    out: &mut [u8],
    s: &LabelledBox,
) -> Result<()> {
    let img = image::RgbImage::from_raw(frame.width, frame.height, frame.data.clone()).ok_or_else(
        || Error::Encode {
            path: s.image.clone(),
            reason: "frame buffer size".into(),
        },
    )?;
    let small = image::imageops::resize(&img, w, h, image::imageops::FilterType::Triangle);
    out.copy_from_slice(small.as_raw());
    Ok(())
}

fn blit(sheet: &mut image::RgbImage, rgb: &[u8], w: u32, h: u32, x0: u32, y0: u32) {
    for y in 0..h {
        for x in 0..w {
            let i = ((y * w + x) * 3) as usize;
            if x0 + x < sheet.width() && y0 + y < sheet.height() {
                sheet.put_pixel(x0 + x, y0 + y, image::Rgb([rgb[i], rgb[i + 1], rgb[i + 2]]));
            }
        }
    }
}

fn outline(sheet: &mut image::RgbImage, b: BoxPx, s: f64, ox: u32, oy: u32, c: [u8; 3]) {
    // Pad the box so that the outline does not cover a few-pixel drone.
    let pad = 4.0;
    let x0 = (f64::from(b.x_min) * s - pad).max(0.0) as u32 + ox;
    let y0 = (f64::from(b.y_min) * s - pad).max(0.0) as u32 + oy;
    let x1 = (f64::from(b.x_min + b.width) * s + pad) as u32 + ox;
    let y1 = (f64::from(b.y_min + b.height) * s + pad) as u32 + oy;
    for x in x0..=x1 {
        for y in [y0, y1] {
            if x < sheet.width() && y < sheet.height() {
                sheet.put_pixel(x, y, image::Rgb(c));
            }
        }
    }
    for y in y0..=y1 {
        for x in [x0, x1] {
            if x < sheet.width() && y < sheet.height() {
                sheet.put_pixel(x, y, image::Rgb(c));
            }
        }
    }
}

/// 3×5 glyphs for the few characters labels use; hand-drawn because a font
/// stack (rasteriser plus font file) would dwarf this module.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 2, 2],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'f' => [3, 4, 6, 4, 4],
        't' => [4, 7, 4, 4, 3],
        'x' => [0, 5, 2, 5, 0],
        _ => [0; 5],
    }
}

fn text(sheet: &mut image::RgbImage, s: &str, x0: u32, y0: u32, scale: u32) {
    for (i, c) in s.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3u32 {
                if bits & (4 >> col) != 0 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let x = x0 + (i as u32 * 4 + col) * scale + dx;
                            let y = y0 + row as u32 * scale + dy;
                            if x < sheet.width() && y < sheet.height() {
                                sheet.put_pixel(x, y, image::Rgb([230, 230, 230]));
                            }
                        }
                    }
                }
            }
        }
    }
}
