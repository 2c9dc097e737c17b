//! Measures the server's crop staging, side by side in one run: the old path
//! (normalise each crop into its own f32 buffer at preprocessing, copy it
//! into the batch tensor at assembly) against the current one (keep the
//! resized u8 crop, normalise it straight into its batch row).
//!
//! ```sh
//! cargo run --release --example batch_assembly -- [ROUNDS] [SIZE]
//! ```
//!
//! Both paths go through `dronedar-core`'s preprocessing; only where the
//! f32 values are first written differs. Prints per-crop times (median of
//! ROUNDS) and the bytes each queued crop holds.

use std::time::Instant;

use dronedar_core::crop::normalize_into;
use dronedar_core::features::{BoxContext, BoxFeatureSet};
use dronedar_core::frame::FrameView;
use dronedar_core::geometry::{BoxPx, FrameSize};
use dronedar_core::sample::{CropSource, InputSpec, Preprocessor};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let rounds: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(30);
    let size: u32 = args.next().map(|a| a.parse()).transpose()?.unwrap_or(220);
    let (w, h) = (1920u32, 1080u32);
    let frame: Vec<u8> = (0..w as usize * h as usize * 3)
        .map(|i| (i * 31 % 251) as u8)
        .collect();
    let view = FrameView::rgb8(&frame, w, h)?;
    let ctx = BoxContext {
        frame: FrameSize::new(w, h)?,
        intrinsics: None,
    };
    let spec = InputSpec {
        size,
        box_features: BoxFeatureSet::WhAreaAspect,
    };
    let per = spec.crop_len();
    let mut pre = Preprocessor::new();
    println!("crop {size}², frame {w}×{h}, box 64×40 px, median of {rounds} rounds");
    println!(
        "| batch | old: normalise per crop + copy (µs/crop) | new: normalise into the batch (µs/crop) | old/new | queued bytes per crop old → new |"
    );
    println!("| ---: | ---: | ---: | ---: | ---: |");
    for batch in [1usize, 8, 32] {
        let boxes: Vec<BoxPx> = (0..batch)
            .map(|i| BoxPx {
                x_min: 100.0 + 50.0 * i as f32,
                y_min: 200.0 + 20.0 * i as f32,
                width: 64.0,
                height: 40.0,
            })
            .collect();
        let mut old = Vec::with_capacity(rounds);
        let mut new = Vec::with_capacity(rounds);
        let mut checksum = 0.0f64;
        for _ in 0..rounds {
            // Old: f32 per crop at preprocessing, memcpy at assembly.
            let t = Instant::now();
            let mut staged = Vec::with_capacity(batch);
            for b in &boxes {
                let mut crop = vec![0.0f32; per];
                let mut feat = vec![0.0f32; spec.feature_len()];
                pre.prepare(
                    &spec,
                    CropSource::Frame(view),
                    b,
                    &ctx,
                    &mut crop,
                    &mut feat,
                )?;
                staged.push((crop, feat));
            }
            let mut tensor = Vec::with_capacity(batch * per);
            for (crop, _) in &staged {
                tensor.extend_from_slice(crop);
            }
            old.push(t.elapsed().as_secs_f64() / batch as f64);
            checksum += f64::from(tensor[per / 2]);

            // New: u8 per crop at preprocessing, normalised into the row.
            let t = Instant::now();
            let mut staged = Vec::with_capacity(batch);
            for b in &boxes {
                let mut crop = vec![0u8; per];
                let mut feat = vec![0.0f32; spec.feature_len()];
                pre.prepare_u8(
                    &spec,
                    CropSource::Frame(view),
                    b,
                    &ctx,
                    &mut crop,
                    &mut feat,
                )?;
                staged.push((crop, feat));
            }
            let mut tensor = vec![0.0f32; batch * per];
            for (row, (crop, _)) in tensor.chunks_exact_mut(per).zip(&staged) {
                normalize_into(crop, size, row)?;
            }
            new.push(t.elapsed().as_secs_f64() / batch as f64);
            checksum -= f64::from(tensor[per / 2]);
        }
        if checksum != 0.0 {
            return Err("the two paths produced different tensors".into());
        }
        let (o, n) = (median(&mut old) * 1e6, median(&mut new) * 1e6);
        println!(
            "| {batch} | {o:.1} | {n:.1} | {:.2} | {} → {} |",
            o / n,
            per * 4,
            per
        );
    }
    Ok(())
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
