//! Section "Full 4K JPEG frames": the decoders alone on the 4K frame
//! (whole frame against the rows the boxes need), then whole frames with
//! 1–4 boxes through the server, split by stage from its `timings`.

use std::fmt::Write as _;
use std::time::Instant;

use dronedar_server::proto;

use crate::Args;
use crate::inproc::{BoxError, Running};
use crate::requests::{PLACEMENTS, frame_request, jpegs_4k};
use crate::stats::median_ms;

/// Crop-rect rows of `boxes` boxes at `placement`, as the server computes them.
fn box_rows(placement: &[(f32, f32); 4], boxes: usize) -> Result<Vec<(u32, u32)>, BoxError> {
    let frame = dronedar_core::geometry::FrameSize::new(3840, 2160)?;
    placement[..boxes]
        .iter()
        .map(|&(x, y)| {
            let r = dronedar_core::geometry::BoxPx {
                x_min: x,
                y_min: y,
                width: 48.0,
                height: 30.0,
            }
            .crop_rect(frame)?;
            Ok((r.y, r.y + r.height))
        })
        .collect()
}

/// The decoders alone, on the same frames: whole (the image crate, which
/// the server used before, and libjpeg-turbo, what it uses now) against the
/// rows four boxes need.
fn decode_4k(md: &mut String, jpegs: &[(&str, Vec<u8>)], reps: usize) -> Result<(), BoxError> {
    use dronedar_core::{jpeg_bands::RestartIndex, jpeg_rows};
    const MAX: u64 = 1 << 26;
    writeln!(
        md,
        "Decoding alone (median of {reps} calls each, one thread, 4 boxes). Whole: the image crate \
         (zune-jpeg, SIMD; what the server ran before) and libjpeg-turbo built from source, {simd} \
         (what trainer and server decode JPEGs with now, so crops are the same pixels in both). Rows: \
         libjpeg-turbo skipping the rows between the boxes (`jpeg_rows`, every row above the lowest box is \
         still entropy-decoded), and for the restart-marker file the bands cut at its markers \
         (`jpeg_bands`, nothing else read).\n",
        simd = if jpeg_rows::SIMD {
            "with its SIMD (nasm found at build time)"
        } else {
            "without SIMD (no nasm at build time)"
        }
    )?;
    writeln!(
        md,
        "| JPEG | whole, image crate (ms) | whole, libjpeg-turbo (ms) | rows, mid-frame boxes (ms) | rows, bottom-edge boxes (ms) | gain vs whole image crate (mid / bottom) |"
    )?;
    writeln!(md, "| --- | ---: | ---: | ---: | ---: | ---: |")?;
    for (name, jpeg) in jpegs {
        let zune = median_ms(reps, || {
            std::hint::black_box(image::load_from_memory_with_format(
                jpeg,
                image::ImageFormat::Jpeg,
            )?);
            Ok(())
        })?;
        let turbo = median_ms(reps, || {
            std::hint::black_box(jpeg_rows::decode_whole(jpeg, MAX, &Default::default())?);
            Ok(())
        })?;
        let mut rows = [0f64; 2];
        for (slot, (_, placement)) in rows.iter_mut().zip(&PLACEMENTS) {
            let spans = box_rows(placement, 4)?;
            *slot = match RestartIndex::parse(jpeg) {
                Some(index) => median_ms(reps, || {
                    for (lo, hi) in index.covering_bands(spans.iter().copied()) {
                        std::hint::black_box(index.decode_band(lo, hi, MAX)?);
                    }
                    Ok(())
                })?,
                None => median_ms(reps, || {
                    std::hint::black_box(jpeg_rows::decode_spans(
                        jpeg,
                        &spans,
                        MAX,
                        &Default::default(),
                    )?);
                    Ok(())
                })?,
            };
        }
        writeln!(
            md,
            "| {name} | {zune:.1} | {turbo:.1} | {:.1} | {:.1} | {:.1}× / {:.1}× |",
            rows[0],
            rows[1],
            zune / rows[0],
            zune / rows[1]
        )?;
    }
    writeln!(md)?;
    Ok(())
}

pub(crate) async fn frames_4k(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let jpegs = jpegs_4k()?;
    writeln!(md, "## Full 4K JPEG frames\n")?;
    writeln!(
        md,
        "The same 3840×2160 frame as two quality-90 JPEGs: {}. 1–4 boxes of 48×30 px, spread across the \
         middle of the frame or reaching its bottom edge (the worst case without restart markers).\n",
        jpegs
            .iter()
            .map(|(name, j)| format!("{name} ({:.1} MB)", j.len() as f64 / 1e6))
            .collect::<Vec<_>>()
            .join(", "),
    )?;
    decode_4k(md, &jpegs, a.frames.max(5))?;
    let server = Running::start(&a.model, |_| {}).await?;
    let mut client = server.client().await?;
    writeln!(
        md,
        "Through the server: {} frames per row, one client, default settings. Mean server-side milliseconds \
         per frame from the response's `timings`; decode + preprocess is what the frame costs before the \
         model.\n",
        a.frames
    )?;
    writeln!(
        md,
        "| JPEG | boxes at | boxes | decode | preprocess | decode + preprocess | queue | inference | server total | client round trip |"
    )?;
    writeln!(
        md,
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    let cells = jpegs.iter().flat_map(|j| {
        PLACEMENTS
            .iter()
            .flat_map(move |p| (1..=4usize).map(move |b| (j, p, b)))
    });
    for ((name, jpeg), (at, placement), boxes) in cells {
        let req = frame_request(jpeg, placement, boxes);
        client.estimate(req.clone()).await?; // warm-up
        let mut sums = [0f64; 5];
        let mut rtt = 0f64;
        for _ in 0..a.frames {
            let t = Instant::now();
            let r = client.estimate(req.clone()).await?.into_inner();
            rtt += t.elapsed().as_secs_f64() * 1e3;
            if r.estimates
                .iter()
                .any(|e| e.status != proto::DetectionStatus::Ok as i32)
            {
                return Err("a 4K detection was not ranged".into());
            }
            let t = r.timings.unwrap_or_default();
            for (s, v) in sums.iter_mut().zip([
                t.decode_us,
                t.preprocess_us,
                t.queue_us,
                t.inference_us,
                t.total_us,
            ]) {
                *s += v as f64 / 1e3;
            }
        }
        let n = a.frames as f64;
        writeln!(
            md,
            "| {name} | {at} | {boxes} | {:.1} | {:.2} | **{:.1}** | {:.1} | {:.1} | {:.1} | {:.1} |",
            sums[0] / n,
            sums[1] / n,
            (sums[0] + sums[1]) / n,
            sums[2] / n,
            sums[3] / n,
            sums[4] / n,
            rtt / n
        )?;
    }
    writeln!(md)?;
    server.stop().await?;
    Ok(())
}
